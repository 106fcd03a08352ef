"""The drive as parameters (issue 12 item 3): drive.<field> overrides, validated like the model's."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim_core import runs
from sim_core import params as pm
from sim_core import waveforms as wf
from sim_core.scene import config_dir, load_scene, override_specs, split_overrides

ROOT = Path(__file__).resolve().parents[2]


def _scene_file_with_drive(tmp_path, scene_name, drive: dict) -> Path:
    """The shipped scene, its drive: replaced by ``drive`` (the equivalent scene file of an override)."""
    data = pm.load_yaml((config_dir() / "scenes" / f"{scene_name}.yaml").read_text())
    data["drive"] = drive
    import yaml

    path = tmp_path / f"{scene_name}_edited.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _run(scene, seconds=2.0):
    r = runs.simulate(scene, "ros2", dt_s=1e-3, duration_s=seconds)
    return np.column_stack([r[k] for k in ("stroke_m", "current_top_a", "current_bottom_a", "input_power_w")])


def test_drive_override_runs_exactly_like_the_equivalent_scene_file(tmp_path):
    base = load_scene("mass_dashpot")  # drive: {preset: energetic_1hz}
    over = load_scene("mass_dashpot", {"drive.frequency_hz": 2, "drive.duty_ratio_bottom": "0.3"})
    edited = dict(wf.drive_fields(wf.PRESETS["energetic_1hz"]), frequency_hz=2.0, duty_ratio_bottom=0.3)
    from_file = load_scene(str(_scene_file_with_drive(tmp_path, "mass_dashpot", edited)))
    assert over.drive == from_file.drive != base.drive
    a, b = _run(over), _run(from_file)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run(base))  # the override did change the run


def test_drive_preset_override_and_fields_on_top():
    s = load_scene("mass_dashpot", {"drive.preset": "leg_energy_recovery", "drive.amplitude_v": 2.5e3})
    assert s.drive == wf.Waveform("square", 2500.0, 0.5, 0.5, 0.4, 0.0, 0.6)
    assert load_scene("leg_squat", {"drive.kind": "sine_half_wave"}).drive == wf.sine_pair(3000.0, 1.0)


def test_scene_file_preset_with_fields_on_top():
    from sim_core.scene import build_scene

    s = build_scene({"drive": {"preset": "energetic_1hz", "frequency_hz": 3}}, name="x")
    assert s.drive == wf.square_pair(3000.0, 3.0)


@pytest.mark.parametrize("path,value,match", [
    ("drive.frequency_hz", 0, "at least 0.0001"),
    ("drive.frequency_hz", 2000.0, "above the maximum 1000"),
    ("drive.frequency_hz", float("nan"), "not finite"),
    ("drive.amplitude_v", float("inf"), "not finite"),
    ("drive.amplitude_v", -1.0, "at least 0"),
    ("drive.amplitude_v", "loud", "not a number"),
    ("drive.duty_ratio_top", 1.5, "above the maximum"),
    ("drive.phase_bottom", True, "not a number"),
    ("drive.kind", "sawtooth", "not one of"),
    ("drive.preset", "fast", "not one of"),
    ("drive.frequency", 1.0, "unknown drive parameter"),
])
def test_bad_drive_overrides_name_the_path(path, value, match):
    with pytest.raises(pm.ConfigError, match=match) as exc:
        load_scene("mass_dashpot", {path: value})
    assert str(exc.value).startswith(path) and "\n" not in str(exc.value)


@pytest.mark.parametrize("drive,match", [
    ({"kind": "square"}, r"x\.drive\.amplitude_v: missing"),
    ({"kind": "square", "amplitude_v": 3e3}, r"x\.drive\.frequency_hz: missing"),
    ({"preset": "energetic_1hz", "frequency_hz": float("nan")}, r"x\.drive\.frequency_hz: .* not finite"),
    ({"preset": "energetic_1hz", "phase_top": 2}, r"x\.drive\.phase_top: 2 is above"),
    ([1, 2], r"x\.drive: expected a mapping"),
])
def test_bad_drive_in_a_scene_file_names_the_scene_and_field(drive, match):
    from sim_core.scene import build_scene

    with pytest.raises(pm.ConfigError, match=match):
        build_scene({"drive": drive}, name="x")


def test_constant_drive_needs_no_frequency():
    from sim_core.scene import build_scene

    s = build_scene({"drive": {"kind": "constant", "amplitude_v": 3e3, "amplitude_bottom_v": 1e3}}, name="x")
    assert s.drive.value(0.7) == (3000.0, 1000.0)


def test_model_paths_and_drive_paths_are_split_and_listed():
    assert split_overrides({"load.mass_kg": 1, "drive.frequency_hz": 2}) == ({"load.mass_kg": 1},
                                                                             {"drive.frequency_hz": 2})
    scene = load_scene("mass_dashpot")
    specs = {s.path: s for s in override_specs(scene)}
    assert specs["drive.frequency_hz"].default == 1.0 and specs["drive.frequency_hz"].max == 1000.0
    assert specs["drive.kind"].choices == wf.KINDS
    assert specs["electrical.series_resistance_ohm"].default == 35e6
    with pytest.raises(pm.ConfigError, match="drive path applies to a scene"):
        pm.apply_overrides(pm.ModelParams(), {"drive.frequency_hz": 2.0})


_drive_values = st.fixed_dictionaries({}, optional={
    "drive.amplitude_v": st.floats(0.0, 20000.0),
    "drive.frequency_hz": st.floats(1e-4, 1000.0),
    "drive.duty_ratio_top": st.floats(0.0, 1.0),
    "drive.duty_ratio_bottom": st.floats(0.0, 1.0),
    "drive.phase_top": st.floats(0.0, 1.0),
    "drive.phase_bottom": st.floats(0.0, 1.0),
    "drive.kind": st.sampled_from(wf.KINDS),
})


@settings(max_examples=60, deadline=None)
@given(_drive_values, st.sampled_from(["mass_dashpot", "leg_squat", "bare"]))
def test_hypothesis_drive_override_equals_the_edited_scene_file(overrides, scene_name):
    """Every in-range drive override gives the drive its scene file would (typed as --set text)."""
    from sim_core.scene import build_scene

    texts = dict(pm.parse_override(f"{p}={v!r}" if isinstance(v, float) else f"{p}={v}") for p, v in overrides.items())
    over = load_scene(scene_name, texts)
    data = pm.load_yaml((config_dir() / "scenes" / f"{scene_name}.yaml").read_text())
    data["drive"] = dict(wf.drive_fields(load_scene(scene_name).drive),
                         **{p[len("drive."):]: v for p, v in overrides.items()})
    assert over.drive == build_scene(data, name=scene_name).drive
    assert np.array_equal(over.drive.packed, build_scene(data, name=scene_name).drive.packed)


def test_cli_set_reaches_the_drive(tmp_path):
    """dcdea simulate --set drive.frequency_hz=2 writes the CSV the edited scene file writes."""
    edited = dict(wf.drive_fields(wf.PRESETS["energetic_1hz"]), frequency_hz=2.0)
    path = _scene_file_with_drive(tmp_path, "mass_dashpot", edited)
    outs = []
    for args in (["--scene", "mass_dashpot", "--set", "drive.frequency_hz=2e0"], ["--scene", str(path)]):
        csv = tmp_path / f"{len(outs)}.csv"
        res = subprocess.run([sys.executable, "-m", "dcdea_ros.cli", "simulate", *args, "--duration-s", "1.5",
                              "--csv", str(csv)], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        outs.append(csv.read_text())
    assert outs[0] == outs[1]
    res = subprocess.run([sys.executable, "-m", "dcdea_ros.cli", "simulate", "--scene", "mass_dashpot", "--set",
                          "drive.frequency_hz=0", "--duration-s", "1"], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode != 0 and "drive.frequency_hz" in res.stderr and "Traceback" not in res.stderr
