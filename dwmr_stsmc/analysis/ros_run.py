"""One run of an experiment through ROS, in sim time, recorded, its figures from the bag.

Each run starts the simulator, the reference and the controller as separate processes
(no ``ros2 launch`` needed) in an isolated environment (localhost discovery, a domain id
of its own), with the simulator owning the time in lockstep by default, so the figures do
not depend on how busy the machine is and equal the offline core's
(:meth:`dwmr_stsmc.core.run_config.RunConfig.run`) to the rounding of the figures. Every
field of the run's :class:`~dwmr_stsmc.core.run_config.RunConfig` reaches the node that
uses it (:func:`dwmr_stsmc.ros.params.experiment_parameters`). The run:

1. simulator paused one control period before ``START_TIME``, robot on the trajectory's
   start pose; reference absolute from ``START_TIME``; controller on sim time, with its
   ``dist_stop`` off (``--dist-stop`` sets it) since the offline core has none;
2. once the controller says (in its log) that it holds the reference and the odometry,
   and the recorder that it records every topic the evaluation needs, the simulator is
   unpaused, runs ``duration`` seconds and stops;
3. the recorder (started first) writes the run to ``OUT/<run>/bag`` (rosbag2, MCAP); the nodes are
   stopped (SIGINT; the controller's last word is a zero command, the recorder closes the
   bag last) and the figures are computed *from the bag* by ``dwmr eval``'s code
   (:func:`dwmr_stsmc.analysis.evaluate.load_run`): ``ground_truth`` (the true pose) against
   ``reference_sample`` at every control instant, commands from ``controller_state``.

A run folder that already holds a run (its ``bag/`` or ``figures.json``) is refused before
anything starts, in one line; ``overwrite`` replaces it.
"""

from __future__ import annotations

import contextlib
import math
import re
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from dwmr_stsmc.analysis import strict_json
from dwmr_stsmc.core.closed_loop import control_steps
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.run_config import RunConfig

START_TIME = 2.0          # s of sim time at which the trajectory and the robot start
PATH_MARGIN = 1.0         # s of reference published beyond the run
READY_TIMEOUT = 60.0      # s of wall time for the nodes to come up
# What the evaluation reads from the bag; the run starts once the recorder records them.
EVALUATED_TOPICS = ("/ground_truth", "/reference_sample", "/controller_state")
RECORDED_TOPICS = ["cmd_vel", "odom", "ground_truth", "reference", "reference_sample",
                   "controller_state", "/diagnostics", "/tf"]


class ExperimentError(DwmrError, RuntimeError):
    """A run through ROS failed (a node died, did not get ready, data missing)."""


