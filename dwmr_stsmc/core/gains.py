"""The STSMC gain condition (26) and the bounds (24) it needs.

For ``sigma'' = F - G u'`` with ``|F| <= C`` and ``0 < Psi_m <= G <= Psi_M`` the paper
(after Levant 1993, Fridman and Levant 2002) requires

    b >= C / Psi_m,    a^2 >= 4 C Psi_M (b + C) / (Psi_m^3 (b - C))               (26)

For the ``v`` channel ``G_v = k1`` (21), so ``Psi_m = Psi_M = k1``; for ``w``,
``G_w = k2 x_e + (k3/2) cos(theta_e / 2)`` (15). (The paper's (23) prints
``cos(theta_e)``; (15) and the proof of Theorem 1 use ``cos(theta_e / 2)``, as here.)
The bound needs ``b > C`` too, or its right side is not defined; this module asks for it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.core.controllers import g_w, k2_for_direction
from dwmr_stsmc.core.errors import ConfigError


class ChannelBounds(NamedTuple):
    """``|F| <= c`` and ``psi_m <= |G| <= psi_max`` of (24) for one channel."""

    c: float
    psi_m: float
    psi_max: float


class GainCheck(NamedTuple):
    """Whether ``(a, b)`` satisfy (26) for ``bounds``, and the smallest admissible gains."""

    ok: bool
    b_min: float        # smallest b: max(C / Psi_m, C), strict at C
    a_min: float        # smallest a for the given b (inf if b is not admissible)
    bounds: ChannelBounds


def a_bound(b: float, bounds: ChannelBounds) -> float:
    """Right side of (26) for ``a``: ``sqrt(4 C Psi_M (b + C) / (Psi_m^3 (b - C)))``."""
    c, pm, pM = bounds
    if b <= c:
        return math.inf
    return math.sqrt(4.0 * c * pM * (b + c) / (pm ** 3 * (b - c)))


def check_channel(a: float, b: float, bounds: ChannelBounds) -> GainCheck:
    """Gain condition (26) for one channel."""
    c, pm, pM = bounds
    if not (pm > 0.0 and pM >= pm and c >= 0.0):
        raise ConfigError(f"bounds need 0 < Psi_m <= Psi_M and C >= 0, got {bounds}")
    b_min = max(c / pm, c)
    a_min = a_bound(b, bounds)
    ok = b >= c / pm and b > c and a >= a_min
    return GainCheck(ok, b_min, a_min, bounds)


@dataclass(frozen=True)
class Envelope:
    """Where the loop is assumed to stay: error box, command box, uncertainty rates.

    ``h_dot_*`` bound the uncertainty terms ``d/dt h`` of Remark 1 as they enter (21), (23).
    """

    x_e: float = 0.05
    y_e: float = 0.05
    theta_e: float = 0.1
    dv_c: float = 0.0        # |v_c - v_r| allowed, m/s
    dw_c: float = 0.0        # |w_c - w_r| allowed, rad/s
    wc_dot: float = 0.5      # |dw_c/dt|, rad/s^2
    h_dot_x: float = 0.0
    h_dot_y: float = 0.0
    h_dot_theta: float = 0.0


def f_v(k1, x_e, y_e, theta_e, v_r, w_r, dv_r, w_c, wc_dot, h_dot_x=0.0):
    """``F_v`` of (21)."""
    return (k1 * wc_dot * y_e - k1 * w_c ** 2 * x_e - k1 * math.sin(theta_e) * v_r * w_r
            + 2 * k1 * math.sin(theta_e) * v_r * w_c + k1 * math.cos(theta_e) * dv_r
            + k1 * h_dot_x)


def f_w(k2, k3, y_e, theta_e, v_r, w_r, dv_r, dw_r, v_c, w_c, h_dot_y=0.0, h_dot_theta=0.0):
    """``F_w`` of (23); the uncertainty terms enter through their bounds."""
    half = 0.5 * theta_e
    return (-0.25 * k3 * (math.sin(half) * (w_r - w_c) ** 2 - 2 * math.cos(half) * dw_r)
            - k2 * (w_c ** 2 * y_e + v_r * math.cos(theta_e) * (2 * w_c - w_r)
                    - math.sin(theta_e) * dv_r - v_c * w_c)
            + abs(k2) * h_dot_y + 0.5 * k3 * h_dot_theta)


def estimate_bounds(trajectory, *, k1: float, k2: float, k3: float,
                    envelope: Envelope = Envelope(),
                    times=None) -> tuple[ChannelBounds, ChannelBounds]:
    """Bounds (24) over the trajectory's samples and the corners of ``envelope``.

    Returns ``(v_bounds, w_bounds)``. ``times`` defaults to 0..60 s every 0.1 s.
    """
    times = np.arange(0.0, 60.0, 0.1) if times is None else times
    env = envelope
    corners = list(itertools.product((-env.x_e, 0.0, env.x_e), (-env.y_e, 0.0, env.y_e),
                                     (-env.theta_e, 0.0, env.theta_e),
                                     (-env.dv_c, env.dv_c), (-env.dw_c, env.dw_c),
                                     (-env.wc_dot, env.wc_dot)))
    cv = cw = 0.0
    gmin, gmax = math.inf, 0.0
    for t in times:
        r = trajectory.sample(float(t))
        k2s = k2_for_direction(k2, r.v)
        for xe, ye, te, dvc, dwc, wcd in corners:
            w_c = r.w + dwc
            v_c = r.v + dvc
            cv = max(cv, abs(f_v(k1, xe, ye, te, r.v, r.w, r.dv, w_c, wcd, env.h_dot_x)))
            cw = max(cw, abs(f_w(k2s, k3, ye, te, r.v, r.w, r.dv, r.dw, v_c, w_c,
                                 env.h_dot_y, env.h_dot_theta)))
            g = abs(g_w(k2s, k3, xe, te))
            gmin, gmax = min(gmin, g), max(gmax, g)
    return ChannelBounds(cv, k1, k1), ChannelBounds(cw, gmin, gmax)


def check_gains(a_v: float, b_v: float, a_w: float, b_w: float,
                v_bounds: ChannelBounds, w_bounds: ChannelBounds) -> dict[str, GainCheck]:
    """Condition (26) on both channels: ``{"v": GainCheck, "w": GainCheck}``."""
    return {"v": check_channel(a_v, b_v, v_bounds), "w": check_channel(a_w, b_w, w_bounds)}
