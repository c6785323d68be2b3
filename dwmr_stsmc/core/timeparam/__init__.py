"""Time-parameterisation of an untimed path: points (or poses) -> a trajectory to track.

A global planner, a hand-drawn route or a CSV of waypoints gives a polyline whose times are
zero or meaningless. :func:`time_parameterise` turns it into a trajectory like the core's
others (``sample(t) -> RefSample``, ``start``, ``end``, ``duration``, ``direction``), so the
offline closed loop, the reference node and the tools take it unchanged. Pure: the standard
library and numpy.

The path's shape (cleaning, simplification, corner blends, sections) is
:mod:`dwmr_stsmc.core.timeparam.path_shape`; the speed along it and the turns in place (the limits,
phases of constant acceleration) :mod:`dwmr_stsmc.core.timeparam.speed_profile`. This module joins
them from the robot's start into a :class:`TimedTrajectory` (at most :data:`MAX_DURATION`
long) and reads untimed CSV files; the public names (:class:`Limits`,
:data:`TIMEPARAM_PARAMETERS`, :data:`DUPLICATE_DISTANCE`) are importable from here.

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
from pathlib import Path

import numpy as np

from dwmr_stsmc.core.errors import ConfigError, TrajectoryError
from dwmr_stsmc.core.geometry import Pose, RefSample, wrap_angle
from dwmr_stsmc.core.params import coerce
from dwmr_stsmc.core.timeparam.path_shape import (
    DUPLICATE_DISTANCE,
    _clean,
    _directions,
    _Piece,
    _Section,
    _sections,
)
from dwmr_stsmc.core.timeparam.speed_profile import (
    TIMEPARAM_PARAMETERS,
    Limits,
    _Move,
    _speed_phases,
    _Turn,
    _turn_phases,
)

ALIGN_TOLERANCE = 0.5        # rad: a moving robot heading this close to the path joins it
REST_SPEED = 1e-3            # m/s: below this the robot is taken to be at rest
# s: the reference is published with integer-nanosecond stamps, and below 2**23 s (97 days)
# a float of seconds is finer than a nanosecond (2**-30 s apart), so the two agree.
MAX_DURATION = float(2 ** 23)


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
        if not self.duration <= MAX_DURATION:
            raise TrajectoryError(f"the path takes {self.duration:.3g} s, more than "
                                  f"{MAX_DURATION:.0f} s (97 days)")
        self.notes = list(notes)
        self.first_pose = first_pose
        self.last_pose = last_pose
        moving = [s.sigma for s in sections]
        self.direction = moving[0] if moving else 1
        self.directions = frozenset(moving)
        self.cusps = sum(1 for a, b in zip(moving[:-1], moving[1:], strict=True) if a != b)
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
            return RefSample(t, ph.x, ph.y,
                             wrap_angle(ph.psi_a + ph.w_a * h + 0.5 * ph.acc * h * h),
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
    :class:`TrajectoryError` for a path that cannot be one (see the module docstring and
    :mod:`dwmr_stsmc.core.timeparam.path_shape`'s).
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


__all__ = ["ALIGN_TOLERANCE", "DUPLICATE_DISTANCE", "Limits", "MAX_DURATION",
           "TIMEPARAM_PARAMETERS", "TimedTrajectory", "load_path", "read_path_csv",
           "time_parameterise"]
