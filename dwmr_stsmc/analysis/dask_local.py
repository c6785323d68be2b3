"""A Dask cluster on this machine, as one is run across machines: a ``dask scheduler``
process and ``dask worker`` processes, all on 127.0.0.1, no dashboard.

What ``dwmr bench study`` measures ``dask_local_s`` on, and what the tests start when
``DWMR_DASK_SCHEDULER`` names no cluster (CI starts its own in ``.ci/run``). On several
machines the same commands run with ``--host`` the machine's address (README, "A
cluster").
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from dwmr_stsmc.analysis.batch_pool import BackendError

ENV_SCHEDULER = "DWMR_DASK_SCHEDULER"


def _dask(*args: str) -> list[str]:
    return [sys.executable, "-m", "dask", *args]


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to each process group (a worker's nanny and its worker), then SIGKILL."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + 10.0
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


@contextmanager
def local_cluster(workers: int = 2, *, timeout: float = 60.0) -> Iterator[str]:
    """Start a scheduler and ``workers`` single-threaded workers on 127.0.0.1; yield the
    scheduler's address (``tcp://127.0.0.1:PORT``); stop them all on exit."""
    tmp = Path(tempfile.mkdtemp(prefix="dwmr-dask-"))
    scheduler_file = tmp / "scheduler.json"
    procs: list[subprocess.Popen] = []
    log = open(tmp / "cluster.log", "wb")
    try:
        procs.append(subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                  "--scheduler-file", str(scheduler_file)),
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp))
        address = _wait_for_address(scheduler_file, procs[0], timeout, tmp)
        for i in range(workers):
            procs.append(subprocess.Popen(
                _dask("worker", address, "--host", "127.0.0.1", "--nworkers", "1",
                      "--nthreads", "1", "--no-dashboard", "--memory-limit", "0",
                      "--local-directory", str(tmp), "--name", f"dwmr-{i}"),
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp))
        wait_for_workers(address, workers, timeout)
        yield address
    finally:
        _stop(procs)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def _wait_for_address(path: Path, proc: subprocess.Popen, timeout: float, tmp: Path) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise BackendError("dask scheduler exited: "
                               + (tmp / "cluster.log").read_text(errors="replace")[-300:])
        try:
            return json.loads(path.read_text())["address"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.1)
    raise BackendError(f"dask scheduler did not start within {timeout:g} s")


def wait_for_workers(address: str, workers: int, timeout: float = 60.0) -> None:
    from distributed import Client

    with Client(address, timeout=timeout, set_as_default=False) as client:
        try:
            client.wait_for_workers(workers, timeout=timeout)
        except TimeoutError as err:
            raise BackendError(f"{workers} dask workers did not join {address} within "
                               f"{timeout:g} s") from err


@contextmanager
def cluster_from_env_or_local(workers: int = 2) -> Iterator[str]:
    """The cluster ``DWMR_DASK_SCHEDULER`` names (CI's), or a local one started here."""
    address = os.environ.get(ENV_SCHEDULER)
    if address:
        wait_for_workers(address, workers)
        yield address
        return
    with local_cluster(workers) as address:
        yield address
