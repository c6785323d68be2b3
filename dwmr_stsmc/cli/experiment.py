"""``dwmr experiment``: the paper's experiments through ROS, in sim time, with figures.

Runs each trajectory and controller asked for (default: the paper's C1 and C2 with STSMC and
FOSMC-BL) through the nodes (:mod:`dwmr_stsmc.analysis.ros_run`), with any field of the
run configuration set by ``--set NAME=VALUE`` (``dwmr fields`` lists them), records each
to MCAP and evaluates the bag. Output folder: ``OUT/<run>/`` with the bag, the node logs
and ``figures.json``; ``OUT/plots/`` with the plots. Prints Table 1 beside the paper and
the offline core (with the same settings), or with ``--json`` the figures (a list for
several runs). A run folder that already holds a run is refused before anything starts, in
one line; ``--overwrite`` replaces it. Runs of other names beside it are kept.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from dwmr_stsmc.analysis.ros_run import (
    START_TIME,
    ExperimentError,
    RunSpec,
    check_out,
    run_experiment,
)
from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.cli.options import add_settings_argument, settings_from_args
from dwmr_stsmc.core import paper
from dwmr_stsmc.core.controllers import CONTROLLER_KINDS, check_k2_direction, controller_kind
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.plants import check_plant

DEFAULT_TRAJECTORIES = paper.TRAJECTORIES
DEFAULT_CONTROLLERS = paper.CONTROLLERS


# --- the command -----------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectory", action="append", metavar="NAME",
                        help="C1, C2, figure8, ... (repeatable; default: C1 and C2)")
    parser.add_argument("--controller", action="append", metavar="KIND",
                        help=f"{', '.join(CONTROLLER_KINDS)} (repeatable; default: stsmc and "
                             "fosmc_bl)")
    parser.add_argument("--profile", default="nominal", choices=tuple(PROFILES),
                        help="uncertainty profile of the simulated Powerbot")
    parser.add_argument("--plant", default="emulated",
                        help="the simulator's body: emulated (the default) or mujoco")
    parser.add_argument("--world", default="", metavar="FILE",
                        help="with --plant mujoco: the floor, a YAML file of World fields")
    parser.add_argument("--duration", type=float, default=60.0, help="s of sim time per run")
    parser.add_argument("--out", default="out", help="output folder (default: out); a run "
                                                     "folder in it that holds a previous run "
                                                     "is refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the runs of the same names already in --out")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--predict", action=argparse.BooleanOptionalAction, default=True,
                        help="controller predicts the pose to the control instant")
    parser.add_argument("--free-run", action="store_true",
                        help="no lockstep: the clock runs at --rtf regardless of the controller")
    parser.add_argument("--rtf", type=float, default=None,
                        help="real-time factor (default: as fast as possible in lockstep, 1 "
                             "with --free-run)")
    add_settings_argument(parser)
    parser.add_argument("--dist-stop", type=float, default=0.0, metavar="M",
                        help="controller's safety stop distance, m (default 0: off, as in the "
                             "offline core, so a diverging run is measured, not stopped)")
    parser.add_argument("--compare", action=argparse.BooleanOptionalAction, default=True,
                        help="also run the offline core and print its figures beside")
    parser.add_argument("--timeout", type=float, default=None, help="wall s per run")
    parser.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                        help="write e(t), theta_e(t), path and command plots to OUT/plots")
    parser.add_argument("--allow-timeouts", action="store_true",
                        help="a lockstep run in which the simulator advanced without the "
                             "controller's command is a warning, not an error (its figures "
                             "are then not the offline core's)")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="runs at once, each in a ROS domain of its own (default: the "
                             "machine's cores, at most the number of runs; lockstep figures "
                             "do not depend on it)")


def specs_from_args(args: argparse.Namespace) -> list[RunSpec]:
    """The runs asked for, every option checked before anything starts."""
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be > 0, got {args.duration}")
    kinds = [controller_kind(k) for k in args.controller or DEFAULT_CONTROLLERS]
    trajectories = args.trajectory or list(DEFAULT_TRAJECTORIES)
    settings = settings_from_args(args)
    if not args.predict:
        settings["run.predict"] = False
    rtf = args.rtf if args.rtf is not None else (1.0 if args.free_run else 0.0)
    if args.free_run and rtf <= 0:
        raise ConfigError("--free-run needs --rtf > 0")
    if not (args.dist_stop >= 0 and math.isfinite(args.dist_stop)):
        raise ConfigError(f"--dist-stop must be >= 0, got {args.dist_stop}")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    plant = check_plant(args.plant)
    if args.world:
        if plant != "mujoco":
            raise ConfigError("--world needs --plant mujoco")
        from dwmr_stsmc.plants.mujoco import load_world

        load_world(args.world)   # a bad file is refused here, not by a node that fails
    if plant == "mujoco":
        from dwmr_stsmc.plants.mujoco import check_engine

        check_engine()
    specs = []
    for name, kind in itertools.product(trajectories, kinds):
        exp = RunConfig.of(name, kind, args.profile, args.duration, settings=settings)
        traj = exp.trajectory.build()     # TrajectoryError names the known shapes
        if exp.controller != "kanayama":  # refused here, not by a node that fails to start
            check_k2_direction(exp.gains.k2, traj.direction, exp.gains.k2_sign_rule)
        specs.append(RunSpec(exp, lockstep=not args.free_run, real_time_factor=rtf,
                             dist_stop=args.dist_stop, plant=plant, world=args.world))
    return specs


def _table(rows: list[dict]) -> str:
    head = f"{'trajectory':10s} {'controller':10s} {'profile':8s} {'e_rms m':>10s} " \
           f"{'theta_rms':>10s} {'e_ss m':>10s} {'theta_ss':>10s} {'rtf':>6s}"
    lines = [head]
    for r in rows:
        lines.append(f"{r['trajectory']:10s} {r['controller']:10s} {r['profile']:8s} "
                     f"{r['e_rms']:10.4g} {r['theta_rms']:10.4g} {r['e_ss']:10.4g} "
                     f"{r['theta_ss']:10.4g} {r['rtf']:6.1f}")
        if "core" in r:
            c = r["core"]
            lines.append(f"{'':10s} {'(core)':10s} {'':8s} {c['e_rms']:10.4g} "
                         f"{c['theta_rms']:10.4g} {c['e_ss']:10.4g} {c['theta_ss']:10.4g}")
    return "\n".join(lines)


def _table1(rows: list[dict]) -> str | None:
    """Table 1's layout, ROS (from the bags) beside the paper and the offline core, when the
    rows hold the paper's cells."""
    from dwmr_stsmc.cli.table import format_table1, paper_column

    cells = {(r["trajectory"], r["controller"]): r for r in rows}
    trajs = [t for t in paper.TRAJECTORIES if any((t, c) in cells for c in paper.CONTROLLERS)]
    if not trajs:
        return None

    def value(kind, core):
        def cell(traj, key):
            row = cells.get((traj, kind))
            if row is None or (core and "core" not in row):
                return f"{'-':>10}"
            return f"{(row['core'] if core else row)[key]:10.4g}"
        return cell

    columns = []
    for kind, tag in zip(paper.CONTROLLERS, ("BL", "ST"), strict=True):
        columns += [paper_column(kind, tag, 10, ".4g"), (f"ROS {tag}", 10, value(kind, False)),
                    (f"core {tag}", 10, value(kind, True))]
    plant = rows[0].get("plant", "emulated")
    offline = "offline core" if plant == "emulated" else f"offline, {plant} plant"
    return format_table1(f"Table 1: paper (real Powerbot) / ROS run from the bag / {offline}",
                         columns, trajectories=trajs)


