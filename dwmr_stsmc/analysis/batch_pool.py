"""The batch engine's chunks on a local process pool: same runs, same bits, in run order.

:func:`run_pool` splits the experiments into chunks (:func:`dwmr_stsmc.core.batch.split_chunks`,
hundreds of runs per task so each task's numpy arrays are wide enough to pay for
themselves), runs :func:`dwmr_stsmc.core.batch.run_chunk` on each in a
``concurrent.futures.ProcessPoolExecutor`` and returns the metrics in the order of the
experiments. A chunk's result depends on its runs only (every operation of the engine is
element-wise over runs), so the split and the number of processes never change a bit;
``workers=1`` runs in this process. Any executor with ``map`` semantics (a Dask
``Client.get_executor()``, for one) can take the same chunks.

Backends (:func:`open_backend`) run chunks of a study or a tuning round as they complete,
so that each result can be stored the moment it arrives: :class:`LocalBackend` (this
process, or a process pool whose workers ignore SIGINT, so an interrupt reaches only the
caller) and :class:`DaskBackend` (an existing Dask cluster, ``distributed.Client``,
tasks keyed by the chunk's content hash). Every task returns the :func:`code_tag` of the
core it ran beside its metrics, so a worker running other code is an error, not a silent
difference: same chunks, same bits, whichever machine runs them.
"""

from __future__ import annotations

import hashlib
import math
import os
import signal
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

from dwmr_stsmc.core.batch import run_chunk, split_chunks
from dwmr_stsmc.core.errors import ConfigError, DwmrError

if TYPE_CHECKING:
    from dwmr_stsmc.core.run_config import RunConfig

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


def run_pool(experiments: Sequence[RunConfig], *, workers: int | None = None,
             chunk: int | None = None, executor: Executor | None = None,
             scheduler: str | None = None) -> list[dict]:
    """Metrics of every experiment, in order, computed in chunks on ``workers`` processes
    (default: the CPUs), on ``executor`` if given (it is not shut down here), or on the
    Dask cluster at ``scheduler`` (``tcp://HOST:PORT``; chunks of ``chunk`` runs, default
    an equal share per worker)."""
    experiments = list(experiments)
    if scheduler is not None:
        with DaskBackend(scheduler) as dask:
            chunks = split_chunks(experiments,
                                  chunk or chunk_size(len(experiments), dask.workers))
            parts: list = [None] * len(chunks)

            def keep(index, result):
                parts[index] = result

            dask.run(engine_task, chunks, keep, engine="batch")
        return [m for part in parts for m in part]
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


# --- engines and backends: chunks as they complete ---------------------------------------

class BackendError(DwmrError, RuntimeError):
    """A backend cannot run the chunks (no cluster at the address, a worker running other
    code, distributed not installed)."""


class BenchMismatch(BackendError):
    """Two backends gave different bits for the same runs."""


@lru_cache(maxsize=1)
def code_files() -> list[Path]:
    """The sources a run's figures depend on: every module of the core, its subpackages
    included, and the modules that turn a study's rows into runs and run them."""
    package = Path(__file__).resolve().parent.parent
    return [*sorted((package / "core").rglob("*.py")), package / "analysis" / "batch_pool.py",
            package / "analysis" / "study" / "spec.py"]


