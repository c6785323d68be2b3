"""``dwmr bench eval``: evaluation speed against rosbags, and the recorder under load.

Figures (``run_bench(args) -> dict``):

- ``eval_1h_s``: :func:`evaluate_bag` on a synthetic one-hour recording (odometry and
  commands every 15 ms, 480,000 messages, written once by rosbags into ``--cache``) with
  the reference from the core (``--trajectory C1``); ``eval_e_rms_error`` is how far its
  ``e_rms`` is from the value the recording was built with.
- ``rosbags_read_s``: rosbags' ``AnyReader`` reading and deserializing the same messages,
  in the same run; ``eval_vs_rosbags_read`` = ``eval_1h_s / rosbags_read_s`` (<= 1 wanted).
- ``recorder_*``: the recorder node recording ``--rate`` messages per second (odometry and
  commands from a publisher process) for ``--recorder-seconds``; ``recorder_cpu_pct`` is
  its CPU time over wall time (psutil, % of one core) while the publisher runs,
  ``recorder_dropped`` the messages published but missing from the bag.

This module also holds what tests share with the benchmark: :func:`synthesize_run`
(bags with a known tracking error, written by rosbags in rosbag2 MCAP / sqlite3 or ROS 1
format), :func:`publisher_main` (a small rclpy publisher process) and
:class:`RecorderProcess` (the recorder node as a subprocess).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.trajectories import make_trajectory, sample_many

T0_NS = 1_700_000_000_000_000_000   # bag time of the first sample of synthetic runs


# ------------------------------------------------------------------------ synthetic runs

def _builders(store):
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
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2),
                                                          w=math.cos(th / 2)))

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
    build = _builders(store)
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
                           state: bool = False, cmd_log_jitter: float = 0.0,
                           seed: int = 0) -> dict:
    """Record the core's closed loop (:func:`control_step` around the Powerbot plant, as
    :func:`run_closed_loop` runs it) as the ROS nodes would publish it: every odometry
    sample on ``/odom`` (stamped at its time), the reference of each tick on
    ``/reference_sample`` (``nav_msgs/Odometry``, twist = ``v_r``, ``w_r``), the command on
    ``/cmd_vel`` logged ``cmd_delay`` after the tick, the true pose on ``/ground_truth``.
    Written with rosbags (rosbag2, MCAP). ``recorded_v_offset = (k, dv)`` adds ``dv`` to the
    *recorded* ``v`` of tick ``k`` only (the plant gets the true command), a known
    difference for replay to find. ``state`` also writes ``/controller_state`` (the
    controller node's layout: ``t``, errors, ..., ``v_cmd``, ``w_cmd``, ``period``,
    ``odom_age``); ``cmd_log_jitter`` (s) shifts each command's log time by a uniform
    random amount in ``[-j, j]`` (``seed``), as a recorder on sim time may log them.
    Returns the commands and where the bag is.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD, control_step
    from dwmr_stsmc.core.experiment import Experiment

    store = get_typestore(Stores.ROS2_JAZZY)
    build = _builders(store)
    ser = store.serialize_cdr
    exp = Experiment.of(trajectory, controller, profile, duration, gains=controller_params)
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
        c_state = (writer.add_connection("/controller_state", "std_msgs/msg/Float64MultiArray",
                                         typestore=store) if state else None)
        rng = np.random.default_rng(seed)
        T = store.types
        label = ("t,x_e,y_e,theta_e,e,sigma_v,sigma_w,int_v,int_w,v_raw,w_raw,v_cmd,w_cmd,"
                 "period,odom_age")
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[T["std_msgs/msg/MultiArrayDimension"](label=label, size=15, stride=15)],
            data_offset=0)
        last_t = None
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
                                    prev=None if last_t is None else (out.v, out.w),
                                    predict=predict)
            last_t = t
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
                values = [tick * 1e-9, *err, err.distance, out.sigma_v, out.sigma_w, out.int_v,
                          out.int_w, out.v_raw, out.w_raw, v_rec, out.w, period, t - odom.t]
                msg = T["std_msgs/msg/Float64MultiArray"](layout=layout,
                                                          data=np.array(values, dtype=float))
                writer.write(c_state, tick + 2000,
                             bytes(ser(msg, "std_msgs/msg/Float64MultiArray")))
            cmds.append((t - t_start, out.v, out.w))
            plant.advance(t + CONTROL_PERIOD)
    return {"path": str(path), "t0_ns": t0_ns, "commands": np.array(cmds),
            "trajectory": trajectory, "controller": controller}


# --------------------------------------------------------------------- publisher process

