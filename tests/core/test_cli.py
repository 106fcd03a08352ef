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
