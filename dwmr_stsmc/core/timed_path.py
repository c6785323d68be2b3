"""The time-parameterised reference as the controller receives it: timed poses -> RefSample.

Encoding (docs/nodes.md): a ``nav_msgs/Path`` whose poses carry the time each is due
in ``header.stamp``. This module holds the math on both sides of that encoding and imports
no ROS: :func:`sample_times` and :func:`sample_trajectory` choose and fill the poses the
reference node publishes; :class:`TimedPath` turns them back into the reference robot
``xi_r(t)``, ``v_r(t)``, ``w_r(t)`` of (8).

Interpolation, segment by segment between two stamped poses:

* the arc length ``s_i`` at each pose is accumulated from the chords, each chord read as a
  constant-curvature arc (``L = c (dtheta/2) / sin(dtheta/2)``), which is exact for circles
  and lines; it is signed, negative where the robot moves against its heading;
* ``s(t)`` and the unwrapped heading ``theta(t)`` are the cubics through the four poses
  around the segment (Lagrange, centred, one-sided at the ends), so ``v_r = s'(t)`` and
  ``w_r = theta'(t)`` are continuous and exact while the speed is constant;
* the position follows the segment's arc from its first pose for ``s(t) - s_i``.

The ramp-in of the core's trajectories has kinks (its jerk jumps where the ramp starts and
ends). The reference node therefore samples the ramp more densely and puts a pose exactly
at its end (:func:`sample_times`); with the defaults the reference is within 1e-6 of
:meth:`dwmr_stsmc.core.trajectories.Trajectory.sample` everywhere (test_core_timed_path.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.geometry import Pose, unicycle_step, wrap_angle
from dwmr_stsmc.core.trajectories import RefSample, sample_many

# Defaults of the reference node (seconds): outside the ramp, during the ramp.
SAMPLE_PERIOD = 0.02
RAMP_SAMPLE_PERIOD = 0.001
REST_SPEED = 1e-9  # m/s and rad/s below which the reference is at rest
RAMP_MARGIN = 4   # fine poses kept past the ramp's end
MAX_POSES = 200_000  # about 16 MB as a Path message; more is refused


class PathError(DwmrError, ValueError):
    """A reference path that cannot be followed (empty, unordered stamps, non-finite)."""


class PathSpan(NamedTuple):
    start_ns: int
    end_ns: int


def _interpolate(tn, yn, t: float) -> tuple[float, float, float]:
    """Value, first and second derivative at ``t`` of the polynomial through ``(tn, yn)``.

    Newton's divided differences, evaluated with the derivative-carrying Horner scheme.
    """
    n = len(tn)
    coef = [float(v) for v in yn]
    for order in range(1, n):
        for j in range(n - 1, order - 1, -1):
            coef[j] = (coef[j] - coef[j - 1]) / (tn[j] - tn[j - order])
    p, dp, d2p = coef[-1], 0.0, 0.0
    for k in range(n - 2, -1, -1):
        h = t - tn[k]
        d2p = d2p * h + 2.0 * dp
        dp = dp * h + p
        p = p * h + coef[k]
    return p, dp, d2p


def stamps_are_relative(first_stamp_ns: int) -> bool:
    """The meaning of a zero first stamp (this package's encoding): the poses' stamps are
    relative, due that long after the reference *starts*; the controller starts such a
    reference when it can first track it (:mod:`dwmr_stsmc.ros.nodes.control_loop`). Any other
    first stamp is an absolute time on the node clock."""
    return int(first_stamp_ns) == 0


class _Stencil(NamedTuple):
    """What :meth:`TimedPath.sample` needs of the segment ``[begin, end)`` (seconds after
    the start): kept from one sample to the next, since ticks fall in the same segment."""

    begin: float
    end: float
    origin: float
    last: float
    tn: list
    s: list
    theta: list
    s_start: float
    kappa: float
    start: Pose


class TimedPath:
    """Timed poses ``(stamp_ns, x, y, yaw)`` as a reference trajectory.

    ``stamps_ns`` must increase strictly. :meth:`sample` is defined on
    ``[start_ns, end_ns]``; the caller decides what happens before and after
    (the controller holds the robot still). ``relative``: see :func:`stamps_are_relative`;
    ``frame_id``: the frame the poses are in (``""``: not given).
    """

    def __init__(self, stamps_ns, x, y, yaw, *, frame_id: str = "") -> None:
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        yaw = np.asarray(yaw, dtype=float)
        n = stamps.size
        if n == 0:
            raise PathError("the reference path is empty")
        if n > MAX_POSES:
            raise PathError(f"the reference path has {n} poses, more than {MAX_POSES}")
        if not (x.size == y.size == yaw.size == n):
            raise PathError("stamps and poses differ in length")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.isfinite(yaw))):
            bad = int(np.flatnonzero(~(np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)))[0])
            raise PathError(f"pose {bad} of the reference path is not finite")
        steps = np.diff(stamps)
        if np.any(steps <= 0):
            bad = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise PathError(f"stamps of the reference path do not increase at pose {bad}")
        self.stamps_ns = stamps
        self.frame_id = frame_id
        self.relative = stamps_are_relative(stamps[0])
        self.start_ns = int(stamps[0])
        self.end_ns = int(stamps[-1])
        self.tau = (stamps - stamps[0]).astype(float) * 1e-9
        self.x = x
        self.y = y
        self.theta = np.unwrap(yaw)
        self.size = n
        self._segment: _Stencil | None = None    # the last sample's (see sample)
        if n == 1:
            self.s = np.zeros(1)
            self.kappa = np.zeros(0)
            self.direction = 1
            self.directions = frozenset({1})
            return
        dx, dy, dth = np.diff(x), np.diff(y), np.diff(self.theta)
        chord = np.hypot(dx, dy)
        half = 0.5 * dth
        small = np.abs(half) < 1e-6
        safe = np.where(small, 1.0, half)
        arc = chord * np.where(small, 1.0 + half * half / 6.0, safe / np.sin(safe))
        mid_heading = self.theta[:-1] + half
        backward = (chord > 0.0) & (np.cos(np.arctan2(dy, dx) - mid_heading) < 0.0)
        length = np.where(backward, -arc, arc)
        self.s = np.concatenate(([0.0], np.cumsum(length)))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.kappa = np.where(np.abs(length) > 1e-12, dth / length, 0.0)
        total = float(np.sum(length))
        self.direction = -1 if total < 0.0 else 1
        # Both, for a path with cusps (Theorem 2 then needs the k2 sign rule).
        moved = chord > 0.0
        self.directions = frozenset(
            ([1] if np.any(moved & ~backward) else []) + ([-1] if np.any(backward) else [])) \
            or frozenset({self.direction})

    def _stencil(self, s: float) -> _Stencil:
        """The segment that holds ``s`` (s after the start) and the four poses around it."""
        n = self.size
        i = int(np.searchsorted(self.tau, s, side="right")) - 1
        i = min(max(i, 0), n - 2)
        lo = min(max(i - 1, 0), max(n - 4, 0))
        hi = min(lo + 4, n)
        # Plain floats (.tolist(), .item()): indexing numpy arrays element by element and
        # computing with numpy scalars cost half of a tick; the values are the same.
        origin = self.tau.item(i)
        last = self.tau.item(-1)
        return _Stencil(begin=-math.inf if i == 0 else origin,
                        end=math.inf if i == n - 2 else self.tau.item(i + 1),
                        origin=origin, last=last,
                        tn=[v - origin for v in self.tau[lo:hi].tolist()],
                        s=self.s[lo:hi].tolist(), theta=self.theta[lo:hi].tolist(),
                        s_start=self.s.item(i), kappa=self.kappa.item(i),
                        start=Pose(self.x.item(i), self.y.item(i), self.theta.item(i)))

    @property
    def span(self) -> PathSpan:
        return PathSpan(self.start_ns, self.end_ns)

    def covers(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns <= self.end_ns

    def sample(self, t_ns: int, t: float | None = None) -> RefSample:
        """The reference robot at ``t_ns`` (clamped to the path); ``t`` labels the sample."""
        label = t_ns * 1e-9 if t is None else t
        n = self.size
        if n == 1:
            return RefSample(label, float(self.x[0]), float(self.y[0]),
                             wrap_angle(float(self.theta[0])), 0.0, 0.0, 0.0, 0.0)
        s = min(max(t_ns - self.start_ns, 0), self.end_ns - self.start_ns) * 1e-9
        seg = self._segment
        if seg is None or not seg.begin <= s < seg.end:
            seg = self._segment = self._stencil(s)
        local = s - seg.origin
        s_t, v, dv = _interpolate(seg.tn, seg.s, local)
        th_t, w, dw = _interpolate(seg.tn, seg.theta, local)
        moved = s_t - seg.s_start
        pos = unicycle_step(seg.start, moved, seg.kappa * moved, 1.0)
        if s >= seg.last:  # past its last pose the reference rests there, as the core's
            v = w = dv = dw = 0.0
        # A reference at rest (the start of a ramp-in) must read as exactly at rest: the
        # sign of v_r picks the sign of k2 (Theorem 2's rule), and round-off is not motion.
        if abs(v) < REST_SPEED:
            v = 0.0
        if abs(w) < REST_SPEED:
            w = 0.0
        return RefSample(label, pos.x, pos.y, wrap_angle(th_t), v, w, dv, dw)


def sample_times(trajectory, *, horizon: float, sample_period: float = SAMPLE_PERIOD,
                 ramp_sample_period: float = RAMP_SAMPLE_PERIOD) -> np.ndarray:
    """Due times (integer nanoseconds after the trajectory's start) of the poses to publish.

    Covers the trajectory up to its end, or ``horizon`` seconds for endless ones;
    ``ramp_sample_period`` during the ramp-in with a pose exactly at its end, the knots of a
    waypoint trajectory, and ``ramp_sample_period`` poses around the ``kinks`` (the changes
    of acceleration) of a time-parameterised path. A :class:`PathError` for more than
    :data:`MAX_POSES` poses, counted before they are made.
    """
    for label, value in (("sample_period", sample_period), ("horizon", horizon),
                         ("ramp_sample_period", ramp_sample_period)):
        if not (math.isfinite(value) and value > 0.0):
            raise PathError(f"{label} must be finite and > 0, got {value!r}")
    length = min(float(trajectory.duration), float(horizon))
    warp = getattr(trajectory, "warp", None)
    ramp = float(warp.ramp) if warp is not None else 0.0
    # The number of poses follows from the input (a plan's length, a horizon, the periods):
    # it is counted, in floats, before any array of that size is made and before the
    # length is turned into int64 nanoseconds, which a long enough one overflows. The fine
    # poses and the coarse ones after them do not overlap: their sum is at most the final
    # count (the margin: the periods are rounded to whole nanoseconds).
    fine = min(ramp + RAMP_MARGIN * ramp_sample_period, length) if ramp > 0.0 else 0.0
    least = (length - fine) / sample_period + fine / ramp_sample_period
    if least > MAX_POSES + RAMP_MARGIN + 2:
        raise _too_many(least, length)
    end_ns = int(round(length * 1e9))
    period_ns = max(int(round(sample_period * 1e9)), 1)
    parts = [np.array([end_ns], dtype=np.int64)]
    coarse_from = 0
    if ramp > 0.0:
        ramp_ns = min(int(round(ramp * 1e9)), end_ns)
        fine_ns = max(int(round(ramp_sample_period * 1e9)), 1)
        # Fine poses through the ramp and a little beyond its end (where the jerk jumps),
        # so no interpolation stencil straddles the kink with a coarse step.
        fine_end = min(ramp_ns + RAMP_MARGIN * fine_ns, end_ns)
        parts.append(np.arange(0, fine_end, fine_ns, dtype=np.int64))
        parts.append(np.array([ramp_ns, fine_end], dtype=np.int64))
        coarse_from = (fine_end // period_ns + 1) * period_ns    # the coarse grid after it
    parts.append(np.arange(coarse_from, end_ns, period_ns, dtype=np.int64))
    knots = getattr(trajectory, "t", None)
    if knots is not None and warp is None:
        parts.append(np.round(np.asarray(knots, dtype=float) * 1e9).astype(np.int64))
    # Where the acceleration jumps (a time-parameterised path's phases): fine poses either
    # side, as at the end of a ramp-in, so no stencil straddles the kink with a coarse step.
    kinks = getattr(trajectory, "kinks", None)
    if kinks is not None:
        fine_ns = max(int(round(ramp_sample_period * 1e9)), 1)
        at = np.round(np.asarray(kinks, dtype=float) * 1e9).astype(np.int64)
        offsets = np.arange(-RAMP_MARGIN, RAMP_MARGIN + 1, dtype=np.int64) * fine_ns
        parts.append((at[:, None] + offsets[None, :]).ravel())
    times = np.unique(np.concatenate(parts))
    times = times[(times >= 0) & (times <= end_ns)]
    if times.size > MAX_POSES:
        raise _too_many(times.size, length)
    return times


def _too_many(poses: float, length: float) -> PathError:
    return PathError(f"{poses:.0f} poses over {length:.6g} s exceed {MAX_POSES}: lengthen "
                     "sample_period or shorten the trajectory (or its horizon)")


def sample_trajectory(trajectory, times_ns: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions and headings of ``trajectory`` at ``trajectory.start + times_ns``."""
    rows = sample_many(trajectory, float(trajectory.start) + np.asarray(times_ns) * 1e-9)
    return rows[:, 1], rows[:, 2], rows[:, 3]
