"""``dwmr experiment``: the paper's experiments through ROS, in sim time, with figures.

Each run starts the simulator, the reference and the controller as separate processes
(no ``ros2 launch`` needed) in an isolated environment (localhost discovery, a domain id
of its own), with the simulator owning the time in lockstep by default, so the figures do
not depend on how busy the machine is and equal the offline core's
(``core.closed_loop.Experiment``) to the rounding of the figures. The run:

1. simulator paused one control period before ``START_TIME``, robot on the trajectory's
   start pose; reference absolute from ``START_TIME``; controller on sim time, with its
   ``dist_stop`` off (``--dist-stop`` sets it) since the offline core has none;
2. once the controller reports (``/diagnostics``) that it holds the reference and the
   odometry, the simulator is unpaused, runs ``duration`` seconds and stops;
3. the recorder (started first, and waited for until it records every topic the
   evaluation needs) writes the run to ``OUT/<run>/bag`` (rosbag2, MCAP); the nodes are
   stopped (SIGINT; the controller's last word is a zero command, the recorder closes the
   bag last) and the figures are computed *from the bag* by ``dwmr eval``'s code
   (:func:`dwmr_stsmc.tools.evaluate.load_run`): ``ground_truth`` (the true pose) against
   ``reference_sample`` at every control instant, commands from ``controller_state``.

Output folder: ``OUT/<trajectory>_<controller>[_<profile>]/`` with the bag, the node logs
and ``figures.json``; ``OUT/plots/`` with the plots. Prints Table 1 beside the paper and
the offline core, or with ``--json`` the figures (a list for several runs). A run folder
that already holds a run (its ``bag/`` or ``figures.json``) is refused before anything
starts, in one line; ``--overwrite`` replaces it. Runs of other names beside it are kept.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD, Experiment
from dwmr_stsmc.core.controllers import (CONTROLLER_KINDS, PARAMETERS, check_k2_direction,
                                         validate_params)
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core import paper
from dwmr_stsmc.core.plant import PROFILES
from dwmr_stsmc.core.trajectories import make_trajectory

START_TIME = 2.0          # s of sim time at which the trajectory and the robot start
PATH_MARGIN = 1.0         # s of reference published beyond the run
READY_TIMEOUT = 60.0      # s of wall time for the nodes to come up
DEFAULT_TRAJECTORIES = paper.TRAJECTORIES
DEFAULT_CONTROLLERS = paper.CONTROLLERS
# What the evaluation reads from the bag; the run starts once the recorder records them.
EVALUATED_TOPICS = ("/ground_truth", "/reference_sample", "/controller_state")
RECORDED_TOPICS = ["cmd_vel", "odom", "ground_truth", "reference", "reference_sample",
                   "controller_state", "/diagnostics", "/tf"]


class ExperimentError(DwmrError, RuntimeError):
    """A run through ROS failed (a node died, did not get ready, data missing)."""


@dataclass(frozen=True)
class RunSpec:
    """One run: what ``core.closed_loop.Experiment`` takes, plus how time is kept."""

    trajectory: str = "C1"
    controller: str = "stsmc"
    profile: str = "nominal"
    duration: float = 60.0
    predict: bool = True
    period: float = CONTROL_PERIOD
    lockstep: bool = True
    real_time_factor: float = 0.0
    controller_params: tuple[tuple[str, object], ...] = ()
    dist_stop: float = 0.0  # the controller's safety stop, off as in the offline core

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.period))

    @property
    def name(self) -> str:
        base = f"{self.trajectory}_{self.controller}"
        if self.profile != "nominal":
            base += f"_{self.profile}"
        if not self.predict:
            base += "_nopredict"
        return base

    def offline(self) -> Experiment:
        """The same configuration for the offline core."""
        return Experiment(self.trajectory, self.controller, self.profile,
                          self.steps * self.period, period=self.period, predict=self.predict,
                          controller_params=self.controller_params)


def _parse_param(text: str) -> tuple[str, object]:
    name, sep, raw = text.partition("=")
    if not sep or name not in PARAMETERS:
        raise ConfigError(f"--param needs NAME=VALUE with NAME one of {', '.join(PARAMETERS)}, "
                          f"got {text!r}")
    default = PARAMETERS[name].default
    if isinstance(default, bool):
        if raw.lower() not in ("true", "false"):
            raise ConfigError(f"--param {name} needs true or false, got {raw!r}")
        return name, raw.lower() == "true"
    if isinstance(default, str):
        return name, raw
    try:
        return name, float(raw)
    except ValueError:
        raise ConfigError(f"--param {name} needs a number, got {raw!r}") from None


# --- the output folder -----------------------------------------------------------------

PREVIOUS_RUN_MARKS = ("bag", "figures.json")   # what a run leaves in OUT/<run>/


def previous_run(out_dir: str | Path, spec: RunSpec) -> Path | None:
    """``OUT/<run>/`` when it holds a previous run of ``spec``'s name (its bag or figures)."""
    folder = Path(out_dir) / spec.name
    return folder if any((folder / m).exists() for m in PREVIOUS_RUN_MARKS) else None


