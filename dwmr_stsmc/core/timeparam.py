"""Time-parameterisation of an untimed path: points (or poses) -> a trajectory to track.

A global planner, a hand-drawn route or a CSV of waypoints gives a polyline whose times are
zero or meaningless. :func:`time_parameterise` turns it into a trajectory like the core's
others (``sample(t) -> RefSample``, ``start``, ``end``, ``duration``, ``direction``), so the
offline closed loop, the reference node and the tools take it unchanged. Pure: the standard
library and numpy.

**Geometry.** Points closer than :data:`DUPLICATE_DISTANCE` to the previous kept one are
dropped, each with a note; fewer than two distinct points are a :class:`TrajectoryError`,
as is a non-finite coordinate. The polyline is cut into *sections* at stop vertices: a
**cusp**, where the direction of travel turns by more than 90 degrees (the robot stops and
drives the next leg in reverse) or where given headings say the robot reverses (a heading
against the leg's direction). Inside a section the robot keeps its direction; points within
``corner_tolerance / 2`` of a straight run are dropped (Ramer-Douglas-Peucker) and each
remaining corner is replaced by a **blend** that cuts it by at most ``corner_tolerance / 2``,
so the path stays within ``corner_tolerance`` of the polyline and passes within
``corner_tolerance`` of every given point. A blend's curvature rises from zero along a
half-cosine ramp, stays constant (a circular arc) and falls back to zero, so the curvature,
its derivative and ``w_r`` are continuous from the straight runs into the corners. The
heading is the tangent's (plus pi in reverse).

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

**The start.** ``v0`` is the robot's speed along ``start_heading``. At rest the robot first
turns to the path. Moving within :data:`ALIGN_TOLERANCE` of the first leg's direction, the
reference starts at ``|v0|`` along it (clamped, with a note, when the path cannot be
followed from that speed). Moving in another direction, the reference first brakes to rest
along the robot's heading (``decel_max``), turns in place, and joins the path from there.

Theorem 2: a path with cusps drives both ways, so ``k2`` must follow the sign of ``v_r``:
keep ``k2_sign_rule`` on (the default); with it off the controller refuses such a path.
"""

from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, TrajectoryError
from .geometry import Pose, RefSample, wrap_angle
from .params import Param, coerce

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

DUPLICATE_DISTANCE = 1e-3    # m: a point this close to the previous kept one is dropped
ALIGN_TOLERANCE = 0.5        # rad: a moving robot heading this close to the path joins it
REST_SPEED = 1e-3            # m/s: below this the robot is taken to be at rest
BLEND_RAMP = 0.25            # fraction of a blend over which its curvature ramps up (and down)
BLEND_INTERVALS = 32         # grid intervals of the speed profile along a blend
MAX_BLEND_TURN = 0.5 * math.pi   # a turn sharper than this is a stop (a cusp or a pivot)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(12)
_GL = tuple(zip(((_GL_X + 1.0) * 0.5).tolist(), (_GL_W * 0.5).tolist()))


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


# --- the blend's shape ----------------------------------------------------------------

def _bump(u: float, r: float = BLEND_RAMP) -> tuple[float, float, float]:
    """Curvature shape ``b(u)`` on ``[0, 1]``, its integral ``B(u)`` and derivative ``b'(u)``:
    a half-cosine ramp over ``[0, r]``, 1 in the middle, the mirror ramp over ``[1 - r, 1]``.
    ``B(1) = 1 - r``."""
    if u <= r:
        k = math.pi / r
        return 0.5 * (1.0 - math.cos(k * u)), 0.5 * (u - math.sin(k * u) / k), \
            0.5 * k * math.sin(k * u)
    if u <= 1.0 - r:
        return 1.0, 0.5 * r + (u - r), 0.0
    k, w = math.pi / r, 1.0 - u
    return 0.5 * (1.0 - math.cos(k * w)), (1.0 - r) - 0.5 * (w - math.sin(k * w) / k), \
        -0.5 * k * math.sin(k * w)


