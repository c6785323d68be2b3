"""The batch engine's chunks on a local process pool: same runs, same bits, in run order.

:func:`run_pool` splits the experiments into chunks (:func:`dwmr_stsmc.core.batch.split_chunks`,
hundreds of runs per task so each task's numpy arrays are wide enough to pay for
themselves), runs :func:`dwmr_stsmc.core.batch.run_chunk` on each in a
``concurrent.futures.ProcessPoolExecutor`` and returns the metrics in the order of the
experiments. A chunk's result depends on its runs only (every operation of the engine is
element-wise over runs), so the split and the number of processes never change a bit;
``workers=1`` runs in this process. Any executor with ``map`` semantics (a Dask
``Client.get_executor()``, for one) can take the same chunks.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import TYPE_CHECKING, Sequence

from dwmr_stsmc.core.batch import run_chunk, split_chunks
from dwmr_stsmc.core.errors import ConfigError

if TYPE_CHECKING:
    from dwmr_stsmc.core.experiment import Experiment

MAX_CHUNK = 500   # runs per task: wide arrays, and still several tasks per worker at 10^4 runs


def default_workers() -> int:
    """The CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def chunk_size(runs: int, workers: int, *, max_chunk: int = MAX_CHUNK) -> int:
    """Runs per task: an equal share per worker, at most ``max_chunk``."""
    return max(1, min(max_chunk, math.ceil(runs / max(1, workers))))


def run_pool(experiments: Sequence[Experiment], *, workers: int | None = None,
             chunk: int | None = None, executor: Executor | None = None) -> list[dict]:
    """Metrics of every experiment, in order, computed in chunks on ``workers`` processes
    (default: the CPUs), or on ``executor`` if given (it is not shut down here)."""
    experiments = list(experiments)
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    chunks = split_chunks(experiments, chunk or chunk_size(len(experiments), workers))
    if executor is not None:
        parts = executor.map(run_chunk, chunks)
    elif workers == 1 or len(chunks) <= 1:
        parts = map(run_chunk, chunks)
    else:
        # The platform's start method (fork on Linux up to Python 3.13: the workers start
        # with numpy and the core imported).
        with ProcessPoolExecutor(max_workers=min(workers, len(chunks))) as pool:
            return [m for part in pool.map(run_chunk, chunks) for m in part]
    return [m for part in parts for m in part]
