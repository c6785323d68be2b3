"""The speed along a section and the turns in place: the limits, and phases of constant
acceleration that hold them.

:class:`Limits` with :data:`TIMEPARAM_PARAMETERS` (the limits and the corner tolerance, with
their ranges), the speed profile of a section of :mod:`dwmr_stsmc.core.timeparam.path_shape`
(:func:`_speed_phases`), a turn in place (:func:`_turn_phases`), and the phases a plan is made
of (:class:`_Move`, :class:`_Turn`); :mod:`dwmr_stsmc.core.timeparam` orders them in time.
Pure: the standard library and numpy.

**Speed profile.** Along each section the speed ``u(s) >= 0`` is the largest that keeps,
at every point: ``u <= v_max``, ``u |kappa| <= w_max``, ``u^2 |kappa| <= a_lat_max``,
``du/dt <= a_max``, ``-du/dt <= decel_max``; it starts from the robot's speed (the first
section) or rest, and ends at rest. On a grid over the arc length (each blend in
:data:`BLEND_INTERVALS` pieces, a straight run in one) the limit on ``u^2`` is taken as a
line between grid values that lie below the true limit over both neighbouring intervals
(the curvature's maximum over an interval is exact), so it holds everywhere, not only at
the grid. A forward pass (acceleration) and a backward pass (deceleration) then give
``u^2(s)`` as the minimum of three lines on each interval: the profile is a sequence of
constant-acceleration phases, and ``s(t)``, ``v_r``, ``dv_r`` follow exactly, with
``w_r = kappa u`` and ``dw_r = kappa' u^2 + kappa du/dt`` from the curve. On a straight
line it is the textbook trapezoid (or triangle).

**Turns in place.** At a cusp whose legs are not collinear, at the start (a robot at rest
heading elsewhere than the path) and at the end (``final_heading``) the robot turns in
place with ``|w| <= w_max``, ``|dw/dt| <= alpha_max`` (a trapezoid in the heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dwmr_stsmc.core.params import Param, coerce
from dwmr_stsmc.core.timeparam.path_shape import _Piece, _Section

# The limits and the tolerance, with their ranges: the CLI, the reference node and the
# offline tools share this table.
TIMEPARAM_PARAMETERS: dict[str, Param] = {
    "v_max": Param(0.5, "top speed along an untimed path, m/s", 1e-3, 10.0),
    "a_max": Param(0.5, "acceleration limit along an untimed path, m/s^2", 1e-3, 50.0),
    "decel_max": Param(0.0, "deceleration limit along an untimed path, m/s^2 (0: a_max)",
                       0.0, 50.0),
    "w_max": Param(1.0, "turn-rate limit on an untimed path (|v kappa| and turns in place), "
                        "rad/s", 1e-3, 20.0),
    "a_lat_max": Param(0.5, "lateral-acceleration limit v^2 |kappa| on an untimed path, m/s^2",
                       1e-3, 50.0),
    "alpha_max": Param(1.0, "angular-acceleration limit of turns in place, rad/s^2",
                       1e-3, 100.0),
    "corner_tolerance": Param(0.1, "an untimed path is smoothed within this distance of its "
                                   "polyline, m (half for straight runs, half for corners)",
                              1e-4, 10.0),
}

BLEND_INTERVALS = 32         # grid intervals of the speed profile along a blend


@dataclass(frozen=True)
class Limits:
    """What the reference may ask of the robot along an untimed path (see the module doc)."""

    v_max: float = TIMEPARAM_PARAMETERS["v_max"].default
    a_max: float = TIMEPARAM_PARAMETERS["a_max"].default
    decel_max: float = TIMEPARAM_PARAMETERS["decel_max"].default
    w_max: float = TIMEPARAM_PARAMETERS["w_max"].default
    a_lat_max: float = TIMEPARAM_PARAMETERS["a_lat_max"].default
    alpha_max: float = TIMEPARAM_PARAMETERS["alpha_max"].default

    def __post_init__(self) -> None:
        for name in ("v_max", "a_max", "decel_max", "w_max", "a_lat_max", "alpha_max"):
            object.__setattr__(self, name, coerce(name, TIMEPARAM_PARAMETERS[name],
                                                  getattr(self, name)))

    @property
    def decel(self) -> float:
        return self.decel_max if self.decel_max > 0.0 else self.a_max

    @classmethod
    def of(cls, values: dict) -> "Limits":
        """The limits among ``values`` (parameter names of :data:`TIMEPARAM_PARAMETERS`)."""
        return cls(**{k: values[k] for k in ("v_max", "a_max", "decel_max", "w_max",
                                             "a_lat_max", "alpha_max") if k in values})


# --- the time plan: phases of constant acceleration ---------------------------------------

@dataclass(frozen=True)
class _Move:
    """Along ``section`` from ``s_a`` at speed ``u_a`` with acceleration ``acc``."""

    t0: float
    duration: float
    section: int
    s_a: float
    u_a: float
    acc: float


@dataclass(frozen=True)
class _Turn:
    """In place at ``(x, y)`` from heading ``psi_a`` at rate ``w_a``, acceleration ``acc``."""

    t0: float
    duration: float
    x: float
    y: float
    psi_a: float
    w_a: float
    acc: float


def _speed_phases(section: _Section, limits: Limits, u_start: float,
                  notes: list) -> list[tuple[float, float, float, float]]:
    """The speed profile of a section as ``(s_a, s_b, u_a, u_b)`` phases of constant
    acceleration (see the module docstring), from ``u_start`` to rest."""
    a, d = limits.a_max, limits.decel
    nodes: list[float] = []
    owners: list[_Piece] = []          # the piece of each interval
    for i, piece in enumerate(section.pieces):
        if piece.turn != 0.0:
            cuts = [piece.length * k / BLEND_INTERVALS for k in range(BLEND_INTERVALS)]
        else:   # short intervals next to blends keep the slope of the limit near them
            prev_blend = i > 0 and section.pieces[i - 1].turn != 0.0
            next_blend = i + 1 < len(section.pieces) and section.pieces[i + 1].turn != 0.0
            h_l = section.pieces[i - 1].length / BLEND_INTERVALS if prev_blend else 0.0
            h_r = section.pieces[i + 1].length / BLEND_INTERVALS if next_blend else 0.0
            cuts = [0.0]
            if h_l + h_r < piece.length:
                cuts += [c for c in (h_l, piece.length - h_r) if 0.0 < c < piece.length]
        for c in cuts:
            nodes.append(piece.s0 + c)
            owners.append(piece)
    nodes.append(section.length)
    s = np.array(nodes)
    n = len(s) - 1
    # Squared-speed limit over each interval, exact in the curvature.
    lim = np.empty(n)
    for j in range(n):
        piece = owners[j]
        k = piece.max_kappa(s[j] - piece.s0, s[j + 1] - piece.s0)
        cap = limits.v_max ** 2
        if k > 0.0:
            cap = min(cap, (limits.w_max / k) ** 2, limits.a_lat_max / k)
        lim[j] = cap
    node_lim = np.empty(n + 1)
    node_lim[0], node_lim[n] = lim[0], lim[-1]
    node_lim[1:n] = np.minimum(lim[:-1], lim[1:])
    ds = np.diff(s)
    fwd = np.empty(n + 1)
    bwd = np.empty(n + 1)
    fwd[0] = min(u_start ** 2, node_lim[0])
    for j in range(n):
        fwd[j + 1] = min(fwd[j] + 2.0 * a * ds[j], node_lim[j + 1])
    bwd[n] = 0.0
    for j in range(n - 1, -1, -1):
        bwd[j] = min(bwd[j + 1] + 2.0 * d * ds[j], node_lim[j])
    start_sq = min(fwd[0], bwd[0])
    if u_start ** 2 > start_sq * (1.0 + 1e-12) + 1e-18:
        notes.append(f"start speed {u_start:.3f} m/s lowered to {math.sqrt(start_sq):.3f} m/s: "
                     "the path cannot be followed from it within the limits")
    fwd[0] = start_sq
    for j in range(n):                       # the forward pass again from the lowered start
        fwd[j + 1] = min(fwd[j] + 2.0 * a * ds[j], node_lim[j + 1])
    phases: list[tuple[float, float, float, float, float]] = []   # s_a, s_b, q_a, q_b, slope
    for j in range(n):
        s0, s1 = s[j], s[j + 1]
        lines = ((fwd[j], 2.0 * a), (bwd[j + 1] + 2.0 * d * ds[j], -2.0 * d),
                 (node_lim[j], (node_lim[j + 1] - node_lim[j]) / ds[j]))

        def q(x, lines=lines, s0=s0):
            return max(min(c + m * (x - s0) for c, m in lines), 0.0)

        cuts = [s0, s1]
        for (c1, m1), (c2, m2) in ((lines[0], lines[1]), (lines[0], lines[2]),
                                   (lines[1], lines[2])):
            if m1 != m2:
                x = s0 + (c2 - c1) / (m1 - m2)
                if s0 < x < s1:
                    cuts.append(x)
        cuts.sort()
        for x0, x1 in zip(cuts[:-1], cuts[1:], strict=True):
            if x1 - x0 <= 1e-12:
                continue
            mid = 0.5 * (x0 + x1)
            slope = min(lines, key=lambda cm, mid=mid, s0=s0: cm[0] + cm[1] * (mid - s0))[1]
            qa, qb = q(x0), q(x1)
            if phases and phases[-1][4] == slope and abs(phases[-1][1] - x0) < 1e-12:
                pa = phases[-1]
                phases[-1] = (pa[0], x1, pa[2], qb, slope)
            else:
                phases.append((x0, x1, qa, qb, slope))
    return [(sa, sb, math.sqrt(qa), math.sqrt(qb)) for sa, sb, qa, qb, _ in phases]


def _turn_phases(angle: float, limits: Limits) -> list[tuple[float, float, float]]:
    """A turn in place by ``angle`` as ``(duration, w_a, acc)`` phases (trapezoid/triangle)."""
    mag, sgn = abs(angle), (1.0 if angle >= 0.0 else -1.0)
    w, al = limits.w_max, limits.alpha_max
    if mag <= 1e-12:
        return []
    if mag >= w * w / al:
        ramp = w / al
        cruise = (mag - w * w / al) / w
        out = [(ramp, 0.0, sgn * al)]
        if cruise > 0.0:
            out.append((cruise, sgn * w, 0.0))
        return out + [(ramp, sgn * w, -sgn * al)]
    peak = math.sqrt(mag * al)
    return [(peak / al, 0.0, sgn * al), (peak / al, sgn * peak, -sgn * al)]
