"""The controller's vocabulary, without ROS: its inputs, its decisions and why.

:class:`OdomSample` (odometry as the controller uses it), :class:`Status` (why it commands
what it does, with the diagnostic level and message), the latched stops (:data:`LATCHING`,
:class:`Latch`), :class:`Tick` (the outcome of a control instant), why odometry is refused
(:data:`REJECT_REASONS`), and :class:`ClockWatch` (the wall-clock watchdog on the node's
time source). The decisions themselves are :class:`dwmr_stsmc.ros.nodes.control_loop.ControlLoop`'s.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from dwmr_stsmc.core.controllers import ControlOutput
from dwmr_stsmc.core.geometry import TrackingError
from dwmr_stsmc.core.trajectories import RefSample


class OdomSample(NamedTuple):
    """Odometry as the controller uses it: stamp (ns), pose, body-frame twist, frames."""

    t_ns: int
    x: float
    y: float
    theta: float
    v: float
    w: float
    frame_id: str = ""
    child_frame_id: str = ""


# Why odometry is dropped (counted per reason on /diagnostics as odom_rejected_<reason>).
REJECT_REASONS = {
    "invalid": "unusable content (non-finite, not a rotation)",
    "frame": "frame_id or child_frame_id other than the configured frames",
    "not_newer": "stamp not newer than the odometry held (backwards or duplicate)",
    "late": "stamped more than odom_timeout before its arrival",
    "future": "stamped more than odom_timeout after its arrival (a clock jump)",
    "jump": "pose jumped away from the previous sample (a second source?)",
}
# The clock went back by more than this: a jump (a bag played in a loop, a simulator
# restarted: seconds), after which the controller resets. A smaller step back is the system
# clock corrected (seen here: 1-10 ms now and then; ntpd slews offsets under 128 ms rather
# than step): the tick then integrates nothing and the run goes on. The paper has no
# clock; the 0.2 s is this package's choice.
CLOCK_JUMP_NS = 200_000_000


class Status(enum.Enum):
    """Why the controller commands what it does; value = (diagnostic level, message)."""

    TRACKING = ("OK", "tracking the reference")
    SETTLING = ("OK", "reference ended: closing on its last pose (the goal)")
    HELD = ("WARN", "the robot does not follow the command (a collision monitor's stop?): "
                    "the reference waits for it")
    GOAL_REACHED = ("OK", "goal reached (within the goal tolerance): holding still")
    NO_REFERENCE = ("WARN", "no reference yet: holding still")
    NOT_STARTED = ("OK", "reference not started yet: holding still")
    ENDED = ("OK", "reference ended: holding still")
    NO_ODOMETRY = ("ERROR", "no odometry yet: zero command")
    ODOMETRY_STALE = ("ERROR", "odometry older than odom_timeout: zero command")
    TOO_FAR = ("ERROR", "robot farther than dist_stop from the reference: stopped until "
                        "~/reset or a new reference")
    ODOMETRY_JUMP = ("ERROR", "odometry jumped (a second source on odom?): stopped until "
                              "~/reset or a new reference")
    NON_FINITE = ("ERROR", "non-finite input: zero command")
    K2_SIGN = ("ERROR", "k2 has the wrong sign for the reference's direction (Theorem 2): "
                        "zero command")
    NO_CLOCK = ("ERROR", "use_sim_time is set but no /clock has arrived: zero command")
    CLOCK_LOST = ("ERROR", "/clock has stopped (use_sim_time): zero command")

    @property
    def level(self) -> str:
        return self.value[0]

    @property
    def message(self) -> str:
        return self.value[1]


LATCHING = frozenset({Status.TOO_FAR, Status.ODOMETRY_JUMP})
# The controller's state runs on (while HELD it is kept, its integral terms frozen).
CONTROLLING = frozenset({Status.TRACKING, Status.SETTLING, Status.HELD})
# The normal ends of a reference: the command brakes to zero within the rate limits. Every
# other stop is for safety (no or stale odometry, a lost clock, a latch, a bad input) and
# commands zero at once.
BRAKING = frozenset({Status.GOAL_REACHED, Status.ENDED})


@dataclass(frozen=True)
class Latch:
    """A latched stop: why, when (node time) and what was measured."""

    status: Status
    t_ns: int
    detail: str


@dataclass(frozen=True)
class Tick:
    """The outcome of one control instant."""

    t_ns: int
    status: Status
    v: float
    w: float
    ref: RefSample | None = None
    err: TrackingError | None = None
    out: ControlOutput | None = None
    odom_age: float = math.nan
    period: float = math.nan
    distance: float = math.nan


def frame_without_slash(name: str) -> str:
    """A frame id without the leading slash ROS 1 used (``/odom`` is ``odom``)."""
    return name[1:] if name.startswith("/") else name


class ClockWatch:
    """A wall-clock watchdog on the node's time source (``use_sim_time``): the clock is
    ``never`` (still zero, no /clock yet), ``lost`` (not advanced for ``timeout`` s of wall
    time) or ``ok``. Fed ``(node_ns, wall_ns)`` pairs; pure, so it is tested without ROS."""

    def __init__(self, timeout: float, start_wall_ns: int) -> None:
        self.timeout_ns = int(round(timeout * 1e9))
        self._start_wall = start_wall_ns
        self._last_node: int | None = None
        self._last_change_wall = start_wall_ns

    def state(self, node_ns: int, wall_ns: int) -> str:
        if node_ns != self._last_node:
            self._last_node = node_ns
            self._last_change_wall = wall_ns
        if node_ns == 0:
            return "never" if wall_ns - self._start_wall > self.timeout_ns else "ok"
        return "lost" if wall_ns - self._last_change_wall > self.timeout_ns else "ok"
