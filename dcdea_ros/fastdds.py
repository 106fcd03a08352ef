"""The Fast DDS profile of our programs: a larger shared-memory segment and port queue, and a
10 ms NACK suppression on the data writers.

With Fast DDS's defaults (a 512 KiB segment per sending participant, 512 descriptors per
listening port), a recorder taking two devices at 1 kHz on every topic lost about 0.1 % of the
samples in some runs: a burst ran out of buffers or port slots, and the reliable repair came after
the writers' keep-last history had moved on. ``config/dds/fastdds_shm.xml`` keeps Fast DDS's
default transports (shared memory + UDPv4) with an 8 MiB segment and an 8192-slot port queue
(measured in docs/RECORDING.md). Its default DataWriter profile sets a 10 ms NACK suppression
(Fast DDS's default 0 wakes the writer's event thread once per sample and remote reliable reader,
a third of a publish's CPU; see the comment in the XML). Both ends need the transport part, so
every program of the package applies it before ``rclpy.init``: sim_node, controller_node and the
recorder (``shutdown.init_ros``) and the benchmark's synthetic devices.

``apply_profile`` sets ``FASTDDS_DEFAULT_PROFILES_FILE`` for this process only when Fast DDS would
otherwise run on its defaults; it never overrides a user's choice:

* the RMW is Fast DDS (``RMW_IMPLEMENTATION`` unset, ``rmw_fastrtps_cpp`` or
  ``rmw_fastrtps_dynamic_cpp``);
* no profile of the user's (``FASTDDS_DEFAULT_PROFILES_FILE``, ``FASTRTPS_DEFAULT_PROFILES_FILE``,
  a ``DEFAULT_FASTDDS_PROFILES.xml`` / ``DEFAULT_FASTRTPS_PROFILES.xml`` in the working directory);
* no ROS setting that Fast DDS's transports implement (``ROS_LOCALHOST_ONLY=1``,
  ``ROS_AUTOMATIC_DISCOVERY_RANGE`` other than ``SUBNET``, ``ROS_DISCOVERY_SERVER``,
  ``ROS_STATIC_PEERS``): rmw_fastrtps builds those transports itself;
* ``/dev/shm`` has at least ``MIN_FREE_SHM_BYTES`` free (a container's 64 MiB default fills at a
  handful of 8 MiB segments; Fast DDS would then fall back to UDP);
* ``DCDEA_FASTDDS_PROFILE`` is not ``off`` (the opt-out; a path uses that file instead).

The decision (what was applied, or why not) is kept for the programs' start-up log line.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import MutableMapping

__all__ = ["PROFILE_NAME", "MIN_FREE_SHM_BYTES", "profile_path", "decide", "apply_profile", "last_decision"]

PROFILE_NAME = "fastdds_shm.xml"
MIN_FREE_SHM_BYTES = 256 * 1024 * 1024
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
USER_PROFILE_VARS = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")
USER_PROFILE_FILES = ("DEFAULT_FASTDDS_PROFILES.xml", "DEFAULT_FASTRTPS_PROFILES.xml")

DESCRIPTION = "8 MiB shared-memory segment, 8192-slot port queue, 10 ms NACK suppression"

_decision: list[str] = []


def profile_path() -> Path:
    """The packaged profile (``config/dds`` of the source tree or of the install)."""
    from sim_core.scene import config_dir

    return config_dir() / "dds" / PROFILE_NAME


def _free_shm_bytes() -> int | None:
    try:
        return shutil.disk_usage("/dev/shm").free
    except OSError:
        return None


def decide(environ: MutableMapping[str, str], cwd: Path | None = None,
           free_shm: int | None = None) -> tuple[Path | None, str]:
    """(the profile to use, or None; the reason), for the environment ``environ``."""
    choice = environ.get("DCDEA_FASTDDS_PROFILE", "").strip()
    if choice.lower() == "off":
        return None, "Fast DDS defaults (DCDEA_FASTDDS_PROFILE=off)"
    rmw = environ.get("RMW_IMPLEMENTATION", "").strip()
    if rmw not in FASTDDS_RMWS:
        return None, f"not applied: RMW_IMPLEMENTATION={rmw} is not Fast DDS"
    ours = Path(choice) if choice else profile_path()
    for var in USER_PROFILE_VARS:
        if environ.get(var):
            if var == USER_PROFILE_VARS[0] and Path(environ[var]) == ours:  # set by us (this or a parent process)
                return ours, f"Fast DDS profile {ours} ({DESCRIPTION})"
            return None, f"your Fast DDS profile ({var}={environ[var]})"
    here = cwd if cwd is not None else Path.cwd()
    for name in USER_PROFILE_FILES:
        if (here / name).is_file():
            return None, f"your Fast DDS profile (./{name})"
    if environ.get("ROS_LOCALHOST_ONLY", "0").strip() == "1":
        return None, "Fast DDS defaults (ROS_LOCALHOST_ONLY=1: rmw_fastrtps builds the transports)"
    discovery_range = environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip().upper()
    if discovery_range not in ("", "SUBNET"):
        return None, f"Fast DDS defaults (ROS_AUTOMATIC_DISCOVERY_RANGE={discovery_range})"
    for var in ("ROS_DISCOVERY_SERVER", "ROS_STATIC_PEERS"):
        if environ.get(var, "").strip():
            return None, f"Fast DDS defaults ({var} is set: rmw_fastrtps builds the transports)"
    path = ours
    if not path.is_file():
        return None, f"Fast DDS defaults (no profile at {path})"
    free = _free_shm_bytes() if free_shm is None else free_shm
    if free is not None and free < MIN_FREE_SHM_BYTES:
        return None, (f"Fast DDS defaults (/dev/shm has {free / 2**20:.0f} MiB free, "
                      f"under {MIN_FREE_SHM_BYTES // 2**20})")
    return path, f"Fast DDS profile {path} ({DESCRIPTION})"


def apply_profile(environ: MutableMapping[str, str] | None = None) -> Path | None:
    """Point Fast DDS at our profile (see the module doc) before ``rclpy.init``; the profile used or
    None. Idempotent."""
    environ = os.environ if environ is None else environ
    path, why = decide(environ)
    if path is not None:
        environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(path)
    _decision[:] = [why]
    return path


def last_decision() -> str:
    """What ``apply_profile`` decided in this process ('' before it ran)."""
    return _decision[0] if _decision else ""
