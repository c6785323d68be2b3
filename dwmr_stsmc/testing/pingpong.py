"""The bare-rclpy anchor of the lockstep speed: two processes answering each other at once.

Role ``odom`` answers every Twist on ``pong`` with an Odometry on ``ping``; role ``twist``
answers every Odometry with a Twist, starts the exchange once both are matched, and after
``--seconds`` prints one JSON line ``{"round_trips_per_s": ..., "rtf": ...}`` (``rtf``: the
lockstep factor the rate allows at one round trip per 15 ms tick). Both spin rclpy's own
``SingleThreadedExecutor`` on message objects, as a plain rclpy program would: this is what
the middleware and rclpy allow, the figure the nodes' lockstep is measured against
(``dwmr bench ros``: ``pingpong_rtf``). Run as ``python -m dwmr_stsmc.testing.pingpong ROLE``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node

    parser = argparse.ArgumentParser(prog="pingpong")
    parser.add_argument("role", choices=("odom", "twist"))
    parser.add_argument("--seconds", type=float, default=5.0)
    argv = sys.argv[1:] if argv is None else argv
    args, _ = parser.parse_known_args(rclpy.utilities.remove_ros_args(["x", *argv])[1:])
    rclpy.init(args=["pingpong", *argv])
    node = Node(f"pingpong_{args.role}")
    count = [0]
    if args.role == "odom":
        pub = node.create_publisher(Odometry, "ping", 10)
        reply, listen, listen_type = Odometry(), "pong", Twist
    else:
        pub = node.create_publisher(Twist, "pong", 10)
        reply, listen, listen_type = Twist(), "ping", Odometry

    def answer(_msg) -> None:
        count[0] += 1
        pub.publish(reply)

    node.create_subscription(listen_type, listen, answer, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(json.dumps({"event": "ready"}), flush=True)
    try:
        if args.role == "odom":
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
            return 0
        while node.count_subscribers("pong") == 0 or node.count_publishers("ping") == 0:
            executor.spin_once(timeout_sec=0.05)
        executor.spin_once(timeout_sec=0.5)          # let the other side match us too
        start, first = time.monotonic(), count[0]
        pub.publish(reply)
        while time.monotonic() - start < args.seconds:
            executor.spin_once(timeout_sec=0.1)
        rate = (count[0] - first) / (time.monotonic() - start)
        print(json.dumps({"event": "result", "round_trips_per_s": rate,
                          "rtf": rate * CONTROL_PERIOD}), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
