"""``dwmr replay BAG --controller KIND``: a core controller fed with a recording, offline.

Checks a new controller version (or other gains) against field recordings: at every
control tick of the recording the controller of :mod:`dwmr_stsmc.core.controllers` gets
what the recorded controller got -- the newest odometry sample stamped at or before the
tick (optionally predicted to the tick, :func:`dwmr_stsmc.core.closed_loop.control_step`,
as the controller node does) and the reference at the tick -- and its command is
compared with the recorded one: maximum and RMS difference per channel and the time of
the largest.

Where the recorded commands come from:

- ``controller_state`` (the controller node's internals, when recorded): its stamp gives
  the tick, ``v_cmd``, ``w_cmd`` the command and the stamp minus ``odom_age`` the stamp of
  the odometry sample the controller used -- exact, whatever the recorder's log times
  (older bags' float ``t`` is snapped to the reference stamps first);
- otherwise ``cmd_vel``: ticks are the stamps of the sampled-reference stream
  (``reference_sample``, published once per tick, twist = ``v_r``, ``w_r``) or, without
  it, the command times; each tick gets the first command recorded at or after it and
  before the next tick, and the newest odometry stamped at or before it.

The reference at a tick is the reference stream there (interpolated if need be), a
``nav_msgs/Path`` interpolated (``v_r``, ``w_r`` by differences), or ``--trajectory``.
The replayed controller starts from rest (zero integral terms) at the first tick, and
afresh after each tick at which the recorded one did not run its law (``controller_state``
NaN there: stale odometry, a stop, a clock that went back), as the node does.

``--node`` replays the recording through the controller node instead, in lockstep on the
bag's clock, and compares it with both (:mod:`dwmr_stsmc.analysis.replay.node`).
"""

from __future__ import annotations

import json
import math

import numpy as np

from dwmr_stsmc.core.closed_loop import control_step
from dwmr_stsmc.core.controllers import CONTROLLER_KINDS, make_controller
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.plant import Odometry
from dwmr_stsmc.core.trajectories import RefSample, make_trajectory, sample_many

from dwmr_stsmc.bag import (PATH_TYPE, POSE_TYPES, STATE_TYPE, TWIST_TYPES, BagError,
                           decode_controller_state, decode_path, decode_poses, decode_twists,
                           open_bag)
from dwmr_stsmc.analysis.evaluate import (CMD_ALIASES, MATCH_NS, ODOM_ALIASES, REFERENCE_ALIASES, describe_topics,
                       name_value, find_topic, snap_times)


def _diff_rates(t, x, y, theta):
    """``v``, ``w`` of a pose sequence by finite differences (signed along the heading)."""
    dt = np.gradient(t)
    dx, dy = np.gradient(x), np.gradient(y)
    v = (np.cos(theta) * dx + np.sin(theta) * dy) / dt
    w = np.gradient(np.unwrap(theta)) / dt
    return v, w


