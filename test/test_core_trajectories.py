"""Reference trajectories (8): exact velocities, consistent derivatives, ramp-in, CSV input."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.errors import TrajectoryError
from dwmr_stsmc.core.geometry import wrap_angle
from dwmr_stsmc.core.trajectories import load_waypoints, make_trajectory

SHAPES = ["C1", "C2", "backward_circle", "figure8", "line"]


@pytest.mark.parametrize("name,v,w", [("C1", 0.5, math.pi / 10), ("C2", 1.0, math.pi / 5)],
                         ids=["C1", "C2"])
def test_paper_circles_have_the_papers_velocities(name, v, w):
    traj = make_trajectory(name, ramp_in=False)
    for t in (0.0, 3.3, 17.0, 59.9):
        s = traj.sample(t)
        assert (s.v, s.w, s.dv, s.dw) == pytest.approx((v, w, 0.0, 0.0), abs=1e-12)
        # On the circle of radius v / w centred at (0, v / w).
        assert math.hypot(s.x, s.y - v / w) == pytest.approx(v / w, abs=1e-12)


@pytest.mark.parametrize("name", SHAPES)
@pytest.mark.parametrize("ramp", [False, True], ids=["no-ramp", "ramp"])
def test_velocities_are_derivatives_of_the_pose(name, ramp):
    traj = make_trajectory(name, ramp_in=ramp)
    h = 1e-5
    for t in np.linspace(0.3, 25.0, 17):
        a, b = traj.sample(t - h), traj.sample(t + h)
        s = traj.sample(t)
        heading = s.theta if s.v >= 0 else s.theta + math.pi
        speed = (math.cos(heading) * (b.x - a.x) + math.sin(heading) * (b.y - a.y)) / (2 * h)
        assert speed == pytest.approx(abs(s.v), abs=1e-6), f"{name} v at t={t}"
        assert wrap_angle(b.theta - a.theta) / (2 * h) == pytest.approx(s.w, abs=1e-6), f"{name} w"
        assert (b.v - a.v) / (2 * h) == pytest.approx(s.dv, abs=1e-4), f"{name} dv at t={t}"
        assert (b.w - a.w) / (2 * h) == pytest.approx(s.dw, abs=1e-4), f"{name} dw at t={t}"


@pytest.mark.parametrize("name", SHAPES)
def test_ramp_in_starts_at_rest_within_the_acceleration_limit(name):
    traj = make_trajectory(name, ramp_in=True, accel_limit=0.5)
    first = traj.sample(0.0)
    assert (first.v, first.w) == (0.0, 0.0)
    dv = [abs(traj.sample(t).dv) for t in np.linspace(0.0, 10.0, 400)]
    assert max(dv) <= 0.5 + 1e-9


def test_backward_circle_moves_backwards():
    traj = make_trajectory("backward_circle")
    assert traj.direction == -1
    s = traj.sample(20.0)
    assert s.v < 0.0


def test_trajectory_ends_at_rest_after_its_duration():
    traj = make_trajectory("C1", duration=10.0)
    end = traj.sample(12.0)
    assert (end.v, end.w) == (0.0, 0.0)
    assert (end.x, end.y) == pytest.approx((traj.sample(10.0).x, traj.sample(10.0).y))


def test_csv_waypoints_follow_the_file(tmp_path):
    path = tmp_path / "square.csv"
    times = np.arange(0.0, 20.01, 0.5)
    rows = ["t,x,y"] + [f"{t},{0.25 * t},{0.0}" for t in times]
    path.write_text("\n".join(rows))
    traj = load_waypoints(path)
    s = traj.sample(7.25)
    assert (s.x, s.y, s.theta, s.v, s.w) == pytest.approx((7.25 * 0.25, 0.0, 0.0, 0.25, 0.0),
                                                          abs=1e-9)
    assert traj.duration == pytest.approx(20.0)


@pytest.mark.parametrize("content,match", [
    ("t,x,y\n0,0,0\n1,abc,0\n", ":3: not a number"),
    ("0,0,0\n1,1\n", ":2: need t,x,y"),
    ("0,0,0\n0,1,0\n", ":2: time 0.0 does not increase"),
    ("0,0,0\n1,nan,0\n", ":2: non-finite"),
    ("0,0,0\n", "at least two"),
    ("", "at least two")],
    ids=["not-a-number", "short-row", "time-not-increasing", "nan", "one-row", "empty"])
def test_bad_csv_rows_are_named(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(TrajectoryError, match=match):
        load_waypoints(path)


def test_missing_csv_is_a_clear_error(tmp_path):
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_waypoints(tmp_path / "nope.csv")


def test_unknown_shape_lists_the_known_ones():
    with pytest.raises(TrajectoryError, match="known: C1, C2"):
        make_trajectory("spiral")
