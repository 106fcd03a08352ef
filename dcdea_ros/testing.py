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
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "claim_domain_id",
    "DomainClaim",
    "ros_env",
    "RosProcess",
    "ros_context",
    "wait_until",
]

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
                 cwd: str | os.PathLike | None = None, preexec_fn: Callable[[], None] | None = None) -> None:
        self.argv = list(argv)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            self.argv, env=ros_env(domain_id, env), cwd=cwd, stdout=subprocess.PIPE,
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
