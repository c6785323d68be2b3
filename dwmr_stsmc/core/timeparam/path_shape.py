"""The shape of an untimed path: the polyline cleaned, simplified and cut into sections of
straight runs and corner blends.

What a path looks like in the plane, whatever the speed along it: the blend's curvature and
its integral (:func:`_bump`, :func:`_blend_offset`), a piece (:class:`_Piece`, a straight run
or a blend) and a section (:class:`_Section`, the pieces the robot drives in one direction),
and the polyline's cleaning, directions, simplification and cutting (:func:`_sections`).
:mod:`dwmr_stsmc.core.timeparam.speed_profile` times a section and :mod:`dwmr_stsmc.core.timeparam`
puts the sections together. Pure: the standard library and numpy.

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
heading is the tangent's (plus pi in reverse). A coordinate beyond :data:`MAX_COORDINATE` is
a :class:`TrajectoryError` too.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from dwmr_stsmc.core.errors import TrajectoryError
from dwmr_stsmc.core.geometry import wrap_angle

DUPLICATE_DISTANCE = 1e-3    # m: a point this close to the previous kept one is dropped
# m: a float resolves 0.12 um this far from the origin, about a thousandth of the smallest
# corner tolerance, and the squares and sums of the geometry stay far from overflowing.
MAX_COORDINATE = 1e9
BLEND_RAMP = 0.25            # fraction of a blend over which its curvature ramps up (and down)
MAX_BLEND_TURN = 0.5 * math.pi   # a turn sharper than this is a stop (a cusp or a pivot)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(12)
_GL = tuple(zip(((_GL_X + 1.0) * 0.5).tolist(), (_GL_W * 0.5).tolist(), strict=True))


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
    far = np.flatnonzero(np.any(np.abs(pts) > MAX_COORDINATE, axis=1))
    if far.size:
        i = int(far[0])
        raise TrajectoryError(f"point {i} of the path is more than {MAX_COORDINATE:g} m from "
                              f"the origin in x or y: ({float(pts[i, 0])!r}, "
                              f"{float(pts[i, 1])!r})")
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
        if (sigmas[k] != sigmas[k - 1]
                or abs(wrap_angle(float(phi[k] - phi[k - 1]))) > MAX_BLEND_TURN):
            cuts.append(k)
    cuts.append(len(pts) - 1)
    out, dropped = [], 0
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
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
        for i, j in zip(inner[:-1], inner[1:], strict=True):
            out.append(_build_section(run[i:j + 1], sigmas[a], tol))
    if dropped:
        notes.append(f"{dropped} point{'s' if dropped > 1 else ''} within {tol:.3g} m of a "
                     "straight run dropped")
    return out