@dataclass(frozen=True)
class RunSpec:
    """One run through ROS: the experiment, and how its time is kept and its robot guarded."""

    experiment: RunConfig = field(default_factory=RunConfig)
    lockstep: bool = True
    real_time_factor: float = 0.0
    dist_stop: float = 0.0  # the controller's safety stop, off as in the offline core
    # A node between the controller and the simulator (a collision monitor, a test's gate):
    # its executable and parameters; it takes the controller's commands on cmd_vel_in and
    # sends the simulator one on cmd_vel for each (stamped as they came, in lockstep).
    relay: str | None = None
    relay_params: tuple[tuple[str, object], ...] = ()
    plant: str = "emulated"  # the simulator's body (dwmr_stsmc.plants.PLANTS)
    world: str = ""          # with plant mujoco: a world file; "": a flat floor

    @property
    def steps(self) -> int:
        exp = self.experiment
        return control_steps(exp.duration, exp.control_period)

    @property
    def duration(self) -> float:
        return self.experiment.duration

    @property
    def name(self) -> str:
        """The experiment's name, with the plant's when it is not the emulated one."""
        return self.experiment.name + ("" if self.plant == "emulated" else f"_{self.plant}")

    def offline(self) -> RunConfig:
        """The same configuration for the offline core (a whole number of periods)."""
        exp = self.experiment
        return replace(exp, duration=self.steps * exp.control_period)

    def offline_metrics(self) -> dict:
        """The figures of :meth:`offline` run on this spec's plant and world, no ROS."""
        from dwmr_stsmc.plants import run

        world = None
        if self.world:
            from dwmr_stsmc.plants.mujoco import load_world

            world = load_world(self.world)
        return run(self.offline(), self.plant, world).metrics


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
        from dwmr_stsmc.ros.wire.adapters import diagnostics_values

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
                   plots: bool = False, overwrite: bool = False, cancel=None,
                   zygote=None, slot=None) -> dict:
    """Run ``spec`` through ROS, record it, and return its figures evaluated from the bag,
    with ``rtf``, ``bag`` and the run's metadata; with ``plots`` also write them.

    Without ``collect`` nothing is recorded (a benchmark of the nodes alone): the result
    has ``rtf`` and ``wall_s`` but no figures. A previous run in ``OUT/<run>/`` is a
    :class:`ConfigError` unless ``overwrite``, which replaces it. ``cancel``: a
    ``threading.Event`` whose setting stops the run (its nodes, then ``KeyboardInterrupt``),
    for a run in a thread of ``dwmr experiment --jobs``. ``zygote``: a
    :class:`dwmr_stsmc.ros.process.procs.Zygote` to fork the nodes from (faster starts), or None
    for a process each. ``slot``: a context manager held while the nodes run, not while the
    bag is evaluated (``dwmr experiment --jobs``: the next run starts meanwhile).
    """
    from dwmr_stsmc.ros.params import experiment_parameters
    from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id

    log = log or (lambda text: None)
    out = Path(out_dir) / spec.name
    if collect:
        check_out(out_dir, [spec], overwrite=overwrite)
        _clear_previous(out)   # with overwrite: the old recording and figures go first
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    exp = spec.experiment
    traj = exp.trajectory.build()
    start = traj.sample(traj.start)
    period_ns = int(round(exp.control_period * 1e9))
    start_ns = int(round(START_TIME * 1e9))
    end_ns = start_ns + spec.steps * period_ns
    timeout = timeout if timeout is not None else max(120.0, 5.0 * exp.duration)
    params = experiment_parameters(exp)
    sim_params = {
        **params["simulator"], "x0": float(start.x), "y0": float(start.y),
        "theta0": float(start.theta), "publish_clock": True, "lockstep": spec.lockstep,
        "plant": spec.plant, "world": str(Path(spec.world).resolve()) if spec.world else "",
        "real_time_factor": float(spec.real_time_factor),
        "clock_start": (start_ns - period_ns) * 1e-9, "start_time": START_TIME,
        "stop_time": end_ns * 1e-9, "paused": True,
        # Stamped commands in lockstep: a command for an instant already passed (the
        # controller's watchdog zero while the simulator was paused, delivered after the
        # unpause) is then refused as late instead of releasing the next instant.
        "use_stamped": spec.lockstep,
    }
    # follow_plans false: a run has its own trajectory and no planner, and the reference
    # node then reads no odometry (one process less woken at every sample).
    ref_params = {**params["reference"], "use_sim_time": True, "start_time": START_TIME,
                  "horizon": exp.duration + PATH_MARGIN, "follow_plans": False}
    # lockstep: the time from the simulator's instants, and odom, both reliable, so that
    # no instant is lost (qos.LOCKSTEP).
    ctrl_params = {**params["controller"], "use_sim_time": True, "diagnostics_period": 1.0,
                   "dist_stop": float(spec.dist_stop), "use_stamped": spec.lockstep,
                   "lockstep": spec.lockstep}
    own_domain = domain_id is None
    with contextlib.nullcontext() if slot is None else slot:
        domain = claim_domain_id() if own_domain else domain_id
        try:
            wall, codes, (timeouts, first_timeout), sim_rtf, held = _run_nodes(
                spec, out, domain, (sim_params, ref_params, ctrl_params), zygote=zygote,
                collect=collect, timeout=timeout, log=log, cancel=cancel, start_ns=start_ns)
        finally:
            if own_domain:
                release_domain_id(domain)
    meta = dict(trajectory=exp.trajectory.name, controller=exp.controller, profile=exp.profile,
                plant=spec.plant, world=spec.world,
                predict=exp.predict, settings=exp.settings(), lockstep=spec.lockstep, wall_s=wall,
                rtf=spec.steps * exp.control_period / wall if wall > 0 else math.nan,
                sim_rtf=sim_rtf, lockstep_timeouts=timeouts,
                lockstep_timeout_first_s=first_timeout, held_ticks=held, exit_codes=codes,
                out=str(out))
    if not collect:
        return meta
    result = evaluate_recording(bag, spec, start_ns, end_ns,
                                plots=out.parent / "plots" if plots else None)
    result.update(meta, bag=str(bag))
    (out / "figures.json").write_text(strict_json.dumps(result, indent=2))
    return result