def check_out(out_dir: str | Path, specs, *, overwrite: bool) -> None:
    """:class:`ConfigError` naming the first run folder of ``specs`` under ``out_dir`` that
    holds a previous run, unless ``overwrite``."""
    if overwrite:
        return
    held = [f for f in (previous_run(out_dir, s) for s in specs) if f is not None]
    if held:
        what = ", ".join(m + ("/" if m == "bag" else "") for m in PREVIOUS_RUN_MARKS
                         if (held[0] / m).exists())
        more = f" (and {len(held) - 1} more of the runs asked for)" if len(held) > 1 else ""
        raise ConfigError(f"{held[0]} holds a previous run ({what}){more}: pass --overwrite to "
                          "replace it, or choose another --out")


def _clear_previous(out: Path) -> None:
    """Remove what a previous run of the same name left that this one writes anew."""
    if (out / "bag").exists():
        shutil.rmtree(out / "bag")
    (out / "figures.json").unlink(missing_ok=True)


# --- one run through ROS ---------------------------------------------------------------

class _Diagnostics:
    """The nodes' ``/diagnostics``, received by the experiment process: readiness, progress."""

    def __init__(self, probe) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.inbox = probe.subscribe("/diagnostics", DiagnosticArray, 1000)
        self._seen = 0
        self._latest: dict[str, dict] = {}

    def status(self, name_contains: str, key: str):
        """The newest value of ``key`` in a /diagnostics status whose name matches."""
        from dwmr_stsmc.ros.adapters import diagnostics_values

        messages = self.inbox.items
        for _, msg in messages[self._seen:]:
            for status in msg.status:
                for name in ("controller", "simulator"):
                    if name in status.name:
                        self._latest.setdefault(name, {}).update(diagnostics_values(msg, name))
        self._seen = len(messages)
        for name, values in self._latest.items():
            if name_contains in name and key in values:
                return values[key]
        return None


