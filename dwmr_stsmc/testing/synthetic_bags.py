"""Synthetic recordings with known figures, for the tests and ``dwmr bench eval``.

:func:`synthesize_run` writes a run whose tracking error is a known constant (rosbag2 MCAP
or sqlite3, or ROS 1, by rosbags' writers); :func:`synthesize_closed_loop` records the
core's closed loop as the ROS nodes would publish it, ``controller_state`` included
(:mod:`.state`). :func:`message_builders` makes rosbags message objects of the few types
involved. Headings go through :func:`dwmr_stsmc.core.geometry.yaw_to_quaternion`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dwmr_stsmc.bag.state import (
    LEGACY_TIME_FIELD,
    PROGRESS_FIELDS,
    STAMP_FIELDS,
    STATE_FIELDS,
    STATE_TYPE,
    state_row,
)
from dwmr_stsmc.core.geometry import yaw_to_quaternion
from dwmr_stsmc.core.trajectories import make_trajectory, sample_many

T0_NS = 1_700_000_000_000_000_000   # bag time of the first sample of synthetic runs



# ------------------------------------------------------------------------ synthetic runs

def message_builders(store) -> dict:
    """Makers of rosbags message objects of ``store`` (ROS 2 Jazzy or ROS 1 Noetic):
    ``odometry``, ``twist``, ``pose_stamped``, ``path``; stamps in integer ns."""
    T = store.types
    cov = np.zeros(36)
    ros1 = "std_msgs/msg/Header" in T and any(n == "seq" for n, _ in store.fielddefs[
        "std_msgs/msg/Header"][1])

    def header(t_ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000),
                                                 nanosec=int(t_ns % 1_000_000_000))
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(x, y, th):
        qx, qy, qz, qw = yaw_to_quaternion(float(th))
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))

    def twist(v, w):
        V = T["geometry_msgs/msg/Vector3"]
        return T["geometry_msgs/msg/Twist"](linear=V(x=float(v), y=0.0, z=0.0),
                                            angular=V(x=0.0, y=0.0, z=float(w)))

    def odometry(t_ns, x, y, th, v, w, frame="odom", child="base_link"):
        return T["nav_msgs/msg/Odometry"](
            header=header(t_ns, frame), child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, th), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist(v, w), covariance=cov))

    def pose_stamped(t_ns, x, y, th, frame="odom"):
        return T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, frame), pose=pose(x, y, th))

    def path(t_ns, poses, frame="odom"):
        return T["nav_msgs/msg/Path"](header=header(t_ns, frame), poses=poses)

    return {"odometry": odometry, "twist": twist, "pose_stamped": pose_stamped, "path": path}


def synthesize_run(path: str | Path, *, duration: float = 60.0, period: float = 0.015,
                   trajectory: str = "C1", error: tuple[float, float, float] = (0.05, -0.03, 0.02),
                   storage: str = "mcap", reference: str | None = "odometry",
                   odom_topic: str = "/odom", reference_topic: str | None = None,
                   cmd_topic: str | None = "/cmd_vel", cmd_wave: tuple[float, float] = (0.05, 2.0),
                   path_period: float = 0.1, t0_ns: int = T0_NS, stamped: bool = True,
                   frame_id: str = "odom") -> dict:
    """Write a run whose tracking error is known: the robot sits at a constant offset
    ``error = (x_e, y_e, theta_e)`` (robot frame, (10)) from the reference ``trajectory``.

    So ``e_rms = hypot(x_e, y_e)`` and ``theta_rms = |theta_e|`` exactly. Commands are
    ``v = v_r + A sin(2 pi f t)``, ``w = w_r`` with ``cmd_wave = (A, f)``: the chattering
    index of ``v`` is then ``2 f`` (two slope reversals per period). ``storage``: ``mcap`` or
    ``sqlite3`` (rosbag2 directory by rosbags' Writer) or ``ros1`` (a ``.bag`` file).
    ``reference``: ``odometry`` (sampled stream), ``pose`` (PoseStamped), ``path``
    (one nav_msgs/Path with stamps relative to its reception) or ``None``.
    Returns the expected figures and what was written.
    """
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    traj = make_trajectory(trajectory)
    n = int(round(duration / period)) + 1
    t_rel = np.arange(n) * period
    t_ns = t0_ns + np.round(t_rel * 1e9).astype(np.int64)
    ref = sample_many(traj, t_rel)                     # t, x, y, theta, v, w, dv, dw
    x_e, y_e, th_e = error
    theta = ref[:, 3] - th_e
    c, s = np.cos(theta), np.sin(theta)
    x = ref[:, 1] - (c * x_e - s * y_e)
    y = ref[:, 2] - (s * x_e + c * y_e)
    amp, freq = cmd_wave
    v_cmd = ref[:, 4] + amp * np.sin(2 * math.pi * freq * t_rel)
    w_cmd = ref[:, 5]

    ros1 = storage == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    build = message_builders(store)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    reference_topic = reference_topic or {"odometry": "/reference_sample",
                                          "pose": "/reference_sample",
                                          "path": "/reference"}.get(reference or "", None)

    def stamp(k):
        return int(t_ns[k]) if stamped else 0

    path.parent.mkdir(parents=True, exist_ok=True)
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        writer = Writer(path, version=9, storage_plugin=plugin)
    with writer:
        c_odom = writer.add_connection(odom_topic, "nav_msgs/msg/Odometry", typestore=store)
        c_cmd = (writer.add_connection(cmd_topic, "geometry_msgs/msg/Twist", typestore=store)
                 if cmd_topic else None)
        ref_type = {"odometry": "nav_msgs/msg/Odometry", "pose": "geometry_msgs/msg/PoseStamped",
                    "path": "nav_msgs/msg/Path"}.get(reference or "")
        c_ref = (writer.add_connection(reference_topic, ref_type, typestore=store)
                 if ref_type else None)
        if reference == "path":
            step = max(1, int(round(path_period / period)))
            idx = list(range(0, n, step))
            if idx[-1] != n - 1:
                idx.append(n - 1)
            poses = [build["pose_stamped"](int(t_ns[k] - t0_ns), ref[k, 1], ref[k, 2], ref[k, 3])
                     for k in idx]
            writer.write(c_ref, int(t_ns[0]), bytes(ser(build["path"](0, poses), ref_type)))
        for k in range(n):
            odom = build["odometry"](stamp(k), x[k], y[k], theta[k], ref[k, 4], ref[k, 5],
                                     frame=frame_id)
            writer.write(c_odom, int(t_ns[k]), bytes(ser(odom, "nav_msgs/msg/Odometry")))
            if reference == "odometry":
                msg = build["odometry"](stamp(k), ref[k, 1], ref[k, 2], ref[k, 3], ref[k, 4],
                                        ref[k, 5])
                writer.write(c_ref, int(t_ns[k]), bytes(ser(msg, ref_type)))
            elif reference == "pose":
                msg = build["pose_stamped"](stamp(k), ref[k, 1], ref[k, 2], ref[k, 3])
                writer.write(c_ref, int(t_ns[k]), bytes(ser(msg, ref_type)))
            if c_cmd is not None:
                # Commands a little after the odometry they answer, as a controller would.
                writer.write(c_cmd, int(t_ns[k]) + 1_000_000,
                             bytes(ser(build["twist"](v_cmd[k], w_cmd[k]),
                                       "geometry_msgs/msg/Twist")))
    messages = n * (1 + (cmd_topic is not None) + (reference in ("odometry", "pose")))
    return {"path": str(path), "e_rms": math.hypot(x_e, y_e), "theta_rms": abs(th_e),
            "e_max": math.hypot(x_e, y_e), "chatter_v_hz": 2.0 * freq if amp else 0.0,
            "samples": n, "messages": messages + (reference == "path"),
            "duration_s": float(t_rel[-1]), "t0_ns": t0_ns, "x": x, "y": y, "theta": theta,
            "v_cmd": v_cmd, "w_cmd": w_cmd, "t_ns": t_ns}


def synthesize_closed_loop(path: str | Path, *, trajectory: str = "C1",
                           controller: str = "stsmc", profile: str = "nominal",
                           duration: float = 30.0, predict: bool = True,
                           controller_params: dict | None = None, cmd_delay: float = 3e-4,
                           reference: bool = True, t0_ns: int = T0_NS,
                           recorded_v_offset: tuple[int, float] | None = None,
                           state: bool = False, legacy_state: bool = False,
                           cmd_log_jitter: float = 0.0, seed: int = 0) -> dict:
    """Record the core's closed loop (:func:`control_step` around the Powerbot plant, as
    :func:`run_closed_loop` runs it) as the ROS nodes would publish it: every odometry
    sample on ``/odom`` (stamped at its time), the reference of each tick on
    ``/reference_sample`` (``nav_msgs/Odometry``, twist = ``v_r``, ``w_r``), the command on
    ``/cmd_vel`` logged ``cmd_delay`` after the tick, the true pose on ``/ground_truth``.
    Written with rosbags (rosbag2, MCAP). ``recorded_v_offset = (k, dv)`` adds ``dv`` to the
    *recorded* ``v`` of tick ``k`` only (the plant gets the true command), a known
    difference for replay to find. ``state`` also writes ``/controller_state`` (the
    controller node's layout, :data:`.state.STATE_FIELDS`: the tick's exact stamp, errors,
    ..., ``v_cmd``, ``w_cmd``, ``period``, ``odom_age`` from the integer stamps, as the node
    computes it; ``legacy_state``: as bags recorded before the stamp fields were, its time a
    float field ``t`` in s); ``cmd_log_jitter`` (s) shifts each command's log time by a
    uniform random amount in ``[-j, j]`` (``seed``), as a recorder on sim time may log them.
    Returns the commands and where the bag is.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD, control_step
    from dwmr_stsmc.core.run_config import RunConfig

    store = get_typestore(Stores.ROS2_JAZZY)
    build = message_builders(store)
    ser = store.serialize_cdr
    exp = RunConfig.of(trajectory, controller, profile, duration, gains=controller_params)
    traj, ctrl, plant = exp.build()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def ns(t: float) -> int:
        return t0_ns + int(round(t * 1e9))

    steps = int(round(duration / CONTROL_PERIOD))
    cmds, odom = [], None
    t_start = plant.t
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        c_truth = writer.add_connection("/ground_truth", "nav_msgs/msg/Odometry", typestore=store)
        c_ref = (writer.add_connection("/reference_sample", "nav_msgs/msg/Odometry",
                                       typestore=store) if reference else None)
        c_cmd = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=store)
        c_state = (writer.add_connection("/controller_state", STATE_TYPE, typestore=store)
                   if state else None)
        rng = np.random.default_rng(seed)
        T = store.types
        # A legacy bag predates the stamp fields and the progress fields after them.
        kept = len(STATE_FIELDS) - len(PROGRESS_FIELDS)
        fields = STATE_FIELDS[len(STAMP_FIELDS):kept] if legacy_state else STATE_FIELDS
        fields = (LEGACY_TIME_FIELD, *fields) if legacy_state else fields
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[T["std_msgs/msg/MultiArrayDimension"](label=",".join(fields), size=len(fields),
                                                       stride=len(fields))],
            data_offset=0)
        last_t = None
        prev = None      # the previous command (rate limits); the odometry's twist at first
        for k in range(steps + 1):
            t = t_start + k * CONTROL_PERIOD
            for sample in plant.take_odometry():
                odom = sample
                writer.write(c_odom, ns(sample.t - t_start), bytes(ser(build["odometry"](
                    ns(sample.t - t_start), sample.x, sample.y, sample.theta, sample.v, sample.w),
                    "nav_msgs/msg/Odometry")))
            ref = traj.sample(t)
            period = math.nan if last_t is None else t - last_t
            err, out = control_step(ctrl, ref, odom, t, 0.0 if last_t is None else t - last_t,
                                    prev=prev, predict=predict)
            last_t, prev = t, (out.v, out.w)
            plant.command(t, out.v, out.w)
            tick = ns(t - t_start)
            if c_ref is not None:
                writer.write(c_ref, tick, bytes(ser(build["odometry"](
                    tick, ref.x, ref.y, ref.theta, ref.v, ref.w), "nav_msgs/msg/Odometry")))
            writer.write(c_truth, tick, bytes(ser(build["odometry"](
                tick, *plant.pose, plant.v, plant.w), "nav_msgs/msg/Odometry")))
            v_rec = out.v + (recorded_v_offset[1] if recorded_v_offset
                             and recorded_v_offset[0] == k else 0.0)
            jitter = rng.uniform(-cmd_log_jitter, cmd_log_jitter) if cmd_log_jitter else 0.0
            writer.write(c_cmd, tick + int(round((cmd_delay + jitter) * 1e9)),
                         bytes(ser(build["twist"](v_rec, out.w), "geometry_msgs/msg/Twist")))
            if c_state is not None:
                values = state_row(tick, x_e=err.x_e, y_e=err.y_e, theta_e=err.theta_e,
                                   e=err.distance, sigma_v=out.sigma_v, sigma_w=out.sigma_w,
                                   int_v=out.int_v, int_w=out.int_w, v_raw=out.v_raw,
                                   w_raw=out.w_raw, v_cmd=v_rec, w_cmd=out.w, period=period,
                                   odom_age=(tick - ns(odom.t - t_start)) * 1e-9,
                                   s_sec=tick // 1_000_000_000, s_nsec=tick % 1_000_000_000,
                                   ds_dt=1.0, held=0.0)
                if legacy_state:
                    values = (tick * 1e-9, *values[len(STAMP_FIELDS):kept])
                msg = T[STATE_TYPE](layout=layout, data=np.array(values, dtype=float))
                writer.write(c_state, tick + 2000, bytes(ser(msg, STATE_TYPE)))
            cmds.append((t - t_start, out.v, out.w))
            plant.advance(t + CONTROL_PERIOD)
    return {"path": str(path), "t0_ns": t0_ns, "commands": np.array(cmds),
            "trajectory": trajectory, "controller": controller}