def _blend_offset(delta: float, u: float, r: float = BLEND_RAMP) -> tuple[float, float]:
    """``int_0^u (cos theta, sin theta) du'`` with ``theta = delta B(u') / (1 - r)``: the
    position on a blend of unit length, in its entry frame. Gauss-Legendre on the ramps
    (12 nodes: the integrand is smooth there), closed form on the circular middle."""
    scale = delta / (1.0 - r)
    x = y = 0.0
    for lo, hi in ((0.0, r), (r, 1.0 - r), (1.0 - r, 1.0)):
        hi = min(hi, u)
        if hi <= lo:
            break
        if lo == r and hi <= 1.0 - r + 1e-15:       # the arc: theta linear in u
            t0, t1 = scale * _bump(lo)[1], scale * _bump(hi)[1]
            if abs(scale) < 1e-12:
                x += hi - lo
            else:
                x += (math.sin(t1) - math.sin(t0)) / scale
                y += (math.cos(t0) - math.cos(t1)) / scale
            continue
        span = hi - lo
        for node, weight in _GL:
            th = scale * _bump(lo + span * node)[1]
            x += weight * span * math.cos(th)
            y += weight * span * math.sin(th)
    return x, y


def _unit_blend(turn: float) -> tuple[float, float]:
    """Tangent length ``T1`` (start to the corner's vertex) and the cut ``d1`` (vertex to the
    curve's middle) of a blend of unit length turning by ``turn`` (0 < turn < pi)."""
    ex, ey = _blend_offset(turn, 1.0)
    t1 = ex - ey * math.cos(turn) / math.sin(turn)
    mx, my = _blend_offset(turn, 0.5)
    return t1, math.hypot(t1 - mx, my)


@dataclass(frozen=True)
class _Piece:
    """A straight run (``turn`` 0) or a blend, ``length`` m from ``(x0, y0)`` with tangent
    ``phi0`` (the direction of travel); ``s0`` its start along its section."""

    s0: float
    length: float
    x0: float
    y0: float
    phi0: float
    turn: float = 0.0

    def at(self, ds: float) -> tuple[float, float, float, float, float]:
        """``x, y``, tangent ``phi``, curvature ``kappa`` and ``dkappa/ds`` at ``ds`` along."""
        c, s = math.cos(self.phi0), math.sin(self.phi0)
        if self.turn == 0.0:
            return self.x0 + ds * c, self.y0 + ds * s, self.phi0, 0.0, 0.0
        ell = self.length
        u = min(max(ds / ell, 0.0), 1.0)
        b, big_b, db = _bump(u)
        scale = self.turn / (1.0 - BLEND_RAMP)
        ox, oy = _blend_offset(self.turn, u)
        return (self.x0 + ell * (c * ox - s * oy), self.y0 + ell * (s * ox + c * oy),
                self.phi0 + scale * big_b, scale * b / ell, scale * db / (ell * ell))

    def max_kappa(self, a: float, b: float) -> float:
        """The largest ``|kappa|`` over ``[a, b]`` along the piece (exact)."""
        if self.turn == 0.0:
            return 0.0
        ua, ub = a / self.length, b / self.length
        r = BLEND_RAMP
        top = 1.0 if (ub >= r and ua <= 1.0 - r) else max(_bump(ua)[0], _bump(ub)[0])
        return abs(self.turn) / (1.0 - r) * top / self.length


