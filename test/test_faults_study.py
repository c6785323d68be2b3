"""Hostile input to ``dwmr study`` and ``dwmr tune``, as a user's client would give it: a
``--scheduler`` that accepts TCP but does not speak Dask, a study too large to hold, a
Ctrl-C in the middle of a search, a different study or search into a folder that holds one.

Each runs the real command in a subprocess; the listeners are the test's own, on 127.0.0.1.
"""

import http.server
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time

import pytest

from dwmr_stsmc.analysis.study.parse import parse_variant
from dwmr_stsmc.analysis.study.size import (
    available_memory,
    disk_estimate,
    free_disk,
    memory_estimate,
)
from dwmr_stsmc.analysis.study.spec import MAX_ROBOTS, StudySpec
from support.paths import DWMR, run_dwmr, timed_dwmr


def one_line(proc, command: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"dwmr {command}: error: "), proc.stderr
    return lines[0]


# --- a scheduler that is not one -------------------------------------------------------

class _Silent:
    """A TCP listener on 127.0.0.1 that accepts every connection and never says a word."""

    def __init__(self, greeting: bytes = b"") -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.greeting = greeting
        self.held: list = []
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            if self.greeting:
                conn.sendall(self.greeting)
            self.held.append(conn)

    def close(self) -> None:
        for conn in self.held:
            conn.close()
        self.sock.close()


class _Http:
    """A tiny HTTP server on 127.0.0.1 (answers every GET with 200)."""

    def __init__(self) -> None:
        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.end_headers()
                self.wfile.write(b"hello")

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.address = f"tcp://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.mark.parametrize("kind", ["silent", "http", "ssh-banner", "no-scheme"])
def test_a_scheduler_that_does_not_speak_dask_is_one_line_within_10_s(tmp_path, kind):
    server = {"silent": _Silent, "http": _Http,
              "ssh-banner": lambda: _Silent(b"SSH-2.0-OpenSSH_9.6\r\n"),
              "no-scheme": lambda: None}[kind]()
    address = server.address if server else "foo"
    try:
        proc, took = timed_dwmr("study", "--runs", "1", "--duration", "1", "--quiet",
                                "--scheduler", address, "--out", tmp_path / "s", timeout=120)
    finally:
        if server:
            server.close()
    line = one_line(proc, "study")      # nothing after it: no finaliser's traceback
    print(f"\n{kind}: exit {proc.returncode} after {took:.2f} s: {line}")
    assert f"no Dask scheduler at {address}" in line
    assert took <= 10.0
    assert not (tmp_path / "s").exists()


# --- a study too large ---------------------------------------------------------------

def _rss_mb(pid: int) -> tuple[float, float]:
    """VmRSS and VmHWM (the peak) of a running process, in MB."""
    fields = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            fields[key] = value
    return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024)


