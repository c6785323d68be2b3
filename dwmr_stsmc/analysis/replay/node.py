"""``dwmr replay BAG --node``: a recording fed to the real controller node, tick by tick.

The offline replay (:func:`dwmr_stsmc.analysis.replay.replay_bag`) proves the algorithm; this
proves the node. It starts this package's controller executable as a process of its own
(:class:`dwmr_stsmc.ros.process.procs.NodeGroup`: a ``ROS_DOMAIN_ID`` of its own, localhost
discovery) with ``use_sim_time``, ``use_stamped`` (its ``cmd_vel`` carries the tick's
time) and the recorded run's controller and gains, and plays the bag into it on the bag's
clock in **lockstep**:

1. the recorded ``reference`` (``nav_msgs/Path``, the recorded CDR bytes) is published
   latched, and the run waits until the node has taken it (its log says so) and has
   noticed that there is no ``/clock`` yet (so its clock watchdog is done with start-up);
2. ``/clock`` goes to one control period before the first recorded tick: the node runs one
   tick there (holding still), as the recorded node did when its clock started;
3. for each recorded tick ``t_k`` (the stamps of ``controller_state``, which the node
   publishes once per tick; without it, those of ``reference_sample``, or the command
   times): the odometry the recorded node had used by then -- every recorded message
   stamped at or before ``t_k - odom_age_k`` (``controller_state``), else ``t_k`` -- goes
   out as recorded, then ``/clock = t_k``; the node's timer fires at ``t_k``, and the
   next tick's data go out only once its ``controller_state`` and ``cmd_vel`` stamped
   ``t_k`` have arrived.

So the node sees what the recorded node saw, in the same order, at the same instants; its
commands are compared with the recorded ones and with the offline replay's at every tick
the offline replay compares. On a bag this package's nodes recorded in sim time (``dwmr
experiment``), the three agree to the rounding of the arithmetic (1e-9). ``--controller``
and ``--param`` replay the recording through another controller or other gains; a name of
:data:`dwmr_stsmc.ros.params.CONTROLLER_NODE_PARAMETERS` (``dist_stop``, ``clock_timeout``,
...) goes to the node only. The node's ``dist_stop`` is 0 unless given (``dwmr experiment``
runs with 0); give the recorded one for a run whose far-away stop latched.

The node's 15 ms timer fires when the clock reaches its next due instant (rcl's timer on ROS
time: due on the multiples of its period under ``use_sim_time``;
:func:`.node_clock.timer_fires`). A sim-time recording's ticks lie there already; a
wall-time recording's (the robot's) lie a little after its own timer's instants, and its
whole time is shifted by less than a period so that they fall just after the node's
(``time_shift_ns``, :func:`.node_clock.tick_shift`; the node computes with differences of
times only). A tick the node's timer still cannot run (closer than a period
to the previous one) is counted (``not_run``), not waited for. What would make the
comparison meaningless is reported, not hidden: the node's clock watchdog firing
(``clock_watchdog``: the player held the clock still for more than ``clock_timeout`` of wall
time -- a machine too busy -- and the watchdog reset the controller), ticks at which the
node used other odometry than the recorded node (``odometry_mismatch``), and a recorded
clock that went back (``clock_jumps``; and from ``/diagnostics``, jumps only the recorded
node saw), after which the recorded node reset itself in ways a replay cannot repeat.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis.replay.node_clock import (
    odometry_due,
    recorded_clock_jumps,
    reference_ticks,
    relative_path,
    shift_inputs,
    tick_shift,
    timer_fires,
)
from dwmr_stsmc.bag import (
    PATH_TYPE,
    POSE_TYPES,
    STATE_TYPE,
    BagError,
    decode_controller_state,
    decode_poses,
    open_bag,
)
from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import PARAMETERS, controller_kind
from dwmr_stsmc.core.errors import ConfigError, DwmrError

ANSWER_TIMEOUT_S = 10.0      # wall time the node has to answer one tick
CLOCK_AGAIN_S = 0.05         # /clock again after this long without an answer (best effort)
READY_TIMEOUT_S = 60.0       # ... to start, take the reference, notice the missing clock
RECORDED_RUN = "figures.json"   # what `dwmr experiment` writes beside a run's bag/


class NodeReplayError(DwmrError, RuntimeError):
    """The node could not be started or did not answer."""


# --- pure parts ------------------------------------------------------------------------

def recorded_run(bag) -> dict:
    """What ``dwmr experiment`` wrote about the run beside its bag (``figures.json``:
    controller, settings, predict), or ``{}``."""
    path = Path(bag)
    candidate = path.parent / RECORDED_RUN           # OUT/<run>/bag beside OUT/<run>/figures.json
    if path.name != "bag" or not candidate.is_file():
        return {}
    try:
        doc = json.loads(candidate.read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def split_params(params: dict) -> tuple[dict, dict]:
    """``(controller gains, node-only parameters)`` of ``--param`` values, each typed as the
    parameter's default (an integer or a bool where the node wants one)."""
    from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS

    def typed(value, default):
        if isinstance(default, bool):
            return bool(value)
        if isinstance(default, int):
            return int(value)
        return float(value) if isinstance(default, float) else value

    gains, node = {}, {}
    for name, value in params.items():
        if name in PARAMETERS:
            gains[name] = typed(value, PARAMETERS[name].default)
        elif name in CONTROLLER_NODE_PARAMETERS and name not in ("controller", "use_stamped"):
            node[name] = typed(value, CONTROLLER_NODE_PARAMETERS[name].default)
        else:
            import difflib

            known = [*PARAMETERS, *CONTROLLER_NODE_PARAMETERS]
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"unknown controller parameter {name!r}{hint}")
    return gains, node