def run_experiment(spec: RunSpec, out_dir: str | Path, *, domain_id: int | None = None,
                   timeout: float | None = None, log=None, collect: bool = True,
                   plots: bool = False, overwrite: bool = False) -> dict:
    """Run ``spec`` through ROS, record it, and return its figures evaluated from the bag,
    with ``rtf``, ``bag`` and the run's metadata; with ``plots`` also write them.

    Without ``collect`` nothing is recorded (a benchmark of the nodes alone): the result
    has ``rtf`` and ``wall_s`` but no figures. A previous run in ``OUT/<run>/`` is a
    :class:`ConfigError` unless ``overwrite``, which replaces it.
    """
    from dwmr_stsmc.ros.probe import Probe
    from dwmr_stsmc.ros.procs import NodeGroup, NodeProcessError
    from dwmr_stsmc.rosenv import claim_domain_id, release_domain_id

    log = log or (lambda text: None)
    out = Path(out_dir) / spec.name
    if collect:
        check_out(out_dir, [spec], overwrite=overwrite)
        _clear_previous(out)   # with overwrite: the old recording and figures go first
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    traj = make_trajectory(spec.trajectory)
    start = traj.sample(traj.start)
    period_ns = int(round(spec.period * 1e9))
    start_ns = int(round(START_TIME * 1e9))
    end_ns = start_ns + spec.steps * period_ns
    timeout = timeout if timeout is not None else max(120.0, 5.0 * spec.duration)
    sim_params = {
        "profile": spec.profile, "x0": float(start.x), "y0": float(start.y),
        "theta0": float(start.theta), "publish_clock": True, "lockstep": spec.lockstep,
        "real_time_factor": float(spec.real_time_factor), "control_period": spec.period,
        "clock_start": (start_ns - period_ns) * 1e-9, "start_time": START_TIME,
        "stop_time": end_ns * 1e-9, "paused": True,
    }
    ref_params = {"use_sim_time": True, "trajectory": spec.trajectory, "start_time": START_TIME,
                  "horizon": spec.duration + PATH_MARGIN}
    ctrl_params = {"use_sim_time": True, "controller": spec.controller, "period": spec.period,
                   "predict_odometry": spec.predict, "diagnostics_period": 1.0,
                   "dist_stop": float(spec.dist_stop), **dict(spec.controller_params)}
    own_domain = domain_id is None
    domain = claim_domain_id() if own_domain else domain_id
    try:
        with NodeGroup(out / "logs", domain) as nodes, Probe(domain, name="experiment") as probe:
            collector = _Diagnostics(probe)
            try:
                # Started first so it is stopped last: it closes the bag after the others.
                recorder = nodes.start("recorder", params={
                    "use_sim_time": True, "output": str(bag), "topics": RECORDED_TOPICS,
                }) if collect else None
                sim = nodes.start("simulator", params=sim_params)
                ref = nodes.start("reference", params=ref_params)
                ctrl = nodes.start("controller", params=ctrl_params)
                for node in (sim, ref, ctrl):
                    node.wait_ready(READY_TIMEOUT)
                for topic in EVALUATED_TOPICS if collect else ():
                    recorder.wait_for_log(rf"recording {topic} \[", READY_TIMEOUT)

                def ready():
                    return ((collector.status("controller", "reference_poses") or 0) > 0
                            and (collector.status("controller", "odom_received") or 0) > 0)

                if not probe.spin_until(ready, READY_TIMEOUT, check=nodes.check_alive):
                    raise ExperimentError("the controller did not receive the reference and the "
                                          f"odometry within {READY_TIMEOUT} s; logs in {out}")
                wall0 = time.monotonic()
                result = probe.set_parameters("simulator", {"paused": False})
                if not result[0].successful:
                    raise ExperimentError(f"cannot unpause the simulator: {result[0].reason}")
                progress = _Progress(log, spec, collector, start_ns)
                if not probe.spin_until(lambda: progress() and collector.status(
                        "simulator", "stopped") == "True", timeout, check=nodes.check_alive):
                    raise ExperimentError(f"{spec.name} did not finish within {timeout} s of "
                                          f"wall time; logs in {out}")
                wall = time.monotonic() - wall0
                probe.spin_until(lambda: False, 0.3)  # the last messages in flight
                codes = nodes.stop()
                probe.spin_until(lambda: False, 0.1)
                timeouts = collector.status("simulator", "lockstep_timeouts")
                sim_rtf = collector.status("simulator", "real_time_factor")
            except NodeProcessError as err:
                raise ExperimentError(str(err)) from err
    finally:
        if own_domain:
            release_domain_id(domain)
    meta = dict(trajectory=spec.trajectory, controller=spec.controller, profile=spec.profile,
                predict=spec.predict, lockstep=spec.lockstep, wall_s=wall,
                rtf=spec.steps * spec.period / wall if wall > 0 else math.nan,
                sim_rtf=sim_rtf, lockstep_timeouts=timeouts, exit_codes=codes, out=str(out))
    if not collect:
        return meta
    result = evaluate_recording(bag, spec, start_ns, end_ns,
                                plots=out.parent / "plots" if plots else None)
    result.update(meta, bag=str(bag))
    (out / "figures.json").write_text(json.dumps(result, indent=2, default=float))
    return result


class _Progress:
    """Progress of a run on stderr: sim time every few seconds of wall time."""

    def __init__(self, log, spec: RunSpec, collector: _Diagnostics, start_ns: int) -> None:
        self.log, self.spec, self.collector, self.start_ns = log, spec, collector, start_ns
        self.next = time.monotonic() + 2.0

    def __call__(self) -> bool:
        now = time.monotonic()
        if now >= self.next:
            self.next = now + 2.0
            t = self.collector.status("simulator", "sim_time_s")
            if t is not None:
                done = max(0.0, float(t) - self.start_ns * 1e-9)
                self.log(f"  {self.spec.name}: {min(done, self.spec.duration):5.1f} / "
                         f"{self.spec.duration:g} s of sim time")
        return True


def evaluate_recording(bag: Path, spec: RunSpec, start_ns: int, end_ns: int, *,
                       plots: Path | None = None) -> dict:
    """The figures of a recorded run, by ``dwmr eval``'s code: the true pose
    (``ground_truth``) against ``reference_sample`` at the control instants of
    ``[start_ns, end_ns]``, commands from ``controller_state``."""
    from dwmr_stsmc.tools.evaluate import load_run, metrics_of

    run = load_run(bag, odom_topic="ground_truth", reference_topic="reference_sample",
                   cmd_source="controller_state")
    stamps = run.t0_ns + run.t * 1e9
    ticks = int(((stamps >= start_ns - 1e3) & (stamps <= end_ns + 1e3)).sum())
    if spec.lockstep and ticks < spec.steps + 1:
        raise ExperimentError(f"{spec.name}: the bag {bag} holds {ticks} of {spec.steps + 1} "
                              "control instants")
    result = metrics_of(run)
    # Free-running, the controller's ticks fall where its timer meets the clock's steps,
    # and a busy machine makes it miss some: say how many.
    result["missed_ticks"] = max(spec.steps + 1 - ticks, 0)
    if plots is not None:
        from dwmr_stsmc.tools.plotting import plot_run

        result["plots"] = [str(p) for p in plot_run(run, plots, label=spec.name)]
    return result


