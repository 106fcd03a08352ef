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


# -- numbers as users type them (issue 9 item 3) ------------------------------------------------------------------

@pytest.mark.parametrize("text", ["35e6", "3.5e7", "35000000", "3.5E+07", "35_000_000", "35e+6", "3.5e7 "])
def test_set_reads_numbers_as_python_does(text):
    path, value = pm.parse_override(f"electrical.series_resistance_ohm={text}")
    assert value == float(text)
    p = pm.apply_overrides(pm.ModelParams(), {path: value})
    assert p.electrical.series_resistance_ohm == float(text) and isinstance(p.electrical.series_resistance_ohm, float)


@pytest.mark.parametrize("text,expected", [("1e-3", 1e-3), ("1.0e5", 1.0e5), (".5", 0.5), ("5.", 5.0), ("-2E-3", -2e-3),
                                           ("012", 12), ("7", 7), ("1_000.5", 1000.5)])
def test_yaml_numbers_follow_python_not_yaml_1_1(text, expected):
    value = pm.load_yaml(text)
    assert value == expected and type(value) is type(expected)


def test_yaml_keeps_its_other_scalars():
    assert pm.load_yaml("{a: .inf, b: yes, c: null, d: '35e6', e: rc_leak, f: 0x10}") == {
        "a": float("inf"), "b": True, "c": None, "d": "35e6", "e": "rc_leak", "f": 16}


def _spellings(x: float) -> list[str]:
    """Ways a user may write x: repr, exponent with and without sign/dot, upper case, fixed, integer."""
    out = [repr(x), f"{x:e}", f"{x:E}", f"{x:.17g}", repr(x).replace("e+", "e"), f"{x:.6e}".replace("e+", "e")]
    mant, _, exp = f"{x:.17e}".partition("e")
    out.append(f"{mant.rstrip('0').rstrip('.')}e{int(exp)}")  # 3.5e7: no dot when integral mantissa, no sign
    if x == int(x) and abs(x) < 1e16:
        out.append(str(int(x)))
    return out


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_hypothesis_every_float_spelling_reads_as_float_does(x):
    for text in _spellings(x):
        assert pm.load_yaml(text) == float(text), text
        assert pm.parse_override(f"a.b={text}")[1] == float(text), text


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(_float_specs), st.floats(0.0, 1.0))
def test_hypothesis_scene_files_accept_every_spelling_of_an_in_range_value(spec, frac):
    value = spec.min + frac * (spec.max - spec.min)
    section, key = spec.path.split(".")
    for text in _spellings(value):
        data = pm.load_yaml(f"parameters:\n  {section}: {{{key}: {text}}}\n")
        try:
            p = pm.model_params_from_dict(data["parameters"])
        except pm.ConfigError as exc:  # only the cross-field geometry rule may refuse an in-range value
            assert "outer_radius_m" in str(exc)
            continue
        assert getattr(getattr(p, section), key) == float(text)


def test_integers_for_floats_in_scene_files(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("parameters:\n  load: {kind: payload, mass_kg: 1e-2, gravity_on: true}\n"
                 "  electrical: {series_resistance_ohm: 30000000}\nduration_s: 5\n")
    scene = load_scene(str(f))
    assert scene.params.load.mass_kg == 0.01 and scene.params.electrical.series_resistance_ohm == 3e7
    assert scene.duration_s == 5.0 and isinstance(scene.duration_s, float)


@pytest.mark.parametrize("text,match", [(".nan", "not finite"), (".inf", "not finite"), ("-1", "above 0"),
                                        ("0", "above 0"), ("soon", "not a number"), ("true", "not a number")])
def test_duration_refuses_nan_inf_and_non_positive(tmp_path, text, match):
    f = tmp_path / "s.yaml"
    f.write_text(f"duration_s: {text}\n")
    with pytest.raises(pm.ConfigError, match=match) as exc:
        load_scene(str(f))
    assert "duration_s" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("text", [".nan", ".inf", "-.inf", "nan", "inf", "1e400"])
def test_model_parameters_refuse_nan_and_inf_naming_the_field(text):
    path, value = pm.parse_override(f"load.mass_kg={text}")
    with pytest.raises(pm.ConfigError, match=r"load\.mass_kg: .*not finite"):
        pm.apply_overrides(pm.ModelParams(), {path: value})


def test_huge_integer_is_one_line_not_a_traceback():
    with pytest.raises(pm.ConfigError, match=r"geometry\.prestretch: an integer of 401 digits is too large"):
        pm.apply_overrides(pm.ModelParams(), {"geometry.prestretch": 10 ** 400})


@pytest.mark.parametrize("text", ["parameters: [1, 2]", "parameters: soft", "parameters: 3", "parameters: {load: 3}"])
def test_parameters_not_a_mapping_is_one_clear_line(tmp_path, text):
    f = tmp_path / "odd.yaml"
    f.write_text(text + "\n")
    with pytest.raises(pm.ConfigError, match="expected a mapping") as exc:
        load_scene(str(f))
    msg = str(exc.value)
    assert ("parameters" in msg or "load" in msg) and "\n" not in msg
