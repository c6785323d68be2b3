"""What the reference node does with an untimed plan or a FollowPath goal, without ROS.

A plan (``nav_msgs/Path`` on ``plan``, or the path of a ``nav2_msgs/action/FollowPath``
goal) carries poses whose stamps mean nothing. :func:`check_plan` refuses what cannot be
followed -- no poses, one pose, a non-finite pose, another frame than the node's
``frame_id`` (the node carries a plan in another frame into it first,
:mod:`.plan_frames`), no recent odometry; after the time-parameterisation, a plan whose timed poses
would be more than a Path may carry (:data:`~dwmr_stsmc.core.timed_path.MAX_POSES`, counted
before they are made) -- with a :class:`PlanError` whose ``code`` is FollowPath's
result code (``INVALID_PATH``; ``TF_ERROR`` when the robot's pose is unknown, as nav2's
controller server says when it cannot look the robot up). :func:`timed_plan` makes the timed
reference: from the robot's pose predicted to the reference's start and its speed there
(:mod:`dwmr_stsmc.core.timeparam`), the robot's position put in front of the plan when the
plan starts elsewhere within ``plan_start_tolerance`` (a plan farther away is refused). So a
new plan mid-run starts where the robot is, at its speed: no jump in the reference, and the
controller's command is rate-limited besides.

:class:`GoalMonitor` follows one goal: feedback (``distance_to_goal`` along what remains of
the reference, the robot's ``speed``), success once the reference has ended and the robot is
about at rest within the goal tolerance (the controller's own, :mod:`.control_loop`), and
nav2's progress checker: ``FAILED_TO_MAKE_PROGRESS`` when the robot has moved less than
``progress_distance`` and turned less than ``progress_angle`` for ``progress_time``. While
the controller holds the robot (it does not follow the commands: a collision monitor's stop)
the progress check waits, the reference waiting with it; a hold longer than ``hold_patience``
ends the goal with ``PATIENCE_EXCEEDED``, as nav2's controller server ends one whose
controller could not act for its ``failure_tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dwmr_stsmc.core.errors import DwmrError, TrajectoryError
from dwmr_stsmc.core.geometry import Pose, unicycle_step, wrap_angle
from dwmr_stsmc.core.params import Param
from dwmr_stsmc.core.timed_path import PathError, sample_times
from dwmr_stsmc.core.timeparam import (
    DUPLICATE_DISTANCE,
    TIMEPARAM_PARAMETERS,
    Limits,
    time_parameterise,
)
from dwmr_stsmc.core.trajectories import sample_many
from dwmr_stsmc.ros.nodes.control_status import frame_without_slash
from dwmr_stsmc.ros.nodes.plan_frames import TF_PARAMETERS

# nav2_msgs/action/FollowPath result codes (ROS 2 Jazzy), so that this module needs no nav2_msgs.
NONE = 0
UNKNOWN = 100
TF_ERROR = 102
INVALID_PATH = 103
PATIENCE_EXCEEDED = 104
FAILED_TO_MAKE_PROGRESS = 105
CODE_NAMES = {NONE: "NONE", UNKNOWN: "UNKNOWN", TF_ERROR: "TF_ERROR",
              INVALID_PATH: "INVALID_PATH", PATIENCE_EXCEEDED: "PATIENCE_EXCEEDED",
              FAILED_TO_MAKE_PROGRESS: "FAILED_TO_MAKE_PROGRESS"}

# The reference node's parameters for plans and goals (beside its trajectory's).
FOLLOW_PARAMETERS: dict[str, Param] = {
    **TIMEPARAM_PARAMETERS,
    "plan_start_tolerance": Param(0.5, "a plan may start this far from the robot, m: its "
                                       "position is put in front; farther is refused", 0.0,
                                  100.0),
    "plan_lead": Param(0.1, "the timed reference of a plan starts this long after it arrives, "
                            "s (it is published then)", 0.0, 5.0),
    "use_goal_orientation": Param(True, "turn in place at the end to the plan's last "
                                        "orientation"),
    "use_path_orientations": Param(False, "read reverse legs from the plan's orientations (a "
                                          "pose facing against its leg); off: from the "
                                          "geometry (a turn over 90 degrees is a cusp)"),
    "robot_odom_timeout": Param(0.5, "odometry older than this does not give the robot's "
                                     "pose for a plan, s", 1e-3, 60.0),
    "goal_xy_tolerance": Param(0.05, "FollowPath succeeds within this distance of the "
                                     "plan's end once the reference has ended, m", 1e-4, 10.0),
    "goal_theta_tolerance": Param(0.1, "... and within this heading error, rad", 1e-4, 3.15),
    "progress_time": Param(5.0, "FollowPath fails (FAILED_TO_MAKE_PROGRESS) when the robot "
                                "has not moved for this long, s", 0.1, 600.0),
    "progress_distance": Param(0.05, "moving this far is progress, m", 1e-4, 10.0),
    "progress_angle": Param(0.1, "turning this far is progress, rad", 1e-4, 6.3),
    # As long as nav2_bringup's progress checker lets a robot stand (movement_time_allowance
    # 10 s), so that a goal held by a collision monitor ends when nav2's would, with the
    # code that says why.
    "hold_patience": Param(10.0, "FollowPath fails (PATIENCE_EXCEEDED) when the controller "
                                 "has held the robot (HELD: a collision monitor's stop) "
                                 "for longer than this, s; while held the progress check "
                                 "waits", 0.1, 3600.0),
    "feedback_period": Param(0.1, "time between FollowPath feedback messages, s", 0.01, 10.0),
}


REST_V, REST_W = 0.02, 0.05   # m/s, rad/s: FollowPath succeeds with the robot about at rest

# Plans in another frame than frame_id (plan_frames): the same node, the same table.
FOLLOW_PARAMETERS.update(TF_PARAMETERS)


class PlanError(DwmrError, ValueError):
    """A plan or goal that cannot be followed; ``code`` is FollowPath's result code."""

    def __init__(self, message: str, code: int = INVALID_PATH) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class RobotState:
    """The robot as the odometry says: stamp (ns), pose, body-frame twist."""

    t_ns: int
    x: float
    y: float
    theta: float
    v: float
    w: float

    def predicted(self, t_ns: int) -> "RobotState":
        """The pose propagated to ``t_ns`` with the robot's own twist (1)."""
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0.0:
            return self
        p = unicycle_step(Pose(self.x, self.y, self.theta), self.v, self.w, dt)
        return RobotState(t_ns, p.x, p.y, p.theta, self.v, self.w)


