"""The bench around the model: the HV amplifier and the sensors (scene section ``instrument:``).

One schema (``Instrument``: units, descriptions and ranges in the fields' metadata) builds the
dataclass from the scene's section and ``--set instrument.field=value``, and declares the ROS
parameters ``instrument.*`` of sim_node (``instrument_specs``). All zero: the ideal instrument,
the device exactly as without one.

**Amplifier** (per channel; acts on the supply voltage the model sees, one value per control
step, held over the step: a zero-order hold). From the command ``u`` (after the command rules)
and the previous output ``V[k-1]``:

1. first-order bandwidth ``f``: ``V = a V[k-1] + (1 - a) u``, ``a = exp(-2 pi f dt)`` (the lag's
   exact response over one step to an input held over it);
2. slew rate ``S``: ``|V - V[k-1]| <= S dt``;
3. current limit ``I``: the series-resistor current ``(V - v)/R_s`` (docs/MODEL.md, the electrical
   port; ``v`` = Q/C, the membrane's voltage at the step start) is held within ``+-I``:
   ``v - I R_s <= V <= v + I R_s``. Over a step with V held the membrane charges towards V, so
   the current is largest at the step start: the bound holds over the whole step (leakage aside,
   which only lowers the charging current). The output sags while the limit acts and recovers
   when the membrane has caught up; it never goes below 0 V (a unipolar supply).

**Sensors** (what is published as measured; the model's state is never touched): each
published sample is the true sample ``sensor_delay_s`` earlier (a whole number of control
steps; before t = delay: the sample at t = 0), stamped now, plus white Gaussian noise of
standard deviation ``stroke_noise_m`` (stroke), ``current_noise_a`` (both supply currents),
``voltage_noise_v`` (both supply monitors and both membrane voltages), the stroke then rounded
to ``stroke_resolution_m``. The noise comes from ``numpy.random.Generator(PCG64(seed))``, a block of
``NOISE_BLOCK`` x 7 normal draws at a time, one row per published sample in the order
(stroke, top current, bottom current, top supply, bottom supply, top voltage, bottom voltage):
the same seed gives the same noise, sample for sample, in lockstep and offline, whichever
noise levels are zero.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from sim_core.params import ConfigError, ParamSpec, number

__all__ = ["Amplifier", "Instrument", "Sensors", "instrument_from_mapping", "instrument_specs", "NOISE_BLOCK", "SENSED"]

#: normal draws made at a time (rows of 7, one row per published sample)
NOISE_BLOCK = 1024
#: the sensed signals, in the order of a noise row: (group, dcdea/state label)
SENSED = (("stroke", "stroke_m"), ("current", "top_current_a"), ("current", "bottom_current_a"),
          ("voltage", "top_supply_voltage_v"), ("voltage", "bottom_supply_voltage_v"),
          ("voltage", "top_voltage_v"), ("voltage", "bottom_voltage_v"))


def _f(default, unit, description, lo=None, hi=None):
    return field(default=default, metadata={"unit": unit, "description": description, "min": lo, "max": hi})


@dataclass(frozen=True)
class Instrument:
    """The amplifier and sensor model (all zero: ideal)."""

    amplifier_slew_v_per_s: float = _f(0.0, "V/s", "HV amplifier slew-rate limit per channel; 0 = unlimited",
                                       0.0, 1e12)
    amplifier_current_limit_a: float = _f(0.0, "A", "HV amplifier output current limit per channel (the output "
                                          "sags so that |(V_out - Q/C)/R_s| stays below it); 0 = unlimited",
                                          0.0, 10.0)
    amplifier_bandwidth_hz: float = _f(0.0, "Hz", "HV amplifier first-order bandwidth (-3 dB); 0 = ideal",
                                       0.0, 1e9)
    stroke_noise_m: float = _f(0.0, "m", "stroke sensor noise, standard deviation (white Gaussian)", 0.0, 1.0)
    current_noise_a: float = _f(0.0, "A", "current sensor noise, standard deviation (white Gaussian)", 0.0, 1.0)
    voltage_noise_v: float = _f(0.0, "V", "voltage monitor noise (supply and membrane voltages), standard "
                                "deviation (white Gaussian)", 0.0, 1e5)
    stroke_resolution_m: float = _f(0.0, "m", "stroke sensor quantisation step; 0 = none", 0.0, 1.0)
    sensor_delay_s: float = _f(0.0, "s", "transport delay of every measured output (a whole number of control "
                               "steps)", 0.0, 10.0)
    seed: int = _f(0, "1", "seed of the sensor noise (the same seed: the same noise, sample for sample)",
                   0, 2 ** 63 - 1)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            name = f"instrument.{f.name}"
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{name}: {value!r} is not a number")
            if f.name == "seed" and not isinstance(value, int):
                raise ConfigError(f"{name}: {value!r} is not an integer")
            if not math.isfinite(value):
                raise ConfigError(f"{name}: {value!r} is not finite")
            lo, hi = f.metadata["min"], f.metadata["max"]
            if value < lo:
                raise ConfigError(f"{name}: {value!r} is below the minimum {lo} {f.metadata['unit']}")
            if value > hi:
                raise ConfigError(f"{name}: {value!r} is above the maximum {hi} {f.metadata['unit']}")

    @property
    def has_amplifier(self) -> bool:
        return bool(self.amplifier_slew_v_per_s or self.amplifier_current_limit_a or self.amplifier_bandwidth_hz)

    @property
    def has_noise(self) -> bool:
        return bool(self.stroke_noise_m or self.current_noise_a or self.voltage_noise_v)

    @property
    def alters_samples(self) -> bool:
        """Noise, quantisation or a delay: a measured sample differs from the true one."""
        return self.has_noise or bool(self.stroke_resolution_m or self.sensor_delay_s)

    @property
    def ideal(self) -> bool:
        """No amplifier limit, no noise, no quantisation, no delay (the seed then changes nothing)."""
        return dataclasses.replace(self, seed=0) == Instrument()

    def delay_steps(self, dt_s: float) -> int:
        """``sensor_delay_s`` in control steps of ``dt_s``; ConfigError unless a whole number."""
        steps = self.sensor_delay_s / dt_s
        if abs(steps - round(steps)) > 1e-6:
            raise ConfigError(f"instrument.sensor_delay_s: {self.sensor_delay_s!r} is not a whole number of control "
                              f"steps of {dt_s:g} s")
        return int(round(steps))


def instrument_from_mapping(values: Mapping[str, Any] | None) -> Instrument:
    """``Instrument`` from the scene's ``instrument:`` mapping (unknown keys and bad values: ConfigError)."""
    values = dict(values or {})
    known = {f.name: f for f in dataclasses.fields(Instrument)}
    for key in values:
        if key not in known:
            raise ConfigError(f"instrument.{key}: unknown field (known: {sorted(known)})")
    out = {}
    for key, value in values.items():
        if key == "seed":
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            elif isinstance(value, str):
                try:
                    value = int(value)
                except ValueError:
                    raise ConfigError(f"instrument.seed: {value!r} is not an integer") from None
            out[key] = value
        else:
            out[key] = number(value, f"instrument.{key}")
    return Instrument(**out)


