"""A core controller fed with a recording, offline (``dwmr replay``, :mod:`dwmr_stsmc.cli.replay`).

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

import numpy as np

from dwmr_stsmc.analysis.evaluate import (
    CMD_ALIASES,
    MATCH_NS,
    ODOM_ALIASES,
    REFERENCE_ALIASES,
    describe_topics,
    find_topic,
    snap_times,
)
from dwmr_stsmc.bag import (
    PATH_TYPE,
    POSE_TYPES,
    STATE_TYPE,
    TWIST_TYPES,
    BagError,
    decode_controller_state,
    decode_path,
    decode_poses,
    decode_twists,
    open_bag,
)
from dwmr_stsmc.core.closed_loop import control_step
from dwmr_stsmc.core.controllers import make_controller
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.plant import Odometry
from dwmr_stsmc.core.trajectories import RefSample, make_trajectory, sample_many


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
