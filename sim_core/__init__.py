"""sim_core: the double-cone DEA model of the paper, its solvers and studies. numpy/scipy/numba only.

Numba's on-disk cache does not notice when a function *called* by a cached kernel changes in
another module, so a stale kernel could silently run old physics. The cache directory is
therefore keyed by a hash of this package's sources (unless NUMBA_CACHE_DIR is set).
"""
import hashlib as _hashlib
import os as _os
import tempfile as _tempfile
from pathlib import Path as _Path

__all__ = ["params", "model", "scene", "integrators", "kernels", "simulator", "waveforms", "health", "runs",
           "energetics"]


def _numba_cache_dir() -> str:
    digest = _hashlib.sha1()
    for path in sorted(_Path(__file__).resolve().parent.glob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:  # only the compiled modules decide what a cached kernel is
            digest.update(path.name.encode())
            digest.update(text)
    key = digest.hexdigest()[:16]
    bases = [_os.environ.get("DCDEA_NUMBA_CACHE", ""), _os.path.join(_os.path.expanduser("~"), ".cache",
             "dcdea_ros", "numba"), _os.path.join(_tempfile.gettempdir(), "dcdea_ros_numba")]
    for base in bases:
        if not base:
            continue
        path = _os.path.join(base, key)
        try:
            _os.makedirs(path, exist_ok=True)
            probe = _os.path.join(path, ".probe")
            with open(probe, "w"):
                pass
            _os.remove(probe)
            return path
        except OSError:
            continue
    return ""


if "NUMBA_CACHE_DIR" not in _os.environ:
    import numba as _numba

    _dir = _numba_cache_dir()
    if _dir:
        _numba.config.CACHE_DIR = _dir
