"""msg_defs: the README table is generated, names are relative, converters are faithful."""

from __future__ import annotations

import importlib
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from msg_defs import interface
from msg_defs.interface import SCALAR_OUTPUTS, STATE_FIELDS, TOPICS, SERVICES, topic
from msg_defs.table import END_MARKER, START_MARKER, readme_section, render_interface_table, replace_section

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class FakeOutputs:
    """Stand-in with the attributes of sim_core.simulator.Outputs (docs/CORE_API.md)."""

    t_s: float = 1.25
    stroke_m: float = 1.5e-3
    velocity_m_per_s: float = -2e-3
    supply_voltage_v: tuple = (3000.0, 0.0)
    voltage_v: tuple = (2900.0, 1.0)
    current_a: tuple = (1e-5, -2e-6)
    leakage_current_a: tuple = (1e-9, 0.0)
    field_v_per_m: tuple = (4e7, 0.0)
    strain_energy_j: float = 0.02
    kinetic_energy_j: float = 1e-6
    input_power_w: float = 0.03
    actuator_force_n: float = 0.7
    knee_angle_rad: float | None = 0.3
    knee_velocity_rad_per_s: float | None = -0.1
    knee_torque_nm: float | None = 0.05
    events: tuple = ()


def test_readme_interface_section_is_generated_from_msg_defs():
    readme = (REPO / "README.md").read_text()
    assert readme_section(readme) == render_interface_table(), (
        "README.md interface table is stale: run `python -m msg_defs.table --write README.md`")


def test_replace_section_is_idempotent_and_keeps_the_rest():
    text = f"head\n{START_MARKER}\nold\n{END_MARKER}\ntail\n"
    new = replace_section(text)
    assert new.startswith("head\n") and new.endswith(f"{END_MARKER}\ntail\n")
    assert readme_section(new) == render_interface_table()
    assert replace_section(new) == new
    with pytest.raises(ValueError):
        readme_section("no markers here")


def test_names_are_relative_except_clock_and_unique():
    for t in TOPICS:
        if t.key == "clock":
            assert t.name == "/clock"
        else:
            assert not t.name.startswith("/"), t.name
    assert len({t.name for t in TOPICS}) == len(TOPICS)
    for s in SERVICES:
        assert not s.name.startswith("/")


def test_every_type_name_resolves_to_a_message_class():
    for t in TOPICS:
        pkg, kind, name = t.type_name.split("/")
        mod = importlib.import_module(f"{pkg}.{kind}")
        assert hasattr(mod, name), t.type_name
    for s in SERVICES:
        pkg, kind, name = s.type_name.split("/")
        assert hasattr(importlib.import_module(f"{pkg}.{kind}"), name)


def test_required_interface_of_issue_4_is_present():
    required = {
        "dcdea/top/voltage_cmd": ("in", "V"), "dcdea/bottom/voltage_cmd": ("in", "V"),
        "dcdea/stroke": ("out", "m"), "dcdea/velocity": ("out", "m/s"),
        "dcdea/top/current": ("out", "A"), "dcdea/bottom/current": ("out", "A"),
        "dcdea/top/voltage": ("out", "V"), "dcdea/bottom/voltage": ("out", "V"),
        "dcdea/strain_energy": ("out", "J"), "dcdea/input_power": ("out", "W"),
    }
    by_name = {t.name: t for t in TOPICS}
    for name, (direction, unit) in required.items():
        assert by_name[name].direction == direction and by_name[name].unit == unit
        assert by_name[name].type_name == "std_msgs/msg/Float64"
    assert by_name["joint_states"].type_name == "sensor_msgs/msg/JointState"
    assert by_name["diagnostics"].type_name == "diagnostic_msgs/msg/DiagnosticArray"
    assert topic("top_voltage_cmd").qos.reliability == "reliable"


