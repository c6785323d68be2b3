"""Postures, the tracking error (10) and the error dynamics (9) of the paper.

Pure functions of the standard library and numpy; angles in radians, SI units, REP 103.
Headings and quaternions convert in one place (:func:`yaw_to_quaternion`,
:func:`quaternion_to_yaw`) for the messages, the bags and the tests.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.core.errors import NonFiniteInputError

TWO_PI = 2.0 * math.pi


class Pose(NamedTuple):
    """Posture ``xi = (x, y, theta)`` of (1)."""

    x: float
    y: float
    theta: float


class RefSample(NamedTuple):
    """The reference robot at time ``t``: posture, velocities (8) and their derivatives."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    w: float
    dv: float
    dw: float

    @property
    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.theta)


class TrackingError(NamedTuple):
    """Posture error ``xi_e = (x_e, y_e, theta_e)`` of (10), in the robot frame."""

    x_e: float
    y_e: float
    theta_e: float

    @property
    def distance(self) -> float:
        """The paper's linear error ``e(x_e, y_e) = sqrt(x_e^2 + y_e^2)`` (Section 4.1)."""
        return math.hypot(self.x_e, self.y_e)


def wrap_angle(angle: float) -> float:
    """Wrap an angle into ``[-pi, pi)``.

    The paper measures ``theta_e`` in ``[-pi, pi]`` (Theorem 2); the half-open interval
    makes the wrap a function (``+pi`` maps to ``-pi``).
    """
    wrapped = math.fmod(angle + math.pi, TWO_PI)
    if wrapped < 0.0:
        wrapped += TWO_PI
    return wrapped - math.pi


def wrap_angles(angles: np.ndarray) -> np.ndarray:
    """Vectorised :func:`wrap_angle` for numpy arrays, its operations (bit for bit)."""
    angles = np.asarray(angles, dtype=float)
    wrapped = np.fmod(angles + math.pi, TWO_PI)
    if angles.ndim == 0:
        return (wrapped + TWO_PI if wrapped < 0.0 else wrapped) - math.pi
    np.add(wrapped, TWO_PI, out=wrapped, where=wrapped < 0.0)
    wrapped -= math.pi
    return wrapped


def yaw_to_quaternion(yaw):
    """``(x, y, z, w)`` of the rotation by ``yaw`` about z (REP 103), for a float or a
    numpy array of yaws (then four arrays)."""
    if isinstance(yaw, float) or np.ndim(yaw) == 0:     # (a float first: every tick's)
        return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    half = 0.5 * np.asarray(yaw, dtype=float)
    zero = np.zeros_like(half)
    return zero, zero.copy(), np.sin(half), np.cos(half)


def quaternion_to_yaw(x, y, z, w):
    """Heading (rotation about z, REP 103) of a unit quaternion ``(x, y, z, w)``: floats,
    or numpy arrays of quaternions. Checking the norm is the caller's business.

    Floats go through ``math.atan2``, arrays through ``np.arctan2``: the two differ in the
    last bit for about 7 % of inputs with numpy 2.4 here (``sin`` and ``cos`` do not), so
    a message read one at a time and a bag read at once each keep the values they had.
    """
    a = 2.0 * (w * z + x * y)
    b = 1.0 - 2.0 * (y * y + z * z)
    if isinstance(a, float) and isinstance(b, float):   # the nodes' case, three a tick
        return math.atan2(a, b)
    if np.ndim(a) == 0 and np.ndim(b) == 0:
        return math.atan2(a, b)
    return np.arctan2(a, b)


def sign(value: float) -> float:
    """``sign(x)`` with ``sign(0) = 0`` (a choice the paper leaves open: docs/design.md)."""
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


def saturate(value: float, limit: float) -> float:
    """``sat(value)`` to ``[-limit, limit]``: ``max(-limit, min(limit, value))``. The one
    saturation of the package: the controllers' command limits, the plant's velocity loop
    and torque limit, the controller node's last clamp (``batch_state._saturate`` is its
    element-wise twin, same operations)."""
    return max(-limit, min(limit, value))


def require_finite(*values: float, what: str = "input") -> None:
    """Raise :class:`NonFiniteInputError` naming ``what`` if a value is NaN or infinite."""
    for value in values:
        if not math.isfinite(value):
            msg = f"non-finite {what}: {values!r}"
            raise NonFiniteInputError(msg)


def tracking_error(pose: Pose, ref: Pose) -> TrackingError:
    """Tracking error (10): ``xi_e = R(theta) (xi_r - xi)`` with ``theta_e`` wrapped.

    ``x_e = cos(theta) dx + sin(theta) dy``, ``y_e = -sin(theta) dx + cos(theta) dy``,
    ``theta_e = wrap(theta_r - theta)``.
    """
    require_finite(*pose, *ref, what="pose")
    dx = ref.x - pose.x
    dy = ref.y - pose.y
    c = math.cos(pose.theta)
    s = math.sin(pose.theta)
    return TrackingError(c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref.theta - pose.theta))


