"""A study's results: the rows of ``runs.csv`` (and ``runs.parquet``), the summary
statistics of ``summary.json``, where each controller breaks, and the worst runs' e(t)."""

from __future__ import annotations

import csv
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np

from dwmr_stsmc.analysis.study.spec import SEED_FIELD, Robots, StudySpec, Vary
from dwmr_stsmc.core.errors import DwmrError

# The metrics summarised per controller (core/metrics.py keys; median, p95, max).
SUMMARY_METRICS = ("e_rms", "theta_rms", "e_ss", "theta_ss", "e_max", "theta_max",
                   "settling_s", "tv_v", "tv_w", "chatter_power_v", "chatter_power_w",
                   "effort_v_rms", "effort_w_rms", "torque_saturated_s", "held_ticks",
                   "slowed_ticks")
# Where a controller breaks: the p95 of e_rms above this (README, Robustness), m.
BREAK_E_RMS = 0.05


@lru_cache(maxsize=1)
def metric_kinds() -> dict[str, type]:
    """The metrics of a run, in the engine's order, with their Python types (float, int,
    bool): from one run of 30 ms through the batch engine, what every run returns."""
    from dwmr_stsmc.core.batch import run_chunk
    from dwmr_stsmc.core.run_config import RunConfig

    (metrics,) = run_chunk([RunConfig.of("C1", "stsmc", duration=0.03)])
    return {name: type(value) for name, value in metrics.items()}


_DTYPES = {bool: np.bool_, int: np.int64, float: np.float64}


def metric_dtype(kind: type):
    return _DTYPES.get(kind, np.float64)


def seed_column(spec: StudySpec, robots: Robots, variant) -> np.ndarray:
    """Per robot, the odometry-noise seed its runs with ``variant`` had (the ``seed``
    column): the variant's, a grid's or ``--set``'s if given, else the robot's own."""
    if SEED_FIELD in variant.settings_dict:
        return np.full(len(robots), variant.settings_dict[SEED_FIELD])
    if any(v.name == SEED_FIELD for v in spec.vary):
        return robots.column(SEED_FIELD)
    if SEED_FIELD in dict(spec.settings):
        return np.full(len(robots), dict(spec.settings)[SEED_FIELD])
    return np.tile(robots.seeds, robots.cells)


class RunTable:
    """The rows of ``runs.csv`` as numbers: one array per metric over every row, the robots'
    varied values and seeds once (:class:`~dwmr_stsmc.analysis.study.spec.Robots`); a row's
    trajectory and controller follow from its place. Rows go by trajectory, controller,
    robot, so each (trajectory, controller) is one slice of every array."""

    def __init__(self, spec: StudySpec, robots: Robots, kinds: dict[str, type]) -> None:
        self.spec, self.robots = spec, robots
        self.names = list(kinds)
        self.columns = {name: np.zeros(spec.total, dtype=metric_dtype(kind))
                        for name, kind in kinds.items()}

    def put(self, start: int, metrics: Sequence[dict]) -> None:
        """The metrics of the rows from ``start`` (one chunk's)."""
        stop = start + len(metrics)
        for name, column in self.columns.items():
            column[start:stop] = [m[name] for m in metrics]

    def group(self, trajectory: str, label: str) -> slice:
        t = self.spec.trajectories.index(trajectory)
        c = [v.label for v in self.spec.controllers].index(label)
        start = (t * len(self.spec.controllers) + c) * self.spec.robots
        return slice(start, start + self.spec.robots)

    def groups(self):
        """``(trajectory, variant, slice)`` of every group of rows, in row order."""
        for trajectory in self.spec.trajectories:
            for variant in self.spec.controllers:
                yield trajectory, variant, self.group(trajectory, variant.label)

    def values(self, name: str, trajectory: str, label: str) -> np.ndarray:
        """Metric ``name`` of one trajectory and controller, in robot order."""
        return self.columns[name][self.group(trajectory, label)]

    def pooled(self, name: str, label: str) -> np.ndarray:
        """Metric ``name`` of one controller over every trajectory."""
        return np.concatenate([self.values(name, t, label) for t in self.spec.trajectories])