# --- the bag ---------------------------------------------------------------------------

def _lockstep_inputs(path, *, odom_topic: str, reference_topic: str, state_topic: str,
                     offline_ticks: np.ndarray) -> dict:
    """The recorded bytes and times the lockstep needs (see the module docstring)."""
    from dwmr_stsmc.analysis.evaluate import ODOM_ALIASES, describe_topics, find_topic
    from dwmr_stsmc.bag.playback import jazzy_store, ros1_converter

    with open_bag(path) as bag:
        warnings = list(bag.warnings)
        odom_name = find_topic(bag, odom_topic, ODOM_ALIASES, POSE_TYPES)
        if odom_name is None or bag.topics[odom_name] != "nav_msgs/msg/Odometry":
            raise BagError(f"{path}: the node needs nav_msgs/Odometry on {odom_topic!r}; the "
                           f"bag has: {describe_topics(bag)}")
        ref_name = find_topic(bag, reference_topic, (), (PATH_TYPE,))
        if ref_name is None:
            raise BagError(f"{path}: the node needs its timed reference, a nav_msgs/Path on "
                           f"{reference_topic!r} (the recorded reference_sample is only its "
                           f"samples: replay without --node); the bag has: {describe_topics(bag)}")
        state_name = find_topic(bag, state_topic, (), (STATE_TYPE,))
        jumps = recorded_clock_jumps(bag)
        if jumps:
            warnings.append(f"the recorded node saw its clock go back {jumps} time(s) "
                            "(/diagnostics clock_jumps) and reset its controller then; the "
                            "replay, on the recorded ticks, does not")
        raw = bag.read([n for n in (odom_name, ref_name, state_name) if n])
        odom, ref = raw[odom_name], raw[ref_name]
        poses = decode_poses(odom, bag)
        odom_data, ref_data = list(odom.data), list(ref.data)
        if bag.kind == "ros1":
            store, cache = jazzy_store(), {}
            for which, name in (("odom", odom_name), ("ref", ref_name)):
                target, convert = ros1_converter(bag, bag.topics[name], store, cache)
                if target is None:
                    raise BagError(f"{path}: {name} cannot be converted to ROS 2: {convert}")
                if which == "odom":
                    odom_data = [bytes(convert(d)) for d in odom_data]
                else:
                    ref_data = [bytes(convert(d)) for d in ref_data]
        relative = relative_path(ref_data[0])
        live = None
        if state_name is not None:
            state = decode_controller_state(raw[state_name], bag, names=("x_e", "odom_age"))
            ticks, ages = state.t_ns, state.columns["odom_age"]
            live = np.isfinite(state.columns["x_e"])
            if not state.exact:
                raise BagError(f"{path}: its controller_state carries float times (a bag "
                               "recorded before the stamp fields): the node cannot be clocked "
                               "at its exact ticks; replay it without --node")
            ticks_from = state_name
        else:
            ticks, ages, ticks_from = offline_ticks, None, "the offline replay's ticks"
    # In the order recorded (the node's own): a clock that went back is replayed as such.
    ticks = np.asarray(ticks, dtype=np.int64)
    ages = None if ages is None else np.asarray(ages)
    live = np.ones(ticks.size, dtype=bool) if live is None else live
    keep = np.ones(ticks.size, dtype=bool)
    keep[1:] = ticks[1:] != ticks[:-1]
    ticks, live = ticks[keep], live[keep]
    ages = None if ages is None else ages[keep]
    o_order = np.argsort(poses.t_ns, kind="stable")
    ref_log = np.asarray(ref.log_ns, dtype=np.int64)
    return {"odom_name": odom_name, "ref_name": ref_name, "ticks": ticks,
            "due": odometry_due(ticks, ages), "odom_stamps": poses.t_ns[o_order],
            "odom_data": [odom_data[i] for i in o_order], "ref_log": ref_log,
            "ref_data": ref_data, "ref_before": reference_ticks(ref_log, ticks, live, relative),
            "warnings": warnings, "ticks_from": ticks_from,
            "recorded_age": (None if ages is None
                             else dict(zip(ticks.tolist(), ages.tolist(), strict=True)))}