def replay_bag(path, *, controller: str = "stsmc", params: dict | None = None,
               odom_topic: str = "odom", reference_topic: str = "reference_sample",
               cmd_topic: str = "cmd_vel", state_topic: str = "controller_state",
               cmd_source: str = "auto", trajectory: str | None = None,
               start: float | None = None, predict: bool = True) -> dict:
    """Replay a bag through ``make_controller(controller, **params)``; see the module doc.

    ``cmd_source``: ``controller_state`` (tick times, commands and the odometry used, from
    its stamp, ``v_cmd``, ``w_cmd``, ``odom_age`` columns), ``cmd_vel`` (commands paired
    with ticks by time), or ``auto`` (the first if the bag has it).
    Returns ``ticks`` (compared), ``v_max_diff``, ``v_rms_diff``, ``v_max_diff_t`` (s since
    the first tick), the same for ``w``, and ``skipped`` (ticks without odometry or command);
    for the callers in this package also ``_series`` (per compared tick: s since the first,
    replayed v, w, recorded v, w) and ``_ticks_ns`` (those ticks, bag time in ns).
    """
    if cmd_source not in ("auto", "controller_state", "cmd_vel"):
        raise DwmrError("cmd_source must be auto, controller_state or cmd_vel, "
                        f"got {cmd_source!r}")
    ctrl = make_controller(controller, **dict(params or {}))
    with open_bag(path) as bag:
        warnings = list(bag.warnings)
        odom_name = find_topic(bag, odom_topic, ODOM_ALIASES, POSE_TYPES)
        state_name = (None if cmd_source == "cmd_vel"
                      else find_topic(bag, state_topic, (), (STATE_TYPE,)))
        if cmd_source == "controller_state" and state_name is None:
            raise BagError(f"{path}: no {STATE_TYPE} topic {state_topic!r}; "
                           f"the bag has: {describe_topics(bag)}")
        cmd_name = None if state_name else find_topic(bag, cmd_topic, CMD_ALIASES, TWIST_TYPES)
        ref_name = None if trajectory else find_topic(
            bag, reference_topic, REFERENCE_ALIASES, (*POSE_TYPES, PATH_TYPE))
        missing = [what for what, ok in (("odometry", odom_name),
                                         ("commands", state_name or cmd_name)) if not ok]
        if trajectory is None and ref_name is None:
            missing.append("a reference (or give --trajectory)")
        if missing:
            raise BagError(f"{path}: cannot replay without {', '.join(missing)}; "
                           f"the bag has: {describe_topics(bag)}")
        raw = bag.read([n for n in (odom_name, cmd_name, state_name, ref_name) if n])
        odom = decode_poses(raw[odom_name], bag)
        ref_is_path = ref_name is not None and bag.topics[ref_name] == PATH_TYPE
        ref = None
        if ref_name is not None:
            decode = decode_path if ref_is_path else decode_poses
            ref = decode(raw[ref_name], bag)
        if state_name:
            state = decode_controller_state(raw[state_name], bag)
        else:
            cmds = decode_twists(raw[cmd_name], bag)
    if odom.t_ns.size == 0:
        raise BagError(f"{path}: no odometry recorded on {odom_name}")
    order = np.argsort(odom.t_ns, kind="stable")
    o_t = odom.t_ns[order]
    o_x, o_y, o_th = odom.x[order], odom.y[order], odom.theta[order]
    o_v = odom.v[order] if odom.v is not None else np.zeros(o_t.size)
    o_w = odom.w[order] if odom.w is not None else np.zeros(o_t.size)
    stream = ref is not None and not ref_is_path
    if stream:
        r_order = np.argsort(ref.t_ns, kind="stable")
        r_t = ref.t_ns[r_order]
        r_x, r_y, r_th = ref.x[r_order], ref.y[r_order], np.unwrap(ref.theta[r_order])
        if ref.v is not None:
            r_v, r_w = ref.v[r_order], ref.w[r_order]
        else:
            r_v, r_w = _diff_rates(r_t / 1e9, r_x, r_y, r_th)

    # Ticks, the command recorded at each, and the odometry sample each used.
    if state_name:
        cols = state.columns
        live = np.isfinite(cols["x_e"])      # the controller ran its law at this tick
        ticks = state.t_ns[live]
        # After a tick at which it did not (stale odometry, a clock that went back, ...)
        # the node's controller starts afresh: so does the replayed one.
        restart = np.concatenate(([True], ~live[:-1]))[live]
        slack = 0 if state.exact else MATCH_NS
        if stream and not state.exact:       # an older bag's float seconds: snap them
            ticks = snap_times(ticks, r_t)
        cmd_v, cmd_w = cols["v_cmd"][live], cols["w_cmd"][live]
        has_cmd = np.ones(ticks.size, dtype=bool)
        age = cols["odom_age"][live]
        used = np.where(np.isfinite(age), ticks - np.round(age * 1e9).astype(np.int64), ticks)
        oi = np.searchsorted(o_t, used + slack, side="right") - 1
        source = f"{state_name} (stamp, v_cmd, w_cmd, odom_age)"
    else:
        c_order = np.argsort(cmds.t_ns, kind="stable")
        c_t, c_v, c_w = cmds.t_ns[c_order], cmds.v[c_order], cmds.w[c_order]
        if c_t.size == 0:
            raise BagError(f"{path}: no commands recorded on {cmd_name}")
        ticks = r_t if stream else c_t
        # Pair each tick with the first command at or after it (and before the next tick).
        nxt = np.append(ticks[1:], np.iinfo(np.int64).max)
        ci = np.searchsorted(c_t, ticks - MATCH_NS, side="left")
        cj = np.minimum(ci, c_t.size - 1)
        has_cmd = (ci < c_t.size) & (c_t[cj] < nxt)
        cmd_v, cmd_w = c_v[cj], c_w[cj]
        oi = np.searchsorted(o_t, ticks, side="right") - 1
        restart = np.zeros(ticks.size, dtype=bool)
        source = f"{cmd_name} (paired by time)"
    if ticks.size == 0:
        raise BagError(f"{path}: no control tick recorded")
    t0 = int(ticks[0])
    ts = (ticks - t0) / 1e9
    if stream:
        rt = (r_t - t0) / 1e9
        x_r, y_r, th_r = (np.interp(ts, rt, a) for a in (r_x, r_y, r_th))
        v_r, w_r = np.interp(ts, rt, r_v), np.interp(ts, rt, r_w)
    elif ref_is_path:
        rt = (ref.t_ns - t0) / 1e9
        th_u = np.unwrap(ref.theta)
        x_r, y_r, th_r = (np.interp(ts, rt, a) for a in (ref.x, ref.y, th_u))
        pv, pw = _diff_rates(rt, ref.x, ref.y, th_u)
        v_r, w_r = np.interp(ts, rt, pv), np.interp(ts, rt, pw)
    else:
        t_start = (t0 / 1e9 if start is None else float(start)) - t0 / 1e9
        samples = sample_many(make_trajectory(trajectory, start=t_start), ts)
        x_r, y_r, th_r, v_r, w_r = (samples[:, i] for i in (1, 2, 3, 4, 5))

    rows, row_ticks = [], []
    last = out = None
    for k in range(ticks.size):
        j = oi[k]
        if j < 0:
            continue
        if restart[k]:
            ctrl.reset()
            last = out = None
        sample = Odometry((o_t[j] - t0) / 1e9, o_x[j], o_y[j], o_th[j], o_v[j], o_w[j])
        r = RefSample(ts[k], x_r[k], y_r[k], float(th_r[k]), v_r[k], w_r[k], 0.0, 0.0)
        _, out = control_step(ctrl, r, sample, ts[k], 0.0 if last is None else ts[k] - last,
                              prev=None if out is None else (out.v, out.w), predict=predict)
        last = ts[k]
        if has_cmd[k]:
            rows.append((ts[k], out.v, out.w, cmd_v[k], cmd_w[k]))
            row_ticks.append(int(ticks[k]))
    if not rows:
        raise BagError(f"{path}: no tick has both odometry before it and a recorded command")
    a = np.array(rows)
    dv, dw = a[:, 1] - a[:, 3], a[:, 2] - a[:, 4]
    iv, iw = int(np.argmax(np.abs(dv))), int(np.argmax(np.abs(dw)))
    return {"bag": str(path), "controller": ctrl.kind, "ticks": int(a.shape[0]),
            "skipped": int(ticks.size - a.shape[0]),
            "v_max_diff": float(abs(dv[iv])), "v_rms_diff": float(np.sqrt(np.mean(dv * dv))),
            "v_max_diff_t": float(a[iv, 0]),
            "w_max_diff": float(abs(dw[iw])), "w_rms_diff": float(np.sqrt(np.mean(dw * dw))),
            "w_max_diff_t": float(a[iw, 0]),
            "commands_from": source, "ticks_from": ("controller_state" if state_name
                                                    else "reference stream" if stream
                                                    else "commands"),
            "reference": ref_name or f"trajectory {trajectory}", "odom_topic": odom_name,
            "predict": predict, "warnings": warnings, "_series": a,
            "_ticks_ns": np.asarray(row_ticks, dtype=np.int64)}


