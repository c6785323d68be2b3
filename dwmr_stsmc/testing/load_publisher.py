"""A load publisher for the recorder's tests and ``dwmr bench eval``: ``odom`` and ``cmd_vel``
at a given rate, as one process (``python -m dwmr_stsmc.testing.load_publisher JSON``).

Start it with :func:`start_load_publisher` (a :class:`~dwmr_stsmc.ros.process.procs.NodeProcess`
in the caller's isolated environment), or with the recorder it loads with
:func:`recording_under_load`; its JSON events are in the process's log
(:meth:`~dwmr_stsmc.ros.process.procs.NodeProcess.json_events`). rclpy is imported by :func:`main`
only, so starting the process needs no ROS in the caller.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from dwmr_stsmc.ros.process.procs import NodeProcess, signal_then_kill

START_TIMEOUT_S = 40.0   # for the publisher to see its subscribers on a busy machine


def start_load_publisher(env: dict, *, log_dir: str | Path, name: str = "load_publisher",
                         **opts) -> NodeProcess:
    """Start the publisher with the options of :func:`main` (``rate``, ``duration``, ...)."""
    return NodeProcess("load_publisher", name=name, env=env, log_dir=log_dir,
                       args=[json.dumps(opts)]).start()


@contextmanager
def recording_under_load(bag: str | Path, env: dict, *, log_dir: str | Path, rate: float,
                         duration: float, topics=("odom", "cmd_vel"),
                         publisher: dict | None = None, **params):
    """The recorder node recording ``topics`` into ``bag`` (its ``params`` as given) and the
    load publisher sending ``rate`` messages a second on each of ``odom`` and ``cmd_vel`` for
    ``duration`` s (more of its options in ``publisher``; no reference Path unless asked).

    Yields ``(recorder, publisher)`` once the publisher has started (its subscribers found);
    at the end whatever still runs is stopped (the recorder with SIGINT, which finishes its
    bag, then SIGKILL after 20 s).
    """
    rec = NodeProcess("recorder", params={"output": str(bag), "topics": list(topics), **params},
                      env=env, log_dir=log_dir).start()
    pub = None
    try:
        pub = start_load_publisher(env, log_dir=log_dir, rate=rate, duration=duration,
                                   **{"wait_s": 30.0, "path": False, **(publisher or {})})
        pub.wait_for_log(r'"event": "start"', START_TIMEOUT_S)
        yield rec, pub
    finally:
        if pub is not None:
            pub.stop()
        rec.stop(signal_then_kill(signal.SIGINT))


def main(argv: list[str] | None = None) -> int:
    """The publisher process: ``python -m dwmr_stsmc.testing.load_publisher JSON [--ros-args ...]``
    with JSON options ``rate`` (Hz per topic), ``duration`` (s),
    ``wait_s`` (for subscribers), ``path`` (publish a transient-local reference first),
    ``clock`` (own the time: publish ``/clock`` at ``sim_t0_s + k / rate`` before each
    odometry message, which is then stamped with that sim time), ``depth`` (of the two
    publishers, reliable: 100; the nodes' per-tick topics are 5000 deep).

    Publishes ``odom`` (header stamp = wall time of publishing, ``pose.position.x = k``)
    and ``cmd_vel`` (``linear.x = k``) in step; prints JSON lines ``{"event": "start"}``
    and, at the end, ``{"event": "done", "count": k, "stamps": [...]}``.
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg

    from dwmr_stsmc.ros.wire.qos import REFERENCE

    opts = json.loads((argv or sys.argv[1:])[0])
    rate, duration = float(opts.get("rate", 500.0)), float(opts.get("duration", 3.0))
    rclpy.init()
    node = rclpy.create_node("dwmr_test_publisher")
    depth = int(opts.get("depth", 100))
    pubs = [node.create_publisher(Odometry, "odom", depth),
            node.create_publisher(Twist, "cmd_vel", depth)]
    clock_pub = None
    if opts.get("clock", False):
        from rosgraph_msgs.msg import Clock

        clock_pub = node.create_publisher(Clock, "/clock", 10)
        sim_t0_ns = int(float(opts.get("sim_t0_s", 1000.0)) * 1e9)
    if opts.get("path", True):
        latched = node.create_publisher(PathMsg, "reference", REFERENCE)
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


if __name__ == "__main__":
    sys.exit(main())
