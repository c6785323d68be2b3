"""The QoS of this package's topics, in one place: publishers and subscribers agree.

``REFERENCE`` is the latched reference: reliable and transient-local, depth 1, so a late
subscriber (a restarted controller, the recorder) gets the current Path. ``ODOMETRY`` is how
the controller listens to a driver: best effort, which matches reliable and best-effort
publishers alike. ``DATA`` is every per-tick topic the nodes publish (odometry, ground
truth, commands, reference samples, ``controller_state``, ``/tf``): reliable and 5000 deep,
so that a recorder starved of CPU for a few seconds (in lockstep, thousands of messages)
catches up instead of losing messages; a subscriber with a shallow queue (a robot's
driver) still sees only its newest few. ``PLAN`` is how the reference node listens to a
planner's ``plan``: reliable and volatile, depth 1 (the newest plan is what counts), which
matches nav2's planner server (reliable, volatile) and transient-local publishers alike.
"""

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

REFERENCE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ODOMETRY = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
DATA = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
PLAN = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)


def subscriber_log(node, topic: str) -> PublisherEventCallbacks:
    """Event callbacks for a publisher of ``node`` on ``topic`` that log, whenever DDS has
    matched or lost one of its subscribers, ``<topic>: <n> subscriber(s)`` (the resolved
    name). For an operator (is the driver listening to cmd_vel?) and for a tool: a
    subscription seen from the subscriber's side is not yet one the publisher sends to, so
    ``dwmr experiment`` lets time run only once the publishers say they have the recorder."""
    name = node.resolve_topic_name(topic)

    def on_matched(status) -> None:
        if status.current_count_change:
            node.get_logger().info(f"{name}: {status.current_count} subscriber(s)")

    return PublisherEventCallbacks(matched=on_matched)
