"""``dwmr bench study``: the batch engine against the scalar core, on a Monte Carlo set.

1,000 runs of 60 s (C2, STSMC) with harsh-class uncertainties sampled per run from a
seeded numpy Generator, run by the local process pool (:mod:`batch_pool`). Reports
``batch_1000x60s_s`` (wall time of the pool, median over ``--repeat``), ``scalar_60s_s``
(median of a sample of the same runs through ``RunConfig.run()``, one process, the same
invocation) and ``speedup_vs_scalar`` (runs x scalar_60s_s / batch time). Targets on the
2-core reference machine: batch at most 5 s, speed-up at least 25.

``dask_local_s``: the same runs, in the same chunks, through a Dask cluster of a scheduler and
2 single-threaded workers on 127.0.0.1 that the bench starts (:mod:`dask_local`; median
over ``--repeat``, after one untimed warm-up chunk that imports the core on the workers,
as a cluster that is already running has), each run checked bit for bit against the
pool's; the pool and the cluster run in turn, and ``dask_vs_pool`` is the median of each
cluster run's time over the pool run's before it: at most 1.5. ``--no-dask`` leaves it out.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dwmr_stsmc.cli.bench import add_json_option, report
from dwmr_stsmc.core.run_config import RunConfig

TARGETS = {"batch_1000x60s_s": 5.0, "speedup_vs_scalar": 25.0, "dask_vs_pool": 1.5}

# Sampling ranges of the harsh class: (field, low, high), uniform. The old fields span
# nominal to beyond the "harsh" profile (plant.PROFILES); the new ones plausible values
# for a Powerbot indoors (plant.Uncertainty's comments give the sources).
HARSH_CLASS = (
    ("payload", 0.0, 100.0),             # kg, Powerbot's maximum payload
    ("odom_period", 0.005, 0.1),         # s, every loop to the SIP default
    ("command_latency", 0.0, 0.05),      # s
    ("actuator_lag", 0.0, 0.03),         # s
    ("disturbance_force", 0.0, 30.0),    # N
    ("disturbance_moment", 0.0, 5.0),    # N m
    ("disturbance_freq", 0.0, 0.5),      # Hz
    ("odom_noise_xy", 0.0, 0.002),       # m
    ("odom_noise_theta", 0.0, 0.002),    # rad
    ("friction_coulomb", 0.0, 40.0),     # N, rolling resistance with payload
    ("friction_viscous", 0.0, 20.0),     # N s/m
    ("wheel_slip", 0.0, 0.03),
    ("odom_radius_error", -0.01, 0.01),
    ("odom_track_error", -0.01, 0.01),
    ("start_offset_x", -0.1, 0.1),       # m
    ("start_offset_y", -0.1, 0.1),       # m
    ("start_offset_theta", -0.1, 0.1),   # rad
    ("torque_reduction", 0.0, 0.3),
)


def harsh_class_experiments(runs: int, *, duration: float = 60.0, seed: int = 0,
                            trajectory: str = "C2", controller: str = "stsmc") -> list[RunConfig]:
    """``runs`` experiments with the harsh-class fields sampled per run (and a noise seed)."""
    rng = np.random.default_rng(seed)
    lows = np.array([low for _, low, _ in HARSH_CLASS])
    highs = np.array([high for _, _, high in HARSH_CLASS])
    values = rng.uniform(lows, highs, size=(runs, len(HARSH_CLASS)))
    seeds = rng.integers(0, 2 ** 31 - 1, size=runs)
    names = [name for name, _, _ in HARSH_CLASS]
    return [RunConfig.of(trajectory, controller, "nominal", duration,
                          settings={**{f"uncertainty.{n}": float(v)
                                       for n, v in zip(names, row, strict=True)},
                                    "uncertainty.seed": int(s)})
            for row, s in zip(values, seeds, strict=True)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_option(parser)
    parser.add_argument("--runs", type=int, default=1000, help="runs in the batch (1000)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (60)")
    parser.add_argument("--scalar-sample", type=int, default=7,
                        help="runs timed through the scalar core (7)")
    parser.add_argument("--repeat", type=int, default=3, help="batch repetitions (median)")
    parser.add_argument("--workers", type=int, default=None, help="pool processes (CPUs)")
    parser.add_argument("--chunk", type=int, default=None, help="runs per task")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampling (0)")
    parser.add_argument("--dask", action=argparse.BooleanOptionalAction, default=True,
                        help="also time a local Dask cluster of 2 workers (dask_local_s)")


def run_bench(args: argparse.Namespace) -> dict:
    from contextlib import nullcontext

    from dwmr_stsmc.analysis.batch_pool import BenchMismatch, chunk_size, default_workers, run_pool
    from dwmr_stsmc.cli.bench import check_options

    optional = {name: value for name, value in (("workers", args.workers), ("chunk", args.chunk))
                if value is not None}
    check_options(positive={"runs": args.runs, "duration": args.duration,
                            "scalar_sample": args.scalar_sample, "repeat": args.repeat,
                            **optional})
    exps = harsh_class_experiments(args.runs, duration=args.duration, seed=args.seed)
    workers = args.workers or default_workers()
    if args.dask:
        from dwmr_stsmc.analysis.dask_local import local_cluster
        cluster = local_cluster(2)
    else:
        cluster = nullcontext()
    batch, dask, metrics = [], [], None
    with cluster as address:
        if address:
            run_pool(exps[:1], scheduler=address, chunk=1)      # warm-up: imports
        # The pool and the cluster in turn, so that both see the same load on a shared machine.
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            metrics = run_pool(exps, workers=workers, chunk=args.chunk)
            batch.append(time.perf_counter() - t0)
            if address:
                t0 = time.perf_counter()
                got = run_pool(exps, scheduler=address,
                               chunk=args.chunk or chunk_size(len(exps), 2))
                dask.append(time.perf_counter() - t0)
                if [repr(m) for m in got] != [repr(m) for m in metrics]:
                    raise BenchMismatch("the Dask cluster's metrics differ from the pool's")
    step = max(1, args.runs // args.scalar_sample)
    sample = exps[::step][:args.scalar_sample]
    scalar = []
    for exp in sample:
        t0 = time.perf_counter()
        exp.run()
        scalar.append(time.perf_counter() - t0)
    key = f"batch_{args.runs}x{args.duration:g}s_s"
    skey = f"scalar_{args.duration:g}s_s"
    result = {key: float(np.median(batch)), f"{key[:-2]}_all_s": batch,
              skey: float(np.median(scalar)), "scalar_sample": len(sample),
              "workers": workers,
              "diverged": int(sum(bool(m["diverged"]) for m in metrics))}
    result["speedup_vs_scalar"] = args.runs * result[skey] / result[key]
    within = (key in TARGETS and result[key] <= TARGETS[key]
              and result["speedup_vs_scalar"] >= TARGETS["speedup_vs_scalar"])
    if dask:
        result["dask_local_s"] = float(np.median(dask))
        result["dask_local_all_s"] = dask
        # Each cluster run against the pool run just before it, the median of the ratios.
        result["dask_vs_pool"] = float(np.median(np.array(dask) / np.array(batch)))
        within = within and result["dask_vs_pool"] <= TARGETS["dask_vs_pool"]
    result["targets"] = TARGETS
    result["within_targets"] = within
    return result


def run(args) -> int:
    return report(run_bench(args), args.json)
