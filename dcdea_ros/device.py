"""The virtual DCDEA as one object, without a transport (no ROS): what ``sim_node`` publishes and
what the in-process device (``dcdea_ros.inprocess``) returns both come from here.

``Device`` holds the ``Simulator`` of a scene, the command rules (``dcdea_ros.command_rules``:
clamp, non-finite hold, watchdog ramp) and the stepper (``dcdea_ros.lockstep.DeviceStepper``:
one compiled call per chunk of held commands), behind a seam like a hardware interface:

* ``write(top_v, bottom_v)`` (or ``write_channel``): commands, at the device's time;
* ``advance(n_steps) -> events``: n control steps (nothing while ``paused``);
* ``read() -> row``: the ``dcdea/state`` row (``msg_defs.STATE_FIELDS`` order) of the current
  instant under the last-good rule (``LastGoodRule``), ``None`` before the first good one;
* ``reset(scope)``: ``"state"`` (the scene's rest state, time goes on: sim_node's reset
  service), ``"time"`` (step 0, the state kept) or ``"all"``.

Also here, so that one definition serves both transports: the node's parameter schema
(``SIM_PARAMS``), where each ``STATE_FIELDS`` value sits in the raw output vector
(``state_index``), the publish decimation (``PublishSchedule``); the driver's view of a sample
(``StateSample``, re-exported from ``dcdea_ros.state_sample``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from msg_defs import interface as api
from msg_defs.interface import CHANNELS
from sim_core import model, solvers
from sim_core.scene import Scene, load_scene
from sim_core.simulator import HealthEvent, Simulator, outputs_from_vector

from dcdea_ros.command_rules import CommandGuard, InputRules
from dcdea_ros.faults import BREAKDOWN_RESISTANCE_FRACTION, FaultSet, faults_from_list
from dcdea_ros.instrument import Amplifier, Instrument, Sensors, instrument_from_mapping
from dcdea_ros.lockstep import DeviceStepper
from dcdea_ros.node_params import NodeParam, defaults
from dcdea_ros.state_sample import StateSample

__all__ = ["SIM_PARAMS", "RESET_SCOPES", "TOPIC_LABELS", "Device", "LastGoodRule", "PublishSchedule",
           "StateSample", "input_rules", "state_index", "topics_without"]

SIM_PARAMS: tuple[NodeParam, ...] = (
    NodeParam("scene", "leg_energy_recovery", "", "scene name (config/scenes) or path to a scene YAML",
              read_only=True),
    NodeParam("solver", "ros2", "", "real-time integration method of sim_core", read_only=True,
              choices=solvers.names(realtime=True)),
    NodeParam("n_substeps", 1, "1", "solver sub-steps per control period", 1, 1000, read_only=True),
    NodeParam("control_rate_hz", 1000.0, "Hz", "model steps per simulated second", 10.0, 20000.0, read_only=True),
    NodeParam("publish_rate_hz", 250.0, "Hz", "output publish rate in simulated time (capped at control_rate_hz; "
              "in lockstep: lockstep_publish_rate_hz)", 1.0, 20000.0),
    NodeParam("publish_topics", "", "", "comma-separated output topic keys to publish (e.g. 'state,rod_state'); "
              "empty = every output topic", read_only=True),
    NodeParam("diagnostics_rate_hz", 1.0, "Hz", "diagnostics publish rate (wall clock); events publish at once",
              0.1, 100.0),
    NodeParam("diagnostics_hold_s", 10.0, "s", "a transient (resync, lockstep timeout, solver event, step error, "
              "non-finite output) keeps its diagnostics entry WARN/ERROR this long (wall) after it last happened, "
              "then OK (its counter stays)", 0.0, 86400.0),
    NodeParam("max_voltage_v", 4000.0, "V", "commands above are clamped to it (below 0: clamped to 0)",
              0.0, 20000.0),
    NodeParam("command_timeout_s", 0.5, "s", "simulated time without a command before the held value ramps "
              "to 0 V; 0 disables", 0.0, 3600.0),
    NodeParam("timeout_ramp_v_per_s", 10000.0, "V/s", "ramp rate to 0 V after a command timeout", 1.0, 1e9),
    NodeParam("flood_rate_hz", 2000.0, "Hz", "command arrival rate per channel above which a flood is reported "
              "(the latest command per step still wins)", 1.0, 1e6),
    NodeParam("publish_clock", False, "", "own simulated time: publish /clock every control step and stamp "
              "outputs with simulated time", read_only=True),
    NodeParam("real_time_factor", 1.0, "1", "simulated seconds per wall second; 0 = as fast as possible",
              0.0, 1000.0),
    NodeParam("lockstep", False, "", "advance only after fresh commands (or lockstep_timeout_s) at every "
              "lockstep_period_steps-th step", read_only=True),
    NodeParam("lockstep_period_steps", 1, "1", "control steps per lockstep handshake "
              "(control_rate_hz / controller rate)", 1, 100000, read_only=True),
    NodeParam("lockstep_timeout_s", 1.0, "s", "wall time to wait for the controller before advancing anyway "
              "(counted)", 0.001, 3600.0),
    NodeParam("lockstep_channels", "both", "", "which fresh commands complete a handshake",
              choices=("both", "any")),
    NodeParam("lockstep_publish_rate_hz", 0.0, "Hz", "in lockstep, output publish rate in simulated time (a whole "
              "number of control steps per publish); 0 = once per handshake", 0.0, 20000.0, read_only=True),
    NodeParam("lockstep_clock_every_step", False, "", "in lockstep, publish /clock at every control step (default: "
              "at the handshake instants only)", read_only=True),
    NodeParam("lockstep_answered_topic", "clock", "", "in lockstep, the topic the controller answers, published "
              "first at a handshake instant (controller_node: clock; dcdea_ros.testing's Python driver: state). "
              "With state, a recorder may log state(k) before /clock(k), at the previous instant's time",
              read_only=True, choices=("clock", "state")),
    NodeParam("lockstep_wait_for_controller", True, "", "in lockstep, do not start stepping until a publisher "
              "of each required command topic is matched and the first handshake is answered (no timeout)",
              read_only=True),
    NodeParam("lockstep_wait_for_subscribers", 0, "1", "in lockstep, before t=0 wait (no timeout) until dcdea/state "
              "has at least this many matched subscriptions, so that recorders get state(0) and /clock(0); "
              "0 = do not wait", 0, 1000, read_only=True),
    NodeParam("max_lag_s", 0.5, "s", "lag beyond which the clock lock re-anchors (a resync, counted) instead "
              "of catching up", 0.001, 60.0),
    NodeParam("realtime_priority", 0, "1", "SCHED_FIFO priority of the stepping thread (1-99; needs "
              "CAP_SYS_NICE); 0 = normal scheduling", 0, 99, read_only=True),
    NodeParam("publish_truth", False, "", "also publish the true values on dcdea/truth (dcdea/state's layout, "
              "without the instrument's noise, delay and quantisation and the sensor faults)", read_only=True),
    NodeParam("joint_prefix", "", "", "prefix of the joint names in joint_states and rod_state (the URDF's, "
              "urdf_gen --joint-prefix)", read_only=True),
    NodeParam("frame_prefix", "", "", "prefix of the rod_state frame_id (the URDF's links, urdf_gen --frame-prefix, "
              "or robot_state_publisher's frame_prefix)", read_only=True),
    NodeParam("warn_throttle_s", 1.0, "s", "minimum wall time between two warnings of the same kind",
              0.0, 3600.0),
    NodeParam("managed", False, "", "a managed (lifecycle) node: nothing runs before configure + activate; "
              "deactivate ramps both supplies to 0 V (dcdea_ros.managed)", read_only=True),
)

#: topics that carry more than one dcdea/state value (a dropout of any of them drops the message)
TOPIC_LABELS = {"rod_state": ("stroke_m", "velocity_m_per_s", "actuator_force_n"),
                "joint_states": ("knee_angle_rad", "knee_velocity_rad_per_s", "knee_torque_nm")}
_O = {name: j for j, name in enumerate(model.OUT_NAMES)}


def topics_without(keys: Sequence[str], dropped: Sequence[str]) -> list[str]:
    """The output topic ``keys`` that carry none of the ``dropped`` dcdea/state labels (dcdea/state
    itself stays: it carries NaN for them)."""
    gone = set(dropped)
    return [k for k in keys if k == "state" or not (set(TOPIC_LABELS.get(k, (api.SCALAR_LABELS.get(k),))) & gone)]

#: what ``Device.reset`` can reset (as simulation_interfaces' reset scopes: time, state, both)
RESET_SCOPES = ("state", "time", "all")


def input_rules(cfg: Mapping[str, Any]) -> InputRules:
    """The command rules of a parameter set (``SIM_PARAMS`` names)."""
    return InputRules(float(cfg["max_voltage_v"]), float(cfg["command_timeout_s"]), float(cfg["timeout_ramp_v_per_s"]),
                      float(cfg["flood_rate_hz"]))


def state_index(has_leg: bool) -> np.ndarray:
    """Where each ``STATE_FIELDS`` value sits in ``[t, u_top, u_bottom, 0, *model outputs]``.

    Found by feeding ``msg_defs.output_values`` distinct numbers (so it follows the converters,
    never a copy of them): a sample is then one gather instead of an ``Outputs`` object and a
    dict per publish."""
    y = np.arange(10.0, 10.0 + model.N_OUT)
    values = api.output_values(outputs_from_vector(-1.0, y, (-2.0, -3.0), has_leg))
    where = {-1.0: 0, -2.0: 1, -3.0: 2, 0.0: 3, **{float(v): 4 + j for j, v in enumerate(y)}}
    return np.array([where[v] for v in values.values()], dtype=np.int64)


class LastGoodRule:
    """The rule for a row with a non-finite value: the last good row is published again (a row is
    good when every ``STATE_FIELDS`` value is finite); nothing is published before the first good
    row. ``take`` applies it to one row, ``take_rows`` to a block of rows at once (the same rule,
    vectorised: the in-process device's rows of a run), both continuing from ``last``."""

    __slots__ = ("labels", "last")

    def __init__(self, labels: Sequence[str] | None = None) -> None:
        self.labels = tuple(labels) if labels is not None else tuple(label for label, _ in api.STATE_FIELDS)
        self.last: tuple[float, ...] | None = None

    @staticmethod
    def is_good(values) -> bool:
        """Every value finite (``values``: a row, or its ``STATE_FIELDS`` values in any layout)."""
        return all(map(math.isfinite, values))

    def take(self, row: tuple[float, ...]) -> tuple[tuple[float, ...] | None, tuple[str, ...]]:
        """(the row to publish, the labels of ``row``'s non-finite values)."""
        if math.isfinite(sum(row)):  # the quick yes; a sum of finite values may still overflow
            self.last = row
            return row, ()
        if self.is_good(row):
            self.last = row
            return row, ()
        return self.last, tuple(label for label, v in zip(self.labels, row) if not math.isfinite(v))

    def _sources(self, rows: np.ndarray) -> np.ndarray:
        """For each row, the index of the row it publishes: itself when good, else the last good
        one before it; -1: ``last`` (the row before this block), -2: nothing (no good row yet)."""
        good = np.isfinite(rows).all(axis=1)
        src = np.where(good, np.arange(len(rows)), -1 if self.last is not None else -2)
        np.maximum.accumulate(src, out=src)
        return src

    def last_of(self, rows: np.ndarray) -> tuple[float, ...] | None:
        """What is published after ``rows`` (n x fields): its last good row, else ``last``; nothing
        is taken."""
        if len(rows):
            j = int(self._sources(rows)[-1])
            if j >= 0:
                return tuple(rows[j].tolist())
        return self.last

    def take_rows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(which rows publish something, what they publish): ``take`` over every row of ``rows``."""
        src = self._sources(rows)
        keep = src >= -1
        out = np.empty((int(keep.sum()), rows.shape[1]))
        kept = src[keep]
        own = kept >= 0
        out[own] = rows[kept[own]]
        if not own.all():
            out[~own] = np.asarray(self.last, dtype=float)
        if len(kept):
            self.last = tuple(out[-1].tolist())
        return keep, out


class PublishSchedule:
    """Which control steps publish the outputs: every ``every_steps``-th step (lockstep, the
    in-process device), or, free-running, the steps at which ``floor(k * publish / control)``
    grows (the publish rate capped at the control rate; a step that jumps several steps
    publishes once)."""

    __slots__ = ("every_steps", "_ratio")

    def __init__(self, control_rate_hz: float, publish_rate_hz: float | None = None,
                 every_steps: int | None = None) -> None:
        self.every_steps = None if every_steps is None else int(every_steps)
        self.set_rate(control_rate_hz, publish_rate_hz if publish_rate_hz is not None else control_rate_hz)

    def set_rate(self, control_rate_hz: float, publish_rate_hz: float) -> None:
        self._ratio = (min(publish_rate_hz, control_rate_hz), control_rate_hz)

    def due(self, k0: int, k: int) -> bool:
        """The outputs are published at step ``k``, reached from step ``k0``."""
        if self.every_steps is not None:
            return k % self.every_steps == 0
        pr, cr = self._ratio
        return math.floor(k * pr / cr + 1e-9) > math.floor(k0 * pr / cr + 1e-9)


class Device:
    """The device of ``scene`` (a ``Scene``, or a name/path with ``overrides``) under the parameters
    ``cfg`` (``SIM_PARAMS`` names; missing ones take the schema's defaults). ``lock``: held while
    the stepper reads the commands (a transport submitting from another thread); None: one thread.

    ``sim``, ``guard`` and ``stepper`` are the parts (read them; write through the methods)."""

    def __init__(self, scene: Scene | str, cfg: Mapping[str, Any] | None = None, *,
                 overrides: Mapping[str, Any] | None = None, lock=None, instrument: Instrument | None = None,
                 faults=None) -> None:
        values = defaults(SIM_PARAMS)
        values.update(cfg or {})
        self.cfg = values
        if not isinstance(scene, Scene):
            scene = load_scene(scene, dict(overrides)) if overrides else load_scene(scene)
        self.scene = scene
        self.sim = Simulator(scene, solver=values["solver"], n_substeps=int(values["n_substeps"]))
        self.dt_ns = int(round(1e9 / float(values["control_rate_hz"])))
        self.guard = CommandGuard(input_rules(values))
        self.stepper = DeviceStepper(self.sim, self.guard, self.dt_ns, lock)
        self.last_good = LastGoodRule()
        self._gather = None  # STATE_FIELDS row from [t, u_top, u_bottom, 0, *outputs] (see read)
        self._y = np.empty(model.N_OUT)
        self.paused = False
        # the instrument (dcdea_ros.instrument) and the faults (dcdea_ros.faults): the scene's
        # sections unless given; ideal and none: nothing below runs (the device as without them)
        self.instrument = instrument if instrument is not None else instrument_from_mapping(scene.instrument)
        self.faults = FaultSet(faults if faults is not None else faults_from_list(scene.faults))
        self.delay_steps = self.instrument.delay_steps(self.dt_ns * 1e-9)
        ideal_port = scene.params.fidelity.electrical == "ideal"
        self._rs = None if ideal_port else float(scene.P[model.P_RS])
        self.amplifier = (Amplifier(self.instrument, self.dt_ns * 1e-9, self._rs, safe=self.sim)
                          if self.instrument.has_amplifier else None)
        self.sensors = Sensors(self.instrument, self.last_good.labels)
        self.truth: tuple[float, ...] | None = None  # the true row of the last read
        self.dropped: tuple[str, ...] = ()  # the dcdea/state labels dropped out at the last read
        self.lost_commands = [0, 0]  # commands ignored by command_loss, per channel
        # the amplifier's outputs of the last step (None: stepper.u_applied; the amplifier alone: its list
        # ``shown``, see _configure)
        self._shown: tuple[float, float] | list[float] | None = None
        self._current_fix = (0.0, 0.0)  # supply current minus the model's current (membrane breakdown)
        self._broken: set[int] = set()  # channels whose membrane has broken down (as of the last step)
        self._fault_events: list = []
        self._yb = np.empty(model.N_OUT)  # outputs at a step start (current limit, breakdown)
        self._ring: deque | None = None
        self._ring_rule = self.last_good  # with a delay line, the rule runs at every step (_record)
        self._ring_bad: tuple[str, ...] = ()
        self._configure()

    # -- time --
    @property
    def k(self) -> int:
        """Control steps taken since time 0."""
        return self.stepper.k

    @property
    def dt_s(self) -> float:
        return self.stepper.dt_s

    @property
    def t_s(self) -> float:
        """The device's time, ``k * dt``."""
        return self.stepper.t_s

    def warm_up(self) -> None:
        """Compile (or load) the step's kernels before a clock lock starts (state and time kept at rest)."""
        self.sim.advance((0.0, 0.0), self.dt_s)
        self.sim.reset()

    # -- the seam --
    def set_rules(self, cfg: Mapping[str, Any]) -> None:
        """New command rules (``SIM_PARAMS`` names: max_voltage_v, command_timeout_s, ...)."""
        self.cfg.update({k: cfg[k] for k in ("max_voltage_v", "command_timeout_s", "timeout_ramp_v_per_s",
                                             "flood_rate_hz") if k in cfg})
        self.guard.set_rules(input_rules(self.cfg))

    def write_channel(self, index: int, raw: float, published: int = 1, t_s: float | None = None) -> str:
        """One channel's command (0 top, 1 bottom) under the command rules; the verdict (``"lost"``:
        ignored by a ``command_loss`` fault)."""
        t = self.stepper.t_s if t_s is None else t_s
        if self.faults.configured and self._lost(index, t):
            return "lost"
        return self.guard.submit(index, raw, t, published)

    def write(self, top_v: float, bottom_v: float, t_s: float | None = None) -> tuple[str, str]:
        """Both commands at ``t_s`` (default: the device's time); the verdicts."""
        t = self.stepper.t_s if t_s is None else t_s
        if self.faults.configured:
            return self.write_channel(0, top_v, 1, t), self.write_channel(1, bottom_v, 1, t)
        top, bottom = self.guard.channels
        return top.submit(top_v, t), bottom.submit(bottom_v, t)

    def advance(self, n_steps: int = 1, on_timeout=None, on_error=None, row: int = -1) -> Sequence:
        """``n_steps`` control steps on the held commands (see ``DeviceStepper.advance``); the solver
        events met (and a fault's ``dielectric_breakdown``). Nothing while ``paused`` (time holds too)."""
        if self.paused:
            return ()
        events = self.stepper.advance(n_steps, on_timeout, on_error, row)
        if self._fault_events:
            events = [*events, *self._fault_events]
            self._fault_events = []
        return events

    def raw_row(self) -> tuple[float, ...]:
        """The ``STATE_FIELDS`` values of the current instant as they are (non-finite included)."""
        if self._gather is None:
            import operator

            self._gather = operator.itemgetter(*state_index(self.scene.has_leg).tolist())
        y = self.sim.output_vector(self._y)
        u0, u1 = self.stepper.u_applied if self._shown is None else self._shown
        row = self._gather((self.stepper.t_s, u0, u1, 0.0, *y.tolist()))
        if self._current_fix != (0.0, 0.0):  # the supply current: the model's plus the breakdown path's
            z = list(row)
            for label, fix in zip(("top_current_a", "bottom_current_a"), self._current_fix):
                z[self.sensors.at[label]] += fix
            row = tuple(z)
        return row

    def read(self) -> tuple[tuple[float, ...] | None, tuple[str, ...]]:
        """(the row published now: the measured row of the true row under ``LastGoodRule`` (None
        before the first good one); the labels of the current instant's non-finite true values).
        ``truth``: the true row. With the ideal instrument and no fault the two are the same."""
        if self._ring is None:
            row, bad = self.last_good.take(self.raw_row())
            self.truth = row
            if not self.measuring:
                return row, bad
        else:  # the delay line took the true row of this instant already (after the step)
            self.truth, bad = self._ring[-1], self._ring_bad
            row = self._ring[0]  # the true row sensor_delay_s ago
        if row is None:
            return None, bad
        dropped, stuck = self.sensor_faults()
        self.dropped = dropped
        return self.sensors.measure(row, self.stepper.t_s, dropped, stuck), bad

    def sensor_faults(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(signals dropped out now, signals stuck now): the dcdea/state labels."""
        if not self.faults.configured:
            return (), ()
        self.faults.update(self.stepper.t_s)
        active = self.faults.active
        return (tuple(t for k, t in active if k == "sensor_dropout"),
                tuple(t for k, t in active if k == "sensor_stuck"))

    # -- the instrument and the faults --
    def set_fault(self, kind: str, target: str, on: bool) -> None:
        """Set or clear a live fault (``dcdea_ros.faults``); effective from the next control step."""
        self.faults.set_live(kind, target, on)
        self._configure()

    def _configure(self) -> None:
        """The stepper's hooks for what is configured (none for the ideal instrument without faults:
        the chunked stepping of the ideal device)."""
        self.measuring = not self.instrument.ideal or self.faults.configured
        amp = self.amplifier
        per_step = amp is not None or self.faults.configured
        if (amp is not None and not self.faults.configured and not amp.needs_membrane
                and self._current_fix == (0.0, 0.0)):
            # the amplifier alone (slew, bandwidth): its own method is the hook (one call per step);
            # what the supplies show is its ``shown`` (the same values _supply would keep)
            if self._shown is not amp.shown:
                amp.shown[:] = self.stepper.u_applied if self._shown is None else self._shown
                self._shown = amp.shown
            self.stepper.supply = amp.outputs
        else:
            if amp is not None and self._shown is amp.shown:
                self._shown = (amp.shown[0], amp.shown[1])  # _supply keeps its own from here on
            self.stepper.supply = self._supply if per_step else None
        if not per_step:
            self._shown, self._current_fix = None, (0.0, 0.0)
        if self.delay_steps > 0 and self._ring is None:
            self._ring = deque([self._ring_rule.take(self.raw_row())[0]], maxlen=self.delay_steps + 1)
        self.stepper.after_step = self._record if self._ring is not None else None

    def _record(self) -> None:
        """After each step (sensor_delay_s > 0): the true row into the delay line (under the last-good
        rule: the delay line's rule is the published truth's)."""
        row, self._ring_bad = self._ring_rule.take(self.raw_row())
        self._ring.append(row)

    def _lost(self, index: int, t_s: float) -> bool:
        self.faults.update(t_s)
        if self.faults.on("command_loss", CHANNELS[index]):
            self.lost_commands[index] += 1
            return True
        return False

    def _supply(self, u0: float, u1: float, t_s: float) -> tuple[float, float]:
        """The supply the model gets over the step from ``t_s`` for the commands ``u0, u1`` (after the
        command rules): the amplifier, a trip (0 V), a membrane breakdown (below)."""
        faults = self.faults
        amp, sim = self.amplifier, self.sim
        if not faults.configured and not amp.needs_membrane:  # the amplifier alone (slew, bandwidth), after
            self._current_fix = (0.0, 0.0)                     # a breakdown's current fix (see _configure)
            self._shown = amp.outputs(u0, u1)  # 0 V in the safe state
            return self._shown
        active = faults.update(t_s) if faults.configured else ()
        need_membrane = (amp is not None and amp.needs_membrane) or (
            bool(active) and any(k == "membrane_breakdown" for k, _ in active))
        y = sim.output_vector(self._yb) if need_membrane else None
        out = [u0, u1]
        for ch in (0, 1):
            name = CHANNELS[ch]
            if sim.safe_state or ("amplifier_trip", name) in active:
                out[ch] = 0.0
                if amp is not None:
                    amp.hold(ch, 0.0)
            elif amp is not None:
                out[ch] = amp.output(ch, out[ch], float(y[_O["voltage_top_v"] + ch]) if y is not None else 0.0)
        self._shown = (out[0], out[1])
        model_in, fix = list(out), [0.0, 0.0]
        for ch in (0, 1):
            if ("membrane_breakdown", CHANNELS[ch]) not in active:
                self._broken.discard(ch)
                continue
            if ch not in self._broken:
                self._broken.add(ch)
                self._fault_events.append(HealthEvent(
                    "dielectric_breakdown", t_s, f"fault membrane_breakdown: the {CHANNELS[ch]} membrane broke "
                    f"down (a breakdown path of {BREAKDOWN_RESISTANCE_FRACTION:g} x R_s)", False))
            if self._rs is not None:
                model_in[ch] = self._breakdown_input(out[ch], float(y[_O["voltage_top_v"] + ch]),
                                                     float(y[_O["capacitance_top_f"] + ch]))
                fix[ch] = (out[ch] - model_in[ch]) / self._rs
        self._current_fix = (fix[0], fix[1])
        return model_in[0], model_in[1]

    def _breakdown_input(self, v_supply: float, v0: float, c_f: float) -> float:
        """The supply V' that, through R_s alone, moves the membrane over one step as the supply
        V through R_s with the breakdown path R_b across the membrane does: that circuit is a
        source V R_b/(R_s+R_b) behind R_s R_b/(R_s+R_b) (Thevenin); for a constant capacitance over
        the step both are exact exponentials, and V' makes their ends meet (stable for any dt)."""
        rs = self._rs
        rb = BREAKDOWN_RESISTANCE_FRACTION * rs
        dt = self.stepper.dt_s
        v_th, r_th = v_supply * rb / (rs + rb), rs * rb / (rs + rb)
        end = v_th + (v0 - v_th) * math.exp(-dt / (r_th * c_f))
        e = math.exp(-dt / (rs * c_f))
        return max(0.0, (end - v0 * e) / (1.0 - e))

    # -- simulation control --
    def reset(self, scope: str = "state") -> None:
        """``"state"``: the scene's rest state (out of the safe state), time goes on; ``"time"``:
        step 0, the state kept; ``"all"``: both."""
        if scope not in RESET_SCOPES:
            raise ValueError(f"scope: {scope!r} is not one of {list(RESET_SCOPES)}")
        if scope in ("state", "all"):
            self.sim.reset()
            if self.amplifier is not None:
                self.amplifier.v = [0.0, 0.0]
        if scope in ("time", "all"):
            self.stepper.k = 0
        if self._ring is not None:  # the delay line starts again from now
            self._ring = deque([self._ring_rule.take(self.raw_row())[0]], maxlen=self.delay_steps + 1)

    def restart(self, scope: str = "all") -> None:
        """A simulation_interfaces reset (``dcdea_ros.sim_protocol``): ``reset(scope)``, and with
        the state also the command rules' memory (held commands 0 V, no command seen, watchdog
        idle; counters kept) and the applied supplies, as at a fresh start."""
        self.reset(scope)
        if scope in ("state", "all"):
            for ch in self.guard.channels:
                ch.held_v, ch.last_accept_t_s, ch.last_raw = 0.0, None, 0.0
                ch._timed_out = ch._unused = ch.flooding = False
                ch._window_start_t_s, ch._window_count, ch.arrival_rate_hz = 0.0, 0, 0.0
            self.stepper.u_applied = (0.0, 0.0)
            self.last_good.last = None
        elif scope == "time":
            for ch in self.guard.channels:  # the watchdog counts from the new time 0
                if ch.last_accept_t_s is not None:
                    ch.last_accept_t_s = 0.0
                ch._window_start_t_s, ch._window_count = 0.0, 0

    def power_off(self) -> None:
        """Both supplies ramp to 0 V from now at the watchdog's ramp (``timeout_ramp_v_per_s``), as
        after a command timeout, whatever ``command_timeout_s`` is (a deactivated managed node)."""
        import dataclasses

        t = self.stepper.t_s
        held = [ch.applied_v(t) for ch in self.guard.channels]
        self.guard.set_rules(dataclasses.replace(input_rules(self.cfg), command_timeout_s=self.dt_s))
        for ch, v in zip(self.guard.channels, held):
            ch.held_v, ch.last_accept_t_s, ch._timed_out = v, t - self.dt_s, True

    def power_on(self) -> None:
        """The configured command rules again, from 0 V (after ``power_off``)."""
        for ch in self.guard.channels:
            ch.held_v, ch.last_accept_t_s, ch._timed_out = 0.0, None, False
        self.guard.set_rules(input_rules(self.cfg))