@dataclass(frozen=True)
class Plan:
    """The poses of a plan: ``xy`` ``(n, 2)``, ``yaw`` ``(n,)``, in ``frame_id``."""

    frame_id: str
    xy: np.ndarray
    yaw: np.ndarray


def check_plan(plan: Plan, *, frame_id: str) -> None:
    """:class:`PlanError` (INVALID_PATH) for a plan that is empty, has one pose, a non-finite
    pose or another frame than ``frame_id``."""
    n = len(plan.xy)
    if n == 0:
        raise PlanError("the plan is empty")
    if frame_without_slash(plan.frame_id) != frame_without_slash(frame_id):
        raise PlanError(f"the plan is in frame '{plan.frame_id}', not '{frame_id}' (frame_id)")
    bad = ~(np.all(np.isfinite(plan.xy), axis=1) & np.isfinite(plan.yaw))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise PlanError(f"pose {i} of the plan is not finite")
    if n == 1:
        raise PlanError("the plan has one pose: a path needs at least two")


SPLICE_DISTANCE = 0.1   # m: a robot this close to the running reference is taken to be on it
SPLICE_WINDOW = 2.0     # s either side of where the running reference should be


def splice_state(robot: RobotState, current, start_ns: int) -> RobotState:
    """Where a new reference starts at ``start_ns``: on the running reference ``current`` (a
    trajectory this node published) when the robot tracks it (within
    :data:`SPLICE_DISTANCE`), so the reference goes on without a jump in pose or speed;
    otherwise the robot's pose predicted to then, with its measured speed."""
    here = robot.predicted(start_ns)
    if current is None:
        return here
    t = start_ns * 1e-9
    if t >= current.end:
        return here
    # The running reference where the robot is: its nearest point within 2 s of where it
    # should be now (the controller may have started it a little later than this node
    # thinks: a plan from rest is published relative).
    times = np.arange(max(t - SPLICE_WINDOW, current.start), min(t + SPLICE_WINDOW, current.end),
                      0.01)
    if times.size == 0:
        return here
    rows = sample_many(current, times)
    d = np.hypot(rows[:, 1] - here.x, rows[:, 2] - here.y)
    k = int(np.argmin(d))
    if d[k] > SPLICE_DISTANCE:
        return here
    _, x, y, theta, v, w, _, _ = rows[k]
    return RobotState(start_ns, float(x), float(y), float(theta), float(v), float(w))