def replay_through_node(path, *, controller: str = "stsmc", params: dict | None = None,
                        odom_topic: str = "odom", path_topic: str = "reference",
                        reference_topic: str = "reference_sample", cmd_topic: str = "cmd_vel",
                        state_topic: str = "controller_state", cmd_source: str = "auto",
                        predict: bool = True, **options) -> dict:
    """``dwmr replay --node``: the offline replay of ``controller`` with ``params`` (the
    controller's own; those of the node go to the node only), then the controller node in
    lockstep on the bag's clock (:func:`dwmr_stsmc.analysis.replay.node.replay_node`, which
    takes ``options``), both compared with the recording and with each other."""
    from dwmr_stsmc.analysis.replay.node import replay_node, split_params

    gains, _ = split_params(dict(params or {}))
    offline = replay_bag(path, controller=controller, params=gains, odom_topic=odom_topic,
                         reference_topic=reference_topic, cmd_topic=cmd_topic,
                         state_topic=state_topic, cmd_source=cmd_source, predict=predict)
    return replay_node(path, offline, controller=controller, params=params,
                       odom_topic=odom_topic, reference_topic=path_topic,
                       state_topic=state_topic, predict=predict, **options)


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="recorded run (any bag `dwmr eval` reads)")
    parser.add_argument("--controller", choices=CONTROLLER_KINDS, default=None,
                        help="controller to replay (default: the recorded run's, from the "
                             "figures.json `dwmr experiment` writes beside its bag)")
    parser.add_argument("--param", type=name_value, action="append", default=[], metavar="NAME=VALUE",
                        help="controller parameter, e.g. a_v=0.8 (repeatable)")
    parser.add_argument("--odom-topic", default="odom")
    parser.add_argument("--reference-topic", default="reference_sample")
    parser.add_argument("--cmd-topic", default="cmd_vel")
    parser.add_argument("--state-topic", default="controller_state",
                        help="the controller's internals (stamp, v_cmd, w_cmd, odom_age columns)")
    parser.add_argument("--cmd-source", choices=("auto", "controller_state", "cmd_vel"),
                        default="auto", help="recorded commands from controller_state (exact "
                                             "tick times; auto: when present) or cmd_vel")
    parser.add_argument("--trajectory", help="reference from the core instead of the bag")
    parser.add_argument("--start", type=float, default=None,
                        help="bag time (s) at which --trajectory starts (default: first tick)")
    parser.add_argument("--no-predict", dest="predict", action="store_false",
                        help="use the odometry pose as is (no prediction to the tick)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="exit 2 if a command differs by more than this (m/s or rad/s)")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    node = parser.add_argument_group("through the controller node (--node)")
    node.add_argument("--node", action="store_true",
                      help="replay through a real controller node (its own process and "
                           "ROS_DOMAIN_ID, use_sim_time) in lockstep on the bag's clock, and "
                           "compare it with the recorded commands and the offline replay")
    node.add_argument("--path-topic", default="reference",
                      help="the timed reference the node follows (nav_msgs/Path)")
    node.add_argument("--answer-timeout", type=float, default=None, metavar="S",
                      help="wall seconds the node has to answer a tick (default 10)")
    node.add_argument("--logs", metavar="DIR", help="keep the node's log in DIR")


def _controller_and_params(args) -> tuple[str, dict, bool]:
    """The controller, its parameters and prediction: ``--controller`` and ``--param``, on
    top of the recorded run's (what ``dwmr experiment`` wrote beside its bag) if any."""
    from dwmr_stsmc.analysis.replay.node import recorded_run

    recorded = recorded_run(args.bag)
    kind = args.controller or recorded.get("controller")
    if not kind:
        # A path that is no bag is said so first: no controller would replay it.
        with open_bag(args.bag):
            pass
        raise DwmrError(f"{args.bag}: give --controller (no figures.json of `dwmr experiment` "
                        "beside the bag says which controller recorded it)")
    params = {}
    if kind == recorded.get("controller"):
        params = {k.split(".", 1)[1]: v for k, v in (recorded.get("settings") or {}).items()
                  if k.startswith("controller.")}
    for key, value in args.param:
        params[key] = value
    predict = args.predict and bool(recorded.get("predict", True))
    return kind, params, predict


def _print_node(res: dict) -> None:
    print(f"{res['bag']}: controller node ({res['controller']}) in lockstep over "
          f"{res['ticks']} ticks ({res['not_run']} not run, {res['skipped']} skipped), "
          f"{res['ticks_per_s']:.0f} ticks/s, reference {res['reference']}")
    for ch, unit in (("v", "m/s"), ("w", "rad/s")):
        print(f"  {ch}: max |node - recorded| {res[f'max_abs_diff_{ch}']:.3g} {unit} at "
              f"t = {res[f'max_abs_diff_{ch}_t']:.3f} s, RMS {res[f'rms_diff_{ch}']:.3g} {unit}")
    print(f"  max |node - offline replay| {res['vs_offline_max_abs_diff']:.3g}; "
          f"offline vs recorded {res['offline_max_abs_diff']:.3g}")


def run(args) -> int:
    if args.tolerance is not None and not args.tolerance >= 0:
        raise DwmrError(f"--tolerance must be >= 0, got {args.tolerance}")
    kind, params, predict = _controller_and_params(args)
    if args.node:
        from dwmr_stsmc.analysis.replay.node import ANSWER_TIMEOUT_S

        timeout = ANSWER_TIMEOUT_S if args.answer_timeout is None else args.answer_timeout
        if not (math.isfinite(timeout) and timeout > 0):
            raise DwmrError(f"--answer-timeout must be > 0 s, got {timeout:g}")
        if args.trajectory:
            raise DwmrError("--node follows the bag's timed reference (nav_msgs/Path): "
                            "--trajectory is for the offline replay")
        res = replay_through_node(args.bag, controller=kind, params=params,
                                  odom_topic=args.odom_topic, path_topic=args.path_topic,
                                  reference_topic=args.reference_topic, cmd_topic=args.cmd_topic,
                                  state_topic=args.state_topic, cmd_source=args.cmd_source,
                                  predict=predict, answer_timeout=timeout, log_dir=args.logs)
        _report(res, args.json, _print_node)
        worst = max(res["max_abs_diff_v"], res["max_abs_diff_w"])
    else:
        from dwmr_stsmc.analysis.replay.node import split_params

        gains, node_only = split_params(params)
        if node_only:
            raise DwmrError(f"{', '.join(node_only)}: a parameter of the controller node, "
                            "not of the controller: give --node")
        res = _offline(args, kind, gains, predict)
        worst = max(res["v_max_diff"], res["w_max_diff"])
    if args.tolerance is not None and worst > args.tolerance:
        return 2
    return 0


def _offline(args, kind: str, params: dict, predict: bool) -> dict:
    res = replay_bag(args.bag, controller=kind, params=params,
                     odom_topic=args.odom_topic, reference_topic=args.reference_topic,
                     cmd_topic=args.cmd_topic, state_topic=args.state_topic,
                     cmd_source=args.cmd_source, trajectory=args.trajectory, start=args.start,
                     predict=predict)
    res.pop("_series")
    res.pop("_ticks_ns")
    _report(res, args.json, _print_offline)
    return res


def _print_offline(res: dict) -> None:
    print(f"{res['bag']}: {res['controller']} replayed over {res['ticks']} ticks "
          f"({res['skipped']} skipped), reference {res['reference']}")
    for ch, unit in (("v", "m/s"), ("w", "rad/s")):
        print(f"  {ch}: max |diff| {res[f'{ch}_max_diff']:.3g} {unit} at "
              f"t = {res[f'{ch}_max_diff_t']:.3f} s, RMS {res[f'{ch}_rms_diff']:.3g} {unit}")


def _report(res: dict, as_json: bool, print_text) -> None:
    """The warnings on stderr, then the result as JSON (non-finite as null) or as text."""
    import sys

    for w in res["warnings"]:
        print(f"dwmr replay: warning: {w}", file=sys.stderr)
    if as_json:
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                          for k, v in res.items()}, indent=2))
    else:
        print_text(res)
