"""Harness for the real-DDS tests: nodes as separate processes, each test in its own domain.

* ``domain_id``: a ROS_DOMAIN_ID in 1..100 claimed with an exclusive file lock, so parallel test
  runs (or leftover processes of another run) never share a domain.
* ``NodeProcess``: ``python -m <module> --ros-args ...`` with that domain; ``stop()`` sends
  SIGINT/SIGTERM and returns the exit status.
* ``Graph``: an rclpy context + node in the test process on the same domain, with helpers that
  wait on *matched* publishers / subscriptions and on received data (never a fixed sleep); the
  wall-clock timeouts are failure bounds, not assertions about speed.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dcdea_ros.testing import claim_domain_id, ros_env
from msg_defs.interface import absolute_name

START_TIMEOUT_S = 60.0  # first start compiles numba kernels


@pytest.fixture
def domain_id():
    claim = claim_domain_id(range(1, 101))
    yield claim.domain_id
    claim.release()


class NodeProcess:
    def __init__(self, module: str, ros_args: list[str], domain_id: int, log_dir: Path, name: str):
        env = ros_env(domain_id, {"RCUTILS_LOGGING_BUFFERED_STREAM": "0"})
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w+")
        # -X faulthandler: a node that hangs is sent SIGABRT by stop(), which dumps every thread's stack
        argv = [sys.executable, "-X", "faulthandler", "-m", module, "--ros-args", *ros_args]
        self.proc = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT, cwd=log_dir)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGINT, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.send_signal(signal.SIGABRT)  # faulthandler prints where each thread is stuck
                try:
                    self.proc.wait(10.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
                raise AssertionError(f"{self.name} did not exit within {timeout_s} s of {sig!r}:\n{self.output()}")
        return self.proc.returncode


@pytest.fixture
def launch(domain_id, tmp_path):
    procs: list[NodeProcess] = []

    def start(module: str, *ros_args: str, name: str | None = None) -> NodeProcess:
        p = NodeProcess(module, list(ros_args), domain_id, tmp_path, name or f"{module.split('.')[-1]}{len(procs)}")
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.alive():
            p.proc.kill()
            p.proc.wait()


class StateLog:
    """Rows of ``dcdea/state`` as dicts keyed by the STATE_FIELDS labels."""

    def __init__(self):
        from msg_defs.interface import STATE_FIELDS
        self.labels = [label for label, _ in STATE_FIELDS]
        self.rows: list[dict[str, float]] = []

    def add(self, msg) -> None:
        assert msg.layout.dim[0].label.split(",") == self.labels
        self.rows.append(dict(zip(self.labels, msg.data)))

    def last(self, key: str) -> float:
        return self.rows[-1][key] if self.rows else math.nan

    def t(self) -> float:
        return self.rows[-1]["t_s"] if self.rows else -math.inf


class Graph:
    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("dcdea_test_observer", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while True:
            result = predicate()
            if result:
                return result
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for_sim_time(self, log: StateLog, t_s: float, timeout_s: float = 60.0):
        return self.spin_until(lambda: log.t() >= t_s, timeout_s, f"simulated time {t_s} s")

    # -- device helpers -------------------------------------------------------------------
    def state_log(self, ns: str = "") -> StateLog:
        from std_msgs.msg import Float64MultiArray
        from msg_defs.interface import topic
        from msg_defs.qos import to_qos_profile
        from msg_defs.interface import QosSpec
        log = StateLog()
        # a deep reader cache: a test process descheduled for a while must not lose samples
        self.node.create_subscription(Float64MultiArray, absolute_name(ns, topic("state").name), log.add,
                                      to_qos_profile(QosSpec("reliable", 20000)))
        return log

    def command_publishers(self, ns: str = ""):
        from std_msgs.msg import Float64
        from msg_defs.interface import topic
        from msg_defs.qos import qos_for
        return [self.node.create_publisher(Float64, absolute_name(ns, topic(f"{ch}_voltage_cmd").name),
                                           qos_for(topic(f"{ch}_voltage_cmd"))) for ch in ("top", "bottom")]

    def diagnostics(self, ns: str = "", history: list | None = None) -> dict:
        """Latest status per name: {name: (level, message, {key: value})}; with ``history``, every
        array received is also appended to it as such a dict."""
        from diagnostic_msgs.msg import DiagnosticArray
        from msg_defs.interface import topic
        from msg_defs.qos import qos_for
        latest: dict = {}

        def cb(msg):
            array = {st.name: (st.level[0] if isinstance(st.level, bytes) else st.level, st.message,
                               {kv.key: kv.value for kv in st.values}) for st in msg.status}
            latest.update(array)
            if history is not None:
                history.append(array)
        self.node.create_subscription(DiagnosticArray, absolute_name(ns, topic("diagnostics").name), cb,
                                      qos_for(topic("diagnostics")))
        return latest

    def wait_for_device(self, log: StateLog, pubs=(), timeout_s: float = START_TIMEOUT_S) -> None:
        self.spin_until(lambda: log.rows and all(p.get_subscription_count() > 0 for p in pubs), timeout_s,
                        "the device to publish state and match the command publishers")

    def publish(self, pub, value: float) -> None:
        from std_msgs.msg import Float64
        pub.publish(Float64(data=float(value)))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def graph(domain_id):
    g = Graph(domain_id)
    yield g
    g.close()


def diag_value(diag: dict, suffix: str, key: str):
    for name, (_, _, values) in diag.items():
        if name.endswith(suffix) and key in values:
            return values[key]
    return None


def diag_status(diag: dict, suffix: str):
    for name, status in diag.items():
        if name.endswith(suffix):
            return status
    return None
