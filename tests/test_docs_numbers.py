"""The numbers the docs quote about the device are the device's: computed here and compared
with the text (README quick start, docs/MODEL.md's rest flexions). The per-scene rest table of
docs/ROS_NODES.md is generated (tests/test_ros_config.py keeps it in sync)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from sim_core.scene import load_scene
from sim_core.simulator import Simulator

pytest.importorskip("rclpy")  # the node's defaults come from its schema

from dcdea_ros.sim_node import SIM_PARAMS  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
DEFAULTS = {p.name: p.default for p in SIM_PARAMS}


def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def _close(quoted: str, value: float) -> bool:
    """The quoted number is ``value`` rounded to the quoted digits."""
    return abs(float(quoted) - value) <= 0.5 * 10 ** -_decimals(quoted) + 1e-12


def _node_sim(scene: str) -> Simulator:
    return Simulator(load_scene(scene), solver=DEFAULTS["solver"], n_substeps=DEFAULTS["n_substeps"])


def _after(scene: str, u: tuple[float, float], duration_s: float):
    sim = _node_sim(scene)
    dt = 1.0 / DEFAULTS["control_rate_hz"]
    for _ in range(int(round(duration_s / dt))):
        sim.step(u, dt)
    return sim.outputs()


def _one(pattern: str, text: str = README) -> tuple[str, ...]:
    found = re.findall(pattern, text.replace("\n", " "))
    assert len(found) == 1, (pattern, found)
    return found[0] if isinstance(found[0], tuple) else (found[0],)


def test_readme_quick_start_rest_values_are_the_default_scenes():
    stroke, knee = _one(r"At rest the leg scene reads stroke ([+-]\d+\.\d+) mm and knee flexion (\d+\.\d+)°")
    rest = _node_sim(DEFAULTS["scene"]).outputs()
    assert _close(stroke, rest.stroke_m * 1e3), (stroke, rest.stroke_m)
    assert _close(knee, math.degrees(rest.knee_angle_rad)), (knee, rest.knee_angle_rad)


def test_readme_quick_start_says_which_way_each_membrane_moves_rod_and_knee():
    rest = _node_sim(DEFAULTS["scene"]).outputs()
    volts, secs = (float(v) for v in _one(r"(\d+) V for (\d+\.\d+) s takes the stroke"))
    top_stroke, top_knee = _one(r"takes the stroke to ([+-]\d+\.\d+) mm and the knee to (\d+\.\d+)°")
    (bottom_knee,) = _one(r"extends the knee \((\d+\.\d+)° after")
    top = _after(DEFAULTS["scene"], (volts, 0.0), secs)
    bottom = _after(DEFAULTS["scene"], (0.0, volts), secs)
    assert _close(top_stroke, top.stroke_m * 1e3) and _close(top_knee, math.degrees(top.knee_angle_rad))
    assert _close(bottom_knee, math.degrees(bottom.knee_angle_rad))
    # the words: top -> rod up, knee flexes; bottom -> rod down, knee extends
    assert "The **top** membrane on moves the rod **up** and flexes the knee" in README.replace("\n", " ")
    assert "the **bottom** membrane moves the rod down and extends the knee" in README.replace("\n", " ")
    assert top.stroke_m > rest.stroke_m and top.knee_angle_rad > rest.knee_angle_rad
    assert bottom.stroke_m < rest.stroke_m and bottom.knee_angle_rad < rest.knee_angle_rad


def test_readme_states_the_watchdog_pulse_from_the_node_defaults():
    (timeout,) = _one(r"`command_timeout_s`, (\d+(?:\.\d+)?) s of simulated time")
    (ramp,) = _one(r"`timeout_ramp_v_per_s` \((\d+) V/s\)")
    assert float(timeout) == DEFAULTS["command_timeout_s"] and float(ramp) == DEFAULTS["timeout_ramp_v_per_s"]
    assert f"# a {timeout} s pulse" in README


def test_model_md_rest_flexions_are_the_models():
    text = (REPO / "docs" / "MODEL.md").read_text()
    knee, d = _one(r"rest flexion under body weight is (\d+\.\d+)° \(d = (\d+\.\d+) mm\)", text)
    (payload_knee,) = _one(r"5 g payload lowers the stance \(rest flexion (\d+\.\d+)°\)", text)
    rest = Simulator(load_scene("leg_squat")).outputs()
    loaded = Simulator(load_scene("leg_squat", {"load.mass_kg": 0.005})).outputs()
    assert _close(knee, math.degrees(rest.knee_angle_rad)), (knee, math.degrees(rest.knee_angle_rad))
    assert _close(d, rest.stroke_m * 1e3), (d, rest.stroke_m * 1e3)
    assert _close(payload_knee, math.degrees(loaded.knee_angle_rad)), (payload_knee,
                                                                      math.degrees(loaded.knee_angle_rad))


def test_model_md_fig20_squat_strokes_are_the_studys():
    from sim_core.studies.leg import compute_figs20_21

    model_md = (REPO / "docs" / "MODEL.md").read_text()
    bare, loaded = _one(r"swings the knee through (\d+\.\d+)° with body weight alone and (\d+\.\d+)° with the 5 g",
                        model_md)
    fig20 = compute_figs20_21(quick=False, progress=False).summary["fig20"]
    assert _close(bare, fig20["squat_0g"]["knee_stroke_deg"]), (bare, fig20["squat_0g"])
    assert _close(loaded, fig20["squat_5g"]["knee_stroke_deg"]), (loaded, fig20["squat_5g"])