def publisher_main(argv: list[str] | None = None) -> int:
    """A test publisher: ``python -c 'from dwmr_stsmc.tools.bench_eval import publisher_main;
    publisher_main()' JSON`` with JSON options ``rate`` (Hz per topic), ``duration`` (s),
    ``wait_s`` (for subscribers), ``path`` (publish a transient-local reference first),
    ``clock`` (own the time: publish ``/clock`` at ``sim_t0_s + k / rate`` before each
    odometry message, which is then stamped with that sim time).

    Publishes ``odom`` (header stamp = wall time of publishing, ``pose.position.x = k``)
    and ``cmd_vel`` (``linear.x = k``) in step; prints JSON lines ``{"event": "start"}``
    and, at the end, ``{"event": "done", "count": k, "stamps": [...]}``.
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry, Path as PathMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile

    opts = json.loads((argv or sys.argv[1:])[0])
    rate, duration = float(opts.get("rate", 500.0)), float(opts.get("duration", 3.0))
    rclpy.init()
    node = rclpy.create_node("dwmr_test_publisher")
    pubs = [node.create_publisher(Odometry, "odom", 100),
            node.create_publisher(Twist, "cmd_vel", 100)]
    clock_pub = None
    if opts.get("clock", False):
        from rosgraph_msgs.msg import Clock

        clock_pub = node.create_publisher(Clock, "/clock", 10)
        sim_t0_ns = int(float(opts.get("sim_t0_s", 1000.0)) * 1e9)
    if opts.get("path", True):
        latched_qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        latched = node.create_publisher(PathMsg, "reference", latched_qos)
        msg = PathMsg()
        msg.header.frame_id = "odom"
        for i in range(3):
            p = PoseStamped()
            p.header.stamp.sec = i
            p.pose.position.x = float(i)
            msg.poses.append(p)
        latched.publish(msg)
    deadline = time.monotonic() + float(opts.get("wait_s", 20.0))
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.02)
    print(json.dumps({"event": "start", "t_ns": time.time_ns(),
                      "subscribed": all(p.get_subscription_count() for p in pubs)}), flush=True)
    stamps = []
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < duration:
        now = time.time_ns()
        if clock_pub is not None:
            now = sim_t0_ns + int(k * 1e9 / rate)
            tick = Clock()
            tick.clock.sec, tick.clock.nanosec = divmod(now, 1_000_000_000)
            clock_pub.publish(tick)
        odom = Odometry()
        odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(now, 1_000_000_000)
        odom.header.frame_id = "odom"
        odom.pose.pose.position.x = float(k)
        cmd = Twist()
        cmd.linear.x = float(k)
        pubs[0].publish(odom)
        pubs[1].publish(cmd)
        stamps.append(now)
        k += 1
        pause = start + k / rate - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    print(json.dumps({"event": "done", "count": k, "t_ns": time.time_ns(), "stamps": stamps}),
          flush=True)
    # Stay a moment so reliable DDS delivers the last samples before the writer goes away.
    time.sleep(float(opts.get("linger_s", 0.5)))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


PUBLISHER_CODE = ("import sys; from dwmr_stsmc.tools.bench_eval import publisher_main; "
                  "sys.exit(publisher_main())")


class ProcessLines:
    """A subprocess whose stdout and stderr lines are collected by reader threads."""

    def __init__(self, cmd: list[str], env: dict) -> None:
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self._cond = threading.Condition()
        self._threads = [threading.Thread(target=self._pump, args=(s, lst), daemon=True)
                         for s, lst in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    def _pump(self, stream, lines):
        for line in stream:
            with self._cond:
                lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_for(self, pattern: str, *, timeout: float, stream: str = "any") -> str | None:
        """The first line matching ``pattern`` (regex), waiting up to ``timeout`` seconds."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                pools = {"out": [self.out], "err": [self.err], "any": [self.out, self.err]}[stream]
                for pool in pools:
                    for line in pool:
                        if rx.search(line):
                            return line
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None and not self._alive_pumps():
                    return None
                self._cond.wait(min(left, 0.1))

    def _alive_pumps(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def finish(self, timeout: float = 20.0) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        for t in self._threads:
            t.join(2.0)
        return rc

    def json_events(self) -> list[dict]:
        events = []
        for line in self.out:
            if line.startswith("{"):
                try:
                    events.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
        return events


def _ros_param(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return str(value)


class RecorderProcess(ProcessLines):
    """The recorder node (``python -m dwmr_stsmc.ros.recorder_node``) as a subprocess."""

    def __init__(self, output: str | Path, *, env: dict, **params) -> None:
        cmd = [sys.executable, "-m", "dwmr_stsmc.ros.recorder_node", "--ros-args",
               "-p", f"output:={output}"]
        for key, value in params.items():
            cmd += ["-p", f"{key}:={_ros_param(value)}"]
        super().__init__(cmd, env)
        self.output = Path(output)

    def wait_recording(self, topic: str, timeout: float = 20.0) -> bool:
        return self.wait_for(rf"recording {re.escape(topic)} \[", timeout=timeout) is not None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.finish(timeout)


def start_publisher(env: dict, **opts) -> ProcessLines:
    return ProcessLines([sys.executable, "-c", PUBLISHER_CODE, json.dumps(opts)], env)


# ------------------------------------------------------------------------------ benchmark

def add_arguments(parser) -> None:
    parser.add_argument("--hours", type=float, default=1.0,
                        help="length of the synthetic recording (default 1 h = 480,000 messages)")
    parser.add_argument("--cache", default=os.path.join(os.environ.get("TMPDIR", "/tmp"),
                                                        "dwmr_bench_cache"),
                        help="where the synthetic recording is written once (default /tmp/...)")
    parser.add_argument("--recorder-seconds", type=float, default=10.0,
                        help="how long the recorder records under load (0 skips it)")
    parser.add_argument("--rate", type=float, default=1000.0,
                        help="messages per second sent to the recorder (half odom, half cmd_vel)")


def _cached_bag(cache: Path, hours: float) -> tuple[Path, dict, float]:
    name = f"eval_{hours:g}h_c1"
    bag = cache / name
    info_file = cache / f"{name}.json"
    if bag.exists() and info_file.exists():
        return bag, json.loads(info_file.read_text()), 0.0
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f"{name}.tmp{os.getpid()}"
    t0 = time.perf_counter()
    info = synthesize_run(tmp, duration=hours * 3600.0, reference=None, storage="mcap")
    took = time.perf_counter() - t0
    os.replace(tmp, bag)
    keep = {k: v for k, v in info.items() if not isinstance(v, np.ndarray)}
    keep["path"] = str(bag)
    info_file.write_text(json.dumps(keep))
    return bag, keep, took


def _rosbags_read(bag: Path) -> tuple[float, int]:
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def bench_recorder(seconds: float, rate: float, workdir: Path) -> dict:
    """Record ``rate`` msg/s for ``seconds``; CPU of the recorder process and drops."""
    import psutil

    from dwmr_stsmc.rosenv import isolated_env, release_domain_id

    from .bagio import open_bag

    env = isolated_env()
    out = workdir / f"recorder_bench_{os.getpid()}_{time.time_ns()}"
    rec = RecorderProcess(out, env=env, topics=["odom", "cmd_vel"])
    pub = None
    try:
        pub = start_publisher(env, rate=rate / 2.0, duration=seconds, wait_s=30.0, path=False)
        if pub.wait_for(r'"event": "start"', timeout=40.0, stream="out") is None:
            raise DwmrError("benchmark publisher did not start: " + " | ".join(pub.err[-3:]))
        proc = psutil.Process(rec.proc.pid)
        # Skip the first second (subscriptions settling), then measure while it runs.
        time.sleep(min(1.0, seconds / 4))
        c0, w0 = sum(proc.cpu_times()[:2]), time.monotonic()
        pub.wait_for(r'"event": "done"', timeout=seconds + 30.0, stream="out")
        c1, w1 = sum(proc.cpu_times()[:2]), time.monotonic()
        pub.finish()
    finally:
        rc = rec.stop()
        if pub is not None and pub.proc.poll() is None:
            pub.proc.kill()
        release_domain_id(int(env["ROS_DOMAIN_ID"]))
    done = next((e for e in pub.json_events() if e.get("event") == "done"), {})
    published = 2 * int(done.get("count", 0))
    with open_bag(out) as bag:
        recorded = bag.counts.get("/odom", 0) + bag.counts.get("/cmd_vel", 0)
    reported = 0
    for line in rec.err:
        m = re.search(r"messages in \d+ file\(s\), (\d+) dropped", line)
        if m:
            reported = int(m.group(1))
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    return {"recorder_cpu_pct": 100.0 * (c1 - c0) / max(w1 - w0, 1e-9),
            "recorder_dropped": max(published - recorded, 0),
            "recorder_reported_dropped": reported, "recorder_published": published,
            "recorder_recorded": recorded, "recorder_rate_msg_s": rate,
            "recorder_seconds": seconds, "recorder_exit_code": rc}


def run_bench(args) -> dict:
    """All figures of ``dwmr bench eval`` (see the module doc)."""
    from .bench import check_options
    from .evaluate import evaluate_bag

    check_options(positive={"hours": args.hours, "rate": args.rate},
                  non_negative={"recorder_seconds": args.recorder_seconds})

    cache = Path(args.cache)
    bag, info, synth_s = _cached_bag(cache, args.hours)
    t0 = time.perf_counter()
    result = evaluate_bag(bag, trajectory="C1", start=info["t0_ns"] / 1e9, cmd_topic="cmd_vel")
    eval_s = time.perf_counter() - t0
    read_s, n = _rosbags_read(bag)
    out = {"eval_1h_s": eval_s, "rosbags_read_s": read_s, "eval_vs_rosbags_read": eval_s / read_s,
           "messages": n, "hours": args.hours, "eval_e_rms": result["e_rms"],
           "eval_e_rms_error": abs(result["e_rms"] - info["e_rms"]),
           "eval_theta_rms_error": abs(result["theta_rms"] - info["theta_rms"]),
           "synth_s": synth_s, "bag": str(bag)}
    if args.recorder_seconds > 0:
        out.update(bench_recorder(args.recorder_seconds, args.rate, cache))
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="dwmr bench eval", description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        res = run_bench(args)
    except DwmrError as err:
        print(f"dwmr bench eval: error: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for key, value in res.items():
            print(f"{key:28s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
