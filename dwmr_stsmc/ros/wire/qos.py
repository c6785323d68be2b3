"""The QoS of this package's topics, in one place: publishers and subscribers agree.

``REFERENCE`` is the latched reference: reliable and transient-local, depth 1, so a late
subscriber (a restarted controller, the recorder) gets the current Path. ``ODOMETRY`` is how
the controller listens to a driver: best effort, which matches reliable and best-effort
publishers alike, and a late sample is worth less than the next one; off lockstep the
controller's time is rclpy's (wall time, or its ``/clock`` subscription: best effort, depth
1, with no way to change it). In lockstep on this package's simulator the controller takes
its odometry as ``LOCKSTEP_ODOMETRY`` and its time from the simulator's ``lockstep`` topic
as ``LOCKSTEP`` instead (no ``/clock``), both reliable as the simulator publishes them: a
best-effort sample that DDS drops (the shared-memory port of a process starved of CPU
overflows, and best-effort samples are then discarded, not repaired) is an instant the
controller never answers, where a reliable one is sent again. Sent again by its own writer:
the odometry and the instant come from two writers, and one's repair can come after the
other's next sample, so each instant carries the stamp of the newest odometry sent before
it, and the controller ticks on it only once it has that sample. ``CLOCK`` is the
simulator's ``/clock``, for every other node (rclpy's best-effort subscriptions and the
recorder's reliable one both match it), as deep as ``DATA``: the recorder logs each message
at the ``/clock`` that arrived before it, so a recorder held back must still get every
``/clock`` of the stretch (at depth 10 the writer overwrote them, and odometry was logged up
to 0.9 s after its stamp).
``DATA`` is every per-tick topic the nodes publish (odometry, ground
truth, commands, reference samples, ``controller_state``, ``/tf``): reliable and 5000 deep,
so that a recorder starved of CPU, or stopped altogether, catches up instead of losing
messages: a writer keeps what a reliable subscriber has not acknowledged yet, up to its
depth, and sends it again once the subscriber is back (5000 is 1.25 s of odometry at 4000 a
second, a lockstep run at 20x real time); beyond that the oldest go. The writers are no
deeper because a writer slows down with what it holds unacknowledged: with the recorder
stopped, a publish took up to 0.12 s at depth 5000 and up to 0.5 s at 20000, the lockstep's
wait for a command (docs/reliability.md). The recorder's subscriptions are deeper than the
writers (its ``queue_depth``, 20000): what the writers send again at once after a stall
must fit, with what comes meanwhile, or the subscription drops the oldest of it. A
subscriber with a shallow queue (a robot's driver) still sees only its newest few. ``PLAN``
is how the reference node listens to a planner's ``plan``: reliable and volatile, depth 1
(the newest plan is what counts), which matches nav2's planner server (reliable, volatile)
and transient-local publishers alike.
``ACTION_SERVICES`` are the goal, cancel and result services of the reference node's
FollowPath server: :data:`ACTION_QUEUE` requests deep. At rclpy's default of 10, the goals of
a burst beyond that get no answer at all: the server takes one request a wait, and DDS keeps
only the newest ``depth`` of those not yet taken.
The recorder takes whatever its publishers offer: :func:`subscription_qos` matches them,
:func:`offered_qos` is what it writes of them into ``metadata.yaml``.
"""

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dwmr_stsmc.bag import qos_dict

REFERENCE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ODOMETRY = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
# Lockstep: the samples of an instant (3 at 5 ms odometry and a 15 ms period) and the
# simulator's repeats while paused are all taken at the next tick; deep enough that none is
# pushed out of the queue while the controller is starved.
LOCKSTEP_ODOMETRY = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
# The lockstep's instants (the simulator's publisher and the controller's subscription):
# every one taken, in order. One is sent per command answered (and one every 0.2 s while
# the simulator holds), so a few tens cover a controller starved for seconds.
LOCKSTEP = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
DATA = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
# The simulator's /clock: reliable, which best-effort and reliable subscribers both match.
CLOCK = QoSProfile(depth=DATA.depth, reliability=ReliabilityPolicy.RELIABLE)
# The reference node's view of the controller's state (is the robot held? where is the
# reference?): only the newest matters, and the next comes a tick later.
CONTROLLER_STATE_NEWEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
PLAN = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)
# nav2's speed limits (nav2_msgs/SpeedLimit on speed_limit): as nav2's controller_server
# (Jazzy) subscribes them, rclcpp::QoS(10): reliable, volatile, keep last 10; its publishers
# (the costmap's speed filter, the route server) offer the same.
SPEED_LIMIT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
# nav2 collision_monitor's state (nav2_msgs/CollisionMonitorState on its state_topic): its
# publisher (Jazzy) is create_publisher(state_topic, 1), reliable and volatile, and it
# publishes a state only when the state changes, so none may be dropped: reliable here too.
COLLISION_MONITOR_STATE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.VOLATILE)
# /tf and /tf_static as tf2_ros's TransformListener (Jazzy, transform_listener.py) subscribes
# them: reliable, keep last 100; /tf volatile, /tf_static transient-local, so the static
# transforms broadcast before the subscriber started (a static_transform_publisher's are
# sent once, transient-local, depth 1) still reach it.
TF = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE)
TF_STATIC = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Requests of one burst a client may send that are all answered; each held is a goal's
# path, so the depth bounds the memory a burst can take.
ACTION_QUEUE = 100
ACTION_SERVICES = QoSProfile(depth=ACTION_QUEUE, reliability=ReliabilityPolicy.RELIABLE,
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


# --- the recorder's: whatever its publishers offer --------------------------------------

def offered_qos(profile) -> dict:
    """A publisher's QoS as rosbag2 writes it into ``metadata.yaml``."""
    def ns(duration) -> int:
        return int(min(duration.nanoseconds, 2 ** 63 - 1))

    return qos_dict(reliability=profile.reliability.name.lower(),
                    durability=profile.durability.name.lower(),
                    history=profile.history.name.lower(), depth=profile.depth,
                    deadline_ns=ns(profile.deadline), lifespan_ns=ns(profile.lifespan),
                    liveliness=profile.liveliness.name.lower(),
                    lease_ns=ns(profile.liveliness_lease_duration),
                    avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def subscription_qos(profiles, depth: int) -> QoSProfile:
    """Match the publishers (as rosbag2 does): reliable / transient-local only if all offer it.
    ``depth`` is the caller's: the graph does not tell a publisher's depth (discovery carries
    no history), so it cannot be matched."""
    reliable = bool(profiles) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = bool(profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                     for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)
