"""Where things are: the repository, its test path, and the ``dwmr`` command to run.

``dwmr`` runs as the installed console script next to this interpreter (what a user runs;
``scripts/bootstrap`` installs it), with :func:`run_dwmr`.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The untimed test path of the FollowPath, timeparam and experiment tests.
TEST_PATH = ROOT / "config" / "trajectories" / "corners_cusp.csv"
DWMR = str(Path(sys.executable).with_name("dwmr"))


def run_dwmr(*args, timeout: float = 300.0, **kwargs) -> subprocess.CompletedProcess:
    """``dwmr ARGS`` (each made a string), its output captured as text."""
    return subprocess.run([DWMR, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kwargs)


def timed_dwmr(*args, **kwargs) -> tuple[subprocess.CompletedProcess, float]:
    """:func:`run_dwmr`, and how long it took (s)."""
    t0 = time.monotonic()
    proc = run_dwmr(*args, **kwargs)
    return proc, time.monotonic() - t0
