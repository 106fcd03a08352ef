"""`dcdea` (dcdea_ros.cli): the offline tool works with ROS absent, and its bag/plot delegation."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

NO_ROS = r'''
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"rclpy", "std_msgs", "sensor_msgs", "rosgraph_msgs", "diagnostic_msgs",
                                  "builtin_interfaces", "rosidl_runtime_py", "rclpy_message_converter"}:
            raise ImportError("blocked: no ROS here: " + name)
        return None
sys.meta_path.insert(0, Block())
from dcdea_ros.cli import main
out = sys.argv[1]
assert main(["simulate", "--scene", "bare", "--duration-s", "0.05", "--csv", out + "/bare.csv"]) == 0
assert main(["simulate", "--scene", "leg_squat", "--duration-s", "0.05", "--bag", out + "/leg_bag"]) == 0
assert main(["study", "fig6", "--quick", "--no-progress", "--out", out]) == 0
assert "rclpy" not in sys.modules
print("OK")
'''


def test_cli_runs_without_ros(tmp_path):
    res = subprocess.run([sys.executable, "-c", NO_ROS, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=600, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin",
                                           "HOME": str(Path.home())})
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().endswith("OK")
    assert (tmp_path / "bare.csv").exists() and (tmp_path / "fig6.png").exists()
    assert (tmp_path / "leg_bag" / "metadata.yaml").exists()


def test_simulate_bag_then_plot(tmp_path):
    pytest.importorskip("rosbags")
    from dcdea_ros import bag_io
    from dcdea_ros.cli import main

    bag = tmp_path / "squat"
    assert main(["simulate", "--scene", "leg_squat", "--duration-s", "0.4", "--dt-s", "1e-3", "--bag", str(bag)]) == 0
    series = bag_io.read_series(bag)
    joint = [name for name in series if name.endswith("joint_states")]
    assert joint, sorted(series)
    # published at the live device's 250 Hz: one message per 4 ms of simulated time, both ends included
    assert len(series[joint[0]]) == 101
    png = tmp_path / "squat.png"
    assert main(["plot", str(bag), "--png", str(png)]) == 0
    assert png.exists() and png.stat().st_size > 0
    assert main(["plot", str(tmp_path / "missing_bag"), "--png", str(png)]) != 0


# ------------------------------------------------------------------ simulate: outputs, size, streaming

def _simulate(tmp_path, *extra):
    from dcdea_ros.cli import main

    return main(["simulate", "--scene", "bare", "--duration-s", "0.2", "--dt-s", "1e-3", "--no-progress", *extra])


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dcdea: error: "), err
    for n in needles:
        assert n in err[0], (n, err[0])


def test_simulate_refuses_an_existing_bag_before_running(tmp_path, capsys):
    bag = tmp_path / "old_bag"
    bag.mkdir()
    (bag / "keep.txt").write_text("x")
    csv_path = tmp_path / "run.csv"
    assert _simulate(tmp_path, "--csv", str(csv_path), "--bag", str(bag)) == 2
    _one_error_line(capsys, "--bag", str(bag), "exists")
    assert not csv_path.exists() and sorted(p.name for p in bag.iterdir()) == ["keep.txt"]


@pytest.mark.parametrize("case", ["directory", "parent_is_file", "read_only_dir", "read_only_fs"])
def test_simulate_refuses_an_unwritable_csv(tmp_path, capsys, case):
    import os

    if case == "directory":
        target = tmp_path
    elif case == "parent_is_file":
        (tmp_path / "afile").write_text("x")
        target = tmp_path / "afile" / "run.csv"
    elif case == "read_only_dir":
        if os.geteuid() == 0:
            pytest.skip("root writes into a mode 0500 directory")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = ro / "run.csv"
    else:
        if not os.path.isdir("/proc/self"):
            pytest.skip("no /proc")
        target = "/proc/dcdea_run.csv"
    before = sorted(tmp_path.rglob("*"))
    assert _simulate(tmp_path, "--csv", str(target)) == 2
    _one_error_line(capsys, "--csv", str(target))
    assert sorted(tmp_path.rglob("*")) == before


def test_simulate_refuses_a_csv_larger_than_the_free_space(tmp_path, capsys, monkeypatch):
    """250 s at 0.5 us is 5e8 samples: the CSV's estimated size is named, with a --record-every that fits."""
    import shutil

    from sim_core import output_paths

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(output_paths.shutil, "disk_usage", lambda p: usage._replace(free=50 * 2 ** 30))
    from dcdea_ros.cli import main

    csv_path = tmp_path / "big.csv"
    assert main(["simulate", "--scene", "bare", "--duration-s", "250", "--dt-s", "5e-7", "--csv", str(csv_path)]) == 2
    _one_error_line(capsys, "--csv", "GiB to write", "50.0 GiB free", "--record-every")
    assert not csv_path.exists()


def test_simulate_streams_in_pieces_with_the_same_csv(tmp_path, monkeypatch):
    """A long run is simulated in pieces (bounded memory): the CSV is the one-call run's, byte for byte."""
    from dcdea_ros import cli

    one = tmp_path / "one.csv"
    assert _simulate(tmp_path, "--csv", str(one), "--record-every", "3") == 0
    monkeypatch.setattr(cli, "CHUNK_STEPS", 30)
    monkeypatch.setattr(cli, "CHUNK_ROWS", 7)  # 21 steps a piece: pieces do not align with the record stride
    calls = []
    real = cli._run_chunks

    def counted(*a):
        for piece in real(*a):
            calls.append(piece[1])
            yield piece

    monkeypatch.setattr(cli, "_run_chunks", counted)
    streamed = tmp_path / "streamed.csv"
    assert _simulate(tmp_path, "--csv", str(streamed), "--record-every", "3") == 0
    assert len(calls) == 10 and sum(calls) == 200
    assert streamed.read_bytes() == one.read_bytes()


def test_simulate_failure_midway_leaves_nothing(tmp_path, capsys, monkeypatch):
    pytest.importorskip("rosbags")
    from dcdea_ros import cli
    from sim_core import runs

    monkeypatch.setattr(cli, "CHUNK_STEPS", 50)
    monkeypatch.setattr(cli, "CHUNK_ROWS", 50)
    real = runs.simulate
    seen = []

    def failing(*a, **k):
        seen.append(k.get("t0_s"))
        if len(seen) == 3:
            raise OSError(28, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(runs, "simulate", failing)
    out = tmp_path / "sub" / "dir"
    assert _simulate(tmp_path, "--csv", str(out / "run.csv"), "--bag", str(out / "bag")) == 2
    _one_error_line(capsys, "No space left", str(out / "run.csv"))
    assert list(tmp_path.iterdir()) == []  # no CSV, no temporary file, no bag, no directories created
