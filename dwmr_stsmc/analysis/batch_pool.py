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
import importlib.util
import itertools
import math
import os
import signal
import time
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

from dwmr_stsmc.core.batch import run_chunk, split_chunks
from dwmr_stsmc.core.errors import ConfigError, DwmrError

if TYPE_CHECKING:
    from dwmr_stsmc.core.run_config import RunConfig

MAX_CHUNK = 500   # runs per task: wide arrays, and still several tasks per worker at 10^4 runs
# Tasks queued per worker: one running and one waiting keeps it busy, and bounds what is
# built ahead of the workers.
IN_FLIGHT = 2
# s a scheduler has to answer in (a loaded one answers in milliseconds): the whole
# probe and the client's connection stay within a user's patience.
PROBE_TIMEOUT = 4.0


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
    return [*sorted((package / "core").rglob("*.py")), *sorted((package / "plants").rglob("*.py")),
            package / "analysis" / "batch_pool.py", package / "analysis" / "study" / "spec.py"]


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


def run_chunk_mujoco(chunk: Sequence[RunConfig], world: tuple = ()) -> tuple[dict, ...]:
    """The same task on the MuJoCo plant (:func:`dwmr_stsmc.plants.run`), one run at a time,
    on the floor of the ``world`` fields (``((name, value), ...)``; a flat floor if empty)."""
    from dwmr_stsmc.plants import run
    from dwmr_stsmc.plants.mujoco import World

    floor = World(**dict(world))
    return tuple(run(exp, "mujoco", floor).metrics for exp in chunk)


ENGINES: dict[str, Callable] = {"batch": run_chunk, "scalar": run_chunk_scalar,
                                "mujoco": run_chunk_mujoco}


def engine_task(chunk: Sequence[RunConfig], engine: str = "batch", world: tuple = ()) -> dict:
    """One task of a backend: ``{"code": code_tag(), "metrics": (...)}`` of the chunk's runs
    through ``engine`` (``batch``, ``scalar``, or ``mujoco`` on the ``world``)."""
    if engine == "mujoco":
        return {"code": code_tag(), "metrics": run_chunk_mujoco(chunk, world)}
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

    def run(self, fn: Callable, chunks: Iterable, on_result: OnResult, *,
            keys: Iterable[str] | None = None, **kwargs) -> None:
        """``on_result(index, fn(chunk, **kwargs)["metrics"])`` for each chunk as it
        completes (in order when inline). An exception in ``on_result`` (an interrupt)
        cancels the chunks not started; the running ones finish first."""
        self.run_tasks(fn, _tasks(chunks, keys), on_result, **kwargs)

    def run_tasks(self, fn: Callable, tasks: Iterable[tuple[str | None, Sequence]],
                  on_result: OnResult, **kwargs) -> None:
        """:meth:`run` of ``(key, chunk)`` pairs, taken from ``tasks`` only as workers come
        free (at most :data:`IN_FLIGHT` per worker queued), so a study builds its chunks
        while the pool runs them, not all before."""
        tasks = iter(tasks)
        first = list(itertools.islice(tasks, 2))
        tasks = itertools.chain(first, tasks)
        if self.workers == 1 or len(first) <= 1:
            for index, (_, chunk) in enumerate(tasks):
                on_result(index, _checked(fn(chunk, **kwargs)))
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_ignore_sigint)
        futures: dict = {}
        numbered = enumerate(tasks)

        def fill() -> None:
            for index, (_, chunk) in itertools.islice(
                    numbered, IN_FLIGHT * self.workers - len(futures)):
                futures[self._pool.submit(fn, chunk, **kwargs)] = index

        try:
            fill()
            while futures:
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for future in done:
                    on_result(futures.pop(future), _checked(future.result()))
                fill()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