# --- the run ---------------------------------------------------------------------------

def replay_node(path, offline: dict, *, controller: str = "stsmc", params: dict | None = None,
                odom_topic: str = "odom", reference_topic: str = "reference",
                state_topic: str = "controller_state", predict: bool = True,
                answer_timeout: float = ANSWER_TIMEOUT_S, log_dir: str | Path | None = None,
                log=None) -> dict:
    """Replay ``path`` through the controller node in lockstep (see the module docstring)
    and compare it with the recording and with ``offline``, the offline replay of the same
    controller and gains (:func:`dwmr_stsmc.analysis.replay.replay_bag`, which
    :func:`dwmr_stsmc.analysis.replay.replay_through_node` runs first); the result keys are
    those of ``dwmr replay --node --json``."""
    log = log or (lambda text: None)
    kind = controller_kind(controller)
    gains, node_params = split_params(dict(params or {}))
    inputs = _lockstep_inputs(path, odom_topic=odom_topic, reference_topic=reference_topic,
                              state_topic=state_topic, offline_ticks=offline["_ticks_ns"])
    period_ns = int(round(float(node_params.get("period", CONTROL_PERIOD)) * 1e9))
    shift = tick_shift(inputs["ticks"], period_ns)
    inputs = shift_inputs(inputs, shift)
    ticks = inputs["ticks"]
    pre_ns = int(ticks[0]) - period_ns
    if pre_ns <= period_ns:
        raise BagError(f"{path}: its first tick ({ticks[0] * 1e-9:.3f} s) is too early for "
                       "the node's clock to start one period before it")
    fires = timer_fires(np.concatenate(([pre_ns], ticks)), period_ns)[1:]
    node = {"controller": kind, **gains, "use_sim_time": True, "use_stamped": True,
            "dist_stop": 0.0, "predict_odometry": bool(predict), "diagnostics_period": 1.0,
            **node_params}
    own_logs = log_dir is None
    folder = Path(tempfile.mkdtemp(prefix="dwmr_replay_node_") if own_logs else log_dir)
    try:
        answers, stats = _lockstep(folder, node, inputs, fires, pre_ns, answer_timeout, log,
                                   float(node_params.get("clock_timeout", 0.5)))
    except BaseException:
        own_logs = False          # keep the node's log for whoever looks into it
        raise
    finally:
        if own_logs:
            shutil.rmtree(folder, ignore_errors=True)
    stats["shift_ns"] = shift
    return _compare(path, kind, {**gains, **node_params}, offline, inputs, answers, stats,
                    fires, None if own_logs else str(folder))


