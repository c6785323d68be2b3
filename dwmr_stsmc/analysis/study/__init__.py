"""A Monte Carlo study of the controllers on sampled robots (``dwmr study``,
:mod:`dwmr_stsmc.cli.study`).

    dwmr study --trajectory C2 --controller stsmc --controller fosmc_bl --runs 1000 \\
        --duration 60 --vary payload=0:100 --vary odom_period=0.005:0.1 --out DIR [--json]
    dwmr study STUDY.yaml [--out DIR]          (the same keys; DIR/study.yaml reproduces)

What runs is :class:`~dwmr_stsmc.analysis.study.spec.StudySpec` (sampling, common random
numbers, controller variants). Its runs go in chunks (hundreds of runs per task) through
the batch engine (or ``--engine scalar``, the scalar closed loop, for cross-checking) on a
local process pool, or on a Dask cluster with ``--scheduler tcp://HOST:PORT``
(:mod:`dwmr_stsmc.analysis.batch_pool`); the same seeds give the same bits on any of them.

Each chunk's metrics are stored in ``DIR/chunks/<key>.json`` the moment the chunk is
done; the key is a hash of the chunk's runs (every field of each), the engine and the
core's code (:func:`~dwmr_stsmc.analysis.batch_pool.code_tag`), so an interrupted study
rerun with the same configuration computes only the chunks that are missing, and a
changed one never reuses a stale result. The runs are built chunk by chunk as the backend
takes them, and what is kept of a run is its row's numbers, so a study's size is bounded
by its rows (:mod:`dwmr_stsmc.analysis.study.size` refuses one that would not fit). At the
end: ``runs.csv`` (and ``runs.parquet`` with pyarrow), ``summary.json``, the plots and
``report.md`` (:mod:`dwmr_stsmc.analysis.study.report`). A folder holding another study is
refused unless ``--overwrite``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
from pathlib import Path
from typing import Callable, Sequence, TextIO

from dwmr_stsmc.analysis import strict_json
from dwmr_stsmc.analysis.batch_pool import MAX_CHUNK, code_tag, engine_task, open_backend
from dwmr_stsmc.analysis.study.results import (
    RunTable,
    metric_kinds,
    summarize_study,
    worst_histories,
    write_runs,
)
from dwmr_stsmc.analysis.study.size import check_size
from dwmr_stsmc.analysis.study.spec import StudySpec, chunk_for
from dwmr_stsmc.core.errors import ConfigError

# --- chunks and their store ----------------------------------------------------------

def chunk_key(chunk: Sequence, engine: str, world: tuple = ()) -> str:
    """The content hash of a chunk: every field of every run (their reprs: floats to the
    last bit), the engine (the MuJoCo plant's world with it) and the core's code."""
    digest = hashlib.sha256(f"{code_tag()}\0{engine}\0{world!r}\0".encode()
                            if world else f"{code_tag()}\0{engine}\0".encode())
    for exp in chunk:
        digest.update(repr(exp).encode())
        digest.update(b"\n")
    return digest.hexdigest()[:32]


class ChunkStore:
    """``DIR/chunks/<key>.json``: a finished chunk's metrics, written atomically."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root) / "chunks"

    def path(self, key: str) -> Path:
        return self.root / f"{key}.json"

    def load(self, key: str, runs: int):
        """The stored metrics of a chunk of ``runs`` runs, or ``None`` (missing, cut short)."""
        try:
            doc = json.loads(self.path(key).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("code") != code_tag():
            return None
        metrics = doc.get("metrics")
        if (not isinstance(metrics, list) or len(metrics) != runs
                or not all(isinstance(m, dict) for m in metrics)):
            return None
        # A figure that is not a finite number is stored as null: read back as NaN.
        return tuple({k: math.nan if v is None else v for k, v in m.items()} for m in metrics)

    def save(self, key: str, engine: str, metrics) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.path(key).with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(strict_json.dumps({"code": code_tag(), "engine": engine,
                                          "metrics": list(metrics)}))
        os.replace(tmp, self.path(key))


class Progress:
    """Runs done, runs per second and time left on ``stream``, at most every
    ``interval`` seconds (a terminal: one line rewritten; a log: a line each time)."""

    def __init__(self, total: int, kept: int, stream: TextIO | None, *,
                 interval: float | None = None) -> None:
        self.total, self.done, self.kept = total, kept, kept
        self.stream = stream
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.interval = interval if interval is not None else (1.0 if self.tty else 10.0)
        self.start = self.last = time.perf_counter()
        self.lines = 0

    def line(self) -> str:
        elapsed = max(time.perf_counter() - self.start, 1e-9)
        computed = self.done - self.kept
        rate = computed / elapsed
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        kept = f" ({self.kept} kept from before)" if self.kept else ""
        left_text = f"{left:.0f} s left" if math.isfinite(left) else "time left unknown"
        return (f"study: {self.done}/{self.total} runs{kept}, {rate:.0f} runs/s, "
                f"{left_text}")

    def update(self, runs: int, *, kept: bool = False) -> None:
        """``runs`` more done: computed, or ``kept`` from before (read back)."""
        self.done += runs
        if kept:
            self.kept += runs
        now = time.perf_counter()
        if self.stream is not None and (now - self.last >= self.interval
                                        or self.done == self.total):
            self.last = now
            self._write(self.line())

    def _write(self, text: str) -> None:
        end = "" if self.tty and self.done < self.total else "\n"
        self.stream.write(("\r" if self.tty else "") + text + end)
        self.stream.flush()
        self.lines += 1


# --- the study -----------------------------------------------------------------------

class StudyInterrupted(KeyboardInterrupt):
    """A study interrupted after some chunks: they are stored; a rerun resumes. Its text
    says so (``dwmr`` prints it and exits with 130)."""


def run_study(spec: StudySpec, out: Path, *, workers: int | None = None,
              scheduler: str | None = None, progress: TextIO | None = None,
              on_chunk: Callable[[int], None] | None = None, plots: bool = True,
              max_chunk: int = MAX_CHUNK, argv: Sequence[str] | None = None,
              overwrite: bool = False) -> dict:
    """Run ``spec`` into ``out``; the summary (also ``out/summary.json``).

    The runs are built chunk by chunk as the backend takes them; what is held per run is
    its row's numbers (:class:`~dwmr_stsmc.analysis.study.results.RunTable`). Before anything
    runs: ``out`` holding another study is refused unless ``overwrite``
    (:func:`check_out`), and so is a study whose rows would not fit in memory or on disk
    (:func:`~dwmr_stsmc.analysis.study.size.check_size`).

    ``on_chunk(n)`` is called after each chunk is stored (``n`` chunks computed so far):
    what an interrupt test hooks. ``argv``: the command line, for the report.
    """
    out = Path(out)
    check_out(spec, out, overwrite=overwrite)
    check_size(spec, out)
    robots = spec.robots_sampled()
    spec.check_runs(robots)                     # what every run shares, before anything runs
    backend = open_backend(workers=workers, scheduler=scheduler)   # a cluster reached
    out.mkdir(parents=True, exist_ok=True)
    if overwrite:
        clear_results(out)
    write_spec(spec, out / "study.yaml")
    total = spec.total
    # A plant beside the emulation runs one run a task: no batch engine to feed.
    size = spec.chunk or (chunk_for(total, max_chunk) if spec.plant == "emulated" else 1)
    count = math.ceil(total / size)
    store = ChunkStore(out)
    kinds = dict(metric_kinds())
    if spec.plant != "emulated":     # what only a plant with contact reports
        kinds.update(odom_drift_m=float, odom_drift_rad=float, stalled_s=float)
    table = RunTable(spec, robots, kinds)
    meter = Progress(total, 0, progress)
    handed: dict[int, tuple[int, str]] = {}     # place among those handed out -> (row, key)
    places = itertools.count()
    stored = computed = 0

    def tasks():
        """Each chunk built in turn; a stored one is read back, the others handed out."""
        nonlocal stored
        for j in range(count):
            start = j * size
            chunk = spec.experiments(robots, start, min(start + size, total))
            key = chunk_key(chunk, spec.task_engine, spec.world)
            metrics = store.load(key, len(chunk))
            if metrics is not None:
                table.put(start, metrics)
                stored += 1
                meter.update(len(chunk), kept=True)
                continue
            handed[next(places)] = (start, key)
            yield key, chunk

    def keep(j: int, metrics) -> None:
        nonlocal computed, stored
        start, key = handed.pop(j)
        store.save(key, spec.task_engine, metrics)
        table.put(start, metrics)
        stored += 1
        computed += 1
        meter.update(len(metrics))
        if on_chunk is not None:
            on_chunk(computed)

    t0 = time.perf_counter()
    backend_name = backend.name
    try:
        with backend:
            extra = {"world": spec.world} if spec.world else {}
            backend.run_tasks(engine_task, tasks(), keep, engine=spec.task_engine, **extra)
    except KeyboardInterrupt:
        if meter.tty and meter.lines:
            progress.write("\n")                # end the progress line being rewritten
        raise StudyInterrupted(f"interrupted: {stored} of {count} chunks are stored in "
                               f"{out / 'chunks'}; rerun the same study to compute the "
                               f"{count - stored} missing") from None
    wall = time.perf_counter() - t0
    write_runs(table, out)
    summary = summarize_study(spec, table)
    summary.update(wall_s=wall, backend=backend_name, engine=spec.task_engine,
                   plant=spec.plant,
                   chunks={"total": count, "computed": computed,
                           "kept": count - computed, "runs_per_chunk": size},
                   code=code_tag())
    if plots:
        from dwmr_stsmc.analysis.study import report as study_report
        worst = worst_histories(table, plant=spec.plant, world=spec.world)
        summary["plots"] = study_report.write_plots(spec, table, worst, out)
        summary["worst"] = {traj: {label: {k: v for k, v in w.items() if k != "history"}
                                   for label, w in by.items()} for traj, by in worst.items()}
        study_report.write_report(spec, summary, out, argv=argv)
    summary = strict_json.plain(summary)
    (out / "summary.json").write_text(strict_json.dumps(summary, indent=2))
    return summary


# What a study writes beside its chunks; ``--overwrite`` removes them first, so a folder
# never holds one study's configuration beside another's results.
RESULT_FILES = ("runs.csv", "runs.parquet", "summary.json", "report.md")
RESULT_PLOTS = ("dist_*.png", "vs_*.png", "worst_e.png")


def check_out(spec: StudySpec, out: Path, *, overwrite: bool) -> None:
    """:class:`ConfigError` when ``out`` holds another study's configuration or results,
    unless ``overwrite``. The same study (its ``study.yaml`` equal to ``spec``'s) resumes."""
    import yaml

    if overwrite:
        return
    held = [name for name in ("study.yaml", *RESULT_FILES) if (out / name).exists()]
    if not held:
        return
    try:
        theirs = yaml.safe_load((out / "study.yaml").read_text())
    except (OSError, yaml.YAMLError):
        theirs = None
    mine = yaml.safe_load(yaml.safe_dump(spec.to_mapping(), sort_keys=False))
    if isinstance(theirs, dict):
        theirs.pop("out", None)
        if theirs == mine:
            return
        differ = [k for k in {**mine, **theirs} if theirs.get(k) != mine.get(k)]
        why = f"its study.yaml differs in {', '.join(differ)}"
    else:
        why = "no readable study.yaml"
    raise ConfigError(f"{out} holds another study ({', '.join(held)}; {why}): pass "
                      "--overwrite to replace it, or choose another --out")


def clear_results(out: Path) -> None:
    """Remove a previous study's results (its chunks stay: they are keyed by content and
    only ever reused by the runs they hold)."""
    for name in RESULT_FILES:
        (out / name).unlink(missing_ok=True)
    for pattern in RESULT_PLOTS:
        for path in out.glob(pattern):
            path.unlink(missing_ok=True)


def write_spec(spec: StudySpec, path: Path) -> None:
    """``study.yaml``: the configuration; ``dwmr study DIR/study.yaml`` reruns it into DIR."""
    import yaml

    doc = {**spec.to_mapping(), "out": "."}
    header = ("# dwmr study configuration: `dwmr study THIS_FILE` reruns it into this folder\n"
              "# (only missing chunks are computed); `--out OTHER` elsewhere.\n")
    path.write_text(header + yaml.safe_dump(doc, sort_keys=False))