@dataclass
class _Section:
    """A run the robot drives in one direction ``sigma`` (+1 forward, -1 reverse), from its
    start speed to rest."""

    sigma: int
    pieces: list
    length: float = 0.0
    starts: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.starts = [p.s0 for p in self.pieces]
        self.length = self.pieces[-1].s0 + self.pieces[-1].length

    def at(self, s: float):
        i = max(bisect.bisect_right(self.starts, s) - 1, 0)
        piece = self.pieces[i]
        return piece.at(min(s - piece.s0, piece.length))

    @property
    def start_heading(self) -> float:
        return self.pieces[0].phi0 + (math.pi if self.sigma < 0 else 0.0)

    @property
    def end_heading(self) -> float:
        p = self.pieces[-1]
        return p.phi0 + p.turn + (math.pi if self.sigma < 0 else 0.0)

    @property
    def end_point(self) -> tuple[float, float]:
        x, y, *_ = self.at(self.length)
        return x, y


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
        for x0, x1 in zip(cuts[:-1], cuts[1:]):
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


# --- the polyline --------------------------------------------------------------------------

def _rdp(points: np.ndarray, eps: float) -> np.ndarray:
    """Indices of the points Ramer-Douglas-Peucker keeps at ``eps`` (distance to segments)."""
    n = len(points)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        ab = b - a
        seg = float(ab @ ab)
        p = points[i + 1:j] - a
        if seg > 0.0:
            t = np.clip(p @ ab / seg, 0.0, 1.0)
            dist = np.hypot(*(p - np.outer(t, ab)).T)
        else:
            dist = np.hypot(*p.T)
        k = int(np.argmax(dist))
        if dist[k] > eps:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return np.flatnonzero(keep)


