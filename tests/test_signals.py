"""Ctrl-C under ``ros2 run``: any number of SIGINT/SIGTERM at any moment gives exit 0, no traceback.

Real processes, started the way ``ros2 run dcdea_ros <exe>`` starts them (the lib/dcdea_ros shim,
which execs the dcdea_* console script). The terminal sends SIGINT to the whole group and
``ros2 run`` / launch forward it again, users press Ctrl-C twice, launch escalates to SIGTERM: so
each trial sends bursts of 1-4 random SIGINT/SIGTERM, 0-20 ms apart, at a random moment of one
phase (start-up: imports, rclpy.init, building the node; running; during the shutdown the first
burst started), and checks exit status 0 and no "Traceback" in the output. The seed of each
trial is in its failure message.

Start-up is counted from the moment the program's signal rule is installed (SigCgt of
/proc/<pid>/status shows SIGTERM caught): before that the interpreter itself is starting (a few
ms) and has the operating system's default behaviour (see dcdea_ros.shutdown).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from dcdea_ros.testing import RosProcess, claim_domain_id, wait_until  # noqa: E402

pytestmark = pytest.mark.ros

LIB = Path(sys.prefix) / "lib" / "dcdea_ros"
#: program -> (extra ROS arguments, a line it prints once running)
PROGRAMS = {
    "sim_node": ((), "scene 'leg_energy_recovery'"),
    "controller_node": ((), "time base"),
    "recorder": (("-p", "output:={bag}"), "recording to"),
}
SIGNALS = (signal.SIGINT, signal.SIGINT, signal.SIGTERM)


def _rule_installed(pid: int) -> bool:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except FileNotFoundError:
        return True  # already gone: the exit status tells
    return False


def _burst(proc: RosProcess, rng: random.Random) -> None:
    for _ in range(rng.randint(1, 4)):
        proc.send_signal(rng.choice(SIGNALS))
        time.sleep(rng.uniform(0.0, 0.02))


@pytest.fixture(scope="module")
def domain():
    claim = claim_domain_id()
    yield claim.domain_id
    claim.release()


def _trial(prog: str, phase: str, seed: int, domain: int, tmp_path: Path) -> tuple[int, float, str]:
    rng = random.Random(seed)
    extra, ready = PROGRAMS[prog]
    args = [a.format(bag=tmp_path / f"bag_{seed}") for a in extra]
    exe = LIB / prog
    assert exe.is_file(), f"{exe} missing: is the package installed in this venv (scripts/test.sh)?"
    proc = RosProcess([str(exe), "--ros-args", *args], domain, cwd=tmp_path)
    try:
        wait_until(lambda: _rule_installed(proc.proc.pid), 60, f"{prog}'s signal rule")
        if phase == "running":
            proc.wait_for_line(ready, 120)
            time.sleep(rng.uniform(0.0, 0.5))
        else:
            time.sleep(rng.uniform(0.0, 1.5))
        t0 = time.monotonic()
        _burst(proc, rng)
        if phase == "shutdown":
            time.sleep(rng.uniform(0.0, 0.3))
            _burst(proc, rng)
        rc = proc.wait(60)
        return rc, time.monotonic() - t0, proc.output
    except BaseException:
        proc.proc.kill()
        raise


@pytest.mark.parametrize("prog", sorted(PROGRAMS))
@pytest.mark.parametrize("phase", ["startup", "running", "shutdown"])
def test_any_number_of_stop_signals_at_any_moment_exit_0_without_traceback(prog, phase, domain, tmp_path):
    for trial in range(2):
        seed = random.SystemRandom().randrange(1 << 30)
        rc, latency, output = _trial(prog, phase, seed, domain, tmp_path)
        where = f"{prog} {phase} seed {seed}: exit {rc} after {latency:.2f} s\n{output[-3000:]}"
        print(where.splitlines()[0])
        assert rc == 0, where
        assert "Traceback" not in output and "KeyboardInterrupt" not in output, where


def _row_matches(row: str, p) -> bool:
    kind = {"float": "double", "int": "integer", "bool": "bool", "str": "string", "str[]": "string[]"}[p.kind]
    default = "[]" if isinstance(p.default, tuple) else repr(p.default)
    return (f" {kind} " in row and f" {default} " in row
            and (not p.unit or p.unit == "1" or f" {p.unit} " in row)
            and (p.min is None or f"[{p.min:g}, {p.max:g}]" in row)
            and (not p.choices or all(str(c) in row for c in p.choices)))


def test_help_prints_parameters_and_starts_nothing(tmp_path):
    """--help / -h: usage and every parameter (name, type, unit, default, range) from the schema,
    exit 0, no rclpy.init (checked with an rclpy that refuses to initialise) and no file written."""
    from dcdea_ros.controller_node import CONTROLLER_PARAMS
    from dcdea_ros.ros_params import RECORDER_PARAMS
    from dcdea_ros.sim_node import SIM_PARAMS

    guard = tmp_path / "guard"
    guard.mkdir()
    # sitecustomize makes rclpy.init fail loudly: a --help that starts ROS cannot pass
    (guard / "sitecustomize.py").write_text(
        "import rclpy\n"
        "def _refuse(*a, **k):\n"
        "    raise SystemExit('rclpy.init called by --help')\n"
        "rclpy.init = _refuse\n")
    env_path = str(guard)
    schemas = {"sim_node": SIM_PARAMS, "controller_node": CONTROLLER_PARAMS, "recorder": RECORDER_PARAMS,
               "bringup": SIM_PARAMS + CONTROLLER_PARAMS}
    work = tmp_path / "cwd"
    work.mkdir()
    commands = [(prog, [str(LIB / prog)]) for prog in schemas]  # as ros2 run starts them
    commands += [(prog, [sys.executable, "-m", f"dcdea_ros.{prog}"]) for prog in schemas]
    for prog, command in commands:
        params = schemas[prog]
        for flag in ("--help", "-h"):
            r = subprocess.run([*command, flag], cwd=work, capture_output=True, text=True, timeout=120,
                               env={**os.environ, "PYTHONPATH": env_path})
            assert r.returncode == 0, (prog, flag, r.stdout, r.stderr)
            assert "usage:" in r.stdout, (prog, r.stdout)
            rows: dict[str, list[str]] = {}
            for line in r.stdout.splitlines():
                if line.startswith("  "):
                    rows.setdefault(line.split()[0], []).append(line)
            for p in params:
                assert any(_row_matches(row, p) for row in rows.get(p.name, [])), (prog, p, rows.get(p.name))
            assert list(work.iterdir()) == [], (prog, flag, list(work.iterdir()))
