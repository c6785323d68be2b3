"""Progress along a timed reference at a rate ``ds/dt`` in [0, 1]: the reference slowed down.

A timed reference says where the robot must be at each instant. When something else caps the
robot's speed (a speed limit), following that schedule lets the reference run ahead: the
error grows, the integral terms wind up. Instead the controller follows the reference at a
*progress time* ``s(t)``: ``ds/dt = 1`` is on schedule, below 1 the reference is slowed down
(0: it stands). The reference the law tracks is then the reference robot of ``xi_r(s(t))``:

* pose ``xi_r(s)``;
* velocities ``v_s = (ds/dt) v_r(s)``, ``w_s = (ds/dt) w_r(s)`` (feed-forward included);
* accelerations ``dv_s/dt = (ds/dt)^2 a_r(s) + (d2s/dt2) v_r(s)``, the same for ``w``.

The paper has no time scaling; the choices here are this package's:

* ``s`` advances by ``(ds/dt) dt`` each tick (Euler), kept as integer nanoseconds: the delay
  ``t - s`` grows by ``dt - round((ds/dt) dt)`` per tick, so for a constant rate it is exact
  and with ``ds/dt = 1`` it stays exactly zero;
* ``ds/dt`` moves towards a target rate with ``d2s/dt2`` bounded so that the scaled
  reference's accelerations stay within ``accel_v`` and ``accel_w``:
  ``|(ds/dt)^2 a_r + (d2s/dt2) v_r| <= accel_v`` and likewise for ``w`` (two intervals of
  ``d2s/dt2``, intersected). Where the reference alone (``(ds/dt)^2 a_r``) already exceeds a
  bound, the interval is widened to hold 0: the rate is then never forced to change, and at
  ``ds/dt = 1`` the reference accelerates as it was built to;
* the target under a speed limit is the largest rate in [0, 1] that keeps
  ``|v_s| <= limit`` at the current ``s`` (:func:`target_rate`); ``w`` scales with it.

A :class:`TimeScaling` at rate exactly 1 with no delay is *idle*: the caller samples and uses
the reference exactly as without scaling (bit for bit the same arithmetic).
"""

from __future__ import annotations

import math

from dwmr_stsmc.core.geometry import RefSample

# A reference velocity below this (m/s, rad/s) does not constrain d2s/dt2: a change of rate
# changes nothing of a reference at rest.
REST = 1e-9


def target_rate(v_ref: float, limit: float) -> float:
    """The largest ``ds/dt`` in [0, 1] with ``ds/dt * |v_ref| <= limit``; 1 for no limit
    (``limit <= 0``, the nav2 encoding of "no limit") or a reference at rest."""
    speed = abs(v_ref)
    if not limit > 0.0 or speed <= limit:
        return 1.0
    return limit / speed


def _channel(rate: float, vel: float, acc: float, bound: float) -> tuple[float, float]:
    """The ``d2s/dt2`` interval with ``|rate^2 acc + d2s vel| <= bound``, widened to hold 0."""
    if abs(vel) < REST:
        return -math.inf, math.inf
    base = rate * rate * acc
    lo, hi = (-bound - base) / vel, (bound - base) / vel
    if vel < 0.0:
        lo, hi = hi, lo
    return min(lo, 0.0), max(hi, 0.0)


def rate_change_bounds(rate: float, ref: RefSample, accel_v: float,
                       accel_w: float) -> tuple[float, float]:
    """The interval of ``d2s/dt2`` that keeps the scaled reference within ``accel_v``
    (m/s^2) and ``accel_w`` (rad/s^2) at ``ref`` (the unscaled sample at ``s``)."""
    lo_v, hi_v = _channel(rate, ref.v, ref.dv, accel_v)
    lo_w, hi_w = _channel(rate, ref.w, ref.dw, accel_w)
    return max(lo_v, lo_w), min(hi_v, hi_w)


def scale(ref: RefSample, rate: float, rate_dot: float) -> RefSample:
    """The reference robot of ``xi_r(s(t))``: ``ref`` (the sample at ``s``) with its
    velocities times ``ds/dt = rate`` and its accelerations by the chain rule."""
    return RefSample(ref.t, ref.x, ref.y, ref.theta, rate * ref.v, rate * ref.w,
                     rate * rate * ref.dv + rate_dot * ref.v,
                     rate * rate * ref.dw + rate_dot * ref.w)


class TimeScaling:
    """The progress ``s`` of one reference: its rate ``ds/dt``, the last ``d2s/dt2`` and the
    delay ``t - s`` accumulated, integer ns (see the module docstring)."""

    def __init__(self, accel_v: float, accel_w: float) -> None:
        self.accel_v = accel_v
        self.accel_w = accel_w
        self.rate = 1.0
        self.rate_dot = 0.0
        self.delay_ns = 0

    @property
    def idle(self) -> bool:
        """On schedule: rate exactly 1 and no delay (``s == t``)."""
        return self.rate == 1.0 and self.delay_ns == 0

    def reset(self) -> None:
        """Back on schedule (a new schedule: a new reference, or a relative one restarted)."""
        self.rate, self.rate_dot, self.delay_ns = 1.0, 0.0, 0

    def advance(self, dt_ns: int) -> None:
        """``s`` moves on by ``rate * dt`` over a tick of ``dt_ns`` (>= 0): the delay grows by
        what it falls short of ``dt``."""
        if dt_ns > 0:
            self.delay_ns += dt_ns - round(self.rate * dt_ns)

    def update(self, ref: RefSample, target: float, dt: float) -> RefSample:
        """Move the rate towards ``target`` (in [0, 1]) over ``dt`` s within the bounds of
        :func:`rate_change_bounds` at ``ref`` (the unscaled sample at ``s``), and return
        ``ref`` scaled by the new rate (:func:`scale`). ``dt <= 0``: the rate stays."""
        target = min(max(target, 0.0), 1.0)
        rate = self.rate
        if dt > 0.0 and target != rate:
            lo, hi = rate_change_bounds(rate, ref, self.accel_v, self.accel_w)
            wanted = (target - rate) / dt
            if lo <= wanted <= hi:
                new = target            # reached within the bounds: exactly, no round-off
            else:
                new = min(max(rate + min(max(wanted, lo), hi) * dt, 0.0), 1.0)
            self.rate_dot = (new - rate) / dt
            self.rate = new
        else:
            self.rate_dot = 0.0
        return scale(ref, self.rate, self.rate_dot)


__all__ = ["REST", "TimeScaling", "rate_change_bounds", "scale", "target_rate"]
