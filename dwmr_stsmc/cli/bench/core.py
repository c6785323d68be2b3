"""``dwmr bench core``: speed of one controller step and of a 60 s closed loop, no ROS.

Prints medians and p99s measured in this run. Targets on the 2-core reference machine:
a controller step at most 20 us, a 60 s closed loop at most 0.25 s (240x real time), and
the same closed loop on the MuJoCo plant at most 2 s (30x real time).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dwmr_stsmc.cli.bench import add_json_option, report
from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import CONTROLLER_KINDS, make_controller
from dwmr_stsmc.core.geometry import Pose, tracking_error
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.core.trajectories import make_trajectory

TARGETS = {"controller_step_us": 20.0, "closed_loop_60s_s": 0.25, "mujoco_60s_s": 2.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_option(parser)
    parser.add_argument("--steps", type=int, default=20000, help="controller steps per kind")
    parser.add_argument("--runs", type=int, default=7, help="60 s closed-loop runs")
    parser.add_argument("--mujoco-runs", type=int, default=3,
                        help="60 s closed-loop runs on the MuJoCo plant")


def _step_times_us(kind: str, steps: int) -> np.ndarray:
    """Wall time of each ``error (10) + step`` call, in microseconds, on C2 samples."""
    traj = make_trajectory("C2")
    ctrl = make_controller(kind)
    refs = [traj.sample(CONTROL_PERIOD * k) for k in range(steps)]
    rng = np.random.default_rng(0)
    poses = [Pose(r.x + float(dx), r.y + float(dy), r.theta + float(dth))
             for r, (dx, dy, dth) in zip(refs, rng.normal(0.0, 0.02, (steps, 3)), strict=True)]
    out = np.empty(steps)
    clock = time.perf_counter_ns
    for k in range(steps):
        t0 = clock()
        ctrl.step(tracking_error(poses[k], refs[k].pose), refs[k], CONTROL_PERIOD)
        out[k] = clock() - t0
    return out / 1e3


def run_bench(args: argparse.Namespace) -> dict:
    from dwmr_stsmc.cli.bench import check_options
    from dwmr_stsmc.plants import run as run_on

    check_options(positive={"steps": args.steps, "runs": args.runs,
                            "mujoco_runs": args.mujoco_runs})
    result: dict = {}
    per_kind = {kind: _step_times_us(kind, args.steps) for kind in CONTROLLER_KINDS}
    stsmc = per_kind["stsmc"]
    result["controller_step_us"] = float(np.median(stsmc))
    result["controller_step_p99_us"] = float(np.percentile(stsmc, 99))
    for kind, times in per_kind.items():
        result[f"{kind}_step_us"] = float(np.median(times))
    loops = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        RunConfig.of("C2", "stsmc", "harsh", 60.0).run()
        loops.append(time.perf_counter() - t0)
    result["closed_loop_60s_s"] = float(np.median(loops))
    result["closed_loop_60s_p99_s"] = float(np.percentile(loops, 99))
    result["closed_loop_realtime_factor"] = 60.0 / result["closed_loop_60s_s"]
    mujoco = []
    for _ in range(args.mujoco_runs):   # the model's build included: a run's whole cost
        t0 = time.perf_counter()
        run_on(RunConfig.of("C2", "stsmc", "harsh", 60.0), "mujoco")
        mujoco.append(time.perf_counter() - t0)
    result["mujoco_60s_s"] = float(np.median(mujoco))
    result["mujoco_realtime_factor"] = 60.0 / result["mujoco_60s_s"]
    result["targets"] = TARGETS
    result["within_targets"] = all(result[k] <= v for k, v in TARGETS.items())
    return result


def run(args) -> int:
    return report(run_bench(args), args.json)