def timed_plan(plan: Plan, robot: RobotState | None, values: dict, *, frame_id: str,
               now_ns: int, start_ns: int, current=None):
    """The time-parameterised reference of ``plan`` from ``robot`` (see the module doc):
    ``(trajectory, notes)``, the trajectory starting at ``start_ns`` (seconds of the node
    clock in ``trajectory.start``); ``current`` is the reference it replaces, if this node
    published it (:func:`splice_state`). ``values`` are :data:`FOLLOW_PARAMETERS`."""
    check_plan(plan, frame_id=frame_id)
    if robot is None:
        raise PlanError("no odometry yet: the robot's pose is unknown", TF_ERROR)
    age = (now_ns - robot.t_ns) * 1e-9
    if age > values["robot_odom_timeout"]:
        raise PlanError(f"the newest odometry is {age:.2f} s old (robot_odom_timeout "
                        f"{values['robot_odom_timeout']} s): the robot's pose is unknown",
                        TF_ERROR)
    here = splice_state(robot, current, start_ns)
    spliced = here.t_ns == start_ns and here is not robot and current is not None and \
        here.v != robot.v
    xy = np.asarray(plan.xy, dtype=float)
    yaw = np.asarray(plan.yaw, dtype=float)
    tol = values["plan_start_tolerance"]
    # Where the robot joins the plan: the nearest point of its first legs (a planner plans
    # from where the robot was; by the reference's start it has moved on).
    reach = tol + abs(here.v) * max((start_ns - robot.t_ns) * 1e-9, 0.0) + 0.5
    i, u, gap = _nearest_on_start(xy, (here.x, here.y), reach)
    notes = []
    if gap > tol:
        where = "starts" if i == 0 and u == 0.0 else "passes"
        raise PlanError(f"the plan {where} {gap:.3f} m from the robot, more than "
                        f"plan_start_tolerance {tol} m")
    if i > 0 or u > 0.0:
        notes.append(f"the robot joins the plan {_length(xy[:i + 1]) + u:.3f} m along it")
    xy = np.vstack(([here.x, here.y], xy[i + 1:]))
    yaw = np.concatenate(([here.theta], yaw[i + 1:]))
    if gap >= DUPLICATE_DISTANCE and i == 0 and u == 0.0:
        xy = np.vstack(([here.x, here.y], plan.xy))
        yaw = np.concatenate(([here.theta], plan.yaw))
        notes.append(f"the plan starts {gap:.3f} m from the robot: its position put in front")
    limits = Limits.of(values)
    try:
        traj = time_parameterise(
            xy, limits, headings=yaw if values["use_path_orientations"] else None,
            corner_tolerance=values["corner_tolerance"], start_heading=here.theta,
            v0=here.v, final_heading=float(yaw[-1]) if values["use_goal_orientation"] else None,
            start=start_ns * 1e-9, name="plan")
    except TrajectoryError as err:
        raise PlanError(f"the plan cannot be followed: {err}") from err
    if spliced:
        notes.append(f"continues the running reference at {here.v:+.3f} m/s (the robot "
                     f"measures {robot.v:+.3f} m/s)")
    return traj, notes + traj.notes


def _length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def _nearest_on_start(xy: np.ndarray, p, reach: float) -> tuple[int, float, float]:
    """The point of the polyline ``xy`` nearest ``p`` among its legs that begin within
    ``reach`` m of its start: ``(leg, metres along it, distance)``."""
    best, along = (0, 0.0, math.hypot(xy[0, 0] - p[0], xy[0, 1] - p[1])), 0.0
    for k in range(len(xy) - 1):
        if along > reach:
            break
        a, b = xy[k], xy[k + 1]
        ab = b - a
        seg = float(ab @ ab)
        if seg <= 0.0:
            continue
        t = min(max(float((np.asarray(p) - a) @ ab) / seg, 0.0), 1.0)
        q = a + t * ab
        d = math.hypot(q[0] - p[0], q[1] - p[1])
        if d < best[2] - 1e-12:
            best = (k, t * math.sqrt(seg), d)
        along += math.sqrt(seg)
    return best


def _plan_times(traj, sample_period: float):
    """:func:`sample_times` over the whole of a plan's ``traj``; a plan too long for that
    many poses is one that cannot be followed (INVALID_PATH), refused before they are made."""
    try:
        return sample_times(traj, horizon=traj.duration, sample_period=sample_period)
    except PathError as err:
        raise PlanError(f"the plan is too long to follow ({traj.length:.6g} m in "
                        f"{traj.duration:.6g} s): {err}") from err


def reference_poses(traj, start_ns: int, sample_period: float):
    """Stamps (absolute ns) and poses of the reference Path of ``traj``."""
    times = _plan_times(traj, sample_period)
    rows = sample_many(traj, traj.start + times * 1e-9)
    return times + start_ns, rows[:, 1], rows[:, 2], rows[:, 3]


