"""A trajectory cut while moving, brought to rest instead of ending in a step.

:class:`RampOut` follows a trajectory up to ``cut`` seconds after its start, then slows its
time along a half cosine, the ramp-in reversed: the rate of the trajectory's time falls from
1 to 0 over ``pi |v_cut| / (2 accel_limit)`` seconds, so on a shape of constant speed the
deceleration peaks at ``accel_limit`` and the reference comes to rest on the trajectory, as
far along it as it drives meanwhile (``|v_cut|`` times half the ramp). Pose, ``v_r``, ``w_r``
and their derivatives follow by the chain rule from the trajectory's own. A choice of this
package (the paper's runs end with the run); the reference node uses it for a trajectory its
``duration`` or ``horizon`` cuts.
"""

from __future__ import annotations

import math

from dwmr_stsmc.core.geometry import RefSample


class RampOut:
    """``base`` (anything with ``start``, ``duration`` and ``sample(t)``), cut ``cut`` s after
    its start and brought to rest within ``accel_limit`` (see the module docstring)."""

    def __init__(self, base, cut: float, accel_limit: float) -> None:
        if not (math.isfinite(cut) and cut > 0.0):
            raise ValueError(f"cut must be finite and > 0, got {cut!r}")
        if not (math.isfinite(accel_limit) and accel_limit > 0.0):
            raise ValueError(f"accel_limit must be finite and > 0, got {accel_limit!r}")
        self.base = base
        self.cut = float(cut)
        speed = abs(base.sample(base.start + self.cut).v)
        self.ramp_out = math.pi * speed / (2.0 * accel_limit)   # s
        self.duration = self.cut + self.ramp_out
        self.name = base.name
        self.direction = getattr(base, "direction", 1)
        # What a publisher samples densely (timed_path.sample_times): the base's ramp-in, and
        # both ends of this ramp, where the jerk jumps.
        self.warp = getattr(base, "warp", None)
        self.kinks = [k for k in getattr(base, "kinks", ()) if k < self.cut] + \
            [self.cut, self.duration]

    @property
    def start(self) -> float:
        return self.base.start

    @property
    def end(self) -> float:
        return self.start + self.duration

    def sample(self, t: float) -> RefSample:
        at = self.start + self.cut
        u = t - at
        if u <= 0.0:
            return self.base.sample(t)
        q = self.ramp_out
        if u >= q:
            g, g1, g2 = at + 0.5 * q, 0.0, 0.0
        else:
            k = math.pi / q
            g = at + 0.5 * (u + math.sin(k * u) / k)
            g1 = 0.5 * (1.0 + math.cos(k * u))
            g2 = -0.5 * k * math.sin(k * u)
        r = self.base.sample(g)
        return RefSample(t, r.x, r.y, r.theta, r.v * g1, r.w * g1,
                         r.dv * g1 * g1 + r.v * g2, r.dw * g1 * g1 + r.w * g2)