def _lockstep(folder: Path, params: dict, inputs: dict, fires, pre_ns: int,
              answer_timeout: float, log, clock_timeout: float):
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from dwmr_stsmc.ros.probe import Probe
    from dwmr_stsmc.ros.process.procs import NodeGroup, NodeProcessError
    from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    data = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    domain = claim_domain_id()
    ticks, due = inputs["ticks"], inputs["due"]
    stamps, odom_data = inputs["odom_stamps"], inputs["odom_data"]
    ref_data, ref_before = inputs["ref_data"], inputs["ref_before"]
    answers: dict[int, dict] = {}
    stats = {"clock_again": 0}
    odom_timeout_ns = int(round(float(params.get("odom_timeout", 0.2)) * 1e9))
    try:
        with NodeGroup(folder, domain) as nodes, Probe(domain, name="dwmr_replay") as probe:
            cmds = probe.subscribe("/cmd_vel", TwistStamped, QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            states = probe.subscribe("/controller_state", Float64MultiArray, QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            odom_pub = probe.publisher("/odom", Odometry, data)
            ref_pub = probe.publisher("/reference", PathMsg, latched)
            clock_pub = probe.publisher("/clock", Clock, QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE))
            clock = Clock()
            try:
                ctrl = nodes.start("controller", params=params)
                ctrl.wait_ready(READY_TIMEOUT_S)
                log(f"controller ready (pid {ctrl.pid}, domain {domain})")

                def send_reference(d: bytes) -> None:
                    """Publish a Path and wait until the node has taken it."""
                    offset = len(ctrl.log_text())
                    ref_pub.publish(d)
                    ctrl.wait_for_log(r"reference: \d+ poses|reference refused",
                                      READY_TIMEOUT_S, since=offset)
                    if "reference refused" in ctrl.log_text()[offset:]:
                        raise NodeReplayError("the node refused the recorded reference: "
                                              + _last_line(ctrl.log_text(), "refused"))

                r = 0                         # next recorded Path (ref_before: when)
                while r < len(ref_data) and ref_before[r] < 0:
                    send_reference(ref_data[r])
                    r += 1
                # Start-up without /clock trips its watchdog once; let that pass first.
                ctrl.wait_for_log(r"no /clock within", clock_timeout + READY_TIMEOUT_S)
                since = len(ctrl.log_text())

                def publish_clock(t_ns: int) -> None:
                    clock.clock.sec, clock.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
                    clock_pub.publish(clock)

                def wait_answer(t_ns: int, what: str) -> dict:
                    deadline = time.monotonic() + answer_timeout
                    next_check = time.monotonic() + 0.5
                    again = time.monotonic() + CLOCK_AGAIN_S
                    while True:
                        _collect(cmds, states, answers)
                        got = answers.get(t_ns)
                        if got is not None and "v" in got and "state" in got:
                            return got
                        now = time.monotonic()
                        if now > again:           # the node's /clock is best effort
                            publish_clock(t_ns)
                            stats["clock_again"] += 1
                            again = now + CLOCK_AGAIN_S
                        if now > next_check:
                            nodes.check_alive()
                            next_check = now + 0.5
                        if now > deadline:
                            raise NodeReplayError(
                                f"the controller did not answer {what} at {t_ns * 1e-9:.3f} s "
                                f"within {answer_timeout:g} s of wall time (node log: "
                                f"{ctrl.log_path})")
                        probe.executor.spin_once(timeout_sec=0.01)

                publish_clock(pre_ns)
                wait_answer(pre_ns, "the tick before the first")
                ctrl.wait_for_log(r"/clock is back", READY_TIMEOUT_S)   # watchdog: ok again
                wall0 = time.monotonic()
                j = 0                         # next odometry message
                for k in range(ticks.size):
                    t_k = int(ticks[k])
                    while r < len(ref_data) and ref_before[r] <= k:
                        send_reference(ref_data[r])
                        r += 1
                    # (what the node would refuse as late, it is not sent: a burst of it
                    # could crowd out what it needs)
                    late = (int(ticks[k - 1]) if k else pre_ns) - odom_timeout_ns
                    while j < len(odom_data) and stamps[j] <= due[k]:
                        if stamps[j] >= late:
                            odom_pub.publish(odom_data[j])
                        j += 1
                    publish_clock(t_k)
                    if fires[k]:
                        wait_answer(t_k, f"tick {k}")
                wall = time.monotonic() - wall0
                probe.spin_until(lambda: False, 0.1)
                _collect(cmds, states, answers)
                log_text = ctrl.log_text()[since:]
                nodes.stop()
            except NodeProcessError as err:
                said = [ln for ln in str(err).splitlines() if "cannot start:" in ln]
                why = said[-1].split("cannot start:", 1)[1] if said else str(err).splitlines()[0]
                raise NodeReplayError(f"the controller node: {' '.join(why.split())} "
                                      f"(its log: {folder / 'controller.log'})") from err
    finally:
        release_domain_id(domain)
    watchdog = log_text.count("clock_lost:") + log_text.count("no_clock:")
    stats.update(wall_s=wall, clock_watchdog=watchdog, domain=domain)
    return answers, stats


def _last_line(text: str, needle: str) -> str:
    lines = [ln for ln in text.splitlines() if needle in ln]
    return " ".join(lines[-1].split()) if lines else needle


def _collect(cmds, states, answers: dict) -> None:
    """File the node's new answers by their stamp: the first ``cmd_vel`` and the
    ``controller_state`` of each tick (a second command stamped alike is counted)."""
    from dwmr_stsmc.bag.state import STATE_FIELDS

    i_age, i_v, i_w = (STATE_FIELDS.index(n) for n in ("odom_age", "v_cmd", "w_cmd"))
    seen = getattr(cmds, "_seen", 0)
    for _, msg in cmds.items[seen:]:
        t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        a = answers.setdefault(t, {})
        if "v" in a:
            a["extra"] = a.get("extra", 0) + 1
        else:
            a["v"], a["w"] = float(msg.twist.linear.x), float(msg.twist.angular.z)
    cmds._seen = len(cmds.items)
    seen = getattr(states, "_seen", 0)
    for _, msg in states.items[seen:]:
        d = msg.data
        t = int(d[0]) * 1_000_000_000 + int(d[1])
        answers.setdefault(t, {})["state"] = (float(d[i_age]), float(d[i_v]), float(d[i_w]))
    states._seen = len(states.items)


def _compare(path, kind, params, offline, inputs, answers, stats, fires, logs) -> dict:
    series, row_ticks = offline["_series"], offline["_ticks_ns"]
    node_v = np.full(row_ticks.size, np.nan)
    node_w = np.full(row_ticks.size, np.nan)
    mismatch = 0
    ages = inputs["recorded_age"]
    shift = stats["shift_ns"]
    for i, t in enumerate((row_ticks - shift).tolist()):
        a = answers.get(t)
        if a is None or "v" not in a:
            continue
        node_v[i], node_w[i] = a["v"], a["w"]
        if ages is not None and "state" in a:
            rec, got = ages.get(t), a["state"][0]
            if rec is not None and math.isfinite(rec) and not (abs(got - rec) < 1e-9):
                mismatch += 1
    ran = np.isfinite(node_v)
    n = int(np.count_nonzero(ran))
    if n == 0:
        raise NodeReplayError(f"{path}: the node answered none of the ticks compared")
    t_rel = series[ran, 0]
    dv = node_v[ran] - series[ran, 3]
    dw = node_w[ran] - series[ran, 4]
    ov = node_v[ran] - series[ran, 1]
    ow = node_w[ran] - series[ran, 2]
    iv, iw = int(np.argmax(np.abs(dv))), int(np.argmax(np.abs(dw)))
    warnings = list(inputs["warnings"])
    not_run = int(np.count_nonzero(fires == 0))
    ticks = inputs["ticks"]
    jumps = int(np.count_nonzero(np.diff(ticks) < 0))
    if jumps:
        at = ", ".join(f"{(ticks[i] + shift) * 1e-9:.3f} s"
                       for i in np.flatnonzero(np.diff(ticks) < 0)[:3])
        warnings.append(f"the recorded node's clock went back {jumps} time(s) (after {at}): "
                        "it reset its controller there, and its timer and the player's differ "
                        "after such a jump")
    if not_run:
        warnings.append(f"{not_run} of {fires.size} recorded ticks fall between the node's "
                        "timer instants (closer than one period to the previous: a wall-time "
                        "recording?); the node could not run them, so the state it carries "
                        "differs from the recorded node's after them")
    if stats["clock_watchdog"]:
        warnings.append(f"the node's clock watchdog fired {stats['clock_watchdog']} time(s): "
                        "the player held /clock still for longer than clock_timeout of wall "
                        "time (a machine too busy?), which resets the controller; the "
                        "differences after it are not the node's")
    if mismatch:
        warnings.append(f"at {mismatch} tick(s) the node used other odometry than the "
                        "recorded node (odom_age differs): a message it did not get in time")
    wall = stats["wall_s"]
    return {"bag": str(path), "controller": kind, "params": params, "ticks": n,
            "max_abs_diff_v": float(abs(dv[iv])), "max_abs_diff_w": float(abs(dw[iw])),
            "rms_diff_v": float(np.sqrt(np.mean(dv * dv))),
            "rms_diff_w": float(np.sqrt(np.mean(dw * dw))),
            "max_abs_diff_v_t": float(t_rel[iv]), "max_abs_diff_w_t": float(t_rel[iw]),
            "vs_offline_max_abs_diff": float(max(np.max(np.abs(ov)), np.max(np.abs(ow)))),
            "offline_max_abs_diff": float(max(offline["v_max_diff"], offline["w_max_diff"])),
            "node_ticks": int(np.count_nonzero(fires)), "not_run": not_run,
            "skipped": int(row_ticks.size - n), "clock_watchdog": stats["clock_watchdog"],
            "odometry_mismatch": mismatch, "clock_jumps": jumps, "time_shift_ns": shift,
            "clock_resent": stats["clock_again"], "wall_s": wall,
            "ticks_per_s": (fires.size / wall) if wall > 0 else math.nan,
            "ticks_from": inputs["ticks_from"], "reference": inputs["ref_name"],
            "odom_topic": inputs["odom_name"], "commands_from": offline["commands_from"],
            "node_logs": logs, "warnings": warnings}


__all__ = ["NodeReplayError", "recorded_run", "replay_node", "split_params"]
