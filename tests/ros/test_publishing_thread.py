"""Where sim_node publishes from: free-running, a sending thread of its own (dcdea_ros.publish_thread),
so that the clock-locked stepping thread never waits for delivery; in lockstep, the stepping thread.
Structural checks over DDS (the timing is bench_dead_reader's, not a test's)."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from ros_harness import diag_status

pytestmark = pytest.mark.ros


def _threads(pid: int) -> set[str]:
    names = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            names.add((task / "comm").read_text().strip())
        except OSError:
            pass
    return names


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_free_running_outputs_go_out_from_their_own_thread(launch, graph, monkeypatch):
    monkeypatch.setenv("DCDEA_PUBLISH_THREAD", "1")  # the launched process inherits it
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "diagnostics_rate_hz:=5.0",
                 "-p", "command_timeout_s:=0.0")
    log = graph.state_log()
    diag = graph.diagnostics()
    graph.wait_for_device(log)
    graph.spin_until(lambda: diag_status(diag, ": simulator"), 60, "diagnostics")
    names = _threads(sim.proc.pid)
    assert {"dcdea_step", "dcdea_publish"} <= names and "dcdea_diag" not in names, names
    # the sending thread's counters are reported, and it publishes what the stepping thread hands it: the
    # node's count runs from its start, the observer's rows from its match, so both are waited for
    graph.spin_until(lambda: int(diag_status(diag, ": simulator")[2].get("publish_instants_sent", 0)) > 10
                     and len(log.rows) > 10, 30, "publish instants sent and received")
    assert "publish_instants_dropped" in diag_status(diag, ": simulator")[2]
    assert sim.stop(signal.SIGINT) == 0, sim.output()


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_by_default_free_running_has_a_sending_thread_lockstep_and_the_opt_out_do_not(launch, graph, monkeypatch):
    monkeypatch.delenv("DCDEA_PUBLISH_THREAD", raising=False)
    monkeypatch.delenv("DCDEA_PUBLISH_GIL_FREE", raising=False)
    free = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "diagnostics_rate_hz:=5.0", name="free")
    log = graph.state_log()
    diag = graph.diagnostics()
    graph.wait_for_device(log)
    assert "dcdea_publish" in _threads(free.proc.pid)
    graph.spin_until(lambda: diag_status(diag, ": simulator"), 60, "diagnostics")
    assert diag_status(diag, ": simulator")[2].get("publish_gil_free_episodes") == "0"
    assert free.stop(signal.SIGINT) == 0, free.output()
    monkeypatch.setenv("DCDEA_PUBLISH_THREAD", "0")
    off = launch("dcdea_ros.sim_node", "-p", "scene:=bare", name="off")
    log1 = graph.state_log()
    graph.wait_for_device(log1)
    assert "dcdea_publish" not in _threads(off.proc.pid)
    assert off.stop(signal.SIGINT) == 0, off.output()
    monkeypatch.setenv("DCDEA_PUBLISH_THREAD", "1")
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "lockstep:=true",
                 "-p", "lockstep_wait_for_controller:=false", "-p", "lockstep_timeout_s:=0.01")
    log2 = graph.state_log()
    graph.wait_for_device(log2)
    names = _threads(sim.proc.pid)
    assert "dcdea_step" in names and "dcdea_publish" not in names, names
    assert sim.stop(signal.SIGINT) == 0, sim.output()