def instrument_specs(instrument: Instrument | None = None) -> list[ParamSpec]:
    """The instrument's fields as ``ParamSpec`` (path ``instrument.<field>``; defaults from ``instrument``)."""
    instrument = instrument or Instrument()
    return [ParamSpec(path=f"instrument.{f.name}", default=getattr(instrument, f.name), unit=f.metadata["unit"],
                      description=f.metadata["description"], min=f.metadata["min"], max=f.metadata["max"],
                      kind="int" if f.name == "seed" else "float", choices=None)
            for f in dataclasses.fields(Instrument)]


class Amplifier:
    """Both channels' HV amplifier (the module docstring's three steps), one output per control step.

    ``output(ch, u, v_membrane)``: the output held over the next step for the command ``u`` [V]
    (``v_membrane``: Q/C at the step start [V], used by the current limit only); ``v`` the outputs.
    ``outputs(u0, u1)``: both channels at once without the current limit (the device's per-step
    supply hook); ``shown`` the outputs it gave last (a list, updated in place; a reset of ``v``
    leaves it: it is what the last step was held at). ``safe``: anything with a ``safe_state``
    flag (the device's ``Simulator``); while it is set ``outputs`` gives and holds 0 V."""

    __slots__ = ("a", "max_step_v", "max_drop_v", "needs_membrane", "v", "shown", "safe")

    def __init__(self, instrument: Instrument, dt_s: float, series_resistance_ohm: float | None,
                 safe=None) -> None:
        f = instrument.amplifier_bandwidth_hz
        self.a = math.exp(-2.0 * math.pi * f * dt_s) if f > 0 else 0.0
        slew = instrument.amplifier_slew_v_per_s
        self.max_step_v = slew * dt_s if slew > 0 else math.inf
        limit = instrument.amplifier_current_limit_a
        if limit > 0 and series_resistance_ohm is None:
            raise ConfigError("instrument.amplifier_current_limit_a: needs a scene with a series-resistor electrical "
                              "port (fidelity.electrical other than ideal: the limit acts through R_s)")
        self.max_drop_v = limit * series_resistance_ohm if limit > 0 else math.inf
        self.needs_membrane = limit > 0
        self.v = [0.0, 0.0]
        self.shown = [0.0, 0.0]
        self.safe = safe

    def output(self, ch: int, u: float, v_membrane: float = 0.0) -> float:
        prev = self.v[ch]
        v = self.a * prev + (1.0 - self.a) * u if self.a else u
        step = self.max_step_v
        if v - prev > step:
            v = prev + step
        elif prev - v > step:
            v = prev - step
        drop = self.max_drop_v
        if v > v_membrane + drop:
            v = v_membrane + drop
        elif v < v_membrane - drop:
            v = v_membrane - drop
        if v < 0.0:
            v = 0.0
        self.v[ch] = v
        return v

    def outputs(self, u0: float, u1: float, t_s: float = 0.0) -> tuple[float, float]:
        """Both channels' ``output`` without the current limit (slew and bandwidth only: the same
        arithmetic, one call; 0 V while ``safe`` is in its safe state). ``t_s`` is not used (the
        signature of the stepper's supply hook, ``DeviceStepper.supply``, so that the device hands
        this method to the stepper as it is: one Python call per step)."""
        v, shown = self.v, self.shown
        safe = self.safe
        if safe is not None and safe.safe_state:
            v[0] = v[1] = shown[0] = shown[1] = 0.0
            return 0.0, 0.0
        a, step = self.a, self.max_step_v
        p0, p1 = v
        w0 = a * p0 + (1.0 - a) * u0 if a else u0
        w1 = a * p1 + (1.0 - a) * u1 if a else u1
        if w0 - p0 > step:
            w0 = p0 + step
        elif p0 - w0 > step:
            w0 = p0 - step
        if w1 - p1 > step:
            w1 = p1 + step
        elif p1 - w1 > step:
            w1 = p1 - step
        if w0 < 0.0:
            w0 = 0.0
        if w1 < 0.0:
            w1 = 0.0
        v[0] = shown[0] = w0
        v[1] = shown[1] = w1
        return w0, w1

    def hold(self, ch: int, v: float) -> None:
        """The output is ``v`` whatever was asked (a trip: 0 V; the safe state: 0 V)."""
        self.v[ch] = v


