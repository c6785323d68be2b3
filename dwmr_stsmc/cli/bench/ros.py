"""``dwmr bench ros``: the controller node's loop on wall-clock time, and lockstep speed.

Phase 1 (``--duration``, at least 60 s for the figures that count): the controller on wall
time tracks C1 against the simulator following the wall clock, all as separate processes
over DDS on loopback, commands as TwistStamped. Figures, from the nodes' own
``/diagnostics`` (each measures what only it can see):

* ``period_dev_*_ms``: |interval between two ticks - 15 ms| (controller, ticks while tracking);
* ``tick_to_publish_*_ms``: from a tick's due instant (the timer's schedule) to the return
  of the ``cmd_vel`` publish call (controller);
* ``transport_*_ms``: ``cmd_vel`` stamp (set just before publishing) to its reception in
  the simulator's callback (simulator).

Both run under the default scheduler, as most users run them; ``--realtime-priority N``
gives them SCHED_FIFO as control processes on a robot may have (where that is not
permitted the nodes say so and run under the default scheduler: ``realtime_granted``).

Phase 2: the speed of lockstep (``dwmr experiment``'s loop), against what DDS allows.

* ``pingpong_rtf``: two bare rclpy processes answering each other's Odometry and Twist at
  once (:mod:`dwmr_stsmc.testing.pingpong`), round trips a second x 15 ms: the anchor,
  measured in the same invocation (median of ``--repeat``);
* ``lockstep_rtf``: sim time over wall time of a ``--lockstep-duration`` run of the nodes
  (simulator, reference, controller) in lockstep, nothing recorded; and
  ``lockstep_rtf_recorded``: the same with the recorder recording every topic of a
  ``dwmr experiment`` run (median of ``--repeat`` each); with their ratios to the anchor.

Targets: p99 period deviation <= 0.5 ms and p99 tick-to-publish <= 0.5 ms
under the default scheduler (``--realtime-priority 0``), p99 transport <= 2 ms; lockstep
>= 20x and >= 0.6 of the anchor; recorded >= 15x and >= 0.45 of the anchor.

``--hog N`` runs phase 1 with N busy loops at the default priority beside the nodes
(:mod:`dwmr_stsmc.testing.cpu_hog`; N = the cores: both taken): its target is then p99
period deviation <= 7.5 ms (half a period), the figure ``test_faults_cpu.py`` prints.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from dwmr_stsmc.cli.bench import add_json_option, report
from dwmr_stsmc.core.errors import DwmrError

TARGETS = {"period_dev_p99_ms": 0.5, "tick_to_publish_p99_ms": 0.5, "transport_p99_ms": 2.0}
HOG_TARGETS = {"period_dev_p99_ms": 7.5}     # phase 1 beside a hog (--hog)
# Lockstep speed: at least (absolute, fraction of pingpong_rtf)
TARGET_RTF = {"lockstep_rtf": (20.0, 0.6), "lockstep_rtf_recorded": (15.0, 0.45)}
PINGPONG_S = 5.0
WARMUP_S = 3.0        # reference delay before tracking starts
DEFAULT_PRIORITY = 0   # the default scheduler, as most users run; 20: SCHED_FIFO
READY_TIMEOUT = 60.0


class BenchRosError(DwmrError, RuntimeError):
    """The ROS benchmark could not run."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_option(parser)
    parser.add_argument("--duration", type=float, default=60.0,
                        help="s of wall-clock tracking (>= 60 for the reported figures)")
    parser.add_argument("--lockstep-duration", type=float, default=60.0,
                        help="s of sim time for the lockstep speed")
    parser.add_argument("--realtime-priority", type=int, default=DEFAULT_PRIORITY,
                        help="realtime_priority of the controller and the simulator (SCHED_FIFO "
                             f"as on a robot; default {DEFAULT_PRIORITY}; 0: default scheduler)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs of each lockstep figure and of the anchor (median; 3)")
    parser.add_argument("--out", default=None, help="folder for the node logs (default: temp)")
    parser.add_argument("--hog", type=int, default=0, metavar="N",
                        help="busy loops beside the nodes during phase 1 (0: none)")