def test_interface_and_table_import_without_ros():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('rclpy','std_msgs','sensor_msgs','diagnostic_msgs','rosgraph_msgs'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import msg_defs, msg_defs.interface, msg_defs.table\n"
        "print(msg_defs.table.render_interface_table()[:10])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_output_values_follow_state_fields_and_outputs_attributes():
    from msg_defs.convert import output_values
    out = FakeOutputs()
    values = output_values(out)
    assert list(values) == [label for label, _ in STATE_FIELDS]
    assert values["top_voltage_v"] == 2900.0 and values["bottom_voltage_v"] == 1.0
    assert values["top_current_a"] == 1e-5 and values["bottom_current_a"] == -2e-6
    assert values["knee_angle_rad"] == 0.3
    no_leg = output_values(FakeOutputs(knee_angle_rad=None, knee_velocity_rad_per_s=None, knee_torque_nm=None))
    assert no_leg["knee_angle_rad"] == 0.0 and no_leg["knee_torque_nm"] == 0.0


def test_output_messages_carry_the_values_with_stamps():
    from msg_defs.convert import SCALAR_LABELS, ns_from_stamp, output_messages, output_values
    out = FakeOutputs()
    values = output_values(out)
    msgs = output_messages(values, stamp_ns=1_250_000_123, has_leg=True, joint_prefix="left_")
    assert set(msgs) == {t.key for t in SCALAR_OUTPUTS} | {"rod_state", "state", "joint_states"}
    for key, label in SCALAR_LABELS.items():
        assert msgs[key].data == values[label]
    assert msgs["stroke"].data == 1.5e-3
    js = msgs["joint_states"]
    assert js.name == ["left_knee_joint"] and list(js.position) == [0.3]
    assert list(js.velocity) == [-0.1] and list(js.effort) == [0.05]
    assert ns_from_stamp(js.header.stamp) == 1_250_000_123
    rod = msgs["rod_state"]
    assert list(rod.position) == [1.5e-3] and list(rod.effort) == [0.7]
    assert rod.header.frame_id == interface.BASE_FRAME_ID
    st = msgs["state"]
    assert st.layout.dim[0].label.split(",") == [label for label, _ in STATE_FIELDS]
    assert list(st.data) == list(values.values())
    assert "joint_states" not in output_messages(values, 0, has_leg=False)


def test_non_finite_fields_are_named():
    from msg_defs.convert import non_finite_fields, output_values
    values = output_values(FakeOutputs(stroke_m=math.nan, input_power_w=math.inf))
    assert non_finite_fields(values) == ["stroke_m", "input_power_w"]
    assert non_finite_fields(output_values(FakeOutputs())) == []


def test_diagnostic_array_and_clock():
    from msg_defs.convert import WARN, StatusReport, clock_message, diagnostic_array, ns_from_stamp
    arr = diagnostic_array(5, [StatusReport("dcdea: x", WARN, "msg", "hw", {"a": 1, "b": 2.5})])
    assert arr.status[0].level == bytes([WARN]) and arr.status[0].name == "dcdea: x"
    assert [(kv.key, kv.value) for kv in arr.status[0].values] == [("a", "1"), ("b", "2.5")]
    assert ns_from_stamp(clock_message(3_000_000_001).clock) == 3_000_000_001


def test_qos_profiles_build():
    from rclpy.qos import ReliabilityPolicy
    from msg_defs.qos import qos_for, sensor_subscriber_qos
    assert qos_for(topic("stroke")).reliability == ReliabilityPolicy.RELIABLE
    assert qos_for(topic("top_voltage_cmd")).depth == 1
    # a recorder of a lockstep run at real_time_factor 0 must not lose samples (seen with depth 50
    # for outputs and 1 for /clock): a second of 1 kHz history on every output and on /clock
    for t in TOPICS:
        if t.direction == "out" and t.key != "diagnostics":
            assert qos_for(t).depth >= 1000, t.key
    assert sensor_subscriber_qos().reliability == ReliabilityPolicy.BEST_EFFORT


def test_reused_output_messages_equal_fresh_ones_every_time():
    from msg_defs.convert import OutputMessages, output_messages, output_values
    reuse = OutputMessages(has_leg=True, joint_prefix="r_")
    for out, stamp in ((FakeOutputs(), 7), (FakeOutputs(stroke_m=-2e-3, knee_angle_rad=1.1, t_s=2.0), 3_000_000_001)):
        values = output_values(out)
        filled = reuse.fill(values, stamp)
        fresh = output_messages(values, stamp, has_leg=True, joint_prefix="r_")
        assert set(filled) == set(fresh)
        for key in fresh:
            assert filled[key] == fresh[key], key


def test_output_messages_fill_row_refills_only_the_keys_asked_for():
    from msg_defs.convert import OutputMessages, output_messages, output_values
    from msg_defs.interface import STATE_FIELDS
    reuse = OutputMessages(has_leg=True)
    first = output_values(FakeOutputs())
    reuse.fill(first, 5)
    second = output_values(FakeOutputs(stroke_m=-2e-3, knee_angle_rad=1.1, t_s=2.0))
    row = [second[label] for label, _ in STATE_FIELDS]
    filled = reuse.fill_row(row, 2_000_000_000, ("state", "stroke", "joint_states"))
    fresh_second = output_messages(second, 2_000_000_000, has_leg=True)
    fresh_first = output_messages(first, 5, has_leg=True)
    for key in fresh_second:
        want = fresh_second if key in ("state", "stroke", "joint_states") else fresh_first
        assert filled[key] == want[key], key