class Sensors:
    """What is published as measured from a true ``dcdea/state`` row (the module docstring):
    noise (seeded), stroke quantisation, stuck and dropped-out signals; the delay is the
    device's (it hands over the row of ``sensor_delay_s`` earlier)."""

    def __init__(self, instrument: Instrument, labels: Sequence[str]) -> None:
        at = {label: j for j, label in enumerate(labels)}
        sigma = {"stroke": instrument.stroke_noise_m, "current": instrument.current_noise_a,
                 "voltage": instrument.voltage_noise_v}
        self._noise = [(j, at[label], sigma[group]) for j, (group, label) in enumerate(SENSED) if sigma[group] > 0]
        self._rng = np.random.Generator(np.random.PCG64(instrument.seed))
        self._block = np.empty((0, len(SENSED)))
        self._next = 0
        self._stroke = at["stroke_m"]
        self._resolution = instrument.stroke_resolution_m
        self.at = at
        self.previous: tuple[float, ...] | None = None  # the last measured row
        self._stuck: dict[int, float] = {}

    def noise_rows(self, n: int) -> np.ndarray:
        """The next ``n`` rows of standard normal draws (7 per published sample): the rows ``n``
        calls of ``next_noise`` would give, in one array (the same blocks, copied out)."""
        out = np.empty((n, len(SENSED)))
        filled = 0
        while filled < n:
            if self._next >= len(self._block):
                self._block = self._rng.standard_normal((NOISE_BLOCK, len(SENSED)))
                self._next = 0
            take = min(n - filled, len(self._block) - self._next)
            out[filled:filled + take] = self._block[self._next:self._next + take]
            self._next += take
            filled += take
        return out

    def noise_state(self) -> tuple:
        """Where the noise stream is (for ``set_noise_state``: rows taken ahead and not used given back)."""
        return self._rng.bit_generator.state, self._block, self._next

    def set_noise_state(self, state: tuple) -> None:
        """Back to a ``noise_state``: the next row drawn is the one that was next then."""
        self._rng.bit_generator.state, self._block, self._next = state

    def next_noise(self) -> np.ndarray:
        """The next row of standard normal draws (a view into the current block)."""
        if self._next >= len(self._block):
            self._block = self._rng.standard_normal((NOISE_BLOCK, len(SENSED)))
            self._next = 0
        row = self._block[self._next]
        self._next += 1
        return row

    def measure(self, row: Sequence[float], t_s: float, dropped: Sequence[str] = (),
                stuck: Sequence[str] = ()) -> tuple[float, ...]:
        """The measured row of the true ``row``, stamped ``t_s``."""
        z = list(row)
        z[0] = t_s
        if self._noise:
            if self._next >= len(self._block):
                self._block = self._rng.standard_normal((NOISE_BLOCK, len(SENSED)))
                self._next = 0
            n = self._block[self._next]
            self._next += 1
            for j, i, sigma in self._noise:
                z[i] += sigma * float(n[j])
        if self._resolution > 0:
            res = self._resolution
            z[self._stroke] = math.floor(z[self._stroke] / res + 0.5) * res
        if stuck or self._stuck:
            now = {self.at[label] for label in stuck}
            for i in now - set(self._stuck):  # the value measured last, before the fault
                self._stuck[i] = self.previous[i] if self.previous is not None else z[i]
            for i in set(self._stuck) - now:
                del self._stuck[i]
            for i, v in self._stuck.items():
                z[i] = v
        self.previous = tuple(z)
        for label in dropped:
            z[self.at[label]] = math.nan
        return tuple(z)
