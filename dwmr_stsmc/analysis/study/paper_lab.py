"""The search that found the ``paper_lab`` profile (:data:`dwmr_stsmc.core.plant.PROFILES`).

    python -m dwmr_stsmc.analysis.study.paper_lab --out DIR
        [--trials 2048] [--parallel 64] [--seed 0]

Wanted: one uncertainty setting under which the simulated STSMC and FOSMC-BL (the paper's
gains, the package's options) both land within 15 % of the paper's real-robot Table 1, in
all eight cells. A candidate is a setting of the fields of :data:`SEARCH` (each rounded to
three significant digits, so the values found are the values run) with the odometry-noise
seed fixed; it is scored by Table 1's four runs of 60 s through the batch engine, as its
worst cell ``max |log(sim / paper)|``. The search (:func:`search`) is a seeded
(1 + lambda) evolution strategy: a uniform first round, then rounds of Gaussian steps
around the best so far; each round's candidates run together in chunks on the local pool or
a Dask cluster, like a study's. It stops at ``--trials`` or at the first round whose best is
within 15 %. Every candidate is in ``DIR/trials.csv``. (Optuna's TPE, tried first, did
worse on this 15-dimensional, sharply curved score: 51 % off after 2,048 candidates.)

Every error of the simulation but the odometry's drifts is the same in metres on C1 and C2
(both circles have a radius of 1.59 m), while the paper's are twice as large on C2 (which
runs twice as fast); only the command latency near its margin and the drifts (wheel slip,
a mis-calibrated radius or track: an error that grows with the distance driven) scale with
the speed. The drifts are searched at a thousandth at most.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis import strict_json
from dwmr_stsmc.core import paper
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.run_config import RunConfig, field_named

# The fields searched and their ranges: a Powerbot in a lab, from nominal to beyond
# "harsh". Commands reach the motors in the next SIP cycle (the robot's 100 ms cycle), so the
# command latency goes up to a little more than the 100 ms cycle.
SEARCH = (
    ("payload", 0.0, 100.0), ("odom_period", 0.005, 0.1), ("command_latency", 0.0, 0.12),
    ("actuator_lag", 0.0, 0.05), ("disturbance_force", 0.0, 60.0),
    ("disturbance_moment", 0.0, 10.0), ("disturbance_freq", 0.0, 0.5),
    ("odom_noise_xy", 0.0, 0.005), ("odom_noise_theta", 0.0, 0.005),
    ("friction_coulomb", 0.0, 60.0), ("friction_viscous", 0.0, 30.0),
    ("start_offset_x", -0.05, 0.05), ("start_offset_y", -0.05, 0.05),
    ("start_offset_theta", -0.05, 0.05), ("torque_reduction", 0.0, 0.3),
    # The odometry's drifts at a thousandth at most: their error grows with the distance
    # driven (C2 drives twice C1's), a few mm over a 60 s run, within what the paper's
    # figures show as converged.
    ("wheel_slip", 0.0, 0.001), ("odom_radius_error", -0.001, 0.001),
    ("odom_track_error", -0.001, 0.001),
)
TOLERANCE = 0.15
CELLS = tuple((traj, kind, key) for traj in paper.TRAJECTORIES for kind in paper.CONTROLLERS
              for key in ("e_rms", "theta_rms"))


def ratios(metrics: dict) -> dict:
    """``{(traj, kind, key): sim / paper}`` from ``{(traj, kind): metrics}``."""
    return {(t, k, key): metrics[(t, k)][key] / paper.TABLE1[t][k][key] for t, k, key in CELLS}


def score(r: dict) -> float:
    """The worst cell: ``max |log(ratio)|`` (within 15 % needs ``|ratio - 1| <= 0.15``)."""
    return max(abs(math.log(x)) if x > 0 and math.isfinite(x) else math.inf for x in r.values())


def within(r: dict, tolerance: float = TOLERANCE) -> bool:
    return all(abs(x - 1.0) <= tolerance for x in r.values())


def _round(value: float, digits: int = 3) -> float:
    return 0.0 if value == 0 else float(f"{value:.{digits}g}")


def table1_runs(values: dict, seed: int, *, duration: float = 60.0) -> dict:
    """Table 1's four runs under an uncertainty setting: ``{(traj, kind): RunConfig}``."""
    settings = {**{field_named(k).qualified: v for k, v in values.items()},
                "uncertainty.seed": seed}
    return {(t, k): RunConfig.of(t, k, "nominal", duration, settings=settings)
            for t in paper.TRAJECTORIES for k in paper.CONTROLLERS}


