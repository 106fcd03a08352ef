"""A bad scene name or params file: non-zero exit and a message naming the field."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros


def _run(launch, *args, module="dcdea_ros.sim_node"):
    p = launch(module, *args)
    rc = p.proc.wait(120)
    return rc, p.output()


@pytest.mark.parametrize("content, needle", [
    ("/**/dcdea_sim:\n  ros__parameters:\n    electrical.series_resistance_ohm: -5.0\n",
     "electrical.series_resistance_ohm"),
    ("/**/dcdea_sim:\n  ros__parameters:\n    electrical.series_resistanse_ohm: 3.0e7\n",
     "electrical.series_resistanse_ohm"),
    ("/**/dcdea_sim:\n  ros__parameters:\n    publish_rate_hz: 0.0\n", "publish_rate_hz"),
    ("/**/dcdea_sim:\n  ros__parameters:\n    control_rate_hz: fast\n", "control_rate_hz"),
    ("/**/dcdea_sim:\n  ros__parameters:\n    fidelity.material: rubber\n", "fidelity.material"),
    ("/**/dcdea_sim:\n  ros__parameters: [not, a, mapping\n", "params file"),
], ids=["out_of_range", "unknown_key", "node_param_range", "wrong_type", "bad_choice", "malformed_yaml"])
def test_bad_params_file_exits_nonzero_naming_the_field(launch, tmp_path, content, needle):
    path = tmp_path / "params.yaml"
    path.write_text(content)
    rc, out = _run(launch, "--params-file", str(path))
    assert rc != 0, out
    assert needle in out, out
    assert "Traceback" not in out


def test_bad_scene_name_exits_nonzero_naming_the_field(launch):
    rc, out = _run(launch, "-p", "scene:=no_such_scene")
    assert rc != 0 and "scene" in out and "no_such_scene" in out, out


def test_controller_bad_parameter_exits_nonzero(launch):
    rc, out = _run(launch, "-p", "duty_ratio_top:=1.5", module="dcdea_ros.controller_node")
    assert rc != 0 and "duty_ratio_top" in out, out


@pytest.mark.parametrize("module", ["dcdea_ros.controller_node", "dcdea_ros.recorder"])
def test_other_programs_reject_a_malformed_params_file(launch, tmp_path, module):
    path = tmp_path / "params.yaml"
    path.write_text("/**:\n  ros__parameters: [not, a, mapping\n")
    rc, out = _run(launch, "--params-file", str(path), module=module)
    assert rc == 2 and "params file" in out and "Traceback" not in out, out
