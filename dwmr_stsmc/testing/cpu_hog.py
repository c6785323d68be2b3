"""A CPU hog: busy loops at the default priority, one per worker, that end by themselves.

What the tests, ``dwmr bench ros --hog`` and ``scripts/test --under-load`` load the machine
with, so that a figure taken "with both cores busy" means the same everywhere. The hog is
one process group (the first worker forks the others), bounded twice: each loop stops
after ``seconds``, and whoever started it kills the group when done (:func:`stop_hog`).

``python -m dwmr_stsmc.testing.cpu_hog WORKERS SECONDS`` runs it in the foreground.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time


def busy(workers: int, seconds: float) -> None:
    """``workers`` busy loops (this process and ``workers - 1`` forks) for ``seconds``."""
    end = time.monotonic() + seconds
    kids = []
    for _ in range(workers - 1):
        pid = os.fork()
        if pid == 0:
            kids = None
            break
        kids.append(pid)
    while time.monotonic() < end:
        pass
    if kids is None:
        os._exit(0)      # a fork: no interpreter teardown, no second run of the caller's code
    for pid in kids:
        os.waitpid(pid, 0)


def start_hog(workers: int, seconds: float) -> subprocess.Popen:
    """The hog as a child process in a session (and process group) of its own."""
    return subprocess.Popen([sys.executable, "-m", __name__, str(workers), str(seconds)],
                            start_new_session=True)


def stop_hog(hog: subprocess.Popen) -> None:
    """Kill the hog's process group (the group of this child only) and reap it."""
    if hog.poll() is None:
        try:
            os.killpg(hog.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    hog.wait()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m dwmr_stsmc.testing.cpu_hog WORKERS SECONDS", file=sys.stderr)
        return 2
    try:
        workers, seconds = int(args[0]), float(args[1])
    except ValueError:
        workers, seconds = 0, 0.0
    if not (workers >= 1 and 0.0 < seconds < float("inf")):
        print(f"cpu_hog: error: need WORKERS >= 1 and finite SECONDS > 0, got {args}",
              file=sys.stderr)
        return 2
    try:
        os.setsid()      # a group of its own, so that its starter can kill every worker at once
    except PermissionError:
        pass             # already a group's leader (start_hog)
    busy(workers, seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
