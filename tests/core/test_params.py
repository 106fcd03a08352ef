"""Schema, validation and every shipped YAML (loaded without ROS)."""
import dataclasses
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings, strategies as st

from sim_core import params as pm
from sim_core.scene import build_scene, config_dir, list_scenes, load_scene

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_are_valid_and_documented():
    p = pm.ModelParams()
    specs = pm.parameter_specs(p)
    assert len(specs) == sum(len(dataclasses.fields(getattr(p, s))) for s in p.to_dict())
    for s in specs:
        assert s.description and s.unit is not None
        if s.kind == "float" and s.min is not None:
            assert s.min <= s.default <= (s.max if s.max is not None else float("inf")), s.path


def test_unknown_key_names_the_field():
    with pytest.raises(pm.ConfigError, match=r"geometry\.rod_heigth_m"):
        pm.model_params_from_dict({"geometry": {"rod_heigth_m": 0.02}})
    with pytest.raises(pm.ConfigError, match=r"geometri"):
        pm.model_params_from_dict({"geometri": {}})


@pytest.mark.parametrize("path,value,match", [
    ("electrical.series_resistance_ohm", -1.0, "below the minimum"),
    ("geometry.prestretch", float("nan"), "not finite"),
    ("fidelity.electrical", "superconducting", "not one of"),
    ("load.gravity_on", "yes", "not a boolean"),
    ("material.mu1_pa", "soft", "not a number"),
])
def test_bad_values_name_field_and_value(path, value, match):
    with pytest.raises(pm.ConfigError, match=match) as exc:
        pm.apply_overrides(pm.ModelParams(), {path: value})
    assert path in str(exc.value)


def test_outer_radius_must_exceed_inner():
    with pytest.raises(pm.ConfigError, match="outer_radius_m"):
        pm.Geometry(inner_radius_m=0.02, outer_radius_m=0.01)


def test_parse_override():
    assert pm.parse_override("load.mass_kg=0.04") == ("load.mass_kg", 0.04)
    assert pm.parse_override("fidelity.electrical=ideal") == ("fidelity.electrical", "ideal")
    with pytest.raises(pm.ConfigError):
        pm.parse_override("load.mass_kg")


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "config" / "scenes").glob("*.yaml")))
def test_every_scene_file_loads(name):
    scene = load_scene(name)
    assert scene.n_states == len(scene.x0) >= 1
    assert scene.dropped, f"{name}: say what physics the scene drops"


def test_every_yaml_in_config_parses():
    for path in (ROOT / "config").rglob("*.yaml"):
        assert yaml.safe_load(path.read_text()) is not None, path


def test_config_dir_and_list():
    assert (config_dir() / "scenes").is_dir()
    assert {"quasi_static", "mass_dashpot", "payload", "leg_squat", "leg_energy_recovery"} <= set(list_scenes())


def test_bad_scene_key_and_name():
    with pytest.raises(pm.ConfigError, match="fidelty"):
        build_scene({"fidelty": {}})
    with pytest.raises(pm.ConfigError, match="not a scene file"):
        load_scene("no_such_scene")


def test_undamped_quasi_static_needs_the_ideal_port():
    with pytest.raises(pm.ConfigError, match="fidelity.electrical"):
        load_scene("quasi_static", {"fidelity.electrical": "rc"})
    assert load_scene("quasi_static", {"fidelity.material": "maxwell", "fidelity.electrical": "rc"}).n_states == 5


_float_specs = [s for s in pm.parameter_specs() if s.kind == "float" and s.min is not None and s.max is not None]


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(_float_specs), st.floats(0.0, 1.0))
def test_in_range_values_accepted_out_of_range_refused(spec, frac):
    value = spec.min + frac * (spec.max - spec.min)
    try:
        pm.apply_overrides(pm.ModelParams(), {spec.path: value})
    except pm.ConfigError as exc:  # only the cross-field geometry rule may refuse an in-range value
        assert "outer_radius_m" in str(exc)
    with pytest.raises(pm.ConfigError, match=spec.path.split(".")[1]):
        pm.apply_overrides(pm.ModelParams(), {spec.path: spec.max * 2 + 1.0})