@dataclass(frozen=True)
class Outcome:
    """How a goal ended: FollowPath's ``code`` (NONE on success) and why."""

    succeeded: bool
    code: int
    message: str


class GoalMonitor:
    """One goal's feedback, success and progress (see the module docstring)."""

    def __init__(self, traj, values: dict, *, start_ns: int, sample_period: float = 0.05) -> None:
        self.traj = traj
        self.values = values
        self.start_ns = start_ns
        self.end_ns = start_ns + int(round(traj.duration * 1e9))
        times = _plan_times(traj, sample_period)
        rows = sample_many(traj, traj.start + times * 1e-9)
        self._t = times * 1e-9
        self._xy = rows[:, 1:3]
        steps = np.hypot(*np.diff(self._xy, axis=0).T)
        self._remaining = np.concatenate((np.cumsum(steps[::-1])[::-1], [0.0]))
        self.goal = traj.sample(traj.end)
        self._mark: tuple[int, float, float, float] | None = None   # t_ns, x, y, theta
        self._held_since: int | None = None       # this spell of holding's first call
        self._last_held_ns = start_ns               # the last call that was held

    def distance_to_goal(self, now_ns: int, robot: RobotState | None,
                         progress_ns: int | None = None) -> float:
        """What remains of the path from the point nearest the robot, m. The search stays
        within 2 s of where the reference is now (at the controller's progress time
        ``progress_ns`` when known: a reference that waited is behind the clock), so legs
        that overlap (a cusp) do not mix."""
        tau = ((now_ns if progress_ns is None else progress_ns) - self.start_ns) * 1e-9
        lo = min(int(np.searchsorted(self._t, tau - 2.0)), len(self._t) - 1)
        hi = max(int(np.searchsorted(self._t, tau + 2.0)), lo + 1)
        if robot is None:
            return float(self._remaining[min(lo, len(self._remaining) - 1)])
        d = np.hypot(self._xy[lo:hi, 0] - robot.x, self._xy[lo:hi, 1] - robot.y)
        return float(self._remaining[lo + int(np.argmin(d))])

    def at_goal(self, robot: RobotState) -> tuple[bool, float, float]:
        dist = math.hypot(robot.x - self.goal.x, robot.y - self.goal.y)
        dth = abs(wrap_angle(robot.theta - self.goal.theta))
        return (dist <= self.values["goal_xy_tolerance"]
                and dth <= self.values["goal_theta_tolerance"]), dist, dth

    def update(self, now_ns: int, robot: RobotState | None, *,
               held: bool = False) -> Outcome | None:
        """The outcome at ``now_ns`` if the goal is over, else None; ``held``: the
        controller holds the robot now."""
        v = self.values
        if held:
            if self._held_since is None:
                self._held_since = now_ns
            if (now_ns - self._held_since) * 1e-9 > v["hold_patience"]:
                return Outcome(False, PATIENCE_EXCEEDED,
                               f"patience exceeded: the robot was held (it did not follow "
                               f"the commands: a collision monitor's stop?) for more than "
                               f"{v['hold_patience']} s (hold_patience)")
            # The progress check waits: its time starts again where the hold ends.
            self._last_held_ns = now_ns
            return None
        self._held_since = None
        if robot is not None and now_ns > self.end_ns:
            done, dist, dth = self.at_goal(robot)
            if done and abs(robot.v) <= REST_V and abs(robot.w) <= REST_W:
                return Outcome(True, NONE, f"goal reached: {dist * 1e3:.1f} mm, {dth:.4f} rad "
                                           "from the end of the plan")
        if robot is not None:
            mark = self._mark
            if (mark is None or math.hypot(robot.x - mark[1], robot.y - mark[2])
                    >= v["progress_distance"]
                    or abs(wrap_angle(robot.theta - mark[3])) >= v["progress_angle"]):
                self._mark = (now_ns, robot.x, robot.y, robot.theta)
        since = max(self.start_ns if self._mark is None else self._mark[0],
                    self._last_held_ns)
        if (now_ns - since) * 1e-9 > v["progress_time"]:
            return Outcome(False, FAILED_TO_MAKE_PROGRESS,
                           f"failed to make progress: the robot moved less than "
                           f"{v['progress_distance']} m and turned less than "
                           f"{v['progress_angle']} rad in {v['progress_time']} s "
                           "(progress_time)")
        return None

    def carry_on(self, before: "GoalMonitor") -> "GoalMonitor":
        """This monitor going on with ``before``'s goal (its plan carried into the frame
        again): the progress check keeps its mark and the hold its time, so corrections
        reset neither."""
        self._mark = before._mark
        self._held_since = before._held_since
        self._last_held_ns = max(self._last_held_ns, before._last_held_ns)
        return self
