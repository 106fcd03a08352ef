"""Pure converters: core ``Outputs`` -> plain values -> standard ROS messages.

Two steps so that every consumer sees the same numbers: ``output_values`` flattens an
``Outputs`` into the labelled floats of ``STATE_FIELDS`` (knee values 0.0 for a scene without a
leg); the ``*_message`` builders turn those values into messages. No function here holds state:
the node keeps the last good sample and decides what to publish when values are non-finite
(``non_finite_fields``).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, Header, MultiArrayDimension

from msg_defs import wire
from msg_defs.interface import (  # noqa: F401 - output_values, non_finite_fields, SCALAR_LABELS: re-exported
    BASE_FRAME_ID,
    KNEE_JOINT_NAME,
    ROD_JOINT_NAME,
    SCALAR_LABELS,
    STATE_FIELDS,
    non_finite_fields,
    output_values,
)

__all__ = [
    "OK", "WARN", "ERROR", "STALE",
    "StatusReport",
    "output_values",
    "non_finite_fields",
    "stamp_from_ns",
    "ns_from_stamp",
    "scalar_messages",
    "rod_state_message",
    "joint_state_message",
    "state_message",
    "output_messages",
    "OutputMessages",
    "clock_message",
    "diagnostic_array",
    "command_value",
    "command_value_from_cdr",
    "clock_from_cdr",
    "state_row_from_cdr",
]

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # DiagnosticStatus levels (bytes on the wire)


def stamp_from_ns(t_ns: int) -> Time:
    t_ns = int(t_ns)
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def ns_from_stamp(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def scalar_messages(values: Mapping[str, float]) -> dict[str, Float64]:
    return {key: Float64(data=float(values[label])) for key, label in SCALAR_LABELS.items()}


def _header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=stamp_from_ns(stamp_ns), frame_id=frame_id)


def rod_state_message(values: Mapping[str, float], stamp_ns: int, joint_prefix: str = "",
                      frame_prefix: str = "") -> JointState:
    """Rod joint state; names follow the device's URDF: ``joint_prefix`` + the rod joint, frame
    ``frame_prefix`` + the root link (see ``device_names``)."""
    return JointState(
        header=_header(stamp_ns, frame_prefix + BASE_FRAME_ID),
        name=[joint_prefix + ROD_JOINT_NAME],
        position=[float(values["stroke_m"])],
        velocity=[float(values["velocity_m_per_s"])],
        effort=[float(values["actuator_force_n"])],
    )


def joint_state_message(values: Mapping[str, float], stamp_ns: int, joint_prefix: str = "") -> JointState:
    """Knee joint state (REP 103 units: rad, rad/s, N*m). Header frame_id is empty, as is usual."""
    return JointState(
        header=_header(stamp_ns, ""),
        name=[joint_prefix + KNEE_JOINT_NAME],
        position=[float(values["knee_angle_rad"])],
        velocity=[float(values["knee_velocity_rad_per_s"])],
        effort=[float(values["knee_torque_nm"])],
    )


def state_message(values: Mapping[str, float]) -> Float64MultiArray:
    labels = [label for label, _ in STATE_FIELDS]
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(labels), stride=len(labels))]
    msg.layout.data_offset = 0
    msg.data = [float(values[label]) for label in labels]
    return msg


def output_messages(values: Mapping[str, float], stamp_ns: int, has_leg: bool,
                    joint_prefix: str = "", frame_prefix: str = "") -> dict[str, Any]:
    """Every data output for one publish instant, keyed by topic key (no diagnostics, no clock)."""
    msgs: dict[str, Any] = dict(scalar_messages(values))
    msgs["rod_state"] = rod_state_message(values, stamp_ns, joint_prefix, frame_prefix)
    msgs["state"] = state_message(values)
    if has_leg:
        msgs["joint_states"] = joint_state_message(values, stamp_ns, joint_prefix)
    return msgs


class OutputMessages:
    """The same messages as ``output_messages``, built once and refilled for every publish.

    For a publisher loop: rclpy serializes on ``publish``, so reusing the objects is safe, and it
    saves most of the per-message construction cost. ``fill`` returns {topic key: message};
    ``fill_row`` fills only the messages asked for, from the values as one sequence in
    ``STATE_FIELDS`` order (a node's publish path: no dict per publish).
    """

    def __init__(self, has_leg: bool, joint_prefix: str = "", frame_prefix: str = ""):
        proto = {label: 0.0 for label, _ in STATE_FIELDS}
        self._msgs = output_messages(proto, 0, has_leg, joint_prefix, frame_prefix)
        self._labels = [label for label, _ in STATE_FIELDS]
        at = {label: j for j, label in enumerate(self._labels)}
        self._scalar_at = {key: at[label] for key, label in SCALAR_LABELS.items()}
        self._joint_at = {"rod_state": (at["stroke_m"], at["velocity_m_per_s"], at["actuator_force_n"]),
                          "joint_states": (at["knee_angle_rad"], at["knee_velocity_rad_per_s"], at["knee_torque_nm"])}
        self.has_leg = has_leg

    def fill(self, values: Mapping[str, float], stamp_ns: int) -> dict[str, Any]:
        return self.fill_row([float(values[label]) for label in self._labels], stamp_ns)

    def fill_row(self, row: Sequence[float], stamp_ns: int, keys: Iterable[str] | None = None) -> dict[str, Any]:
        """Refill the messages of ``keys`` (default: all) from ``row`` (floats, ``STATE_FIELDS``
        order); the other messages keep what they had. Returns {topic key: message}."""
        msgs = self._msgs
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        for key in msgs if keys is None else keys:
            msg = msgs[key]
            if key == "state":
                msg.data = array("d", row)
            elif key in self._joint_at:
                msg.header.stamp.sec = sec
                msg.header.stamp.nanosec = nsec
                p, v, e = self._joint_at[key]
                msg.position[0] = row[p]
                msg.velocity[0] = row[v]
                msg.effort[0] = row[e]
            else:
                msg.data = float(row[self._scalar_at[key]])
        return msgs


def clock_message(t_ns: int) -> Clock:
    return Clock(clock=stamp_from_ns(t_ns))


@dataclass
class StatusReport:
    """One ``DiagnosticStatus`` as plain data."""

    name: str
    level: int
    message: str
    hardware_id: str = ""
    values: dict[str, Any] = field(default_factory=dict)


def diagnostic_array(stamp_ns: int, reports: list[StatusReport]) -> DiagnosticArray:
    arr = DiagnosticArray(header=_header(stamp_ns, ""))
    for r in reports:
        arr.status.append(DiagnosticStatus(
            level=bytes([int(r.level)]),
            name=r.name,
            message=r.message,
            hardware_id=r.hardware_id,
            values=[KeyValue(key=str(k), value=str(v)) for k, v in r.values.items()],
        ))
    return arr


def command_value(msg: Float64) -> float:
    """The raw commanded value of a ``std_msgs/Float64`` voltage command (may be non-finite)."""
    return float(msg.data)


# Messages taken raw (CDR bytes): ``msg_defs.wire`` reads the little-endian CDR every rmw of ROS 2
# sends; anything else (big-endian, XCDR2) is read by rclpy, so nothing is lost.

def _deserialized(data: bytes, msg_type: type) -> Any:
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, msg_type)


def command_value_from_cdr(data: bytes) -> float:
    """``command_value`` of a voltage command taken as CDR bytes."""
    value = wire.read_float64(data)
    return value if value is not None else command_value(_deserialized(data, Float64))


def clock_from_cdr(data: bytes) -> tuple[int, Clock | None]:
    """The stamp [ns] of a ``/clock`` taken as CDR bytes, and the message when rclpy had to read
    it (else None: no message object was built)."""
    stamp_ns = wire.read_clock_ns(data)
    if stamp_ns is not None:
        return stamp_ns, None
    msg = _deserialized(data, Clock)
    return ns_from_stamp(msg.clock), msg


def state_row_from_cdr(data: bytes) -> tuple[float, ...]:
    """The values of a ``dcdea/state`` (``Float64MultiArray``) taken as CDR bytes."""
    row = wire.read_float64_array(data)
    return row if row is not None else tuple(_deserialized(data, Float64MultiArray).data)
