"""Output paths of the offline tools: checked before the work starts, written whole or not at all.

``check_file`` / ``check_new_dir`` raise :class:`OutputError` (one line naming the option, the
path and the reason) for a path that cannot be written: a directory where a file is due, an
existing bag, a parent that is a file, a read-only or missing-permission directory (probed by
creating and removing a file, so it also holds for root and read-only mounts), or too little
free space for the estimated size. ``atomic_file`` writes into a hidden temporary file beside
the target and renames it into place on success; on any error the temporary file and the
directories it created are removed.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["OutputError", "check_file", "check_new_dir", "atomic_file", "missing_parents", "remove_new_tree", "gib"]


class OutputError(ValueError):
    """An output path cannot be written; the message names the option and the path."""


def gib(n_bytes: float) -> str:
    return f"{n_bytes / 2 ** 30:.1f} GiB" if n_bytes >= 2 ** 30 else f"{n_bytes / 2 ** 20:.1f} MiB"


def _existing_ancestor(path: Path) -> Path:
    parent = path.parent if str(path.parent) else Path(".")
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    return parent


def _probe_dir(option: str, path: Path, directory: Path) -> None:
    if not directory.is_dir():
        raise OutputError(f"{option} {path}: {directory} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".dcdea-probe-", dir=directory)
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write in {directory} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def _check_space(option: str, path: Path, directory: Path, size_bytes: float | None, hint: str) -> None:
    if size_bytes is None:
        return
    free = shutil.disk_usage(directory).free
    if size_bytes > free:
        raise OutputError(f"{option} {path}: about {gib(size_bytes)} to write, {gib(free)} free in {directory}"
                          + (f"; {hint}" if hint else ""))


def check_file(option: str, path: str | os.PathLike, size_bytes: float | None = None, hint: str = "") -> Path:
    """A file the tool will (over)write: not a directory, its directory writable, room for it."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a directory (give a file path)")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{option} {path}: the file is not writable")
    ancestor = _existing_ancestor(path)
    _probe_dir(option, path, ancestor)
    _check_space(option, path, ancestor, size_bytes, hint)
    return path


def check_new_dir(option: str, path: str | os.PathLike, size_bytes: float | None = None, hint: str = "") -> Path:
    """A directory the tool will create (a bag): it must not exist yet; its parent writable."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise OutputError(f"{option} {path}: exists already (give a new path; nothing is overwritten)")
    ancestor = _existing_ancestor(path)
    _probe_dir(option, path, ancestor)
    _check_space(option, path, ancestor, size_bytes, hint)
    return path


def missing_parents(path: Path) -> list[Path]:
    missing = []
    parent = path.parent
    while str(parent) and not parent.exists():
        missing.append(parent)
        if parent.parent == parent:
            break
        parent = parent.parent
    return missing


def _file_mode(path: Path) -> int:
    """The mode a plain open() would give: the existing file's, else 0o666 minus the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "w", newline: str | None = ""):
    """Open a temporary file beside ``path``; on success rename it to ``path``, on error remove it
    (and the parent directories this call created)."""
    path = Path(path)
    created = missing_parents(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, mode, newline=newline) as fh:
            yield fh
        os.chmod(tmp, _file_mode(path))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        for d in created:
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


def remove_new_tree(path: str | os.PathLike, created: list[Path] | None = None) -> None:
    """Remove a directory this run created (a half-written bag), and its created parents."""
    path = Path(path)
    shutil.rmtree(path, ignore_errors=True)
    for d in created or []:
        with contextlib.suppress(OSError):
            d.rmdir()