class DaskBackend:
    """Chunks on an existing Dask cluster (``dask scheduler`` and ``dask worker``
    processes; README, "A cluster"). Each task's key carries its chunk's content hash
    (``keys``), so resubmitting a chunk is the same task; results come as they complete."""

    def __init__(self, address: str, *, timeout: float = PROBE_TIMEOUT) -> None:
        if importlib.util.find_spec("distributed") is None:
            raise BackendError("--scheduler needs Dask's distributed: pip install "
                               "'dwmr_stsmc[study]'")
        _probe(address, timeout)        # before distributed is imported: seconds of its own
        from distributed import Client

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

    def run(self, fn: Callable, chunks: Iterable, on_result: OnResult, *,
            keys: Iterable[str] | None = None, **kwargs) -> None:
        self.run_tasks(fn, _tasks(chunks, keys), on_result, **kwargs)

    def run_tasks(self, fn: Callable, tasks: Iterable[tuple[str | None, Sequence]],
                  on_result: OnResult, **kwargs) -> None:
        """As :meth:`LocalBackend.run_tasks`: at most :data:`IN_FLIGHT` tasks per worker
        thread submitted at a time."""
        from distributed import as_completed as dask_completed

        futures: dict = {}
        numbered = enumerate(tasks)
        window = IN_FLIGHT * self.workers

        def submit(count: int) -> list:
            new = []
            for index, (key, chunk) in itertools.islice(numbered, count):
                # The content hash names the task (its place too: two equal chunks of a
                # study are two tasks); without a key, every submission is a new task.
                name = f"dwmr-{index}-{key}" if key is not None else None
                future = self.client.submit(fn, chunk, key=name, pure=False, **kwargs)
                futures[future] = index
                new.append(future)
            return new

        try:
            pending = dask_completed(submit(window), loop=self.client.loop)
            for future in pending:
                on_result(futures.pop(future), _checked(future.result()))
                for new in submit(window - len(futures)):
                    pending.add(new)
        except BaseException:
            self.client.cancel(list(futures))
            raise


def _tasks(chunks: Iterable, keys: Iterable[str] | None):
    """``(key, chunk)`` pairs of ``chunks`` and ``keys`` in step (keys ``None`` if not given)."""
    if keys is None:
        return zip(itertools.repeat(None), chunks, strict=False)
    return zip(keys, chunks, strict=True)


# The longest a scheduler's first message (its handshake: a few dozen bytes) may be; a
# server announcing more is not a Dask scheduler, and nothing of its size is allocated.
HANDSHAKE_MAX = 1 << 16
SCHEMES = ("tcp", "tls")


def _probe(address: str, timeout: float) -> None:
    """Whether a Dask scheduler answers at ``address``, within ``timeout`` in all, or one
    line (:class:`BackendError`). distributed's own client waits without a bound for the
    first message of a server that accepts and says nothing, takes what another protocol
    answers for the length of a message to allocate, and on failure leaves a client whose
    finaliser blocks the exit for 20 s. A Dask server speaks first on a new connection
    (its handshake, a length-prefixed msgpack message): over ``tcp://`` that is read here
    and decoded, so a client is made only for a server that speaks Dask; over ``tls://``
    only the connection is tried."""
    import socket
    from urllib.parse import urlsplit

    scheme, sep, _ = address.partition("://")
    try:
        parts = urlsplit(address)
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not sep or scheme not in SCHEMES or not host or not port:
        raise BackendError(f"no Dask scheduler at {address}: not tcp://HOST:PORT")
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            if scheme == "tcp":
                _read_handshake(sock, address, deadline)
    except socket.timeout:
        raise BackendError(f"no Dask scheduler at {address}: it accepts connections but "
                           f"sent nothing Dask speaks within {timeout:g} s") from None
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise BackendError(f"no Dask scheduler at {address}: {reason}") from None


def _read_handshake(sock, address: str, deadline: float) -> None:
    """Read and decode the first message of the server on ``sock`` (raises
    ``socket.timeout`` past ``deadline``)."""
    import struct

    def exactly(n: int) -> bytes:
        data = b""
        while len(data) < n:
            sock.settimeout(max(1e-3, deadline - time.monotonic()))
            part = sock.recv(n - len(data))
            if not part:
                raise BackendError(f"no Dask scheduler at {address}: it closed the "
                                   "connection without a Dask handshake")
            data += part
        return data

    (size,) = struct.unpack("<Q", exactly(8))
    if not 0 < size <= HANDSHAKE_MAX:
        raise BackendError(f"no Dask scheduler at {address}: it answers, but not in Dask's "
                           "protocol")
    payload = exactly(size)
    from distributed.protocol.core import loads
    from distributed.protocol.utils import unpack_frames

    try:
        frames, more = unpack_frames(payload, partial=True)
        message = None if more else loads(frames, deserialize=False)
    except Exception:   # whatever a foreign payload makes the decoder raise
        message = None
    if not isinstance(message, dict):
        raise BackendError(f"no Dask scheduler at {address}: it answers, but not in Dask's "
                           "protocol")


def open_backend(*, workers: int | None = None, scheduler: str | None = None):
    """The backend for ``--scheduler`` (Dask) or ``--workers`` (a local pool)."""
    if scheduler:
        return DaskBackend(scheduler)
    return LocalBackend(workers)