def write_runs(table: RunTable, out: Path, *, block: int = 65536) -> list[str]:
    """``runs.csv`` (floats to the last digit, ``nan`` for NaN, ``True``/``False``), and
    ``runs.parquet`` when pyarrow is installed: columns ``run``, ``controller``,
    ``trajectory``, ``seed``, each varied field (its column name), then every metric. Both
    are written ``block`` rows at a time. The files written."""
    spec, robots = table.spec, table.robots
    names = ["run", "controller", "trajectory", "seed", *(v.column for v in spec.vary),
             *table.names]
    varied = [robots.column(v.name) for v in spec.vary]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pa = pq = None
    written = ["runs.csv"]
    parquet = None
    try:
        with open(out / "runs.csv", "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(names)
            for trajectory, variant, rows in table.groups():
                seeds = seed_column(spec, robots, variant)
                for a in range(0, spec.robots, block):
                    b = min(a + block, spec.robots)
                    n = b - a
                    cols = [list(range(a, b)), [variant.label] * n, [trajectory] * n,
                            seeds[a:b].tolist(), *(x[a:b].tolist() for x in varied),
                            *(table.columns[m][rows.start + a:rows.start + b].tolist()
                              for m in table.names)]
                    writer.writerows(zip(*cols, strict=True))
                    if pa is not None:
                        part = pa.table(dict(zip(names, cols, strict=True)))
                        if parquet is None:
                            parquet = pq.ParquetWriter(out / "runs.parquet", part.schema)
                        parquet.write_table(part.cast(parquet.schema))
    finally:
        if parquet is not None:
            parquet.close()
    return written + (["runs.parquet"] if parquet is not None else [])


def stats(values) -> dict:
    """``median``, ``p95``, ``max`` of the finite values (``None`` when there are none)."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(np.max(a))}


def controller_stats(column) -> dict:
    """Statistics of one controller's rows: ``column(name)`` gives a metric's values."""
    out = {}
    for name in SUMMARY_METRICS:
        values = column(name)
        if values is not None:
            out[name] = stats(values)
    out["diverged"] = int(np.count_nonzero(column("diverged")))
    settling = column("settling_s")
    if settling is not None:
        out["settling_s"]["unsettled"] = int(np.count_nonzero(np.isnan(settling)))
    return out


def summarize_study(spec: StudySpec, table: RunTable) -> dict:
    """``{"runs": robots per trajectory and controller, "controllers": {label: stats over
    every trajectory}, "by_trajectory": {traj: {label: stats}}, "grid": breaking points}``."""
    def of(trajectory=None, label=None):
        def column(name):
            if name not in table.columns:
                return None
            return (table.pooled(name, label) if trajectory is None
                    else table.values(name, trajectory, label))
        return column

    labels = [v.label for v in spec.controllers]
    summary = {"runs": spec.robots, "rows": spec.total,
               "trajectories": list(spec.trajectories),
               "controllers": {label: controller_stats(of(label=label)) for label in labels},
               "by_trajectory": {traj: {label: controller_stats(of(traj, label))
                                        for label in labels}
                                 for traj in spec.trajectories},
               "varied": {v.column: (list(v.values) if v.is_grid else [v.low, v.high])
                          for v in spec.vary},
               "config": spec.to_mapping()}
    grids = [v for v in spec.vary if v.is_grid]
    if grids:
        summary["grid"] = breaking_points(grids, table)
    return summary


def breaking_points(grids: Sequence[Vary], table: RunTable) -> dict:
    """Per grid field, trajectory and controller: p95 of e_rms at each value (pooled over
    the other fields) and ``breaks_at``, the smallest value at which it exceeds
    :data:`BREAK_E_RMS` (``None``: never within the grid)."""
    out: dict = {}
    for v in grids:
        values = sorted(set(v.values), key=_order)
        index = table.robots.grid_index(v.name)
        at = {x: np.isin(index, [k for k, y in enumerate(v.values) if y == x]) for x in values}
        field_out: dict = {}
        for traj, variant, _ in table.groups():
            e = table.values("e_rms", traj, variant.label)
            p95 = [stats(e[at[x]])["p95"] for x in values]
            breaks = next((x for x, p in zip(values, p95, strict=True)
                           if p is not None and p > BREAK_E_RMS), None)
            field_out.setdefault(traj, {})[variant.label] = {"values": values,
                                                             "e_rms_p95": p95,
                                                             "breaks_at": breaks}
        out[v.column] = field_out
    return out


def _order(value):
    return (0, value) if isinstance(value, (int, float)) else (1, str(value))


def worst_histories(table: RunTable, plant: str = "emulated", world: tuple = ()) -> dict:
    """Per trajectory and controller, its worst run (largest e_rms; NaN counts as worst),
    run again through the scalar closed loop on ``plant`` (on ``world``) for its e(t)."""
    spec, robots = table.spec, table.robots
    out: dict = {}
    for traj, variant, rows in table.groups():
        e = table.columns["e_rms"][rows]
        i = int(np.argmax(np.where(np.isnan(e), np.inf, e)))
        robot = robots.robot(i)
        (exp,) = spec.experiments(robots, rows.start + i, rows.start + i + 1)
        entry = {"run": robot.run, "e_rms": float(e[i]),
                 "diverged": bool(table.columns["diverged"][rows.start + i]),
                 "values": {spec_column(spec, k): v for k, v in robot.values.items()},
                 "seed": exp.uncertainty.seed}
        try:
            result = exp.run() if plant == "emulated" else _run_on(exp, plant, world)
            entry["history"] = (result.column("t") - result.column("t")[0],
                                np.hypot(result.column("x_e"), result.column("y_e")))
        except DwmrError as err:   # a run the scalar loop refuses (non-finite state)
            entry["note"] = str(err)
        out.setdefault(traj, {})[variant.label] = entry
    return out


def _run_on(exp, plant: str, world: tuple):
    from dwmr_stsmc.plants import run
    from dwmr_stsmc.plants.mujoco import World

    return run(exp, plant, World(**dict(world)))


def spec_column(spec: StudySpec, qualified: str) -> str:
    for v in spec.vary:
        if v.name == qualified:
            return v.column
    return qualified
