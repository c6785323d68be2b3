"""What a study will hold, estimated from its configuration before anything of that size
exists: its rows in memory (one number per metric of each run, a few per robot: the
:class:`~dwmr_stsmc.analysis.study.results.RunTable`) and on disk (the chunk files, ``runs.csv``
and ``runs.parquet``). A study that would not fit is refused in one line with the estimate.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis.study.results import metric_dtype, metric_kinds
from dwmr_stsmc.analysis.study.spec import StudySpec
from dwmr_stsmc.core.errors import ConfigError

# Bytes a value takes at most as text: a float's repr ("-1.2345678901234567e-308"), an
# integer's (a 64-bit one), a bool's ("False"); with its separator.
TEXT_BYTES = {float: 25, int: 21, bool: 6}
# A robot's varied value or seed held per robot (float64, int64 or a pointer), and the
# copies the summary and the plots make of one metric column at a time.
ROBOT_VALUE_BYTES = 8
COLUMN_COPIES = 2


def _size(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


def memory_estimate(spec: StudySpec) -> tuple[int, int]:
    """``(bytes, bytes per run)`` the study holds in memory."""
    kinds = metric_kinds()
    per_run = sum(np.dtype(metric_dtype(k)).itemsize for k in kinds.values())
    per_run += COLUMN_COPIES * 8
    per_robot = ROBOT_VALUE_BYTES * (len(spec.vary) + 2)
    return spec.total * per_run + spec.robots * per_robot, per_run


def disk_estimate(spec: StudySpec) -> tuple[int, int]:
    """``(bytes, bytes per run)`` the study writes: a chunk file's entry (each metric's
    name and value as JSON), a row of ``runs.csv`` and, with pyarrow, of ``runs.parquet``."""
    kinds = metric_kinds()
    json_row = sum(len(name) + 4 + TEXT_BYTES.get(k, 25) for name, k in kinds.items())
    labels = max(len(c.label) for c in spec.controllers) + max(map(len, spec.trajectories))
    csv_row = (len(str(spec.robots)) + labels + 2 + TEXT_BYTES[int]
               + sum(TEXT_BYTES.get(kind, 25) for kind in kinds.values())
               + TEXT_BYTES[float] * len(spec.vary))
    parquet_row = 8 * (len(kinds) + len(spec.vary) + 4)
    per_run = json_row + csv_row
    if importlib.util.find_spec("pyarrow") is not None:
        per_run += parquet_row
    return spec.total * per_run, per_run


def available_memory() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes (``None`` where there is none)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def free_disk(out: Path) -> int:
    """Free bytes where ``out`` is or would be created (its first existing parent)."""
    path = Path(os.path.abspath(out))
    while not path.exists() and path != path.parent:
        path = path.parent
    return shutil.disk_usage(path).free


def check_size(spec: StudySpec, out: Path) -> None:
    """:class:`ConfigError` with the estimate when the study's rows would not fit in the
    memory available now or on the disk of ``out``."""
    need, per_run = memory_estimate(spec)
    have = available_memory()
    if have is not None and need > have:
        raise ConfigError(f"{spec.total:,} runs would hold about {_size(need)} in memory "
                          f"({per_run} bytes a run), more than the {_size(have)} available: "
                          "fewer --runs, smaller grids, fewer controllers or trajectories")
    need, per_run = disk_estimate(spec)
    have = free_disk(out)
    if need > have:
        raise ConfigError(f"{spec.total:,} runs would write about {_size(need)} to {out} "
                          f"({per_run} bytes a run: chunk files, runs.csv, runs.parquet), "
                          f"more than the {_size(have)} free there: fewer --runs, smaller "
                          "grids, fewer controllers or trajectories, or another --out")


__all__ = ["check_size", "disk_estimate", "memory_estimate"]