def _wall_phase(duration: float, out: str, priority: int = 0) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray

    from dwmr_stsmc.core.trajectories import make_trajectory
    from dwmr_stsmc.ros.probe import Probe
    from dwmr_stsmc.ros.process.procs import NodeGroup
    from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id
    from dwmr_stsmc.ros.wire.adapters import diagnostics_values

    start = make_trajectory("C1").sample(0.0)
    domain = claim_domain_id()
    latest: dict[str, dict] = {}
    try:
        with NodeGroup(out, domain) as nodes, Probe(domain, name="bench") as probe:
            diag = probe.subscribe("/diagnostics", DiagnosticArray, 1000)

            def update() -> None:
                while diag.items:
                    _, msg = diag.items.pop(0)
                    for name in ("controller", "simulator"):
                        values = diagnostics_values(msg, name)
                        if values is not None:
                            latest[name] = values

            nodes.start("simulator", params={"use_stamped": True, "x0": float(start.x),
                                             "y0": float(start.y), "theta0": float(start.theta),
                                             "realtime_priority": priority})
            nodes.start("reference", params={"trajectory": "C1", "start_delay": WARMUP_S,
                                             "horizon": duration + 3 * WARMUP_S})
            ctrl = nodes.start("controller", params={"use_stamped": True,
                                                     "realtime_priority": priority})
            for node in nodes.nodes:
                node.wait_ready(READY_TIMEOUT)
            ctrl.wait_for_log(r"tracking: tracking", READY_TIMEOUT)
            t_end = time.monotonic() + duration
            while time.monotonic() < t_end:
                probe.spin_for(0.2)
                update()
                nodes.check_alive()
            probe.spin_for(1.5)  # the statistics are refreshed every second
            update()
            granted = "running with SCHED_FIFO" in ctrl.log_text()
    finally:
        release_domain_id(domain)
    ctrl_d, sim_d = latest.get("controller", {}), latest.get("simulator", {})
    if "period_dev_p99_ms" not in ctrl_d or "cmd_latency_p99_ms" not in sim_d:
        raise BenchRosError(f"no timing figures received; logs in {out}")
    result = {}
    for key in ("period_dev", "tick_to_publish"):
        for stat in ("p50", "p99", "max"):
            result[f"{key}_{stat}_ms"] = float(ctrl_d[f"{key}_{stat}_ms"])
    for stat in ("p50", "p99", "max"):
        result[f"transport_{stat}_ms"] = float(sim_d[f"cmd_latency_{stat}_ms"])
    result["ticks"] = int(ctrl_d.get("timing_ticks", 0))
    result["realtime_granted"] = granted
    result["wall_duration_s"] = duration
    result["stops_while_tracking"] = {k: v for k, v in ctrl_d.items()
                                      if k.startswith("count_") and k != "count_tracking"}
    return result


def pingpong_rtf(out: str, seconds: float = PINGPONG_S) -> float:
    """Round trips a second x 15 ms of two bare rclpy processes (:mod:`..ros.pingpong`)."""
    from dwmr_stsmc.ros.process.procs import NodeGroup
    from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id

    domain = claim_domain_id()
    try:
        with NodeGroup(out, domain) as nodes:
            nodes.start("pingpong", name="pingpong_odom", args=["odom"])
            twist = nodes.start("pingpong", name="pingpong_twist",
                                args=["twist", "--seconds", str(seconds)])
            deadline = time.monotonic() + READY_TIMEOUT + seconds
            while time.monotonic() < deadline:
                found = [e for e in twist.json_events() if e.get("event") == "result"]
                if found:
                    return float(found[0]["rtf"])
                nodes.check_alive()
                time.sleep(0.1)
            raise BenchRosError(f"the pingpong anchor gave no result; logs in {out}")
    finally:
        release_domain_id(domain)


def _median(values) -> float:
    values = sorted(values)
    return float(values[len(values) // 2]) if len(values) % 2 else \
        float(sum(values[len(values) // 2 - 1:len(values) // 2 + 1]) / 2)


def run_bench(args: argparse.Namespace) -> dict:
    from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
    from dwmr_stsmc.cli.bench import check_options
    from dwmr_stsmc.core.run_config import RunConfig
    from dwmr_stsmc.ros.process.rosenv import isolate_this_process
    from dwmr_stsmc.testing.cpu_hog import start_hog, stop_hog

    check_options(positive={"duration": args.duration,
                            "lockstep_duration": args.lockstep_duration,
                            "repeat": args.repeat}, non_negative={"hog": args.hog})

    isolate_this_process()
    out = args.out or tempfile.mkdtemp(prefix="dwmr_bench_ros_")
    # (bounded by itself too: the start-up, the run and its last statistics)
    hog = start_hog(args.hog, args.duration + 2 * READY_TIMEOUT) if args.hog else None
    try:
        result = _wall_phase(args.duration, f"{out}/wall", args.realtime_priority)
    finally:
        if hog is not None:
            stop_hog(hog)
    result["realtime_priority"] = args.realtime_priority
    result["hog_workers"] = args.hog
    wall_targets = HOG_TARGETS if args.hog else TARGETS
    spec = RunSpec(RunConfig.of("C1", "stsmc", duration=args.lockstep_duration))
    runs: dict[str, list] = {"pingpong_rtf": [], "lockstep_rtf": [], "lockstep_rtf_recorded": []}
    timeouts = 0
    for i in range(args.repeat):       # interleaved, so a busy spell hits them alike
        runs["pingpong_rtf"].append(pingpong_rtf(f"{out}/pingpong_{i}"))
        for key, collect in (("lockstep_rtf", False), ("lockstep_rtf_recorded", True)):
            lock = run_experiment(spec, f"{out}/{key}_{i}", collect=collect, overwrite=True)
            runs[key].append(float(lock["rtf"]))
            timeouts += int(lock["lockstep_timeouts"] or 0)
    for key, values in runs.items():
        result[key] = _median(values)
        result[f"{key}_runs"] = values
    for key in TARGET_RTF:
        result[f"{key}_vs_pingpong"] = result[key] / result["pingpong_rtf"]
    result["lockstep_sim_s"] = args.lockstep_duration
    result["lockstep_timeouts"] = timeouts
    result["logs"] = out
    result["targets"] = {**wall_targets, **{k: {"at_least": a, "vs_pingpong_at_least": f}
                                            for k, (a, f) in TARGET_RTF.items()}}
    result["within_targets"] = (
        all(result[k] <= v for k, v in wall_targets.items())
        and all(result[k] >= a and result[f"{k}_vs_pingpong"] >= f
                for k, (a, f) in TARGET_RTF.items()))
    if args.duration < 60.0:
        result["note"] = "shorter than the 60 s the targets are stated for"
    return result


def run(args) -> int:
    return report(run_bench(args), args.json)
