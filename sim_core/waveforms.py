"""Antagonistic drive signals: duty-ratio square pairs (with passive gaps) and sine pairs.

A waveform is a frozen description packed into a small float array for the compiled kernels
(``Waveform.packed``); ``Waveform.value(t)`` is the same formula in Python. Square channel:
on (amplitude) while frac(f t - phase) < duty_ratio. Sine pairs: the paper's "sinusoidal"
drive is undefined for two membranes (E^2 makes a +-A sine on both cancel), so we offer
``half_wave`` (top = A max(sin, 0), bottom = A max(-sin, 0): a +-A sine split by polarity,
the analogue of the paper's square pair; used for every headline number) and ``offset``
(top = A (1 + sin)/2, bottom = A (1 - sin)/2). See docs/MODEL.md.

The drive is a parameter like the model's: ``DRIVE_SCHEMA`` gives each field of a scene's
``drive:`` mapping its unit, range and description, and the same fields are the override paths
``drive.<field>`` (``--set drive.frequency_hz=2``), read by ``drive_from_dict`` and
``apply_drive_overrides`` (docs/CORE_API.md, 'The drive as parameters').
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba as nb
import numpy as np

from ._dispatch import compiled_overload

__all__ = ["Waveform", "square_pair", "sine_pair", "constant_pair", "PRESETS", "wave_value", "wave_pair", "EDGE_EPS",
           "WaveKind", "KINDS", "DRIVE_SCHEMA", "drive_specs", "drive_fields", "drive_from_dict",
           "apply_drive_overrides"]


class WaveKind(IntEnum):
    """The waveform kinds; the value is the code in ``Waveform.packed[0]`` that ``wave_value`` reads."""

    SQUARE = 0
    SINE_HALF_WAVE = 1
    SINE_OFFSET = 2
    CONSTANT = 3


KINDS = tuple(k.name.lower() for k in WaveKind)  # ('square', 'sine_half_wave', 'sine_offset', 'constant')
KIND_SQUARE, KIND_SINE_HALF, KIND_SINE_OFFSET, KIND_CONSTANT = (int(k) for k in WaveKind)
EDGE_EPS = 1e-9  # an instant within 1e-9 of an edge (in cycles) counts as after it


@dataclass(frozen=True)
class Waveform:
    kind: str  # square | sine_half_wave | sine_offset | constant
    amplitude_v: float
    frequency_hz: float
    duty_ratio_top: float = 0.5
    duty_ratio_bottom: float = 0.5
    phase_top: float = 0.0
    phase_bottom: float = 0.5
    amplitude_bottom_v: float | None = None  # constant kind: (top, bottom) levels

    def __post_init__(self):
        from .params import ConfigError

        if self.kind not in KINDS:
            raise ConfigError(f"waveform.kind: {self.kind!r} is not square, sine_half_wave, sine_offset or constant")
        if not (math.isfinite(self.amplitude_v) and self.amplitude_v >= 0):
            raise ConfigError(f"waveform.amplitude_v: {self.amplitude_v!r} must be finite and >= 0")
        if self.kind != "constant" and not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise ConfigError(f"waveform.frequency_hz: {self.frequency_hz!r} must be > 0")
        for name in ("duty_ratio_top", "duty_ratio_bottom"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"waveform.{name}: {v!r} must be in [0, 1]")
        for name in ("phase_top", "phase_bottom"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"waveform.{name}: {getattr(self, name)!r} is not finite")
        if self.amplitude_bottom_v is not None and not (math.isfinite(self.amplitude_bottom_v)
                                                        and self.amplitude_bottom_v >= 0):
            raise ConfigError(f"waveform.amplitude_bottom_v: {self.amplitude_bottom_v!r} must be finite and >= 0")

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    @property
    def packed(self) -> np.ndarray:
        kind = WaveKind[self.kind.upper()]
        bottom = self.amplitude_v if self.amplitude_bottom_v is None else self.amplitude_bottom_v
        return np.array([kind, self.amplitude_v, self.frequency_hz, self.duty_ratio_top, self.duty_ratio_bottom,
                         self.phase_top, self.phase_bottom, bottom], dtype=float)

    def value(self, t_s: float) -> tuple[float, float]:
        # the packed array and the compiled wave_pair for its types are bound once per (frozen)
        # waveform: a Python driver evaluates value() at every handshake (1.0 -> ~0.3 us a call);
        # ``packed`` itself still returns a fresh array for callers to own
        bound = self.__dict__.get("_bound_value")
        if bound is None:
            wp = self.packed
            wave_pair(wp, 0.0)  # compiled (or loaded from the cache) for these types
            bound = (wp, compiled_overload(wave_pair, (wp, 0.0)))
            object.__setattr__(self, "_bound_value", bound)
        wp, fn = bound
        return fn(wp, float(t_s))  # a tuple of Python floats; no buffer, so safe from several threads

    def edges(self, t0: float, t1: float) -> list[float]:
        """Switching instants in (t0, t1) (square only; a sine has none)."""
        if self.kind != "square":
            return []
        f = self.frequency_hz
        times = []
        for phase, dr in ((self.phase_top, self.duty_ratio_top), (self.phase_bottom, self.duty_ratio_bottom)):
            if dr <= 0.0 or dr >= 1.0:
                continue
            for offset in (phase, phase + dr):
                k0 = math.floor(t0 * f - offset)
                for k in range(k0, int(math.ceil(t1 * f - offset)) + 1):
                    t = (k + offset) / f
                    if t0 < t < t1:
                        times.append(t)
        return sorted(set(round(t, 12) for t in times))


@nb.njit(cache=True, error_model="numpy")
def wave_value(wp, t, out):
    """Packed waveform wp at time t into out[2] = (top, bottom) [V]."""
    kind = int(wp[0])
    A = wp[1]
    if kind == KIND_CONSTANT:
        out[0] = A
        out[1] = wp[7]
        return
    f = wp[2]
    if kind == KIND_SQUARE:
        for k in range(2):
            ph = wp[5 + k]
            dr = wp[3 + k]
            c = t * f - ph + EDGE_EPS
            frac = c - math.floor(c)
            out[k] = (A if k == 0 else wp[7]) if frac < dr else 0.0
        return
    s = math.sin(2.0 * math.pi * f * t)
    if kind == KIND_SINE_HALF:
        out[0] = A * max(s, 0.0)
        out[1] = wp[7] * max(-s, 0.0)
    else:
        out[0] = 0.5 * A * (1.0 + s)
        out[1] = 0.5 * wp[7] * (1.0 - s)


@nb.njit(cache=True, error_model="numpy")
def wave_pair(wp, t):
    """``wave_value`` as a tuple (top, bottom) [V]: what ``Waveform.value`` calls from Python (the
    buffer is allocated in compiled code, where it costs a fraction of a NumPy array's)."""
    out = np.empty(2)
    wave_value(wp, t, out)
    return out[0], out[1]


def square_pair(amplitude_v, frequency_hz, duty_ratio_top=0.5, duty_ratio_bottom=0.5, phase_top=0.0,
                phase_bottom=0.5) -> Waveform:
    return Waveform("square", float(amplitude_v), float(frequency_hz), float(duty_ratio_top),
                    float(duty_ratio_bottom), float(phase_top), float(phase_bottom))


def reduced_duty_pair(amplitude_v, frequency_hz, duty_ratio) -> Waveform:
    """Symmetric pair of Fig 17: each membrane on for DR of the period, then a passive gap."""
    return square_pair(amplitude_v, frequency_hz, duty_ratio, duty_ratio, 0.0, 0.5)


def sine_pair(amplitude_v, frequency_hz, mode="half_wave") -> Waveform:
    kind = {"half_wave": "sine_half_wave", "offset": "sine_offset"}.get(mode)
    if kind is None:
        from .params import ConfigError

        raise ConfigError(f"waveform.mode: {mode!r} is not half_wave or offset")
    return Waveform(kind, float(amplitude_v), float(frequency_hz))


def constant_pair(top_v, bottom_v) -> Waveform:
    return Waveform("constant", float(top_v), 1.0, amplitude_bottom_v=float(bottom_v))


PRESETS = {
    # section 3.4 / Figs 7, 8, 10: 3 kV, 0.25 Hz, antagonistic square
    "characterisation_0p25hz": square_pair(3000.0, 0.25),
    # section 4: 3 kV, 1 Hz
    "energetic_1hz": square_pair(3000.0, 1.0),
    # Fig 21: 2 s cycle; Phi_I on 0-1 s, both off 1-1.2 s, Phi_II on 1.2-2 s
    "leg_energy_recovery": square_pair(3000.0, 0.5, 0.5, 0.4, 0.0, 0.6),
}


# The drive's fields as parameters: (field, unit, description, min, max); kind is a choice, the rest
# floats. The ranges are those of the controller node's parameters: a supply up to 20 kV, a cycle
# of 1e-4..1000 Hz, duty ratios and phases as fractions of the cycle.
DRIVE_SCHEMA = (
    ("kind", "", "square pair, rectified (half-wave) sine, offset sine, or constant", None, None),
    ("amplitude_v", "V", "on-level of the square pair / sine amplitude / constant top level", 0.0, 20000.0),
    ("frequency_hz", "Hz", "cycle frequency (ignored by constant)", 1e-4, 1000.0),
    ("duty_ratio_top", "1", "fraction of the cycle the top membrane is on (square)", 0.0, 1.0),
    ("duty_ratio_bottom", "1", "fraction of the cycle the bottom membrane is on (square)", 0.0, 1.0),
    ("phase_top", "1", "start of the top on-phase, in cycles (square)", 0.0, 1.0),
    ("phase_bottom", "1", "start of the bottom on-phase, in cycles (square)", 0.0, 1.0),
    ("amplitude_bottom_v", "V", "bottom channel level (absent or null: same as amplitude_v)", 0.0, 20000.0),
)
_DRIVE_FIELDS = tuple(f[0] for f in DRIVE_SCHEMA)
DEFAULT_PRESET = "characterisation_0p25hz"  # a scene without drive: gets this one


def drive_fields(wave: Waveform) -> dict:
    """The drive: mapping that describes ``wave`` (what a scene file would write)."""
    out = {f: getattr(wave, f) for f in _DRIVE_FIELDS}
    if out["amplitude_bottom_v"] is None:
        del out["amplitude_bottom_v"]
    return out


def drive_specs(wave: Waveform | None = None) -> list:
    """The drive's override paths as params.ParamSpec ("drive.frequency_hz", ...), defaults from ``wave``
    (default: the preset a scene without a drive gets)."""
    from .params import ParamSpec

    fields = drive_fields(wave or PRESETS[DEFAULT_PRESET])
    return [ParamSpec(path=f"drive.{name}", default=fields.get(name), unit=unit, description=text, min=lo, max=hi,
                      kind="str" if name == "kind" else "float", choices=KINDS if name == "kind" else None)
            for name, unit, text, lo, hi in DRIVE_SCHEMA]


def drive_from_dict(spec: dict | None, name: str = "drive") -> Waveform:
    """A Waveform from a scene's drive: mapping: ``preset`` (optional) gives the starting fields, the
    other keys (DRIVE_SCHEMA) replace them; each checked against its range; ConfigError names
    ``name.field`` and the value. Numbers may be ints or text Python's float() reads."""
    from .params import ConfigError, finite_number

    if spec is None:
        spec = {"preset": DEFAULT_PRESET}
    if not isinstance(spec, dict):
        raise ConfigError(f"{name}: expected a mapping, got {spec!r}")
    known = ("preset",) + _DRIVE_FIELDS
    for key in spec:
        if key not in known:
            raise ConfigError(f"{name}.{key}: unknown key (known: {sorted(known)})")
    fields: dict = {"kind": "square"}
    if "preset" in spec:
        preset = spec["preset"]
        if not isinstance(preset, str) or preset not in PRESETS:
            raise ConfigError(f"{name}.preset: {preset!r} is not one of {sorted(PRESETS)}")
        fields = drive_fields(PRESETS[preset])
    fields.update({k: v for k, v in spec.items() if k != "preset"})
    kind = fields["kind"]
    if kind not in KINDS:
        raise ConfigError(f"{name}.kind: {kind!r} is not one of {list(KINDS)}")
    if "amplitude_v" not in fields:
        raise ConfigError(f"{name}.amplitude_v: missing (the drive's level, V)")
    if "frequency_hz" not in fields:
        if kind != "constant":
            raise ConfigError(f"{name}.frequency_hz: missing (a {kind} drive needs its cycle frequency, Hz)")
        fields["frequency_hz"] = 1.0
    values = {}
    for field, unit, _, lo, hi in DRIVE_SCHEMA[1:]:
        if field in fields and not (field == "amplitude_bottom_v" and fields[field] is None):
            values[field] = finite_number(fields[field], f"{name}.{field}", lo, hi, unit)
    return Waveform(kind, **values)


def apply_drive_overrides(drive: Waveform | dict | None, overrides: dict | None) -> Waveform:
    """``drive`` (a Waveform, or a scene's drive: mapping) with {"drive.field": value} replaced
    ("drive.preset" first restarts from that preset), validated as a scene file's drive."""
    from .params import ConfigError

    spec = drive_fields(drive) if isinstance(drive, Waveform) else dict(drive or {"preset": DEFAULT_PRESET})
    overrides = overrides or {}
    for path in overrides:
        if not path.startswith("drive.") or path[len("drive."):] not in ("preset",) + _DRIVE_FIELDS:
            raise ConfigError(f"{path}: unknown drive parameter (known: drive.preset, "
                              f"{', '.join('drive.' + f for f in _DRIVE_FIELDS)})")
    if "drive.preset" in overrides:
        spec = {"preset": overrides["drive.preset"]}
    spec.update({path[len("drive."):]: v for path, v in overrides.items() if path != "drive.preset"})
    return drive_from_dict(spec, "drive")
