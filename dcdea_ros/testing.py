"""Controller-in-the-loop testing of the virtual device, for your own tests (and ours).

    from dcdea_ros.testing import virtual_device

    def test_my_controller(tmp_path):
        with virtual_device("leg_energy_recovery", bag=tmp_path / "run") as dev:
            dev.attach_controller(duty_ratio_top=0.4)        # our controller_node, or:
            # dev.drive(lambda t, state: (3000.0, 0.0))      # your own control law, in lockstep
            run = dev.run(4.0)                               # simulated seconds
        assert run["stroke_m"].max() > 1e-3                  # numpy arrays, one per signal

Every device gets a private ``ROS_DOMAIN_ID`` (claimed with a lock file, so parallel tests and
other users of this module never share one), runs ``sim_node`` as a separate process in lockstep
with the controller, so runs are deterministic and faster than real time, and is recorded to a
real bag with :mod:`dcdea_ros.recorder`.  A pytest fixture, ``dcdea_device``, wraps the same.

Lower-level helpers (also used by our DDS tests): :func:`claim_domain_id`, :class:`RosProcess`,
:func:`ros_context`.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from dcdea_ros.state_sample import StateSample, state_positions

__all__ = [
    "VirtualDevice",
    "DeviceRun",
    "StateSample",
    "ESSENTIAL_TOPICS",
    "TRANSPORTS",
    "virtual_device",
    "dcdea_device",
    "claim_domain_id",
    "DomainClaim",
    "ros_env",
    "RosProcess",
    "ros_context",
    "wait_until",
]

#: ``"dds"``: sim_node and the recorder as processes over DDS; ``"inprocess"``: the same device
#: stepped in the test's process (``dcdea_ros.inprocess``), no DDS, a bag only when asked.
TRANSPORTS = ("dds", "inprocess")
DOMAIN_RANGE = range(120, 230)  # Fast DDS maps domains <= 232 onto valid UDP ports
_LOCK_DIR = Path(tempfile.gettempdir()) / "dcdea_ros_domains"


class DomainClaim:
    """A ROS_DOMAIN_ID held (by an flock) until :meth:`release`."""

    def __init__(self, domain_id: int, fd: int) -> None:
        self.domain_id = domain_id
        self._fd = fd

    def release(self) -> None:
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1

    def __int__(self) -> int:
        return self.domain_id

    def __enter__(self) -> "DomainClaim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def claim_domain_id(candidates: Sequence[int] = DOMAIN_RANGE) -> DomainClaim:
    """Claim a ROS_DOMAIN_ID no other process using this function holds (flock-based)."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % len(candidates)
    order = list(candidates[start:]) + list(candidates[:start])
    for domain in order:
        fd = os.open(_LOCK_DIR / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return DomainClaim(domain, fd)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {candidates[0]}..{candidates[-1]}")


def ros_env(domain_id: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a ROS process in ``domain_id`` that finds this repository's packages."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra or {})
    return env


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll ``predicate`` until true; TimeoutError naming ``what`` after ``timeout_s`` (a safety net only)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


class RosProcess:
    """A ROS program run as a child process in a given domain, its output collected by a thread.

    ``RosProcess([sys.executable, "-m", "dcdea_ros.recorder", "--ros-args", ...], domain_id)``.
    ``wait_for_line(text)`` blocks until a line of stdout/stderr contains ``text``.
    """

    def __init__(self, argv: Sequence[str], domain_id: int, *, env: dict[str, str] | None = None,
                 cwd: str | os.PathLike | None = None, preexec_fn: Callable[[], None] | None = None,
                 nice: int = 0) -> None:
        self.argv = list(argv)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        run = self.argv
        if nice and shutil.which("nice"):  # every thread of the program inherits it (os.nice is per thread)
            run = ["nice", "-n", str(int(nice)), *self.argv]
        self.proc = subprocess.Popen(
            run, env=ros_env(domain_id, env), cwd=cwd, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, preexec_fn=preexec_fn,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @classmethod
    def python_module(cls, module: str, domain_id: int, *args: str, **kwargs: Any) -> "RosProcess":
        return cls([sys.executable, "-m", module, *args], domain_id, **kwargs)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for_line(self, text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if text in line:
                        return line
                seen = len(self.lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    raise RuntimeError(f"{self.argv[:3]} exited ({self.proc.returncode}) before printing "
                                       f"{text!r}:\n{self.output}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no line containing {text!r} from {self.argv[:3]}:\n{self.output}")
                self._cond.wait(min(left, 0.1))

    def send_signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)

    def wait(self, timeout_s: float = 30.0) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=5.0)
        return rc

    def stop(self, signum: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """Signal, wait, and kill if it does not exit; returns the exit status."""
        self.send_signal(signum)
        try:
            return self.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.wait(5.0)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def __enter__(self) -> "RosProcess":
        return self

    def __exit__(self, *exc) -> None:
        if self.alive:
            self.stop()


@contextlib.contextmanager
def ros_context(domain_id: int, node_name: str = "dcdea_test") -> Iterator[Any]:
    """An rclpy context in ``domain_id`` with one node, for a test process; yields the node."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(domain_id))
    node = None
    try:
        node = Node(node_name, context=ctx)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------------------------------
# The virtual device in lockstep


#: What the harness records by default: ``dcdea/state`` carries every output, so the scalar
#: topics would only multiply the recorder's load (a Python recorder takes a few thousand
#: messages per second; beyond that the device's keep-last history drops samples).
#: The harness's recorder runs this much nicer than the loop (``nice -n``). In lockstep the
#: simulator and the controller are a chain (each waits for the other) and the recorder is not on
#: it: on a 2-core machine it would otherwise take a core from the chain whenever the outputs
#: arrive, and it catches up while the chain waits (the writers keep 1000 samples). Measured:
#: controller_node + recorder at 1 kHz +13-19 % in 4 alternating pairs, 0 samples lost
#: (docs/RECORDING.md).
RECORDER_NICE = 10

ESSENTIAL_TOPICS = ("state", "rod_state", "joint_states", "top_voltage_cmd", "bottom_voltage_cmd",
                    "diagnostics", "clock")


class DeviceRun(dict):
    """What :meth:`VirtualDevice.run` returns: ``{label: np.ndarray}`` over simulated time.

    Keys are the labels of ``msg_defs.STATE_FIELDS`` (``t_s``, ``stroke_m``, ``top_current_a``,
    ``knee_angle_rad``, ...): every ``dcdea/state`` sample the harness received, sorted by
    simulated time.  ``bag`` is the recorded bag (the same samples, checked value by value;
    ``bag_missing`` counts samples the recorder missed; 0 unless the recorder fell more than the
    device's keep-last history behind), ``stats`` the simulator's lockstep counters (handshakes,
    timeouts) from ``diagnostics``.

    A volatile DDS reader only gets what is published after the *writer* matched it, which only
    the simulator can observe: the harness starts it with ``lockstep_wait_for_subscribers`` = 2
    (the recorder and the harness's own ``dcdea/state`` readers), so state(0) and /clock(0) are
    published only once both are matched and the bag is complete from t=0.

    ``truth`` is ``{label: np.ndarray}`` of the true values at the same instants, beside the measured
    ones (docs/INSTRUMENT.md; the same values without an instrument): in-process always; over DDS
    when sim_node publishes them (``sim_params={"publish_truth": True}``: the harness then reads
    ``dcdea/truth``), else None. ``truth_missing`` counts instants whose true row did not arrive
    (NaN in ``truth``; 0 unless a reader missed it).
    """

    bag: Path
    truth: dict | None
    truth_missing: int
    wall_s: float  # wall time from the first handshake (the first state after t=0) to the end of the run
    bag_missing: int
    stats: dict
    cpu_s: dict  # CPU seconds of each process from the first handshake on ("driver", "sim_node", "recorder", ...)


class VirtualDevice:
    """A ``sim_node`` in lockstep in a private domain, recorded to a bag, driven by the test.

    Parameters: ``scene`` (name or YAML path; its ``faults:`` apply), ``overrides``
    (``{"section.field": value}``, ``"drive.field"``, ``"instrument.field"``: docs/INSTRUMENT.md),
    ``control_rate_hz`` (model steps per simulated second), ``controller_rate_hz`` (one
    command handshake per controller period; must divide the control rate),
    ``publish_rate_hz`` (outputs; a multiple of the controller rate, default the largest one up to
    250 Hz, the device's default), ``bag`` (directory; default a temporary one), ``record``
    (``"essential"``: ``ESSENTIAL_TOPICS``,
    ``"all"`` device topics, or ``"off"``: no recorder, no bag), ``storage``, ``solver``, ``real_time_factor``
    (0 = as fast as possible), ``lockstep_timeout_s`` (wall time before the simulator advances
    without commands; counted in ``stats``), ``sim_params`` (extra sim_node parameters),
    ``publish_topics`` (the output topic keys the device publishes, or ``"all"``; default: the
    recorded ones, and all of them when a controller program of your own is attached).

    Drive it with :meth:`drive` (a function ``(t_s, state) -> (top_v, bottom_v)``, a
    ``sim_core`` ``Waveform`` or a constant pair), evaluated in this process once per controller
    period on the state published at that instant, or attach our ``controller_node`` with
    :meth:`attach_controller`; then :meth:`run` for a simulated duration.
    """

    def __init__(self, scene: str = "leg_energy_recovery", *, overrides: dict[str, Any] | None = None,
                 control_rate_hz: float = 1000.0, controller_rate_hz: float = 100.0,
                 publish_rate_hz: float | None = None, bag: str | os.PathLike | None = None,
                 storage: str = "mcap", solver: str = "ros2", real_time_factor: float = 0.0,
                 lockstep_timeout_s: float = 10.0, sim_params: dict[str, Any] | None = None,
                 record: str = "essential", publish_topics: Sequence[str] | str | None = None,
                 transport: str = "dds", startup_timeout_s: float = 120.0) -> None:
        if transport not in TRANSPORTS:
            raise ValueError(f"transport: {transport!r} is not one of {list(TRANSPORTS)}")
        self.transport = transport
        steps = control_rate_hz / controller_rate_hz
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(f"controller_rate_hz {controller_rate_hz:g} must divide control_rate_hz "
                             f"{control_rate_hz:g}")
        if publish_rate_hz is None:  # the largest multiple of the controller rate <= 250 Hz
            publish_rate_hz = controller_rate_hz * max(1, int(250.0 // controller_rate_hz + 1e-9))
        self.publish_rate_hz = float(publish_rate_hz)
        ratio = self.publish_rate_hz / controller_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"publish_rate_hz {self.publish_rate_hz:g} must be a multiple of controller_rate_hz "
                             f"{controller_rate_hz:g} (the driver answers the state of each handshake)")
        self.scene = scene
        self.overrides = dict(overrides or {})
        self.control_rate_hz = float(control_rate_hz)
        self.controller_rate_hz = float(controller_rate_hz)
        self.period_steps = int(round(steps))
        self.storage = storage
        self.solver = solver
        self.real_time_factor = float(real_time_factor)
        self.lockstep_timeout_s = float(lockstep_timeout_s)
        self.sim_params = dict(sim_params or {})
        if record not in ("essential", "all", "off"):
            raise ValueError(f"record must be 'essential', 'all' or 'off', got {record!r}")
        self.record = record
        self.publish_topics = publish_topics
        self.startup_timeout_s = float(startup_timeout_s)
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.bag = Path(bag) if bag is not None else None
        self._driver: Callable[[float, dict], tuple[float, float]] | None = None
        self._controller_params: dict[str, Any] | None = None
        self._controller_command: list[str] | None = None
        self._claim: DomainClaim | None = None
        self._procs: list[RosProcess] = []
        self.domain_id: int | None = None

    # -- configuration --
    def drive(self, law: Any) -> "VirtualDevice":
        """Command law: ``f(t_s, state) -> (top_v, bottom_v)``, a Waveform (``.value(t)``) or a pair.

        ``state`` is the handshake's ``dcdea/state`` sample as a :class:`StateSample` (a read-only
        mapping ``label -> float``; ``dict(state)`` for a dict of your own), on either transport."""
        if hasattr(law, "value") and callable(law.value):
            waveform = law
            self._driver = lambda t, _state: tuple(waveform.value(t))
        elif callable(law):
            self._driver = law
        else:
            top, bottom = (float(v) for v in law)
            self._driver = lambda t, _state: (top, bottom)
        self._controller_params = None
        return self

    def attach_controller(self, command: Sequence[str] | None = None, **params: Any) -> "VirtualDevice":
        """Put a controller process in the loop instead of :meth:`drive`.

        Default: our ``dcdea_ros.controller_node`` (its ROS parameters as keywords, e.g.
        ``preset=...``, ``duty_ratio_top=0.4``), on ``/clock`` at the controller rate, so each
        lockstep handshake gets one command pair.  ``command``: your own ROS program (argv list);
        it gets ``--ros-args -p use_sim_time:=true`` and ``params`` appended, runs in the device's
        domain, and must answer every ``/clock`` tick of a handshake with both voltage commands,
        once: the simulator repeats ``/clock(0)`` while discovering the controller, and a second
        answer to a stamp already answered completes the next handshake with stale commands.
        """
        params = dict(params)
        if command is None:
            params.setdefault("publish_rate_hz", self.controller_rate_hz)
        self._controller_command = list(command) if command is not None else None
        self._controller_params = params
        self._driver = None
        return self

    # -- lifecycle --
    def __enter__(self) -> "VirtualDevice":
        if self.transport == "inprocess":
            self.domain_id = -1  # no domain: nothing leaves this process
            return self
        self._claim = claim_domain_id()
        self.domain_id = self._claim.domain_id
        if self.bag is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="dcdea_device_")
            self.bag = Path(self._tmp.name) / "bag"
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for proc in reversed(self._procs):
            if proc.alive:
                proc.stop(signal.SIGINT, timeout_s=20)
        self._procs.clear()
        if self._claim is not None:
            self._claim.release()
            self._claim = None

    def _record_topics(self, outputs_only: bool = False) -> list[str]:
        from msg_defs import interface as api

        keys = None if self.record == "all" else set(ESSENTIAL_TOPICS)
        names = []
        for t in api.TOPICS:
            if keys is not None and t.key not in keys:
                continue
            if outputs_only and (t.direction != "out" or t.key in ("joint_states", "diagnostics")):
                continue  # joint_states: only with a leg; diagnostics: first published after start
            names.append(api.absolute_name("/", t.name))
        return names

    def _publish_topics(self) -> list[str]:
        """The device's output topics: all of them for a controller program of the user's (it may read
        any), else the recorded ones (our driver and controller_node read only dcdea/state, /clock)."""
        from msg_defs import interface as api

        if self._controller_command is not None or self.publish_topics == "all":
            keys = [t.key for t in api.TOPICS if t.direction == "out"]
        elif self.publish_topics is not None:
            keys = list(self.publish_topics)
        elif self.record == "off":
            keys = ["state"]
        else:
            keys = [t.key for t in api.TOPICS if t.direction == "out" and (self.record == "all"
                                                                           or t.key in ESSENTIAL_TOPICS)]
        if "state" not in keys:
            keys.append("state")  # the harness reads every sample from dcdea/state
        keys = [k for k in keys if k not in ("diagnostics", "clock")]
        if not _scene_has_leg(self.scene):
            keys = [k for k in keys if k != "joint_states"]
        return keys

    def _sim_args(self) -> list[str]:
        params = {
            "scene": self.scene, "solver": self.solver, "control_rate_hz": self.control_rate_hz,
            "publish_rate_hz": self.publish_rate_hz, "use_sim_time": False,
            # /clock for a controller program and for the bag; a drive(...) law unrecorded reads only
            # dcdea/state, and every /clock would be one more DDS delivery per handshake
            "publish_clock": self._driver is None or self.record != "off",
            "lockstep": True, "lockstep_period_steps": self.period_steps, "lockstep_channels": "both",
            "lockstep_publish_rate_hz": self.publish_rate_hz, "publish_topics": ",".join(self._publish_topics()),
            # the topic that gets answered goes out first: dcdea/state for drive(...), /clock for a
            # controller; but with a recorder /clock always leads: the recorder logs a sample at the
            # simulated time of the last /clock it took, so state(k) must not overtake /clock(k)
            "lockstep_answered_topic": "state" if self._driver is not None and self.record == "off" else "clock",
            "lockstep_timeout_s": self.lockstep_timeout_s, "real_time_factor": self.real_time_factor,
            "command_timeout_s": 0.0, "diagnostics_rate_hz": 1.0,
            # t=0 only once the recorder's and our dcdea/state readers are matched (see DeviceRun)
            "lockstep_wait_for_subscribers": 1 if self.record == "off" else 2,
        }
        params.update(self.overrides)
        params.update(self.sim_params)
        return _ros_args(params)

    def run(self, duration_s: float) -> DeviceRun:
        """Run for ``duration_s`` simulated seconds; the recorded time series as arrays."""
        if self.domain_id is None:
            raise RuntimeError("use VirtualDevice as a context manager (with ... as dev:)")
        if self._driver is None and self._controller_params is None:
            raise RuntimeError("call drive(...) or attach_controller(...) before run()")
        if self.transport == "inprocess":
            return self._run_inprocess(duration_s)
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64, Float64MultiArray

        from msg_defs import convert, wire
        from msg_defs import interface as api
        from msg_defs.qos import qos_for

        state_topic = api.absolute_name("/", api.topic("state").name)
        cmd_specs = [api.topic(f"{ch}_voltage_cmd") for ch in api.CHANNELS]
        labels = [label for label, _ in api.STATE_FIELDS]
        handshake_ns = int(round(1e9 / self.controller_rate_hz))
        done = threading.Event()
        end_ns = int(round(duration_s * 1e9))
        seen: dict[int, tuple[float, ...]] = {}
        started: list[float] = []  # wall time of the first handshake (the first state after t=0)
        cpu_at_start: dict[str, float] = {}

        with ros_context(self.domain_id, "dcdea_testing_driver") as node:
            cmd_pubs: list[Any] = []
            first: list[tuple[float, ...]] = []  # state(0): answered once the recorder is matched

            positions = state_positions()

            def respond(row: tuple[float, ...]) -> None:
                top, bottom = self._driver(row[0], StateSample(row, positions))
                cmd_pubs[0].publish(wire.float64_bytes(float(top)))  # CDR bytes: no message conversion
                cmd_pubs[1].publish(wire.float64_bytes(float(bottom)))

            def on_state(raw: bytes) -> None:
                row = convert.state_row_from_cdr(raw)  # taken as CDR bytes: no message object per sample
                t_ns = int(round(row[0] * 1e9))
                if t_ns > 0 and not started:
                    started.append(time.perf_counter())
                    cpu_at_start.update(_cpu_seconds(self._procs))  # after every start-up
                seen[t_ns] = row
                if t_ns >= end_ns:
                    done.set()
                    return
                if self._driver is not None and t_ns % handshake_ns == 0:
                    if t_ns == 0:
                        first.append(row)
                    else:
                        respond(row)

            # With a controller program nothing here answers a sample: they are taken in batches
            # (every spin of the wait below, 10 ms) from a node no executor runs, instead of one
            # executor wake-up and callback per sample (most of this process's CPU at 1 kHz, on
            # the cores the loop needs). Wall times then come from the samples' reception stamps.
            from dcdea_ros.command_intake import CommandIntake

            batch_node = None if self._driver is not None else Node("dcdea_testing_samples", context=node.context)
            truth = _TruthReader(node.context) if self._publishes_truth() else None  # before sim_node starts
            batch = CommandIntake(batch_node, lambda _i, msg, info: on_batched(msg, info)) if batch_node else None
            ended: list[float] = []

            def perf_at(info: dict) -> float:
                """A sample's reception time (system clock, ns) on this process's perf_counter."""
                return time.perf_counter() - (time.time_ns() - info["received_timestamp"]) * 1e-9

            def on_batched(raw: bytes, info: dict) -> None:
                data = convert.state_row_from_cdr(raw)
                t_ns = int(round(data[0] * 1e9))
                if t_ns > 0 and not started:
                    started.append(perf_at(info))
                    cpu_at_start.update(_cpu_seconds(self._procs))
                seen[t_ns] = data
                if t_ns >= end_ns and not ended:
                    ended.append(perf_at(info))
                    done.set()

            def subscribe_state() -> None:
                if batch is not None:
                    # deep: the batches must never lose a sample (10 s of 1 kHz samples)
                    batch.subscribe(Float64MultiArray, state_topic,
                                    QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
                    return
                node.create_subscription(Float64MultiArray, state_topic, on_state,
                                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)

            if self._driver is not None:
                subscribe_state()  # (unrecorded: no /clock at all, nobody would read it)
            rec = None
            if self.record != "off":
                rec_topics = {"topics": self._record_topics()} if self.record != "all" else {}
                rec = RosProcess.python_module(
                    "dcdea_ros.recorder", self.domain_id, "--ros-args",
                    *_ros_args({"output": str(self.bag), "storage": self.storage, "use_sim_time": True,
                                "namespaces": ["/"], "discover": False, **rec_topics}), nice=RECORDER_NICE)
                self._procs.append(rec)
            sim = RosProcess.python_module("dcdea_ros.sim_node", self.domain_id, "--ros-args", *self._sim_args())
            self._procs.append(sim)

            # Start-up without losing a sample.  Volatile readers only get what is published after
            # the writer matched them, so: (1) the simulator holds t=0 until the recorder's and our
            # dcdea/state readers are matched on its side (lockstep_wait_for_subscribers); (2) the
            # recorder reports its subscriptions to the simulator's outputs matched, and only then
            # do we create the command publishers the simulator waits for
            # (lockstep_wait_for_controller); (3) the simulator publishes state(0) and waits for
            # our answer, which we hold until the recorder has matched our command publishers too
            # (with a controller program: we subscribe to dcdea/state, releasing t=0, only once
            # the recorder has matched its command publishers).
            sim_topics = [n for n in self._record_topics(outputs_only=True)]

            def recorder_matched(names: Sequence[str]) -> bool:
                if rec is None:
                    return True
                out = rec.output
                return all(f"recorder: matched {n}" in out for n in names)

            readers = 1 if rec is None else 2  # of our commands: the simulator's (and the recorder's)
            # (and our dcdea/truth reader the simulator's writer: state(0) and truth(0) go out together)
            _spin_until(node, lambda: node.count_publishers(state_topic) >= 1 and recorder_matched(sim_topics)
                        and (truth is None or truth.matched()),
                        self.startup_timeout_s, "the recorder to match the simulator's outputs", self._procs)
            cmd_names = [api.absolute_name("/", s.name) for s in cmd_specs]
            if self._driver is not None:
                cmd_pubs.extend(node.create_publisher(Float64, n, qos_for(s)) for n, s in zip(cmd_names, cmd_specs))
                _spin_until(node, lambda: bool(first) and recorder_matched(cmd_names)
                            and all(p.get_subscription_count() >= readers for p in cmd_pubs),
                            self.startup_timeout_s, "the first lockstep handshake", self._procs)
                respond(first[0])
            else:
                argv = self._controller_command or [sys.executable, "-m", "dcdea_ros.controller_node"]
                ctl = RosProcess([*argv, "--ros-args", *_ros_args({"use_sim_time": True, **self._controller_params})],
                                 self.domain_id)
                self._procs.append(ctl)
                # t=0 waits for our dcdea/state reader too: hold it until the recorder has matched
                # the controller's commands, so that the first answer is recorded and no command
                # reader matches after it (controller_node re-sends an answer to a /clock(0)
                # repeat when one does: a second answer would complete the next handshake)
                _spin_until(node, lambda: recorder_matched(cmd_names), self.startup_timeout_s,
                            "the recorder to match the controller's commands", self._procs)
                subscribe_state()
            wall_start = time.perf_counter()
            finished = done.is_set if batch is None else (lambda: batch.take(0.0) >= 0 and done.is_set())
            if truth is not None:
                finished = truth.draining(finished)
            _spin_until(node, finished, max(60.0, duration_s * 600.0), f"simulated time {duration_s:g} s",
                        self._procs)
            self.last_wall_s = (ended[0] if ended else time.perf_counter()) - (started[0] if started else wall_start)
            if batch is not None:
                batch.close()
                batch_node.destroy_node()
            cpu1 = _cpu_seconds(self._procs)
            self.last_cpu_s = {k: round(cpu1[k] - cpu_at_start.get(k, 0.0), 3) for k in cpu1}
            if truth is not None:  # the true row of the last instant follows its state
                truth.wait_for(max((k for k in seen if k <= end_ns), default=0), 10.0)
                truth.close()
            ctl = self._procs[-1] if self._driver is None else None
            # a controller program is frozen (SIGSTOP), not stopped: the simulator then holds at its
            # next handshake (for lockstep_timeout_s) and the recorder below catches up on a finite
            # history, while every writer stays alive. Running on, the controller kept the lockstep
            # chain going while the recorder caught up: 30 s more of simulated time, and a recorder
            # 1000 samples of a topic behind lost the oldest (a fresh-clone CI run: 57 dcdea/state
            # samples at t = 21 s). Stopped (SIGINT) instead, its last commands died with its writers
            # before the niced recorder had taken them (a run under load: the edge at t = 2 s missing).
            if ctl is not None:
                ctl.send_signal(signal.SIGSTOP)
            try:
                if rec is not None:  # the niced recorder may lag: what it has not taken yet dies with the writers
                    _wait_until_idle(rec)
                sim.stop(signal.SIGINT)
            finally:
                if ctl is not None:
                    ctl.send_signal(signal.SIGCONT)
            if ctl is not None:
                ctl.stop(signal.SIGINT)
        if rec is None:
            run = self._unrecorded(duration_s, seen, labels)
        else:
            rc = rec.stop(signal.SIGINT)
            if rc != 0:
                raise RuntimeError(f"recorder failed ({rc}):\n{rec.output}")
            run = self._read(duration_s, seen, labels)
        if truth is not None:
            run.truth, run.truth_missing = truth.columns(sorted(k for k in seen if k <= end_ns), labels)
        return run

    def _publishes_truth(self) -> bool:
        """sim_node runs with ``publish_truth`` (``sim_params`` or ``overrides``, as ``_sim_args``; a bool:
        ``_ros_args`` passes a string as a string parameter, which the node's bool refuses)."""
        return {**self.overrides, **self.sim_params}.get("publish_truth", False) is True

    def _unrecorded(self, duration_s: float, seen: dict[int, tuple[float, ...]], labels: list[str]) -> DeviceRun:
        """The samples received, without a bag (``record="off"`` or in-process without ``bag``)."""
        end_ns = int(round(duration_s * 1e9))
        keys = sorted(k for k in seen if k <= end_ns)
        run = DeviceRun({label: _column(seen, keys, i) for i, label in enumerate(labels)})
        run.bag, run.bag_missing, run.stats, run.truth, run.truth_missing = None, 0, {}, None, 0
        run.wall_s = getattr(self, "last_wall_s", float("nan"))
        run.cpu_s = dict(getattr(self, "last_cpu_s", {}))
        return run

    def _inprocess_driver(self) -> Callable[[float, dict], tuple[float, float]]:
        """drive(...)'s law, or what our controller_node would answer (on /clock at the controller rate)."""
        if self._driver is not None:
            return self._driver
        if self._controller_command is not None:
            raise ValueError("attach_controller(command=...) runs a ROS program: it needs transport='dds'")
        from dcdea_ros.control_law import WaveformLaw

        return WaveformLaw(self._controller_params)

    def _run_inprocess(self, duration_s: float) -> DeviceRun:
        from dcdea_ros.inprocess import InProcessDevice

        params = {"command_timeout_s": 0.0, **self.sim_params}
        dev = InProcessDevice(self.scene, overrides=self.overrides, solver=self.solver,
                              n_substeps=int(params.get("n_substeps", 1)), control_rate_hz=self.control_rate_hz,
                              period_steps=self.period_steps,
                              publish_every=int(round(self.control_rate_hz / self.publish_rate_hz)), params=params)
        record = [t.key for t in _recorded_specs(self.record)]
        bag = self.bag if self.record != "off" else None
        result = dev.run(self._inprocess_driver(), duration_s, bag=bag, storage=self.storage, record=record)
        self.last_wall_s = result.wall_s
        from msg_defs import interface as api

        labels = [label for label, _ in api.STATE_FIELDS]
        if bag is not None:
            run = self._read(duration_s, result.samples, labels)
        else:  # the result's arrays are the columns already (sorted by time, one row per instant)
            keep = result.t_ns <= int(round(duration_s * 1e9))
            run = DeviceRun({label: result.rows[keep, i] for i, label in enumerate(labels)})
            run.bag, run.bag_missing, run.stats, run.cpu_s = None, 0, {}, {}
            run.wall_s = result.wall_s
        keep = result.t_ns <= int(round(duration_s * 1e9))
        run.truth = {label: result.truth[keep, i] for i, label in enumerate(labels)}
        run.truth_missing = 0
        run.stats = {"lockstep_handshakes": float(result.handshakes), "lockstep_timeouts": 0.0,
                     "achieved_real_time_factor": duration_s / result.wall_s if result.wall_s > 0 else math.inf,
                     "simulator_calls": float(result.calls)}
        return run

    def _read(self, duration_s: float, seen: dict[int, tuple[float, ...]], labels: list[str]) -> DeviceRun:
        """Arrays of the states this process received (every one: the simulator waits for us), checked
        against the bag; ``bag_missing`` counts samples the recorder did not get."""
        from dcdea_ros.bag_io import read_series
        from msg_defs import interface as api

        import numpy as np

        end_ns = int(round(duration_s * 1e9))
        keys = sorted(k for k in seen if k <= end_ns)
        data = np.array([seen[k] for k in keys], dtype=float).reshape(len(keys), len(labels))
        run = DeviceRun({label: data[:, i] for i, label in enumerate(labels)})
        state_topic = api.absolute_name("/", api.topic("state").name)
        series = read_series(self.bag, topics=[state_topic, "/diagnostics"], keep_messages=True)
        state = series.get(state_topic)
        in_bag = set()
        if state is not None and len(state):
            for i, t in enumerate(state["t_s"]):
                k = int(round(t * 1e9))
                if k in seen:
                    if not _same_row(tuple(state[label][i] for label in labels), seen[k]):
                        raise AssertionError(f"bag {self.bag}: state at t={t:.6f} s differs from what was published")
                    in_bag.add(k)
        run.bag = self.bag
        run.truth, run.truth_missing = None, 0  # over DDS: filled by run() from dcdea/truth when published
        run.wall_s = getattr(self, "last_wall_s", float("nan"))
        run.bag_missing = sum(1 for k in keys if k not in in_bag)
        run.stats = _lockstep_stats(series.get("/diagnostics"))
        run.cpu_s = dict(getattr(self, "last_cpu_s", {}))
        return run


class _TruthReader:
    """The harness's reader of ``dcdea/truth`` (sim_node's ``publish_truth``), only when it is
    published: a subscription on a node of its own that no executor runs
    (``dcdea_ros.command_intake.CommandIntake``), its samples taken in batches (every 20 ms of the
    run's wait, and at the end), so the lockstep chain pays no executor wake-up per sample.
    Keyed by the true row's own time (the instant it was published at; a row repeated by the
    last-good rule keeps its earlier time, and its later instants count as missing)."""

    def __init__(self, context) -> None:
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray

        from dcdea_ros.command_intake import CommandIntake
        from msg_defs import interface as api

        self.rows: dict[int, tuple[float, ...]] = {}
        self._node = Node("dcdea_testing_truth", context=context, start_parameter_services=False)
        self._intake = CommandIntake(self._node, self._on_truth)
        # deep: nothing may be lost between two batches (10 s of 1 kHz samples)
        self._sub = self._intake.subscribe(Float64MultiArray, api.absolute_name("/", api.topic("truth").name),
                                           QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self._next = 0.0

    def _on_truth(self, _index: int, raw: bytes, _info) -> None:
        from msg_defs import convert

        row = convert.state_row_from_cdr(raw)
        self.rows[int(round(row[0] * 1e9))] = row

    def matched(self) -> bool:
        """The simulator's dcdea/truth writer is matched (on this reader's side)."""
        return self._sub.get_publisher_count() >= 1

    def draining(self, predicate: Callable[[], bool]) -> Callable[[], bool]:
        """``predicate``, taking the waiting samples at most every 20 ms (wall) on the way."""
        def check() -> bool:
            now = time.monotonic()
            if now >= self._next:
                self._next = now + 0.02
                self._intake.take(0.0)
            return predicate()
        return check

    def wait_for(self, t_ns: int, timeout_s: float) -> None:
        """Take samples until the true row of ``t_ns`` has arrived (at most ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        self._intake.take(0.0)
        while t_ns not in self.rows and time.monotonic() < deadline:
            self._intake.take(0.05)

    def columns(self, keys: Sequence[int], labels: Sequence[str]) -> tuple[dict, int]:
        """``({label: array over keys}, instants without a true row)``; NaN where one is missing."""
        import numpy as np

        nan = (math.nan,) * len(labels)
        data = np.array([self.rows.get(k, nan) for k in keys], dtype=float).reshape(len(keys), len(labels))
        return {label: data[:, i] for i, label in enumerate(labels)}, sum(1 for k in keys if k not in self.rows)

    def close(self) -> None:
        self._intake.close()
        self._node.destroy_node()


def _same_row(a: Sequence[float], b: Sequence[float]) -> bool:
    """Equal value for value, NaN equal to NaN (a dropped-out sensor's value in dcdea/state)."""
    return len(a) == len(b) and all(x == y or (x != x and y != y) for x, y in zip(a, b))


def _wait_until_idle(proc: RosProcess, window_s: float = 0.3, busy_fraction: float = 0.25,
                     timeout_s: float = 2.0) -> None:
    """Wait (at most ``timeout_s``) until ``proc`` used less than ``busy_fraction`` of a core over
    ``window_s``: a recorder still taking the samples left in the writers' history is CPU-bound,
    one that has them all only spins its executor. The recorder runs niced (RECORDER_NICE) and
    catches up while the lockstep chain waits; at the end of a run nothing waits, and stopping
    sim_node at once drops what the recorder has not taken yet. Bounded: the recorder's executor
    can keep a core busy after it has caught up (seen: the full 15 s of an earlier bound), and a
    recorder takes a few thousand samples per second, so 2 s covers the 1000 a writer keeps."""
    path = Path(f"/proc/{proc.proc.pid}/stat")
    hz = os.sysconf("SC_CLK_TCK")

    def ticks() -> int | None:
        try:
            fields = path.read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return int(fields[11]) + int(fields[12])

    deadline = time.monotonic() + timeout_s
    last = ticks()
    while last is not None and time.monotonic() < deadline:
        time.sleep(window_s)
        now = ticks()
        if now is None or (now - last) < busy_fraction * window_s * hz:
            return
        last = now


def _cpu_seconds(procs: Sequence[RosProcess]) -> dict[str, float]:
    """CPU seconds so far of this process ("driver") and of each child (by module name)."""
    out = {"driver": time.process_time()}
    for p in procs:
        try:
            fields = Path(f"/proc/{p.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = p.argv[2].rsplit(".", 1)[-1] if len(p.argv) > 2 else str(p.argv[0])
        out[name] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def _recorded_specs(record: str):
    from msg_defs import interface as api

    return [t for t in api.TOPICS if record == "all" or t.key in ESSENTIAL_TOPICS]


def _column(samples: dict[int, tuple[float, ...]], keys: list[int], i: int):
    import numpy as np

    return np.array([samples[k][i] for k in keys], dtype=float)


def _scene_has_leg(scene: str) -> bool:
    from sim_core.scene import load_scene

    return load_scene(scene).has_leg


def _lockstep_stats(diag) -> dict:
    stats: dict[str, float] = {}
    if diag is None:
        return stats
    for msg in diag.messages:
        for status in msg.status:
            for kv in status.values:
                if kv.key in ("lockstep_handshakes", "lockstep_timeouts", "achieved_real_time_factor"):
                    try:
                        stats[kv.key] = float(kv.value)
                    except ValueError:
                        pass
    return stats


def _ros_args(params: dict[str, Any]) -> list[str]:
    out = []
    for name, value in params.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ",".join(f"'{v}'" if isinstance(v, str) else repr(v) for v in value) + "]"
        elif isinstance(value, float):
            text = repr(value)
        elif isinstance(value, str):
            text = value if value and _yaml_is_str(value) else "'" + value.replace("'", "''") + "'"
        else:
            text = str(value)
        out += ["-p", f"{name}:={text}"]
    return out


def _yaml_is_str(text: str) -> bool:
    """True when rcl's YAML parsing of ``-p name:=text`` gives back the string itself."""
    import yaml

    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def _executor(context):
    """rclpy's C++ events executor where there is one (a fraction of the Python one's cost per
    message), else the single-threaded one."""
    import rclpy

    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return rclpy.executors.SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def _spin_until(node: Any, predicate: Callable[[], bool], timeout_s: float, what: str,
                procs: Sequence[RosProcess] = ()) -> None:

    executor = _executor(node.context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout_s
        next_check = 0.0
        while not predicate():
            now = time.monotonic()
            if now >= next_check:  # not at every message: a spin returns after each callback
                next_check = now + 0.1
                for p in procs:
                    if not p.alive:
                        raise RuntimeError(f"{p.argv[2] if len(p.argv) > 2 else p.argv} exited "
                                           f"({p.proc.returncode}) while waiting for {what}:\n{p.output}")
                if now > deadline:
                    raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.remove_node(node)
        executor.shutdown()


@contextlib.contextmanager
def virtual_device(scene: str = "leg_energy_recovery", **kwargs: Any) -> Iterator[VirtualDevice]:
    """``with virtual_device("leg_energy_recovery") as dev: dev.drive(...); run = dev.run(4.0)``."""
    dev = VirtualDevice(scene, **kwargs)
    with dev:
        yield dev


try:  # a pytest fixture for users who `pytest_plugins = ["dcdea_ros.testing"]` or import it
    import pytest as _pytest

    @_pytest.fixture
    def dcdea_device(tmp_path):
        """Factory fixture: ``dev = dcdea_device("leg_energy_recovery", controller_rate_hz=100)``;
        every device is closed at teardown and recorded under ``tmp_path``."""
        made: list[VirtualDevice] = []

        def factory(scene: str = "leg_energy_recovery", **kwargs: Any) -> VirtualDevice:
            kwargs.setdefault("bag", tmp_path / f"device_{len(made)}")
            dev = VirtualDevice(scene, **kwargs).__enter__()
            made.append(dev)
            return dev

        yield factory
        for dev in made:
            dev.close()
except ImportError:  # pytest is optional at run time
    pass
