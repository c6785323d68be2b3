"""A study's results: the rows of ``runs.csv`` (and ``runs.parquet``), the summary
statistics of ``summary.json``, where each controller breaks, and the worst runs' e(t)."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from dwmr_stsmc.core.errors import DwmrError

from dwmr_stsmc.analysis.study.spec import StudySpec, Vary

# The metrics summarised per controller (core/metrics.py keys; median, p95, max).
SUMMARY_METRICS = ("e_rms", "theta_rms", "e_ss", "theta_ss", "e_max", "theta_max",
                   "settling_s", "tv_v", "tv_w", "chatter_power_v", "chatter_power_w",
                   "effort_v_rms", "effort_w_rms", "torque_saturated_s")
# Where a controller breaks: the p95 of e_rms above this (README, Robustness), m.
BREAK_E_RMS = 0.05


def study_table(rows, metrics, spec: StudySpec) -> dict[str, list]:
    """Columns of ``runs.csv`` by name: ``run``, ``controller``, ``trajectory``, ``seed``,
    each varied field (its column name), then every metric."""
    names = list(metrics[0]) if metrics else []
    columns: dict[str, list] = {"run": [], "controller": [], "trajectory": [], "seed": []}
    for v in spec.vary:
        columns[v.column] = []
    for name in names:
        columns.setdefault(name, [])
    for (traj, variant, robot, exp), m in zip(rows, metrics):
        columns["run"].append(robot.run)
        columns["controller"].append(variant.label)
        columns["trajectory"].append(traj)
        columns["seed"].append(exp.uncertainty.seed)
        for v in spec.vary:
            columns[v.column].append(robot.values[v.name])
        for name in names:
            columns[name].append(m[name])
    return columns


def write_runs(table: dict[str, list], out: Path) -> list[str]:
    """``runs.csv`` (floats to the last digit, ``nan`` for NaN, ``True``/``False``), and
    ``runs.parquet`` when pyarrow is installed. The files written."""
    names = list(table)
    rows = zip(*(table[n] for n in names))
    with open(out / "runs.csv", "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        writer.writerows(rows)
    written = ["runs.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    pq.write_table(pa.table({n: table[n] for n in names}), out / "runs.parquet")
    return written + ["runs.parquet"]


def stats(values) -> dict:
    """``median``, ``p95``, ``max`` of the finite values (``None`` when there are none)."""
    a = np.asarray([v for v in values if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(np.max(a))}


def controller_stats(metrics: list[dict]) -> dict:
    out = {}
    for name in SUMMARY_METRICS:
        if metrics and name in metrics[0]:
            out[name] = stats(m[name] for m in metrics)
    out["diverged"] = int(sum(bool(m["diverged"]) for m in metrics))
    if metrics and "settling_s" in metrics[0]:
        out["settling_s"]["unsettled"] = int(sum(math.isnan(m["settling_s"]) for m in metrics))
    return out


def summarize_study(spec: StudySpec, rows, metrics) -> dict:
    """``{"runs": robots per trajectory and controller, "controllers": {label: stats over
    every trajectory}, "by_trajectory": {traj: {label: stats}}, "grid": breaking points}``."""
    by: dict = {}
    pooled: dict = {}
    for (traj, variant, _, _), m in zip(rows, metrics):
        by.setdefault(traj, {}).setdefault(variant.label, []).append(m)
        pooled.setdefault(variant.label, []).append(m)
    summary = {"runs": spec.robots, "rows": len(metrics),
               "trajectories": list(spec.trajectories),
               "controllers": {label: controller_stats(ms) for label, ms in pooled.items()},
               "by_trajectory": {traj: {label: controller_stats(ms) for label, ms in d.items()}
                                 for traj, d in by.items()},
               "varied": {v.column: (list(v.values) if v.is_grid else [v.low, v.high])
                          for v in spec.vary},
               "config": spec.to_mapping()}
    grids = [v for v in spec.vary if v.is_grid]
    if grids:
        summary["grid"] = breaking_points(grids, rows, metrics)
    return summary


def breaking_points(grids: Sequence[Vary], rows, metrics) -> dict:
    """Per grid field, trajectory and controller: p95 of e_rms at each value (pooled over
    the other fields) and ``breaks_at``, the smallest value at which it exceeds
    :data:`BREAK_E_RMS` (``None``: never within the grid)."""
    out: dict = {}
    for v in grids:
        values = sorted(set(v.values), key=_order)
        per: dict = {}
        for (traj, variant, robot, _), m in zip(rows, metrics):
            per.setdefault(traj, {}).setdefault(variant.label, {}).setdefault(
                robot.values[v.name], []).append(m["e_rms"])
        field_out: dict = {}
        for traj, by_label in per.items():
            for label, by_value in by_label.items():
                p95 = [stats(by_value.get(x, []))["p95"] for x in values]
                breaks = next((x for x, p in zip(values, p95)
                               if p is not None and p > BREAK_E_RMS), None)
                field_out.setdefault(traj, {})[label] = {"values": values, "e_rms_p95": p95,
                                                         "breaks_at": breaks}
        out[v.column] = field_out
    return out


def _order(value):
    return (0, value) if isinstance(value, (int, float)) else (1, str(value))


def worst_histories(rows, metrics, spec: StudySpec) -> dict:
    """Per trajectory and controller, its worst run (largest e_rms; NaN counts as worst),
    run again through the scalar closed loop for its e(t)."""
    worst: dict = {}
    for i, ((traj, variant, robot, exp), m) in enumerate(zip(rows, metrics)):
        value = m["e_rms"]
        score = math.inf if value is None or math.isnan(value) else value
        best = worst.setdefault(traj, {}).get(variant.label)
        if best is None or score > best[0]:
            worst[traj][variant.label] = (score, i)
    out: dict = {}
    for traj, by in worst.items():
        for label, (_, i) in by.items():
            _, variant, robot, exp = rows[i]
            entry = {"run": robot.run, "e_rms": metrics[i]["e_rms"],
                     "diverged": bool(metrics[i]["diverged"]),
                     "values": {spec_column(spec, k): v for k, v in robot.values.items()},
                     "seed": exp.uncertainty.seed}
            try:
                result = exp.run()
                entry["history"] = (result.column("t") - result.column("t")[0],
                                    np.hypot(result.column("x_e"), result.column("y_e")))
            except DwmrError as err:   # a run the scalar loop refuses (non-finite state)
                entry["note"] = str(err)
            out.setdefault(traj, {})[label] = entry
    return out


def spec_column(spec: StudySpec, qualified: str) -> str:
    for v in spec.vary:
        if v.name == qualified:
            return v.column
    return qualified