def _clean(points, headings) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    """Finite points with duplicates dropped (each a note); a TrajectoryError for fewer than
    two distinct points."""
    pts = np.asarray(points, dtype=float)
    if pts.size == 0:
        raise TrajectoryError("the path is empty")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise TrajectoryError(f"a path is a list of (x, y) points, got shape {pts.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        i = int(bad[0])
        raise TrajectoryError(f"point {i} of the path is not finite: ({pts[i, 0]!r}, "
                              f"{pts[i, 1]!r})")
    hd = None
    if headings is not None:
        hd = np.asarray(headings, dtype=float)
        if hd.shape != (pts.shape[0],):
            raise TrajectoryError(f"{hd.size} headings for {pts.shape[0]} points")
        if not np.all(np.isfinite(hd)):
            raise TrajectoryError(f"heading {int(np.flatnonzero(~np.isfinite(hd))[0])} of the "
                                  "path is not finite")
    notes, kept = [], [0]
    for i in range(1, len(pts)):
        gap = math.hypot(*(pts[i] - pts[kept[-1]]))
        if gap < DUPLICATE_DISTANCE:
            notes.append(f"point {i} dropped: a duplicate of point {kept[-1]} "
                         f"({gap * 1e3:.3f} mm away)")
        else:
            kept.append(i)
    if len(kept) < 2:
        dup = f" ({len(pts) - 1} duplicate{'s' if len(pts) > 2 else ''} dropped)" \
            if len(pts) > 1 else ""
        raise TrajectoryError(f"the path needs at least two distinct points, got 1{dup}")
    return pts[kept], None if hd is None else hd[kept], notes


def _directions(pts: np.ndarray, hd: np.ndarray | None, first: int) -> list[int]:
    """The direction of travel of each leg: from the given headings, else +``first`` on the
    first leg, flipped at every turn sharper than 90 degrees (a cusp)."""
    d = np.diff(pts, axis=0)
    phi = np.arctan2(d[:, 1], d[:, 0])
    if hd is not None:
        return [1 if math.cos(hd[i] - phi[i]) + math.cos(hd[i + 1] - phi[i]) >= 0.0 else -1
                for i in range(len(phi))]
    out = [first]
    for i in range(1, len(phi)):
        sharp = abs(wrap_angle(float(phi[i] - phi[i - 1]))) > MAX_BLEND_TURN
        out.append(-out[-1] if sharp else out[-1])
    return out


def _build_section(pts: np.ndarray, sigma: int, tol: float) -> _Section:
    """Straight runs and blends through ``pts`` (no turn sharper than 90 degrees inside)."""
    d = np.diff(pts, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    phi = np.arctan2(d[:, 1], d[:, 0])
    m = len(pts)
    turns = [0.0] + [wrap_angle(float(phi[k] - phi[k - 1])) for k in range(1, m - 1)] + [0.0]
    blend = [abs(t) > 1e-9 for t in turns]
    tangent = [0.0] * m
    ell = [0.0] * m
    for k in range(1, m - 1):
        if not blend[k]:
            continue
        t1, d1 = _unit_blend(abs(turns[k]))
        room = min(length[k - 1] * (0.5 if blend[k - 1] else 1.0),
                   length[k] * (0.5 if blend[k + 1] else 1.0))
        scale = min(tol / d1 if d1 > 0.0 else math.inf, room / t1)
        ell[k], tangent[k] = scale, scale * t1
    pieces, s = [], 0.0
    for k in range(m - 1):
        ux, uy = math.cos(phi[k]), math.sin(phi[k])
        x0, y0 = pts[k, 0] + tangent[k] * ux, pts[k, 1] + tangent[k] * uy
        run = float(length[k]) - tangent[k] - tangent[k + 1]
        if run > 1e-12 or (k == 0 and m == 2):
            pieces.append(_Piece(s, max(run, 0.0), float(x0), float(y0), float(phi[k])))
            s += max(run, 0.0)
        if k + 1 < m - 1 and blend[k + 1]:
            bx = pts[k + 1, 0] - tangent[k + 1] * ux
            by = pts[k + 1, 1] - tangent[k + 1] * uy
            pieces.append(_Piece(s, ell[k + 1], float(bx), float(by), float(phi[k]),
                                 turns[k + 1]))
            s += ell[k + 1]
    return _Section(sigma, pieces)


def _sections(pts: np.ndarray, sigmas: list[int], tol: float, notes: list) -> list[_Section]:
    """Cut at stop vertices (direction changes, turns sharper than 90 degrees), simplify each
    run within ``tol`` (RDP) and build its pieces."""
    d = np.diff(pts, axis=0)
    phi = np.arctan2(d[:, 1], d[:, 0])
    cuts = [0]
    for k in range(1, len(pts) - 1):
        if sigmas[k] != sigmas[k - 1] or abs(wrap_angle(float(phi[k] - phi[k - 1]))) > MAX_BLEND_TURN:
            cuts.append(k)
    cuts.append(len(pts) - 1)
    out, dropped = [], 0
    for a, b in zip(cuts[:-1], cuts[1:]):
        run = pts[a:b + 1]
        keep = _rdp(run, tol)
        dropped += len(run) - len(keep)
        run = run[keep]
        # Simplifying may leave a turn sharper than 90 degrees: a stop there too.
        dd = np.diff(run, axis=0)
        ph = np.arctan2(dd[:, 1], dd[:, 0])
        inner = [0] + [k for k in range(1, len(run) - 1)
                       if abs(wrap_angle(float(ph[k] - ph[k - 1]))) > MAX_BLEND_TURN] \
            + [len(run) - 1]
        for i, j in zip(inner[:-1], inner[1:]):
            out.append(_build_section(run[i:j + 1], sigmas[a], tol))
    if dropped:
        notes.append(f"{dropped} point{'s' if dropped > 1 else ''} within {tol:.3g} m of a "
                     "straight run dropped")
    return out


# --- the result ----------------------------------------------------------------------------

class TimedTrajectory:
    """An untimed path, time-parameterised (build it with :func:`time_parameterise`).

    ``sample(t)`` gives the reference robot at absolute time ``t``: at rest on the first pose
    before ``start``, on the last after ``end``. ``t`` holds the times (after ``start``) at
    which the profile changes phase, so a publisher can put poses there. ``notes`` says what
    was dropped or lowered; ``directions`` the directions of travel it uses, ``cusps`` how
    often it reverses.
    """

    def __init__(self, sections: list[_Section], plan: list, *, start: float, name: str,
                 notes: list[str], first_pose: Pose, last_pose: Pose) -> None:
        self.name = name
        self.sections = sections
        self.phases = plan
        self._starts = [p.t0 for p in plan]
        self._start = float(start)
        self.duration = plan[-1].t0 + plan[-1].duration if plan else 0.0
        if not self.duration > 0.0:
            raise TrajectoryError("the path asks for no motion")
        self.notes = list(notes)
        self.first_pose = first_pose
        self.last_pose = last_pose
        moving = [s.sigma for s in sections]
        self.direction = moving[0] if moving else 1
        self.directions = frozenset(moving)
        self.cusps = sum(1 for a, b in zip(moving[:-1], moving[1:]) if a != b)
        self.origin = first_pose
        knots = []
        for p in plan:
            if not knots or p.t0 - knots[-1] > 2e-3:
                knots.append(p.t0)
        self.t = np.array(knots + [self.duration])
        self.kinks = self.t     # the acceleration jumps there: publishers sample around them

    @property
    def start(self) -> float:
        return self._start

    @property
    def end(self) -> float:
        return self._start + self.duration

    def shift(self, start: float) -> None:
        """Start at ``start`` instead (absolute time): the same motion, later or earlier."""
        if not math.isfinite(start):
            raise ConfigError(f"start must be finite, got {start!r}")
        self._start = float(start)

    @property
    def length(self) -> float:
        """Metres driven (both directions)."""
        return float(sum(s.length for s in self.sections))

    def sample(self, t: float) -> RefSample:
        if not math.isfinite(t):
            raise TrajectoryError(f"time must be finite, got {t!r}")
        tau = t - self._start
        if tau <= 0.0:
            p = self.first_pose
            return RefSample(t, p.x, p.y, p.theta, 0.0, 0.0, 0.0, 0.0)
        if tau >= self.duration:
            p = self.last_pose
            return RefSample(t, p.x, p.y, p.theta, 0.0, 0.0, 0.0, 0.0)
        i = max(bisect.bisect_right(self._starts, tau) - 1, 0)
        ph = self.phases[i]
        h = min(tau - ph.t0, ph.duration)
        if isinstance(ph, _Turn):
            w = ph.w_a + ph.acc * h
            return RefSample(t, ph.x, ph.y, wrap_angle(ph.psi_a + ph.w_a * h + 0.5 * ph.acc * h * h),
                             0.0, w, 0.0, ph.acc)
        sec = self.sections[ph.section]
        u = max(ph.u_a + ph.acc * h, 0.0)
        s = min(ph.s_a + ph.u_a * h + 0.5 * ph.acc * h * h, sec.length)
        x, y, phi, kappa, dkappa = sec.at(s)
        heading = phi + (math.pi if sec.sigma < 0 else 0.0)
        return RefSample(t, x, y, wrap_angle(heading), sec.sigma * u, kappa * u,
                         sec.sigma * ph.acc, dkappa * u * u + kappa * ph.acc)


def time_parameterise(points, limits: Limits | None = None, *, headings=None,
                      corner_tolerance: float = TIMEPARAM_PARAMETERS["corner_tolerance"].default,
                      start_heading: float | None = None, v0: float = 0.0,
                      final_heading: float | None = None, start: float = 0.0,
                      name: str = "path") -> TimedTrajectory:
    """Time-parameterise the polyline ``points`` (``(n, 2)``) within ``limits``.

    ``headings`` (one per point) mark reverse legs (a heading against the leg's direction);
    without them the robot starts forward and reverses at every cusp. ``start_heading`` and
    ``v0`` are the robot's heading and signed speed at the first point (``None``: on the
    path's tangent, ``v0 >= 0`` along it); ``final_heading`` makes the robot turn in place to
    it at the end. ``start`` is the absolute time the trajectory starts. A
    :class:`TrajectoryError` for a path that cannot be one (see the module docstring).
    """
    limits = Limits() if limits is None else limits
    tol = coerce("corner_tolerance", TIMEPARAM_PARAMETERS["corner_tolerance"], corner_tolerance)
    for label, value in (("v0", v0), ("start", start)):
        if not math.isfinite(value):
            raise ConfigError(f"{label} must be finite, got {value!r}")
    for label, value in (("start_heading", start_heading), ("final_heading", final_heading)):
        if value is not None and not math.isfinite(value):
            raise ConfigError(f"{label} must be finite, got {value!r}")
    if start_heading is None and v0 < 0.0:
        raise ConfigError("a negative v0 needs the robot's start_heading")
    pts, hd, notes = _clean(points, headings)
    sigmas = _directions(pts, hd, 1)
    plan: list = []
    sections: list[_Section] = []
    t = 0.0

    def add_turn(x, y, psi_from, psi_to):
        nonlocal t
        psi = psi_from
        for dur, w_a, acc in _turn_phases(wrap_angle(psi_to - psi_from), limits):
            plan.append(_Turn(t, dur, x, y, psi, w_a, acc))
            psi += w_a * dur + 0.5 * acc * dur * dur
            t += dur

    def add_section(sec, u_start):
        nonlocal t
        sections.append(sec)
        for s_a, s_b, u_a, u_b in _speed_phases(sec, limits, u_start, notes):
            dur = 2.0 * (s_b - s_a) / (u_a + u_b) if u_a + u_b > 0.0 else 0.0
            if dur <= 0.0:
                continue
            plan.append(_Move(t, dur, len(sections) - 1, s_a, u_a, (u_b - u_a) / dur))
            t += dur

    speed = abs(v0) if abs(v0) > REST_SPEED else 0.0
    simplified: list[str] = []
    plan_sections = _sections(pts, sigmas, 0.5 * tol, simplified)
    path_heading = plan_sections[0].start_heading
    heading0 = path_heading if start_heading is None else float(start_heading)
    first_pose = Pose(float(pts[0, 0]), float(pts[0, 1]), wrap_angle(heading0))
    turn_from = heading0          # the heading the robot turns from before the path (at rest)
    u_first = 0.0
    if speed > 0.0:
        way = 1 if v0 > 0.0 else -1
        travel = heading0 + (0.0 if way > 0 else math.pi)
        leg0 = plan_sections[0].pieces[0].phi0
        if way == plan_sections[0].sigma and abs(wrap_angle(travel - leg0)) <= ALIGN_TOLERANCE:
            u_first, turn_from = speed, None   # joins at once (the heading closed by control)
        else:                                   # brake straight to rest, join from there
            stop = speed * speed / (2.0 * limits.decel)
            ex = pts[0, 0] + stop * math.cos(travel)
            ey = pts[0, 1] + stop * math.sin(travel)
            brake = _Section(way, [_Piece(0.0, stop, float(pts[0, 0]), float(pts[0, 1]),
                                          travel)])
            add_section(brake, min(speed, limits.v_max))
            notes.append(f"moving at {v0:+.3f} m/s away from the path: brakes to rest over "
                         f"{stop:.3f} m first")
            rest = pts[1:] if math.hypot(pts[1, 0] - ex, pts[1, 1] - ey) >= DUPLICATE_DISTANCE \
                else pts[2:]
            if len(rest) == 0:
                raise TrajectoryError("the path ends where braking stops the robot")
            if hd is not None:
                hd = np.concatenate(([hd[0]], hd[len(pts) - len(rest):]))
            pts = np.vstack(([ex, ey], rest))
            simplified = []
            plan_sections = _sections(pts, _directions(pts, hd, 1), 0.5 * tol, simplified)
            turn_from = brake.end_heading
    notes += simplified
    if turn_from is not None:
        add_turn(float(pts[0, 0]), float(pts[0, 1]), turn_from, plan_sections[0].start_heading)
    for k, sec in enumerate(plan_sections):
        if k > 0:
            x, y = sections[-1].end_point
            add_turn(x, y, sections[-1].end_heading, sec.start_heading)
        add_section(sec, min(u_first, limits.v_max) if k == 0 else 0.0)
        if k == 0 and u_first > limits.v_max:
            notes.append(f"start speed {u_first:.3f} m/s above v_max {limits.v_max} m/s: "
                         "lowered to it")
    x, y = sections[-1].end_point
    end_heading = sections[-1].end_heading
    if final_heading is not None:
        add_turn(x, y, end_heading, float(final_heading))
        end_heading = float(final_heading)
    last_pose = Pose(float(pts[-1, 0]), float(pts[-1, 1]), wrap_angle(end_heading))
    if plan and isinstance(plan[0], _Move):     # joined at speed: the path's own heading
        first_pose = Pose(first_pose.x, first_pose.y, wrap_angle(sections[0].start_heading))
    return TimedTrajectory(sections, plan, start=start, name=name, notes=notes,
                           first_pose=first_pose, last_pose=last_pose)


# --- untimed CSV files ---------------------------------------------------------------------

def read_path_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray | None] | None:
    """``(points, headings or None)`` of an untimed CSV path, or ``None`` when the file is
    timed (``t,x,y`` rows, the core's waypoints).

    Untimed: rows of two numbers (``x,y``), or a header naming the columns ``x`` and ``y``
    (and ``theta`` or ``yaw``), without a ``t``/``time`` column. A :class:`TrajectoryError`
    names the file and line of a bad row.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"cannot read trajectory file {path}: {err}") from err
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), start=1)
            if row and "".join(row).strip() and not row[0].lstrip().startswith("#")]
    if not rows:
        return None
    first = [c.strip().lower() for c in rows[0][1]]
    columns = None
    try:
        [float(c) for c in first]
    except ValueError:
        columns = first
        rows = rows[1:]
    if columns is None:
        if len(rows[0][1]) != 2:
            return None
        ix, iy, ih = 0, 1, None
    else:
        if "t" in columns or "time" in columns or "x" not in columns or "y" not in columns:
            return None
        ix, iy = columns.index("x"), columns.index("y")
        ih = next((columns.index(n) for n in ("theta", "yaw") if n in columns), None)
    need = max(i for i in (ix, iy, ih) if i is not None) + 1
    pts, heads = [], []
    for lineno, row in rows:
        if len(row) < need:
            raise TrajectoryError(f"{path}:{lineno}: need {need} columns, got {row!r}")
        try:
            values = [float(row[i]) for i in (ix, iy)] + ([float(row[ih])] if ih is not None
                                                          else [])
        except ValueError:
            raise TrajectoryError(f"{path}:{lineno}: not a number in {row!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryError(f"{path}:{lineno}: non-finite value in {row!r}")
        pts.append(values[:2])
        heads.append(values[2] if ih is not None else 0.0)
    if not pts:
        raise TrajectoryError(f"{path}: no points")
    return np.array(pts), (np.array(heads) if ih is not None else None)


def load_path(path: str | Path, limits: Limits | None = None, *, start: float = 0.0,
              corner_tolerance: float = TIMEPARAM_PARAMETERS["corner_tolerance"].default
              ) -> TimedTrajectory:
    """An untimed CSV path (:func:`read_path_csv`), time-parameterised; a
    :class:`TrajectoryError` for a timed file or one that makes no path."""
    read = read_path_csv(path)
    if read is None:
        raise TrajectoryError(f"{path}: not an untimed path (rows of x,y, or a header with x "
                              "and y and no t)")
    pts, heads = read
    try:
        return time_parameterise(pts, limits, headings=heads, corner_tolerance=corner_tolerance,
                                 start=start, name=f"path:{Path(path).name}")
    except TrajectoryError as err:
        raise TrajectoryError(f"{path}: {err}") from None


__all__ = ["ALIGN_TOLERANCE", "DUPLICATE_DISTANCE", "Limits", "TIMEPARAM_PARAMETERS",
           "TimedTrajectory", "load_path", "read_path_csv", "time_parameterise"]