# --- the command -----------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectory", action="append", metavar="NAME",
                        help="C1, C2, figure8, ... (repeatable; default: C1 and C2)")
    parser.add_argument("--controller", action="append", metavar="KIND",
                        help=f"{', '.join(CONTROLLER_KINDS)} (repeatable; default: stsmc and "
                             "fosmc_bl)")
    parser.add_argument("--profile", default="nominal", choices=tuple(PROFILES),
                        help="uncertainty profile of the simulated Powerbot")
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
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="controller parameter (repeatable), e.g. --param k2=5.0")
    parser.add_argument("--dist-stop", type=float, default=0.0, metavar="M",
                        help="controller's safety stop distance, m (default 0: off, as in the "
                             "offline core, so a diverging run is measured, not stopped)")
    parser.add_argument("--compare", action=argparse.BooleanOptionalAction, default=True,
                        help="also run the offline core and print its figures beside")
    parser.add_argument("--timeout", type=float, default=None, help="wall s per run")
    parser.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                        help="write e(t), theta_e(t), path and command plots to OUT/plots")


def specs_from_args(args: argparse.Namespace) -> list[RunSpec]:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be > 0, got {args.duration}")
    kinds = args.controller or list(DEFAULT_CONTROLLERS)
    for kind in kinds:
        if kind not in CONTROLLER_KINDS:
            raise ConfigError(f"unknown controller {kind!r}; known: {', '.join(CONTROLLER_KINDS)}")
    trajectories = args.trajectory or list(DEFAULT_TRAJECTORIES)
    params = tuple(_parse_param(p) for p in args.param)
    # Refused here, in one line, rather than by a node that then fails to start.
    gains = validate_params(dict(params))
    for name in trajectories:
        traj = make_trajectory(name)  # TrajectoryError names the known shapes
        check_k2_direction(gains["k2"], traj.direction, gains["k2_sign_rule"])
    rtf = args.rtf if args.rtf is not None else (1.0 if args.free_run else 0.0)
    if args.free_run and rtf <= 0:
        raise ConfigError("--free-run needs --rtf > 0")
    if not (args.dist_stop >= 0 and math.isfinite(args.dist_stop)):
        raise ConfigError(f"--dist-stop must be >= 0, got {args.dist_stop}")
    return [RunSpec(trajectory=t, controller=c, profile=args.profile, duration=args.duration,
                    predict=args.predict, lockstep=not args.free_run, real_time_factor=rtf,
                    controller_params=params, dist_stop=args.dist_stop)
            for t, c in itertools.product(trajectories, kinds)]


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
    from dwmr_stsmc.tools.table import format_table1, paper_column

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
    for kind, tag in zip(paper.CONTROLLERS, ("BL", "ST")):
        columns += [paper_column(kind, tag, 10, ".4g"), (f"ROS {tag}", 10, value(kind, False)),
                    (f"core {tag}", 10, value(kind, True))]
    return format_table1("Table 1: paper (real Powerbot) / ROS run from the bag / offline core",
                         columns, trajectories=trajs)


def run(args: argparse.Namespace) -> int:
    from dwmr_stsmc.rosenv import isolate_this_process

    specs = specs_from_args(args)
    check_out(args.out, specs, overwrite=args.overwrite)   # before anything starts
    isolate_this_process()

    def log(text):
        print(text, file=sys.stderr, flush=True)

    rows = []
    for i, spec in enumerate(specs, start=1):
        log(f"[{i}/{len(specs)}] {spec.name}: {spec.duration:g} s of sim time "
            f"({'lockstep' if spec.lockstep else f'rtf {spec.real_time_factor:g}'}, "
            f"profile {spec.profile})")
        row = run_experiment(spec, args.out, timeout=args.timeout, log=log, plots=args.plots,
                             overwrite=args.overwrite)
        if args.compare:
            core = spec.offline().run().metrics
            row["core"] = {k: core[k] for k in ("e_rms", "theta_rms", "e_ss", "theta_ss")}
        log(f"[{i}/{len(specs)}] {spec.name}: e_rms {row['e_rms']:.4g} m, theta_rms "
            f"{row['theta_rms']:.4g} rad, {row['wall_s']:.1f} s wall (rtf {row['rtf']:.1f}), "
            f"bag {row['bag']}")
        rows.append(row)
    if args.json:
        print(json.dumps(rows[0] if len(rows) == 1 else rows, indent=2, default=float))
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


__all__ = ["RunSpec", "add_arguments", "check_out", "evaluate_recording", "previous_run", "run",
           "run_experiment", "specs_from_args", "ExperimentError"]
