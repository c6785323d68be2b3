"""Plans in another frame than the controller's, without ROS: the frames' tree, a plan carried
into the controller's frame, and the remaining plan carried again when the transform moves.

nav2 plans in ``map`` (``global_frame: map`` in nav2_bringup's Jazzy ``nav2_params.yaml``)
and its controller server carries the plan into its own frame through TF at every cycle
(``transformGlobalPlan`` of nav2_regulated_pure_pursuit_controller's ``path_handler.cpp``),
with the latest transform of every link (a lookup at time zero, as nav2_util's
``getCurrentPose``). The reference node does the same for a timed reference:

* :class:`FrameBuffer` holds the latest transform of each frame to its parent from
  ``/tf`` and ``/tf_static`` (tf2_msgs/TFMessage) and looks a frame up in another through
  their common root (:meth:`FrameBuffer.lookup`). A transform is refused, with a reason
  and counted (:meth:`FrameBuffer.add`), for what tf2's ``BufferCore::setTransform`` refuses
  -- an empty frame id, a frame its own parent, a non-finite value, a quaternion whose norm
  squared is off 1 by :data:`QUATERNION_NORM_TOLERANCE` or more (tf2's figure) -- and for
  what would make the plan jump: a dynamic transform older than the one held for its frame
  (tf2 keeps it in its history, where a lookup of the latest never finds it), a second
  parent for a frame that has one (REP 105: one parent a frame; tf2 would re-parent it, and
  two localisers publishing alternately would throw the plan back and forth), and a link
  that closes a loop. :func:`check_transform` is the part that needs no buffer, for
  tf2_ros's own when it is installed.
* :func:`transform_plan` carries a :class:`~dwmr_stsmc.ros.nodes.follow_logic.Plan` into the
  controller's frame. :func:`correction` says how far a newer transform moves what remains
  of it there, and :func:`retransformed_plan` makes the polyline that carries the running
  reference onto the moved plan without a jump: from the reference's own pose, straight on
  along its heading for a while (:data:`LEAD_IN_TIME`), then to a vertex of the moved plan
  ahead and on. The time-parameterisation then continues the running reference at its
  speed (:func:`~dwmr_stsmc.ros.nodes.follow_logic.timed_plan`), so the pose and the speed
  of the reference are continuous and the correction is taken up along one leg; the
  heading too where the time-parameterisation keeps the lead-in, else it steps by at most
  :data:`MAX_JOIN_TURN`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from dwmr_stsmc.core.geometry import Transform2D, quaternion_to_yaw
from dwmr_stsmc.core.params import Param
from dwmr_stsmc.ros.nodes.control_status import frame_without_slash

# The reference node's parameters for plans in another frame (beside FOLLOW_PARAMETERS).
TF_PARAMETERS: dict[str, Param] = {
    # What nav2 calls transform_tolerance: the costmap's default (costmap_2d_ros.cpp, 0.3 s)
    # is what nav2's controller server waits for the robot's pose and the plan's end.
    "tf_timeout": Param(0.3, "a plan in another frame than frame_id waits this long for a "
                             "transform into frame_id, then ends with TF_ERROR, s (node clock)",
                        0.0, 60.0),
    # Well inside goal_xy_tolerance (0.05 m): a moved transform ignored leaves the robot's
    # end that much off the plan's in its own frame at most.
    "retransform_distance": Param(0.02, "the remaining plan is carried into frame_id again "
                                        "when a newer transform moves one of its poses by "
                                        "more than this, m", 1e-4, 10.0),
    "retransform_angle": Param(0.02, "... or turns it by more than this, rad (well inside "
                                     "goal_theta_tolerance)", 1e-4, 3.15),
}

QUATERNION_NORM_TOLERANCE = 10e-3   # |x²+y²+z²+w² - 1| below this, as tf2's BufferCore
LEAD_IN_TIME = 1.0       # s of the reference's speed straight on before it turns to the moved plan
LEAD_IN_MIN = 0.05       # m
LEAD_IN_SHARE = 0.4      # of the way to the next vertex, at most
CLEAR_OF_VERTEX = 0.3    # m: the moved plan is joined at a vertex at least this far ahead
MAX_JOIN_TURN = 0.05     # rad: the largest step of the reference's heading a correction makes
ALIGN_TURN = 0.5         # rad: a lead-in turning more than this onto the plan waits for later
JOIN_REACH = 10.0        # m: the farthest vertex the moved plan is joined at
MOVING = 1e-3            # m/s, rad/s: below this the reference is at rest


class TfLookupError(LookupError):
    """No transform between two frames (unknown frame, not connected, a loop)."""


def check_transform(parent: str, child: str, values) -> str | None:
    """Why tf2 would refuse a transform ``parent -> child`` of ``values`` (x, y, z, qx, qy,
    qz, qw), or None."""
    parent, child = frame_without_slash(parent), frame_without_slash(child)
    if not child:
        return "no child_frame_id"
    if not parent:
        return "no frame_id"
    if parent == child:
        return f"frame_id and child_frame_id are both '{child}'"
    if not all(math.isfinite(v) for v in values):
        return "a non-finite value"
    qx, qy, qz, qw = values[3:]
    norm2 = qx * qx + qy * qy + qz * qz + qw * qw
    if abs(norm2 - 1.0) >= QUATERNION_NORM_TOLERANCE:
        return f"a quaternion of norm {math.sqrt(norm2):.4g}, not a rotation"
    return None


def planar(values) -> Transform2D:
    """The planar part of a transform (x, y, z, qx, qy, qz, qw): z, roll and pitch dropped."""
    x, y, _z, qx, qy, qz, qw = values
    return Transform2D(float(x), float(y), float(quaternion_to_yaw(qx, qy, qz, qw)))


@dataclass(frozen=True)
class _Link:
    parent: str
    t_ns: int
    tf: Transform2D
    static: bool


class FrameBuffer:
    """The latest transform of each frame to its parent (see the module docstring)."""

    def __init__(self) -> None:
        self._links: dict[str, _Link] = {}
        self.refused: Counter[str] = Counter()
        self.accepted = 0

    def add(self, parent: str, child: str, t_ns: int, values, *, static: bool) -> str | None:
        """Take a transform (``values`` as :func:`check_transform`'s); why it was refused,
        or None. A static transform replaces whatever its frame had; a dynamic one must be
        newer than a dynamic one held."""
        why = check_transform(parent, child, values)
        parent, child = frame_without_slash(parent), frame_without_slash(child)
        held = self._links.get(child)
        if why is None and held is not None:
            if held.parent != parent:
                why = f"'{child}' already has the parent '{held.parent}'"
            elif not static and not held.static and t_ns < held.t_ns:
                why = (f"older ({t_ns * 1e-9:.3f} s) than the transform held "
                       f"({held.t_ns * 1e-9:.3f} s)")
        if why is None and held is None and child in self._ancestors(parent):
            why = f"'{child}' is an ancestor of '{parent}': a loop"
        if why is not None:
            self.refused[why.split(" (")[0] if why.startswith("older") else why] += 1
            return why
        self._links[child] = _Link(parent, int(t_ns), planar(values), static)
        self.accepted += 1
        return None

    def _ancestors(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while frame in self._links:
            frame = self._links[frame].parent
            if frame in seen:
                break
            chain.append(frame)
            seen.add(frame)
        return chain

    def _to_root(self, frame: str) -> tuple[list[str], list[Transform2D]]:
        """The frames from ``frame`` up to its root and each one's transform to the root."""
        chain = self._ancestors(frame)
        tfs = [Transform2D(0.0, 0.0, 0.0)] * len(chain)
        for k in range(len(chain) - 2, -1, -1):
            tfs[k] = tfs[k + 1].compose(self._links[chain[k]].tf)
        return chain, tfs

    def frames(self) -> set[str]:
        return set(self._links) | {link.parent for link in self._links.values()}

    def lookup(self, target: str, source: str) -> Transform2D:
        """The transform that carries points of ``source`` into ``target`` (``p_target = T
        p_source``), from the latest of every link; :class:`TfLookupError` says why not."""
        target, source = frame_without_slash(target), frame_without_slash(source)
        if target == source:
            return Transform2D(0.0, 0.0, 0.0)
        known = self.frames()
        for frame in (source, target):
            if frame not in known:
                raise TfLookupError(f"frame '{frame}' is not in the tree"
                                    + (f" (frames: {', '.join(sorted(known))})" if known
                                       else " (no transform received)"))
        s_chain, s_tfs = self._to_root(source)
        t_chain, t_tfs = self._to_root(target)
        if s_chain[-1] != t_chain[-1]:
            raise TfLookupError(f"'{source}' and '{target}' are not connected (roots "
                                f"'{s_chain[-1]}' and '{t_chain[-1]}')")
        # Both to their common root: p_root = R_s p_source = R_t p_target.
        return t_tfs[0].inverse().compose(s_tfs[0])


def transform_plan(plan, tf: Transform2D, frame_id: str):
    """``plan`` (a follow_logic ``Plan``: frame_id, xy, yaw) carried by ``tf`` into
    ``frame_id``."""
    xy, yaw = tf.apply(plan.xy, plan.yaw)
    return replace(plan, frame_id=frame_id, xy=xy, yaw=yaw)


def correction(used: Transform2D, now: Transform2D, xy) -> tuple[float, float]:
    """How far ``now`` moves the points ``xy`` (of the plan's frame) from where ``used``
    put them, m, and how far it turns them, rad."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return 0.0, 0.0
    d = now.apply(xy) - used.apply(xy)
    turn = abs(math.remainder(now.yaw - used.yaw, 2.0 * math.pi))
    return float(np.max(np.hypot(d[:, 0], d[:, 1]))), turn


def plan_progress(xy, point, direction, first_leg: int, reach: float) -> tuple[int, float]:
    """Where along the polyline ``xy`` the pose at ``point`` is: ``(leg, fraction)`` of the
    nearest leg among those from ``first_leg`` that begin within ``reach`` m of it, a leg
    that runs against ``direction`` (the way the reference moves, a unit vector; zero at
    rest) only if none runs with it. So legs that overlap at a cusp are told apart, and the
    later of two equally near (a vertex) is taken."""
    xy = np.asarray(xy, dtype=float)
    p = np.asarray(point, dtype=float)
    d = np.asarray(direction, dtype=float)
    best, best_key, along = (first_leg, 0.0), (True, math.inf), 0.0
    for k in range(first_leg, len(xy) - 1):
        if along > reach:
            break
        a, ab = xy[k], xy[k + 1] - xy[k]
        seg = float(ab @ ab)
        if seg <= 0.0:
            continue
        t = min(max(float((p - a) @ ab) / seg, 0.0), 1.0)
        dist = float(np.hypot(*(a + t * ab - p)))
        key = (float(ab @ d) < 0.0, dist)
        if key[0] < best_key[0] or (key[0] == best_key[0] and dist <= best_key[1] + 1e-9):
            best, best_key = (k, t), key
        along += math.sqrt(seg)
    return best


def _join(ahead: np.ndarray, start: np.ndarray, tolerance: float) -> int | None:
    """The vertex of ``ahead`` the moved plan is joined at: the farthest (up to
    :data:`JOIN_REACH`) whose leg from ``start`` passes within ``tolerance / 2`` of every
    vertex before it, so a dense plan (a grid planner's, a vertex every few cm) is joined
    well ahead; at least :data:`CLEAR_OF_VERTEX` away. None when no vertex is that far."""
    gaps = np.hypot(*(ahead - start).T)
    best = None
    for j in range(len(ahead)):
        if gaps[j] < CLEAR_OF_VERTEX:
            continue
        if best is not None and gaps[j] > JOIN_REACH:
            break
        u = (ahead[j] - start) / gaps[j]
        if j and np.any(np.abs((ahead[:j] - start) @ np.array([-u[1], u[0]]))
                        > 0.5 * tolerance):
            break
        best = j
    return best


@dataclass(frozen=True)
class Retransform:
    """What :func:`retransformed_plan` made: the polyline ``xy``/``yaw`` in the controller's
    frame (starting at the reference's pose) and the leg of the plan it continues on."""

    xy: np.ndarray
    yaw: np.ndarray
    leg: int


def retransformed_plan(plan, now: Transform2D, used: Transform2D, here, first_leg: int,
                       reach: float, tolerance: float) -> Retransform | None:
    """The polyline that carries the running reference (its pose and speed ``here``: x, y,
    theta, v, w in the controller's frame, as ``used`` put the plan there) onto ``plan``
    (in its own frame) as ``now`` puts it, or None while that has to wait.

    From ``here`` straight on along the reference's heading (a lead-in of
    :data:`LEAD_IN_TIME` at its speed), then to a vertex of the moved plan ahead
    (:func:`_join`) and on along the plan. A lead-in within ``tolerance / 2`` (the corner
    tolerance's simplification) of the leg to that vertex is simplified away, and the
    reference then starts along the leg: that leg must point within :data:`MAX_JOIN_TURN`
    of the heading, the step it makes. Otherwise (a corner near, the reference turning in
    place, the end near) it waits for a later look: past the corner, or from rest once the
    reference has ended."""
    moving = abs(here.v) >= MOVING
    if not moving and abs(here.w) >= MOVING:
        return None                                   # turning in place
    sign = 1.0 if here.v >= 0.0 else -1.0
    heading = np.array([math.cos(here.theta), math.sin(here.theta)]) * sign
    inv = used.inverse()
    p_plan = inv.apply([[here.x, here.y]])[0]
    d_plan = Transform2D(0.0, 0.0, inv.yaw).apply([heading])[0]     # a direction: turned only
    leg, _u = plan_progress(plan.xy, p_plan, d_plan if moving else (0.0, 0.0), first_leg, reach)
    ahead_xy, ahead_yaw = now.apply(plan.xy[leg + 1:], plan.yaw[leg + 1:])
    start = np.array([here.x, here.y])
    if not moving:          # from rest: the time-parameterisation turns it to the plan
        return Retransform(np.vstack((start[None, :], ahead_xy)),
                           np.concatenate(([here.theta], ahead_yaw)), leg)
    j = _join(ahead_xy, start, tolerance)
    if j is None:
        return None          # a corner, or the end, near: past it, or from rest at the end
    chord = ahead_xy[j] - start
    gap = float(np.hypot(*chord))
    lead = min(max(abs(here.v) * LEAD_IN_TIME, LEAD_IN_MIN), LEAD_IN_SHARE * gap)
    turn = abs(math.remainder(math.atan2(chord[1], chord[0])
                              - math.atan2(heading[1], heading[0]), 2 * math.pi))
    # The lead-in kept (off the leg by more than the simplification's tolerance): the
    # reference starts along its own heading and turns in a blend; dropped: it starts along
    # the leg, a step of `turn`.
    kept = lead * math.sin(turn) > 0.5 * tolerance
    if turn > (ALIGN_TURN if kept else MAX_JOIN_TURN):
        return None
    return Retransform(np.vstack((start[None, :], (start + lead * heading)[None, :],
                                  ahead_xy[j:])),
                       np.concatenate(([here.theta, here.theta], ahead_yaw[j:])), leg)