def _run_nodes(spec, out: Path, domain: int, params, *, zygote, collect, timeout, log, cancel,
               start_ns):
    """The nodes of a run (``params``: the simulator's, the reference's, the controller's),
    from their start to their stop: (wall s of the run, exit codes, (lockstep timeouts, the
    sim time in s of the first instant not answered), the simulator's real-time factor, the
    controller's held ticks as its last /diagnostics said)."""
    from dwmr_stsmc.ros.probe import Probe
    from dwmr_stsmc.ros.process.procs import NodeGroup, NodeProcessError

    sim_params, ref_params, ctrl_params = params
    bag = out / "bag"
    with NodeGroup(out / "logs", domain, zygote=zygote) as nodes, \
            Probe(domain, name=f"experiment_{domain}") as probe:
        def alive():
            if cancel is not None and cancel.is_set():
                raise KeyboardInterrupt
            nodes.check_alive()

        collector = _Diagnostics(probe)
        try:
            # Started first so it is stopped last: it closes the bag after the others.
            recorder = nodes.start("recorder", params={
                "use_sim_time": True, "output": str(bag), "topics": RECORDED_TOPICS,
            }) if collect else None
            sim = nodes.start("simulator", params=sim_params)
            unpause = _unpause_request(probe)    # discovered while the nodes start
            ref = nodes.start("reference", params=ref_params)
            relay = None if spec.relay is None else nodes.start(
                spec.relay, params={"use_stamped": spec.lockstep, **dict(spec.relay_params)})
            ctrl = nodes.start("controller", params=ctrl_params,
                               remaps=None if relay is None else {"cmd_vel": "cmd_vel_in"})
            for node in (sim, ref, ctrl, *(() if relay is None else (relay,))):
                node.wait_ready(READY_TIMEOUT)
            # (and /clock, by which the recorder gives each message its log time)
            for topic in (*EVALUATED_TOPICS, "/clock") if collect else ():
                recorder.wait_for_log(rf"matched {topic} \(", READY_TIMEOUT)

            # Ready when the controller has said, in its log, that it holds the
            # reference and the odometry (its /diagnostics would reach this process only
            # once discovery is done, which took seconds on a loaded machine).
            def said(pattern):
                return re.search(pattern, ctrl.log_text()) is not None

            if not probe.spin_until(lambda: said(r"\]: reference: \d+ poses")
                                    and said(r"\]: first odometry received"),
                                    READY_TIMEOUT, check=alive):
                raise ExperimentError("the controller did not receive the reference and the "
                                      f"odometry within {READY_TIMEOUT} s; logs in {out}")
            # ... and the publishers say they send to the recorder too (a subscription
            # matched on the recorder's side may not be one yet on the publisher's:
            # 33 control instants were missing at the start of a bag). /odom: the
            # controller (the reference node reads none, follow_plans false).
            wanted = ([(ctrl, "/cmd_vel", 1 + collect)] if relay is None else
                      [(ctrl, "/cmd_vel_in", 1), (relay, "/cmd_vel", 1 + collect)])
            wanted += [(sim, "/odom", 1 + collect)]
            if collect:
                # /clock: the time sources of the other nodes (the controller's in lockstep
                # is the simulator's instants instead), and the recorder's own
                # subscription, which gives each message its log time.
                wanted += [(ctrl, "/controller_state", 1), (ctrl, "/reference_sample", 1),
                           (sim, "/ground_truth", 1),
                           (sim, "/clock", 3 if spec.lockstep else 4)]
            if not probe.spin_until(lambda: all(_subscribers(node, topic) >= count
                                                for node, topic, count in wanted),
                                    READY_TIMEOUT, check=alive):
                short = [f"{topic} ({_subscribers(node, topic)} of {count})"
                         for node, topic, count in wanted
                         if _subscribers(node, topic) < count]
                raise ExperimentError(f"publishers without their subscribers after "
                                      f"{READY_TIMEOUT} s: {', '.join(short)}; logs in {out}")
            wall0 = time.monotonic()
            result = unpause().results[0]
            if not result.successful:
                raise ExperimentError(f"cannot unpause the simulator: {result.reason}")
            progress = _Progress(log, spec, collector, start_ns)
            if not probe.spin_until(lambda: progress() and re.search(
                    r"\]: stop time [\d.]+ s reached", sim.log_text()) is not None,
                    timeout, check=alive):
                raise ExperimentError(f"{spec.name} did not finish within {timeout} s of "
                                      f"wall time; logs in {out}")
            wall = time.monotonic() - wall0
            # The simulator reports the stop once the controller has answered the last
            # instant (its command, state and reference sample go out together); the
            # recorder, stopped last, takes whatever is still on its way. Its status,
            # with the run's lockstep timeouts, may still be on the way here.
            probe.spin_until(lambda: str(collector.status("simulator", "stopped")).lower()
                             == "true", 1.0)
            codes = nodes.stop()
            probe.spin_until(lambda: False, 0.1)
            first = collector.status("simulator", "lockstep_timeout_first_s")
            timeouts = (collector.status("simulator", "lockstep_timeouts"),
                        first if isinstance(first, float) and math.isfinite(first) else None)
            sim_rtf = collector.status("simulator", "real_time_factor")
            held = collector.status("controller", "held_ticks")
        except NodeProcessError as err:
            raise ExperimentError(str(err)) from err
    return wall, codes, timeouts, sim_rtf, held