class _Places:
    """The ``--jobs`` places for runs' nodes, taken in the order the runs were asked for and
    given back when a run's nodes stop, so that the next run starts while that one's bag is
    evaluated (the evaluation had left a core idle for 2 s between the demo's pairs)."""

    def __init__(self, jobs: int, cancel) -> None:
        self._free, self._next, self._cancel = jobs, 1, cancel
        self._changed = threading.Condition()

    @contextlib.contextmanager
    def place(self, i: int, announce):
        with self._changed:
            self._changed.wait_for(lambda: self._next == i and self._free > 0)
            self._free -= 1
            self._next += 1
            if self._cancel is None or not self._cancel.is_set():
                announce()                  # in order
            self._changed.notify_all()
        try:
            if self._cancel is not None and self._cancel.is_set():
                raise KeyboardInterrupt
            yield
        finally:
            with self._changed:
                self._free += 1
                self._changed.notify_all()


def _run_one(i: int, count: int, spec: RunSpec, args, log, cancel, zygote,
             places: _Places) -> dict:
    def announce():
        log(f"[{i}/{count}] {spec.name}: {spec.duration:g} s of sim time "
            f"({'lockstep' if spec.lockstep else f'rtf {spec.real_time_factor:g}'}, "
            f"profile {spec.experiment.profile})")

    row = run_experiment(spec, args.out, timeout=args.timeout, log=log, plots=args.plots,
                         overwrite=args.overwrite, cancel=cancel, zygote=zygote,
                         slot=places.place(i, announce))
    if args.compare:
        core = spec.offline_metrics()
        row["core"] = {k: core[k] for k in ("e_rms", "theta_rms", "e_ss", "theta_ss")}
    log(f"[{i}/{count}] {spec.name}: e_rms {row['e_rms']:.4g} m, theta_rms "
        f"{row['theta_rms']:.4g} rad, {row['wall_s']:.1f} s wall (rtf {row['rtf']:.1f}), "
        f"bag {row['bag']}")
    if spec.lockstep and row.get("lockstep_timeouts"):
        first = row.get("lockstep_timeout_first_s")
        at = ("" if first is None else
              f", first at t = {first:.3f} s of sim time ({first - START_TIME:.3f} s into the run)")
        what = (f"the simulator advanced {row['lockstep_timeouts']:g} time(s) without the "
                f"controller's command{at}: this run is not the lockstep the offline core "
                "computes")
        if not args.allow_timeouts:
            # Every instant reaches the controller (reliable /clock and odometry): a timeout
            # is a controller that did not answer within the simulator's wait.
            raise ExperimentError(f"{spec.name}: lockstep timeout: {what} (bag and figures "
                                  f"in {Path(row['out'])}; --allow-timeouts keeps such a run)")
        log(f"[{i}/{count}] {spec.name}: warning: {what}, and its figures may differ from the "
            "core's")
    if row.get("recorder_dropped"):
        log(f"[{i}/{count}] {spec.name}: warning: the recorder missed "
            f"{row['recorder_dropped']} messages (a machine too busy for --jobs "
            f"{args.jobs or 'default'}?); the bag's metadata.yaml lists them per topic")
    return row