def tracking_errors(x, y, theta, x_r, y_r, theta_r) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised tracking error (10) over arrays of postures (for evaluating recordings)."""
    x, y, theta = (np.asarray(a, dtype=float) for a in (x, y, theta))
    dx = np.asarray(x_r, dtype=float) - x
    dy = np.asarray(y_r, dtype=float) - y
    c = np.cos(theta)
    s = np.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angles(np.asarray(theta_r) - theta)


def error_dynamics(err: TrackingError, v: float, w: float, v_r: float, w_r: float) -> TrackingError:
    """Error dynamics (9): the time derivative of ``xi_e`` for robot velocity ``(v, w)``."""
    return TrackingError(
        w * err.y_e + v_r * math.cos(err.theta_e) - v,
        -w * err.x_e + v_r * math.sin(err.theta_e),
        w_r - w,
    )


def unicycle_step(pose: Pose, v: float, w: float, dt: float) -> Pose:
    """Exact integral of the kinematics (1), (4) over ``dt`` at constant ``(v, w)``.

    Follows the arc of radius ``v / w``; the straight-line limit is taken for small ``w dt``.
    """
    dtheta = w * dt
    if abs(dtheta) < 1e-9:
        mid = pose.theta + 0.5 * dtheta
        dist = v * dt
        return Pose(pose.x + dist * math.cos(mid), pose.y + dist * math.sin(mid),
                    wrap_angle(pose.theta + dtheta))
    radius = v / w
    theta1 = pose.theta + dtheta
    return Pose(pose.x + radius * (math.sin(theta1) - math.sin(pose.theta)),
                pose.y - radius * (math.cos(theta1) - math.cos(pose.theta)),
                wrap_angle(theta1))


def unicycle_steps(x, y, theta, v, w, dt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`unicycle_step` over arrays of poses and velocities (``dt`` an array
    or a number): the same operations branch by branch, so the same bits per element."""
    dtheta = w * dt
    theta1 = theta + dtheta
    with np.errstate(divide="ignore", invalid="ignore"):  # w = 0 takes the straight branch
        radius = v / w
        x1 = x + radius * (np.sin(theta1) - np.sin(theta))
        y1 = y - radius * (np.cos(theta1) - np.cos(theta))
    straight = np.abs(dtheta) < 1e-9
    if straight.any():
        i = np.nonzero(straight)
        if np.ndim(dt):
            dt = dt[i] if np.shape(dt) == straight.shape else np.broadcast_to(dt, straight.shape)[i]
        mid = theta[i] + 0.5 * dtheta[i]
        dist = v[i] * dt
        x1[i] = x[i] + dist * np.cos(mid)
        y1[i] = y[i] + dist * np.sin(mid)
    return x1, y1, wrap_angles(theta1)


def apply_math(func, *args) -> np.ndarray:
    """``func`` (a ``math`` or builtin function) element by element over arrays (numbers are
    repeated): the scalar code's exact bits where numpy's own version differs in the last
    one (``np.hypot``, ``np.arctan2``, ``np.power``, ``np.log`` on 0.1-8 % of values here)."""
    shape = np.broadcast_shapes(*(np.shape(a) for a in args))
    count = math.prod(shape)
    columns = [itertools.repeat(a) if np.ndim(a) == 0 else
               np.broadcast_to(np.asarray(a, dtype=float), shape).ravel().tolist() for a in args]
    return np.fromiter(map(func, *columns), dtype=float, count=count).reshape(shape)


class Transform2D(NamedTuple):
    """A rigid motion of the plane, as a transform from a child frame to its parent:
    ``p_parent = R(yaw) p_child + (x, y)`` (REP 103; what a ``geometry_msgs/Transform``
    between two frames of a planar robot says, its z, roll and pitch dropped)."""

    x: float
    y: float
    yaw: float

    def compose(self, other: "Transform2D") -> "Transform2D":
        """``self`` after ``other``: child-of-child to parent (``a.compose(b)`` maps what
        ``b`` maps into ``a``'s child frame on into ``a``'s parent)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Transform2D(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                           wrap_angle(self.yaw + other.yaw))

    def inverse(self) -> "Transform2D":
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Transform2D(-(c * self.x + s * self.y), s * self.x - c * self.y,
                           wrap_angle(-self.yaw))

    def apply(self, xy, yaw=None):
        """Points ``xy`` (``(n, 2)``) of the child frame in the parent's, and with ``yaw``
        (``(n,)``) their headings too: ``(xy, yaw)``, headings wrapped."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.column_stack((self.x + c * xy[:, 0] - s * xy[:, 1],
                               self.y + s * xy[:, 0] + c * xy[:, 1]))
        if yaw is None:
            return out
        return out, wrap_angles(np.asarray(yaw, dtype=float) + self.yaw)


IDENTITY = Transform2D(0.0, 0.0, 0.0)