def _subscribers(node, topic: str) -> int:
    """The newest subscriber count ``node`` logged for its publisher on ``topic``
    (:func:`dwmr_stsmc.ros.wire.qos.subscriber_log`), 0 before any."""
    counts = re.findall(rf"\]: {re.escape(topic)}: (\d+) subscriber", node.log_text())
    return int(counts[-1]) if counts else 0


def _unpause_request(probe):
    """A call of the simulator's ``set_parameters`` service (only that one: the six of a
    parameter client take longer to discover) for ``paused: false``, its client made now."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    service = "/simulator/set_parameters"
    probe.client(service, SetParameters)
    request = SetParameters.Request(
        parameters=[Parameter("paused", value=False).to_parameter_msg()])
    return lambda: probe.call(service, SetParameters, request, timeout=READY_TIMEOUT)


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


def _recorder_dropped(bag: Path) -> int:
    """Messages the recorder saw missing (gaps in the publishers' sequence numbers), from
    the ``custom_data`` of the bag's ``metadata.yaml``; 0 when it does not say."""
    import yaml

    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text(encoding="utf-8"))
        custom = info["rosbag2_bagfile_information"].get("custom_data") or {}
        return int(custom.get("dwmr_recorder_dropped", 0))
    except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError):
        return 0


def evaluate_recording(bag: Path, spec: RunSpec, start_ns: int, end_ns: int, *,
                       plots: Path | None = None) -> dict:
    """The figures of a recorded run, by ``dwmr eval``'s code: the true pose
    (``ground_truth``) against ``reference_sample`` at the control instants of
    ``[start_ns, end_ns]``, commands from ``controller_state``."""
    from dwmr_stsmc.analysis.evaluate import load_run, metrics_of

    run = load_run(bag, odom_topic="ground_truth", reference_topic="reference_sample",
                   cmd_source="controller_state")
    stamps = run.t0_ns + run.t * 1e9
    ticks = int(((stamps >= start_ns - 1e3) & (stamps <= end_ns + 1e3)).sum())
    if spec.lockstep and ticks < spec.steps + 1:
        raise ExperimentError(f"{spec.name}: the bag {bag} holds {ticks} of {spec.steps + 1} "
                              "control instants")
    result = metrics_of(run)
    result["recorder_dropped"] = _recorder_dropped(bag)
    # Free-running, the controller's ticks fall where its timer meets the clock's steps,
    # and a busy machine makes it miss some: say how many.
    result["missed_ticks"] = max(spec.steps + 1 - ticks, 0)
    if plots is not None:
        from dwmr_stsmc.analysis.plotting import plot_run

        result["plots"] = [str(p) for p in plot_run(run, plots, label=spec.name)]
    return result




__all__ = ["ExperimentError", "RunSpec", "check_out", "evaluate_recording", "previous_run",
           "run_experiment"]
