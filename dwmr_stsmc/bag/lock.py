"""Whether a bag is being recorded: the recording lock, and writers found in ``/proc``.

A bag being recorded is locked: the writer holds an exclusive ``flock`` on
``<bag>/.dwmr-recording.lock`` (the file holds its pid) from the directory's creation to
``close()``, when it removes it; the kernel releases the lock of a killed writer, so a
leftover lock file that nobody holds means a killed recorder. :func:`bag_in_use` says
whether a bag is being recorded: its lock is held, or (for any recorder: ``ros2 bag
record``, rosbags' writer) some process has one of its files open for writing
(``/proc/<pid>/fd`` and ``fdinfo`` on Linux; what cannot be read is skipped).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from dwmr_stsmc.bag.errors import BagError
from dwmr_stsmc.bag.metadata import bag_files

RECORDING_LOCK = ".dwmr-recording.lock"


def recording_lock(bag_dir: str | Path) -> int:
    """Create ``bag_dir``'s lock file, lock it (exclusive) and write this process's pid in
    it; the open descriptor, held for as long as the bag is written
    (:func:`release_recording_lock`). :class:`BagError` if another process holds it."""
    path = Path(bag_dir) / RECORDING_LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise BagError(f"cannot create the lock file {path}: {err.strerror}") from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        raise BagError(f"{bag_dir} is being recorded ({_holder(path)} holds its lock)") from err
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def release_recording_lock(bag_dir: str | Path, fd: int) -> None:
    """Remove the lock file, then release the lock (whoever opens it later finds it gone
    or, if they opened it before, finds it free)."""
    try:
        os.unlink(Path(bag_dir) / RECORDING_LOCK)
    except OSError:
        pass
    os.close(fd)


def _holder(lock_path: Path) -> str:
    try:
        text = lock_path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "a process"


def lock_holder(bag_dir: str | Path, *, exclusive: bool = False):
    """Who holds ``bag_dir``'s recording lock (``"pid N"``), or ``None`` if nobody does.

    With ``exclusive`` the lock is taken and kept: the return value is then ``None`` and
    the open descriptor (close it to release), ``(holder, None)`` if it is held, or
    ``(None, None)`` if the bag has no lock file. Without it the lock is only tried
    (shared, so that readers never exclude each other) and released at once.
    """
    path = Path(bag_dir) / RECORDING_LOCK
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return (None, None) if exclusive else None
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        holder = _holder(path)
        return (holder, None) if exclusive else holder
    if exclusive:
        return None, fd
    os.close(fd)
    return None


def _writes(pid: str, fd: str) -> bool:
    """Whether descriptor ``fd`` of process ``pid`` is open for writing (``fdinfo`` flags)."""
    with open(f"/proc/{pid}/fdinfo/{fd}", encoding="ascii") as f:
        for line in f:
            if line.startswith("flags:"):
                return int(line.split()[1], 8) & os.O_ACCMODE in (os.O_WRONLY, os.O_RDWR)
    return False


def open_for_writing(files) -> list[tuple[int, Path]]:
    """``(pid, file)`` for each process that has one of ``files`` open for writing, from
    ``/proc/*/fd`` (Linux; elsewhere, or for processes whose descriptors this user cannot
    read, nothing is found)."""
    targets = {os.path.realpath(f): Path(f) for f in files}
    found: list[tuple[int, Path]] = []
    try:
        pids = [d for d in os.listdir("/proc") if d.isdigit()]
    except OSError:
        return found
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target in targets and _writes(pid, fd):
                    found.append((int(pid), targets[target]))
            except (OSError, ValueError, IndexError):
                continue
    return found


def bag_in_use(path: str | Path, files=None) -> str | None:
    """Why the bag (directory or file) ``path`` is being recorded -- ``"pid N holds its
    lock"`` or ``"pid N has x.mcap open for writing"`` -- or ``None``. ``files``: its
    storage files (default: those in it)."""
    path = Path(path)
    bag_dir = path if path.is_dir() else path.parent
    holder = lock_holder(bag_dir)
    if holder:
        return f"{holder} holds its lock"
    if files is None:
        files = bag_files(path) if path.is_dir() else [path]
    writers = open_for_writing(files)
    if writers:
        pid, file = writers[0]
        return f"pid {pid} has {file.name} open for writing"
    return None

