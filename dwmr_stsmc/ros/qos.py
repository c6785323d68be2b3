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

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

REFERENCE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
ODOMETRY = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
DATA = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
PLAN = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)
