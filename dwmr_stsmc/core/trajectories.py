"""Time-parameterised reference trajectories ``xi_r(t)``, ``eta_r(t)`` of (8).

Every analytic shape is a planar curve ``p(tau)`` (with derivatives up to the third)
driven by a time warp ``tau(t)``. Without ramp-in ``tau = t - start``. With ramp-in the
phase rate rises from 0 to 1 along a half cosine, so the reference starts at rest and its
acceleration stays below ``accel_limit`` (a choice of this package: the paper's robot
starts on the trajectory, Definition 1, but a robot at rest cannot jump to ``v_r``).
Pose, ``v_r``, ``w_r`` and their derivatives follow exactly from the chain rule.

:meth:`Trajectory.sample_array` samples many times at once with numpy, bit for bit what
:meth:`Trajectory.sample` gives (the batch closed loop needs 4,000 samples per run): the
analytic curves are written once for numbers and arrays, and the three operations whose
numpy versions differ from ``math`` in the last bit on this machine (``math.hypot``,
``math.atan2``, ``x ** n``) are applied element by element with the ``math`` ones.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dwmr_stsmc.core.errors import TrajectoryError
from dwmr_stsmc.core.geometry import Pose, RefSample, apply_math, wrap_angle, wrap_angles  # noqa: F401

# A curve: tau -> (p, p', p'', p''') with each a pair (x, y).
Curve = Callable[[float], tuple[tuple[float, float], ...]]


@dataclass(frozen=True)
class TimeWarp:
    """Phase ``tau(t)`` with optional half-cosine ramp of length ``ramp`` seconds."""

    start: float = 0.0
    ramp: float = 0.0

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return ``(tau, tau', tau'')`` at time ``t``."""
        s = t - self.start
        r = self.ramp
        if s < 0.0 or (s == 0.0 and r > 0.0):
            return 0.0, 0.0, 0.0
        if r <= 0.0 or s >= r:
            return s - 0.5 * r, 1.0, 0.0
        k = math.pi / r
        return (0.5 * s - math.sin(k * s) / (2.0 * k),
                0.5 * (1.0 - math.cos(k * s)),
                0.5 * k * math.sin(k * s))

    def arrays(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`__call__` over an array of times, the same operations branch by branch."""
        s = t - self.start
        r = self.ramp
        rest = (s < 0.0) | ((s == 0.0) & (r > 0.0))
        cruise = ~rest if r <= 0.0 else (s >= r) & ~rest
        tau = np.where(cruise, s - 0.5 * r, 0.0)
        d1 = np.where(cruise, 1.0, 0.0)
        d2 = np.zeros_like(s)
        if r > 0.0:
            ramp = ~(rest | cruise)
            k = math.pi / r
            sin_ks = np.sin(k * s)
            tau = np.where(ramp, 0.5 * s - sin_ks / (2.0 * k), tau)
            d1 = np.where(ramp, 0.5 * (1.0 - np.cos(k * s)), d1)
            d2 = np.where(ramp, 0.5 * k * sin_ks, d2)
        return tau, d1, d2


class Trajectory:
    """A reference trajectory: ``sample(t)`` gives a :class:`RefSample` at any time.

    ``duration`` is the time after ``start`` at which the trajectory ends
    (``math.inf`` for periodic shapes); past the end the reference rests at its last pose.
    ``direction`` is +1 for forward motion, -1 for backward (Theorem 2's sign of ``v_r``).
    """

    def __init__(self, name: str, curve: Curve, *, start: float = 0.0, ramp: float = 0.0,
                 duration: float = math.inf, direction: int = 1,
                 x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0) -> None:
        if direction not in (1, -1):
            raise TrajectoryError(f"direction must be +1 or -1, got {direction!r}")
        if not (duration > 0.0):
            raise TrajectoryError(f"duration must be positive, got {duration!r}")
        for label, value in (("start", start), ("ramp", ramp), ("x0", x0), ("y0", y0),
                             ("theta0", theta0)):
            if not math.isfinite(value):
                raise TrajectoryError(f"{label} must be finite, got {value!r}")
        if ramp < 0.0:
            raise TrajectoryError(f"ramp must be >= 0, got {ramp!r}")
        self.name = name
        self.curve = curve
        self.warp = TimeWarp(start, ramp)
        self.duration = duration
        self.direction = direction
        self.origin = Pose(x0, y0, theta0)

    @property
    def start(self) -> float:
        return self.warp.start

    @property
    def end(self) -> float:
        """Absolute time at which the trajectory ends (``inf`` if it does not)."""
        return self.warp.start + self.duration

    def sample(self, t: float) -> RefSample:
        """Posture, ``v_r``, ``w_r``, ``dv_r``, ``dw_r`` of the reference robot at ``t``."""
        if not math.isfinite(t):
            raise TrajectoryError(f"time must be finite, got {t!r}")
        moving = t < self.end
        tau, d1, d2 = self.warp(min(t, self.end))
        if not moving:
            d1 = d2 = 0.0
        (px, py), (x1, y1), (x2, y2), (x3, y3) = self.curve(tau)
        speed = math.hypot(x1, y1)
        cross = x1 * y2 - y1 * x2
        dot12 = x1 * x2 + y1 * y2
        kappa = cross / speed ** 3
        dkappa = (x1 * y3 - y1 * x3) / speed ** 3 - 3.0 * cross * dot12 / speed ** 5
        # Heading of the tangent, flipped for backward motion; w = dphi/dt either way.
        phi = math.atan2(y1, x1) + (math.pi if self.direction < 0 else 0.0)
        v = speed * d1
        dv = dot12 / speed * d1 * d1 + speed * d2
        w = kappa * v
        dw = dkappa * d1 * v + kappa * dv
        c, s = math.cos(self.origin.theta), math.sin(self.origin.theta)
        return RefSample(t, self.origin.x + c * px - s * py, self.origin.y + s * px + c * py,
                         wrap_angle(phi + self.origin.theta),
                         self.direction * v, w, self.direction * dv, dw)

    def sample_array(self, times) -> np.ndarray:
        """:meth:`sample` at each time as an ``(n, 8)`` array (columns of :class:`RefSample`),
        vectorised and bit for bit equal to :meth:`sample` (tested); a curve that is not an
        :class:`AnalyticCurve` is sampled one time at a time (:func:`sample_many`)."""
        t = np.asarray(times, dtype=float).ravel()
        if not np.all(np.isfinite(t)):
            raise TrajectoryError("times must be finite")
        if not isinstance(self.curve, AnalyticCurve):
            return sample_many(self, t)
        moving = t < self.end
        tau, d1, d2 = self.warp.arrays(np.minimum(t, self.end))
        d1 = np.where(moving, d1, 0.0)
        d2 = np.where(moving, d2, 0.0)
        # A line's derivatives are numbers; every term becomes an array of len(t).
        (px, py), (x1, y1), (x2, y2), (x3, y3) = (
            np.broadcast_arrays(x, y, t)[:2] for x, y in self.curve(tau, np))
        speed = apply_math(math.hypot, x1, y1)
        cross = x1 * y2 - y1 * x2
        dot12 = x1 * x2 + y1 * y2
        speed3 = apply_math(pow, speed, 3)
        kappa = cross / speed3
        dkappa = (x1 * y3 - y1 * x3) / speed3 - 3.0 * cross * dot12 / apply_math(pow, speed, 5)
        phi = apply_math(math.atan2, y1, x1) + (math.pi if self.direction < 0 else 0.0)
        v = speed * d1
        dv = dot12 / speed * d1 * d1 + speed * d2
        w = kappa * v
        dw = dkappa * d1 * v + kappa * dv
        c, s = math.cos(self.origin.theta), math.sin(self.origin.theta)
        return np.stack((t, self.origin.x + c * px - s * py, self.origin.y + s * px + c * py,
                         wrap_angles(phi + self.origin.theta),
                         self.direction * v, w, self.direction * dv, dw), axis=1)


class AnalyticCurve:
    """A curve ``p(tau)`` written once for numbers and numpy arrays: ``curve(tau, lib)``
    returns ``(p, p', p'', p''')``, each a pair ``(x, y)``, with ``lib.sin``, ``lib.cos`` of
    ``math`` (the default) or ``numpy``: the same operations in the same order either way.
    """


@dataclass(frozen=True)
class Circle(AnalyticCurve):
    """Circle through the origin, tangent to +x, travelled at ``v`` with turn rate ``w``."""

    v: float
    w: float

    def __call__(self, tau, lib=math):
        v, w = self.v, self.w
        radius = v / w
        a = w * tau
        s, c = lib.sin(a), lib.cos(a)
        return ((radius * s, radius * (1.0 - c)), (v * c, v * s),
                (-v * w * s, v * w * c), (-v * w * w * c, -v * w * w * s))


@dataclass(frozen=True)
class Line(AnalyticCurve):
    """Straight line along +x at speed ``v``."""

    v: float

    def __call__(self, tau, lib=math):
        v = self.v
        return (v * tau, 0.0), (v, 0.0), (0.0, 0.0), (0.0, 0.0)


@dataclass(frozen=True)
class FigureEight(AnalyticCurve):
    """Lissajous figure-eight ``x = A sin(W tau)``, ``y = (A/2) sin(2 W tau)``,
    ``W = 2 pi / period``."""

    size: float
    period: float

    def __call__(self, tau, lib=math):
        amp, om = self.size, 2.0 * math.pi / self.period
        a = om * tau
        s1, c1, s2, c2 = lib.sin(a), lib.cos(a), lib.sin(2 * a), lib.cos(2 * a)
        h = 0.5 * amp
        return ((amp * s1, h * s2), (amp * om * c1, h * 2 * om * c2),
                (-amp * om ** 2 * s1, -h * 4 * om ** 2 * s2),
                (-amp * om ** 3 * c1, -h * 8 * om ** 3 * c2))



def _ramp_time(peak_speed: float, accel_limit: float) -> float:
    """Half-cosine ramp length whose peak acceleration ``v pi / (2 T)`` is the limit."""
    if accel_limit is None or accel_limit <= 0.0:
        return 0.0
    return math.pi * abs(peak_speed) / (2.0 * accel_limit)


class Waypoints:
    """Timed waypoints ``t, x, y`` from a CSV file, interpolated by cubic Hermite pieces.

    Tangents come from finite differences (the slope of the neighbouring chords), so
    pose and velocity are continuous; ``v_r`` and ``w_r`` follow from the interpolant.
    Times in the file are relative to ``start``. Unlike the analytic shapes the
    velocities are as exact as the waypoints are dense.
    """

    def __init__(self, times: np.ndarray, xy: np.ndarray, *, start: float = 0.0,
                 name: str = "csv", direction: int = 1) -> None:
        self.name = name
        self.t = times
        self.xy = xy
        self._start = start
        self.direction = direction
        self.duration = float(times[-1])
        self.origin = Pose(float(xy[0, 0]), float(xy[0, 1]), 0.0)
        self.m = np.gradient(xy, times, axis=0, edge_order=1)

    @property
    def start(self) -> float:
        return self._start

    @property
    def end(self) -> float:
        return self._start + self.duration

    def sample(self, t: float) -> RefSample:
        if not math.isfinite(t):
            raise TrajectoryError(f"time must be finite, got {t!r}")
        s = min(max(t - self._start, 0.0), self.duration)
        i = int(np.clip(np.searchsorted(self.t, s, side="right") - 1, 0, len(self.t) - 2))
        h = self.t[i + 1] - self.t[i]
        u = (s - self.t[i]) / h
        p0, p1, m0, m1 = self.xy[i], self.xy[i + 1], self.m[i] * h, self.m[i + 1] * h
        # Cubic Hermite basis and its first three derivatives in u.
        b = np.array([2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u,
                      -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2])
        b1 = np.array([6 * u ** 2 - 6 * u, 3 * u ** 2 - 4 * u + 1, -6 * u ** 2 + 6 * u,
                       3 * u ** 2 - 2 * u]) / h
        b2 = np.array([12 * u - 6, 6 * u - 4, -12 * u + 6, 6 * u - 2]) / h ** 2
        b3 = np.array([12.0, 6.0, -12.0, 6.0]) / h ** 3
        pts = np.array([p0, m0, p1, m1])
        p, d1, d2, d3 = (basis @ pts for basis in (b, b1, b2, b3))
        speed = math.hypot(*d1)
        moving = 0.0 < t - self._start < self.duration and speed > 1e-9
        if speed < 1e-9:  # at rest: keep the direction of the segment
            d1 = p1 - p0
            speed = max(math.hypot(*d1), 1e-12)
        cross = d1[0] * d2[1] - d1[1] * d2[0]
        dot12 = float(d1 @ d2)
        kappa = cross / speed ** 3
        dkappa = (d1[0] * d3[1] - d1[1] * d3[0]) / speed ** 3 - 3 * cross * dot12 / speed ** 5
        phi = math.atan2(d1[1], d1[0]) + (math.pi if self.direction < 0 else 0.0)
        v = speed if moving else 0.0
        dv = dot12 / speed if moving else 0.0
        w = kappa * v
        dw = dkappa * v * v + kappa * dv
        return RefSample(t, float(p[0]), float(p[1]), wrap_angle(phi),
                         self.direction * v, w, self.direction * dv, dw)



def sample_many(trajectory, times) -> np.ndarray:
    """``trajectory.sample`` at each time as an ``(n, 8)`` array, columns of :class:`RefSample`.

    Built with ``np.fromiter`` over the flattened samples, without ``np.array``'s per-row
    tuple handling (a third faster over the 240,000 samples of an hour at 15 ms).
    """
    times = np.asarray(times, dtype=float)
    flat = itertools.chain.from_iterable(map(trajectory.sample, times.ravel().tolist()))
    return np.fromiter(flat, dtype=float, count=8 * times.size).reshape(-1, 8)


def load_waypoints(path: str | Path, *, start: float = 0.0, direction: int = 1) -> Waypoints:
    """Read a CSV of ``t,x,y`` rows (a header line is allowed) into :class:`Waypoints`.

    Raises :class:`TrajectoryError` naming the file and line of the first bad row.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"cannot read trajectory file {path}: {err}") from err
    rows = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        try:
            values = [float(cell) for cell in row[:3]]
        except ValueError:
            if not rows and lineno == 1:
                continue  # header
            raise TrajectoryError(f"{path}:{lineno}: not a number in {row!r}") from None
        if len(values) < 3:
            raise TrajectoryError(f"{path}:{lineno}: need t,x,y, got {row!r}")
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryError(f"{path}:{lineno}: non-finite value in {row!r}")
        if rows and values[0] <= rows[-1][0]:
            raise TrajectoryError(f"{path}:{lineno}: time {values[0]} does not increase")
        rows.append(values)
    if len(rows) < 2:
        raise TrajectoryError(f"{path}: need at least two waypoints, found {len(rows)}")
    data = np.array(rows)
    times = data[:, 0] - data[0, 0]
    return Waypoints(times, data[:, 1:3], start=start, name=f"csv:{path.name}",
                     direction=direction)


# Shapes by name. C1 and C2 are the paper's (Section 4.1).
SHAPES = ("C1", "C2", "circle", "backward_circle", "figure8", "line", "csv")

DEFAULT_ACCEL_LIMIT = 0.5  # m/s^2; well inside what the Powerbot's 2 x 20.45 N m allow.


def make_trajectory(name: str, *, v: float | None = None, w: float | None = None,
                    start: float = 0.0, ramp_in: bool = True,
                    accel_limit: float = DEFAULT_ACCEL_LIMIT, duration: float = math.inf,
                    size: float = 2.0, period: float = 30.0, file: str | None = None,
                    x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0):
    """Build a trajectory by name (one of :data:`SHAPES`).

    ``v``, ``w`` override the circle's speed and turn rate (C1: 0.5 m/s, pi/10 rad/s;
    C2: 1 m/s, pi/5 rad/s); ``size`` and ``period`` shape the figure-eight; ``file`` is the
    CSV for ``csv``: timed ``t,x,y`` waypoints, or an untimed ``x,y`` path, time-parameterised
    by :mod:`dwmr_stsmc.core.timeparam` with ``v`` as its top speed and ``accel_limit`` as its
    acceleration limit. ``ramp_in`` limits the start-up acceleration to ``accel_limit``.
    """
    key = name.strip()
    lowered = key.lower()
    if lowered in ("c1", "c2", "circle", "backward_circle"):
        dv, dw = {"c1": (0.5, math.pi / 10),
                  "c2": (1.0, math.pi / 5)}.get(lowered, (0.5, math.pi / 10))
        v = dv if v is None else v
        w = dw if w is None else w
        if not (math.isfinite(v) and math.isfinite(w)) or v <= 0.0 or w == 0.0:
            raise TrajectoryError(f"circle needs v > 0 and w != 0, got v={v!r}, w={w!r}")
        direction = -1 if lowered == "backward_circle" else 1
        ramp = _ramp_time(v, accel_limit) if ramp_in else 0.0
        return Trajectory(key, Circle(v, w), start=start, ramp=ramp, duration=duration,
                          direction=direction, x0=x0, y0=y0, theta0=theta0)
    if lowered == "line":
        v = 0.5 if v is None else v
        if not math.isfinite(v) or v == 0.0:
            raise TrajectoryError(f"line needs v != 0, got {v!r}")
        ramp = _ramp_time(v, accel_limit) if ramp_in else 0.0
        return Trajectory(key, Line(abs(v)), start=start, ramp=ramp, duration=duration,
                          direction=1 if v > 0 else -1, x0=x0, y0=y0, theta0=theta0)
    if lowered in ("figure8", "figure_eight", "eight"):
        if not (size > 0.0 and period > 0.0):
            raise TrajectoryError(f"figure8 needs size > 0 and period > 0, "
                                  f"got {size!r}, {period!r}")
        peak = math.hypot(size, size) * 2.0 * math.pi / period
        ramp = _ramp_time(peak, accel_limit) if ramp_in else 0.0
        return Trajectory("figure8", FigureEight(size, period), start=start, ramp=ramp,
                          duration=duration, x0=x0, y0=y0, theta0=theta0)
    if lowered == "csv" or lowered.endswith(".csv"):
        from dwmr_stsmc.core.timeparam import (  # (above this module)
            Limits,
            load_path,
            read_path_csv,
        )

        if read_path_csv(file or key) is not None:   # untimed x,y: time-parameterised
            limits = Limits(v_max=abs(v) if v else Limits.v_max, a_max=accel_limit)
            return load_path(file or key, limits, start=start)
        return load_waypoints(file or key, start=start)
    raise TrajectoryError(f"unknown trajectory {name!r}; known: {', '.join(SHAPES)} or a .csv file")
