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

Both run with ``realtime_priority`` (SCHED_FIFO, ``--realtime-priority``, default 20) as
control processes on a robot do; where that is not permitted the nodes say so and run under
the default scheduler (``realtime_granted`` in the result).

Phase 2 (``--lockstep-duration`` of sim time): the same nodes in lockstep, as fast as they
go; ``lockstep_rtf`` is sim time over wall time. Targets (issue 3): p99 period deviation
<= 0.5 ms, p99 tick-to-publish <= 1 ms, p99 transport <= 2 ms, lockstep >= 10x.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from dwmr_stsmc.core.errors import DwmrError

TARGETS = {"period_dev_p99_ms": 0.5, "tick_to_publish_p99_ms": 1.0, "transport_p99_ms": 2.0}
TARGET_LOCKSTEP_RTF = 10.0
WARMUP_S = 3.0        # reference delay before tracking starts
DEFAULT_PRIORITY = 20  # SCHED_FIFO, as a robot's control processes run (nodes fall back if denied)
READY_TIMEOUT = 60.0


class BenchRosError(DwmrError, RuntimeError):
    """The ROS benchmark could not run."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0,
                        help="s of wall-clock tracking (>= 60 for the reported figures)")
    parser.add_argument("--lockstep-duration", type=float, default=60.0,
                        help="s of sim time for the lockstep speed")
    parser.add_argument("--realtime-priority", type=int, default=DEFAULT_PRIORITY,
                        help="realtime_priority of the controller and the simulator (SCHED_FIFO "
                             f"as on a robot; default {DEFAULT_PRIORITY}; 0: default scheduler)")
    parser.add_argument("--out", default=None, help="folder for the node logs (default: temp)")


def _wall_phase(duration: float, out: str, priority: int = 0) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray

    from dwmr_stsmc.core.trajectories import make_trajectory
    from dwmr_stsmc.ros.adapters import diagnostics_values
    from dwmr_stsmc.ros.probe import Probe
    from dwmr_stsmc.ros.procs import NodeGroup
    from dwmr_stsmc.rosenv import claim_domain_id, release_domain_id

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


def run_bench(args: argparse.Namespace) -> dict:
    from dwmr_stsmc.rosenv import isolate_this_process
    from dwmr_stsmc.tools.bench import check_options
    from dwmr_stsmc.core.experiment import Experiment
    from dwmr_stsmc.tools.ros_experiment import RunSpec, run_experiment

    check_options(positive={"duration": args.duration,
                            "lockstep_duration": args.lockstep_duration})

    isolate_this_process()
    out = args.out or tempfile.mkdtemp(prefix="dwmr_bench_ros_")
    result = _wall_phase(args.duration, f"{out}/wall", args.realtime_priority)
    result["realtime_priority"] = args.realtime_priority
    lock = run_experiment(RunSpec(Experiment.of("C1", "stsmc", duration=args.lockstep_duration)),
                          f"{out}/lockstep", collect=False)
    result["lockstep_rtf"] = float(lock["rtf"])
    result["lockstep_sim_s"] = args.lockstep_duration
    result["lockstep_timeouts"] = lock["lockstep_timeouts"]
    result["logs"] = out
    result["targets"] = {**TARGETS, "lockstep_rtf": TARGET_LOCKSTEP_RTF}
    result["within_targets"] = (all(result[k] <= v for k, v in TARGETS.items())
                                and result["lockstep_rtf"] >= TARGET_LOCKSTEP_RTF)
    if args.duration < 60.0:
        result["note"] = "shorter than the 60 s the targets are stated for"
    return result