def _tree_rss_mb(pid: int) -> float:
    """The RSS of a process and its children (the pool's workers), in MB."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            total += _rss_mb(p)[0]
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except (OSError, ValueError):
            pass
    return total


def test_a_large_study_writes_its_first_chunk_within_seconds_holding_little(tmp_path):
    """800,000 runs (200,000 robots x C1, C2 x STSMC, FOSMC-BL): the runs are built chunk
    by chunk, so the first chunk is stored within seconds and what the study holds is its
    rows' numbers, not its inputs. Ctrl-C stops it with the chunks kept."""
    out = tmp_path / "big"
    proc = subprocess.Popen([DWMR, "study", "--runs", "200000", "--duration", "1",
                             "--workers", "2", "--no-plots", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    first = None
    try:
        while time.monotonic() - t0 < 60 and proc.poll() is None:
            if first is None and any(out.glob("chunks/*.json")):
                first = time.monotonic() - t0
            if first is not None and time.monotonic() - t0 >= first + 10:
                break
            time.sleep(0.05)
        rss, peak = _rss_mb(proc.pid)
        tree = _tree_rss_mb(proc.pid)
        chunks = len(list(out.glob("chunks/*.json")))
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    print(f"\nfirst chunk stored after {first} s; 10 s later {chunks} chunks of 500 runs, "
          f"RSS {rss:.0f} MB (peak {peak:.0f} MB) in the study's process, {tree:.0f} MB "
          f"with its workers; Ctrl-C: exit {proc.returncode}")
    assert first is not None and first <= 15.0, "no chunk stored within 15 s"
    assert peak <= 400.0, f"the study's process holds {peak:.0f} MB"
    assert proc.returncode == 130 and "chunks are stored" in err, err


def _measured(*args, timeout: float = 30.0):
    """``dwmr ARGS``, killed after ``timeout``: ``(exit code, stderr, seconds, peak RSS in
    MB)``, the peak of that process alone (``wait4``)."""
    with open(os.devnull, "w") as null, \
            open(os.path.join(os.environ.get("TMPDIR", "/tmp"), f"err-{os.getpid()}"),
                 "w+") as err:
        t0 = time.monotonic()
        proc = subprocess.Popen([DWMR, *map(str, args)], stdout=null, stderr=err)
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        took = time.monotonic() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read()
    os.unlink(err.name)
    return proc.returncode, text, took, usage.ru_maxrss / 1024


def _refused(code: int, err: str, took: float, timeout: float = 30.0) -> str:
    assert code != -signal.SIGKILL, f"still running after {timeout:g} s, not refused"
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and lines[0].startswith("dwmr study: error: "), err
    return lines[0]


def _controllers(count: int) -> list[str]:
    return [arg for i in range(count) for arg in ("--controller", f"c{i}=stsmc:k1={1 + i / 100}")]


def test_a_study_whose_rows_would_not_fit_in_memory_is_refused_with_the_estimate(tmp_path):
    have = available_memory()
    assert have is not None
    spec = StudySpec(trajectories=("C1",), controllers=(parse_variant("stsmc"),),
                     runs=MAX_ROBOTS, duration=1.0)
    _, per_run = memory_estimate(spec)
    count = have // (per_run * MAX_ROBOTS) + 2          # controllers: rows beyond the memory
    code, err, took, peak = _measured("study", "--trajectory", "C1", *_controllers(count),
                                      "--runs", MAX_ROBOTS, "--duration", "1",
                                      "--out", tmp_path / "s")
    print(f"\n{count * MAX_ROBOTS:,} runs: exit {code} after {took:.2f} s, peak RSS "
          f"{peak:.0f} MB: {err.strip()}")
    line = _refused(code, err, took)
    assert "in memory" in line and "bytes a run" in line and "available" in line
    assert not (tmp_path / "s").exists()
    # Nothing of the study's size (tens of GB) was made: the process holds what its
    # imports and its draws take (400-560 MB seen, the study libraries loaded).
    assert peak <= 1024.0


def test_a_study_whose_rows_would_not_fit_on_disk_is_refused_with_the_estimate(tmp_path):
    """On the smallest filesystem at hand that can hold a folder: /dev/shm (tmpfs), or the
    test's own."""
    where = "/dev/shm" if os.access("/dev/shm", os.W_OK) else str(tmp_path)
    free = free_disk(where)
    spec = StudySpec(trajectories=("C1",), controllers=(parse_variant("stsmc"),), runs=1000,
                     duration=1.0)
    _, per_run = disk_estimate(spec)
    _, mem_per_run = memory_estimate(spec)
    # Twice the rows that fit: the free space of a shared tmpfs moves while the suite runs
    # (DDS segments come and go), and one row over what was free a moment ago once fitted
    # by the time the study looked, and it ran.
    rows = 2 * (free // per_run) + 1
    if rows * mem_per_run >= (available_memory() or 0):
        where, rows = str(tmp_path), 2 * (free_disk(tmp_path) // per_run) + 1
    count = -(-rows // MAX_ROBOTS)
    runs = -(-rows // count)
    out = os.path.join(where, f"dwmr-study-{os.getpid()}")
    try:
        code, err, took, peak = _measured("study", "--trajectory", "C1", *_controllers(count),
                                          "--runs", runs, "--duration", "1", "--out", out)
        made = os.path.exists(out)
    finally:
        shutil.rmtree(out, ignore_errors=True)     # nothing left for a rerun to trip on
    print(f"\n{count * runs:,} runs into {where} ({free / 1e9:.1f} GB free): exit {code} "
          f"after {took:.2f} s, peak RSS {peak:.0f} MB: {err.strip()}")
    line = _refused(code, err, took)
    assert "would write about" in line and "free there" in line
    assert not made
    # Nothing of the study's size (tens of GB) was made: the process holds what its
    # imports and its draws take (400-560 MB seen, the study libraries loaded).
    assert peak <= 1024.0


# --- a search interrupted ------------------------------------------------------------

def _journal_states(folder) -> dict:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(folder / "journal.log")))
    (summary,) = optuna.get_all_study_summaries(storage)
    trials = optuna.load_study(study_name=summary.study_name, storage=storage).trials
    states: dict = {}
    for t in trials:
        states[t.state.name] = states.get(t.state.name, 0) + 1
    return states


def test_ctrl_c_to_dwmr_tune_leaves_no_trial_running(tmp_path):
    """A real SIGINT to ``dwmr tune`` while a round of 4 trials runs on a 2-process pool:
    exit 130 with one line; the trials in flight are FAIL in the journal, none RUNNING;
    the same command then finishes the search, still with none RUNNING."""
    out = tmp_path / "tune"
    args = [DWMR, "tune", "--trajectory", "C2", "--trials", "40", "--runs-per-trial", "4",
            "--duration", "4", "--parallel", "4", "--workers", "2", "--compare-runs", "0",
            "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()       # the first round told: the next one is running
    assert line.startswith("tune: "), line
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    states = _journal_states(out)
    print(f"\nafter '{line.strip()}' and SIGINT: exit {proc.returncode}, {err.strip()!r}; "
          f"journal {states}")
    assert proc.returncode == 130 and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("dwmr tune: interrupted: the "), err
    in_flight = int(last.split()[4])
    assert "RUNNING" not in states and states.get("FAIL", 0) == in_flight
    again = run_dwmr(*args[1:], "--trials", "12", "--quiet", timeout=600)
    assert again.returncode == 0, again.stderr
    states = _journal_states(out)
    rows = (out / "trials.csv").read_text().splitlines()[1:]
    print(f"resumed: journal {states}; trials.csv {len(rows)} rows")
    assert "RUNNING" not in states and not any(",RUNNING," in r for r in rows)
    assert states.get("COMPLETE", 0) + states.get("PRUNED", 0) >= 12


# --- another study or search into a folder -------------------------------------------

STUDY = ["study", "--trajectory", "C1", "--controller", "stsmc", "--runs", "3", "--duration",
         "1", "--workers", "1", "--no-plots", "--quiet"]


def test_a_different_study_into_a_folder_is_refused_and_the_same_resumes(tmp_path):
    out = tmp_path / "s"
    assert run_dwmr(*STUDY, "--out", out).returncode == 0
    kept = {n: (out / n).read_bytes() for n in ("runs.csv", "study.yaml", "summary.json")}
    refused = run_dwmr(*STUDY, "--runs", "4", "--out", out)
    line = one_line(refused, "study")
    print(f"\n{line}")
    assert "holds another study" in line and "runs" in line and "--overwrite" in line
    assert {n: (out / n).read_bytes() for n in kept} == kept, "nothing replaced"
    same = run_dwmr(*STUDY, "--json", "--out", out)
    assert same.returncode == 0 and json.loads(same.stdout)["chunks"]["computed"] == 0
    assert run_dwmr(*STUDY, "--runs", "4", "--overwrite", "--out", out).returncode == 0
    assert len((out / "runs.csv").read_text().splitlines()) == 1 + 4


TUNE = ["tune", "--trajectory", "C2", "--trials", "2", "--runs-per-trial", "1", "--duration",
        "1", "--parallel", "2", "--workers", "1", "--compare-runs", "0", "--quiet"]


def test_a_different_search_into_a_folder_is_refused_and_the_same_continues(tmp_path):
    out = tmp_path / "t"
    assert run_dwmr(*TUNE, "--out", out).returncode == 0
    gains = (out / "gains.yaml").read_bytes()
    refused = run_dwmr(*TUNE, "--controller", "kanayama", "--out", out)
    line = one_line(refused, "tune")
    print(f"\n{line}")
    assert "holds another tune" in line and "controller" in line and "--overwrite" in line
    assert (out / "gains.yaml").read_bytes() == gains, "nothing replaced"
    assert run_dwmr(*TUNE, "--trials", "4", "--out", out).returncode == 0
    assert _journal_states(out).get("COMPLETE", 0) + _journal_states(out).get("PRUNED", 0) == 4
    replaced = run_dwmr(*TUNE, "--controller", "kanayama", "--overwrite", "--out", out)
    assert replaced.returncode == 0, replaced.stderr
    assert "controller: kanayama" in (out / "gains.yaml").read_text()