def _run_all(specs: list[RunSpec], args, log, jobs: int, zygote=None) -> list[dict]:
    """Every run, ``jobs`` at once (threads: each run's work is in its node processes),
    rows in the order asked for. A failed run or Ctrl-C stops the others' nodes too."""
    cancel = threading.Event()
    count = len(specs)
    places = _Places(jobs, cancel)
    if jobs == 1:
        return [_run_one(i, count, spec, args, log, None, zygote, places)
                for i, spec in enumerate(specs, 1)]
    # A thread a run (each waits for a place for its nodes), at most two evaluating at once
    # beside the runs: the evaluation is the only work in this process.
    with ThreadPoolExecutor(max_workers=min(count, 2 * jobs), thread_name_prefix="run") as pool:
        futures = [pool.submit(_run_one, i, count, spec, args, log, cancel, zygote, places)
                   for i, spec in enumerate(specs, 1)]
        try:
            return [f.result() for f in futures]
        except BaseException:
            cancel.set()
            for f in futures:
                f.cancel()
            raise


def run(args: argparse.Namespace) -> int:
    from dwmr_stsmc.ros.process.procs import Zygote
    from dwmr_stsmc.ros.process.rosenv import isolate_this_process

    specs = specs_from_args(args)
    check_out(args.out, specs, overwrite=args.overwrite)   # before anything starts
    isolate_this_process()

    def log(text):
        sys.stderr.write(text + "\n")       # one write: runs log from several threads
        sys.stderr.flush()

    jobs = min(len(specs), args.jobs or os.cpu_count() or 1)
    # The node processes are forked from one that has imported them: 0.4-0.6 s of CPU
    # less for each of a run's four.
    with Zygote() as zygote:
        rows = _run_all(specs, args, log, jobs, zygote)
    if args.json:
        print(dumps(rows[0] if len(rows) == 1 else rows, indent=2))
        return 0
    print(_table(rows))
    table1 = _table1(rows) if args.profile == "nominal" else None
    if table1:
        print()
        print(table1)
    if args.plots:
        print(f"\nplots in {Path(args.out) / 'plots'}; bags under {args.out}/<run>/bag "
              "(dwmr eval reads them)")
    return 0


__all__ = ["add_arguments", "run", "specs_from_args"]