def code_tag() -> str:
    """A hash of :func:`code_files`. Chunk results are stored and compared under it, so a
    changed core never reuses a stale result and a worker running other code is refused."""
    digest = hashlib.sha256()
    package = Path(__file__).resolve().parent.parent
    for path in code_files():
        digest.update(path.relative_to(package).as_posix().encode() + b"\0"
                      + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def run_chunk_scalar(chunk: Sequence[RunConfig]) -> tuple[dict, ...]:
    """The same task as :func:`run_chunk`, one run at a time through the scalar closed loop
    (``RunConfig.run()``): slow, for cross-checking the batch engine."""
    return tuple(exp.run().metrics for exp in chunk)


ENGINES: dict[str, Callable] = {"batch": run_chunk, "scalar": run_chunk_scalar}


def engine_task(chunk: Sequence[RunConfig], engine: str = "batch") -> dict:
    """One task of a backend: ``{"code": code_tag(), "metrics": (...)}`` of the chunk's runs
    through ``engine`` (``batch`` or ``scalar``)."""
    return {"code": code_tag(), "metrics": ENGINES[engine](chunk)}


def _checked(result: dict) -> tuple[dict, ...]:
    if result["code"] != code_tag():
        raise BackendError(f"a worker runs other dwmr_stsmc core code (hash {result['code']}, "
                           f"here {code_tag()}): install the same version on every machine")
    return result["metrics"]


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the caller, which stores what is done and stops them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


OnResult = Callable[[int, tuple], None]


class LocalBackend:
    """Chunks in this process (``workers=1``) or on a pool of ``workers`` processes, kept
    open across calls of :meth:`run` (a tuning run sends a round of trials per call)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = default_workers() if workers is None else int(workers)
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        self._pool: ProcessPoolExecutor | None = None

    @property
    def name(self) -> str:
        return "inline" if self.workers == 1 else f"pool ({self.workers} processes)"

    def __enter__(self) -> "LocalBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def run(self, fn: Callable, chunks: Sequence, on_result: OnResult, *,
            keys: Sequence[str] | None = None, **kwargs) -> None:
        """``on_result(index, fn(chunk, **kwargs)["metrics"])`` for each chunk as it
        completes (in order when inline). An exception in ``on_result`` (an interrupt)
        cancels the chunks not started; the running ones finish first."""
        if self.workers == 1 or len(chunks) <= 1:
            for index, chunk in enumerate(chunks):
                on_result(index, _checked(fn(chunk, **kwargs)))
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_ignore_sigint)
        futures = {self._pool.submit(fn, chunk, **kwargs): index
                   for index, chunk in enumerate(chunks)}
        try:
            for future in as_completed(futures):
                on_result(futures[future], _checked(future.result()))
        except BaseException:
            for future in futures:
                future.cancel()
            raise


class DaskBackend:
    """Chunks on an existing Dask cluster (``dask scheduler`` and ``dask worker``
    processes; README, "A cluster"). Each task's key carries its chunk's content hash
    (``keys``), so resubmitting a chunk is the same task; results come as they complete."""

    def __init__(self, address: str, *, timeout: float = 10.0) -> None:
        try:
            from distributed import Client
        except ImportError as err:
            raise BackendError("--scheduler needs Dask's distributed: pip install "
                               "'dwmr_stsmc[study]'") from err
        _probe(address, timeout)
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise BackendError(f"no Dask scheduler at {address}: "
                               f"{' '.join(str(err).split()) or type(err).__name__}") from None
        self.address = address

    @property
    def workers(self) -> int:
        """Threads of the cluster's workers (at least 1)."""
        info = self.client.scheduler_info()
        return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    @property
    def name(self) -> str:
        return f"dask ({self.address}, {self.workers} worker threads)"

    def __enter__(self) -> "DaskBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.client.close()

    def run(self, fn: Callable, chunks: Sequence, on_result: OnResult, *,
            keys: Sequence[str] | None = None, **kwargs) -> None:
        from distributed import as_completed as dask_completed

        futures = {}
        for index, chunk in enumerate(chunks):
            # The content hash names the task (its place too: two equal chunks of a study
            # are two tasks); without keys, every submission is a new task.
            key = f"dwmr-{index}-{keys[index]}" if keys is not None else None
            future = self.client.submit(fn, chunk, key=key, pure=False, **kwargs)
            futures[future] = index
        try:
            for future in dask_completed(list(futures), loop=self.client.loop):
                on_result(futures[future], _checked(future.result()))
        except BaseException:
            self.client.cancel(list(futures))
            raise


def _probe(address: str, timeout: float) -> None:
    """A refused ``tcp://HOST:PORT`` fails at once (distributed would retry until its
    timeout); other addresses are left to distributed."""
    import socket
    from urllib.parse import urlsplit

    if not address.startswith("tcp://"):
        return
    try:
        parts = urlsplit(address)
        host, port = parts.hostname, parts.port
    except ValueError:
        raise BackendError(f"no Dask scheduler at {address}: not tcp://HOST:PORT") from None
    if not host or not port:
        raise BackendError(f"no Dask scheduler at {address}: not tcp://HOST:PORT")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise BackendError(f"no Dask scheduler at {address}: {reason}") from None


def open_backend(*, workers: int | None = None, scheduler: str | None = None):
    """The backend for ``--scheduler`` (Dask) or ``--workers`` (a local pool)."""
    if scheduler:
        return DaskBackend(scheduler)
    return LocalBackend(workers)