def check_profile(values: dict, seed: int, *, duration: float = 60.0) -> dict:
    """Table 1's eight cells under an uncertainty setting, through the batch engine:
    ``{(traj, kind, key): sim / paper}``."""
    from dwmr_stsmc.core.batch import run_batch

    exps = table1_runs(values, seed, duration=duration)
    return ratios(dict(zip(exps, run_batch(list(exps.values())).metrics, strict=True)))


def search(out: Path, *, trials: int = 2048, parallel: int = 64, seed: int = 0,
           noise_seed: int = 1, workers: int | None = None, scheduler: str | None = None,
           progress=None) -> dict:
    """A (1 + lambda) evolution strategy: a first round of ``4 * parallel`` candidates
    uniform on :data:`SEARCH`, then rounds of ``parallel`` Gaussian steps around the best
    so far (``step`` of each range, halved after a round without improvement), all drawn
    from one seeded generator; stops at ``trials`` or once a candidate is within 15 %."""
    from dwmr_stsmc.analysis.batch_pool import chunk_size, engine_task, open_backend

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.Generator(np.random.PCG64(seed))
    lows = np.array([lo for _, lo, _ in SEARCH])
    highs = np.array([hi for _, _, hi in SEARCH])
    names = [n for n, _, _ in SEARCH]
    rows: list[dict] = []
    best, step = None, 0.1
    with open_backend(workers=workers, scheduler=scheduler) as backend:
        while len(rows) < trials:
            count = min(4 * parallel if best is None else parallel, trials - len(rows))
            if best is None:
                points = rng.uniform(lows, highs, size=(count, len(names)))
            else:
                centre = np.array([best["values"][n] for n in names])
                points = centre + rng.normal(0.0, step, size=(count, len(names))) * (highs - lows)
                points = np.clip(points, lows, highs)
            batch = []
            for point in points:
                values = {n: _round(float(x)) for n, x in zip(names, point, strict=True)}
                batch.append((values, table1_runs(values, noise_seed)))
            runs = [exp for _, exps in batch for exp in exps.values()]
            size = chunk_size(len(runs), backend.workers)
            chunks = [runs[i:i + size] for i in range(0, len(runs), size)]
            parts: list = [None] * len(chunks)

            def keep(i, metrics, parts=parts):
                parts[i] = metrics

            backend.run(engine_task, chunks, keep, engine="batch")
            metrics = iter(m for part in parts for m in part)
            improved = False
            for values, exps in batch:
                r = ratios({key: next(metrics) for key in exps})
                row = {"number": len(rows), "score": score(r), **values,
                       **{"/".join(c): r[c] for c in CELLS}}
                rows.append(row)
                if best is None or row["score"] < best["score"]:
                    best = {"score": row["score"], "values": values, "ratios": r,
                            "number": row["number"]}
                    improved = True
            if not improved:
                step *= 0.5
            if progress is not None:
                progress.write(f"paper_lab: {len(rows)}/{trials} candidates, the best's worst "
                               f"cell off by {math.exp(best['score']) - 1:.1%}, step {step:g}\n")
                progress.flush()
            if within(best["ratios"]):
                break
    _write_rows(rows, out / "trials.csv")
    values = best["values"]
    checked = check_profile(values, noise_seed)
    result = {"values": values, "seed": noise_seed,
              "ratios": {"/".join(c): checked[c] for c in CELLS},
              "within_15pct": within(checked), "score": score(checked),
              "candidates": len(rows), "trial": best["number"], "search_seed": seed}
    (out / "paper_lab.json").write_text(strict_json.dumps(result, indent=2))
    return result


def _write_rows(rows, path: Path) -> None:
    import csv

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dwmr_stsmc.analysis.study.paper_lab",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--trials", type=int, default=2048)
    parser.add_argument("--parallel", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampler")
    parser.add_argument("--noise-seed", type=int, default=1, help="the odometry noise's")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--scheduler", default=None)
    args = parser.parse_args(argv)
    try:
        result = search(Path(args.out), trials=args.trials, parallel=args.parallel,
                        seed=args.seed, noise_seed=args.noise_seed, workers=args.workers,
                        scheduler=args.scheduler, progress=sys.stderr)
    except DwmrError as err:
        print(f"paper_lab: error: {err}", file=sys.stderr)
        return 1
    print(strict_json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
