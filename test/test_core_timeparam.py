"""Time-parameterisation of untimed paths (core.timeparam): every limit at every sample, rest
at the end, the textbook trapezoid on a straight line, cusps, corners within tolerance,
the start from the robot's state, bad inputs, and the closed loop on such a path."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.closed_loop import run_closed_loop
from dwmr_stsmc.core.controllers import make_controller
from dwmr_stsmc.core.errors import ConfigError, TrajectoryError
from dwmr_stsmc.core.geometry import wrap_angle
from dwmr_stsmc.core.plant import PROFILES, Powerbot, PowerbotParams
from dwmr_stsmc.core.timeparam import (
    DUPLICATE_DISTANCE,
    MAX_DURATION,
    Limits,
    load_path,
    read_path_csv,
    time_parameterise,
)
from dwmr_stsmc.core.trajectories import load_waypoints, make_trajectory, sample_many
from support.paths import TEST_PATH

LIMITS = Limits(v_max=0.8, a_max=0.5, w_max=1.0, a_lat_max=0.5)
REL = 1e-9        # round-off allowed on a limit


def _samples(traj, step=0.002):
    """Samples every ``step`` s and at every phase boundary (and just either side of it)."""
    knots = np.array([p.t0 for p in traj.phases] + [traj.duration])
    times = np.unique(np.concatenate([np.arange(0.0, traj.duration, step), knots,
                                      knots[1:] - 1e-7, knots[:-1] + 1e-7]))
    times = times[(times >= 0.0) & (times <= traj.duration)]
    return times, sample_many(traj, traj.start + times)


def _check_limits(traj, lim: Limits, label: str) -> dict:
    """Assert every limit at every sample; return the largest of each, for the printout."""
    t, s = _samples(traj)
    v, w, dv, dw = s[:, 4], s[:, 5], s[:, 6], s[:, 7]
    speed = np.abs(v)
    accel = np.sign(v) * dv          # d|v|/dt where moving
    moving = speed > 1e-9
    lat = speed * np.abs(w)          # v^2 |kappa| = |v w|
    worst = {"v": speed.max(), "w": np.abs(w).max(), "a": accel[moving].max(initial=0.0),
             "decel": -accel[moving].min(initial=0.0), "a_lat": lat.max(),
             "alpha": np.abs(dw[~moving]).max(initial=0.0)}
    assert worst["v"] <= lim.v_max * (1 + REL), f"{label}: |v| {worst['v']}"
    assert worst["w"] <= lim.w_max * (1 + REL), f"{label}: |w| {worst['w']}"
    assert worst["a"] <= lim.a_max * (1 + REL), f"{label}: accel {worst['a']}"
    assert worst["decel"] <= lim.decel * (1 + REL), f"{label}: decel {worst['decel']}"
    assert worst["a_lat"] <= lim.a_lat_max * (1 + REL), f"{label}: v^2 kappa {worst['a_lat']}"
    assert worst["alpha"] <= lim.alpha_max * (1 + REL), f"{label}: dw/dt in place {worst['alpha']}"
    # The speeds between samples change no faster than the limits allow (no jump hidden
    # between two samples).
    dt = np.diff(t)
    big = dt > 1e-6
    assert np.all(np.abs(np.diff(speed))[big] <= max(lim.a_max, lim.decel) * dt[big] * (1 + 1e-6)
                  + 1e-12), f"{label}: the speed jumps"
    return worst


def _polyline_distance(points, xy):
    """Distance of each point of ``xy`` to the polyline ``points``."""
    p = np.asarray(points, dtype=float)
    best = np.full(len(xy), np.inf)
    for a, b in zip(p[:-1], p[1:], strict=True):
        ab = b - a
        t = np.clip(((xy - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(xy - a - np.outer(t, ab)).T))
    return best


# --- the straight line, by hand ------------------------------------------------------------

@pytest.mark.parametrize("length, lim, expected", [
    # trapezoid: L / v + v / (2 a) + v / (2 d): 5 / 0.8 + 0.8 / 1.0 + 0.8 / 1.0 = 7.85 s
    (5.0, Limits(v_max=0.8, a_max=0.5), 5.0 / 0.8 + 0.8 / 1.0 + 0.8 / 1.0),
    # a_max 0.5, decel 1.0: 5 / 0.8 + 0.8 / 1.0 + 0.8 / 2.0 = 7.45 s
    (5.0, Limits(v_max=0.8, a_max=0.5, decel_max=1.0), 5.0 / 0.8 + 0.8 + 0.4),
    # triangle (v_max never reached): peak sqrt(a L) = 0.5 m/s, 2 sqrt(L / a) = 2 s
    (0.5, Limits(v_max=0.8, a_max=0.5), 2.0),
], ids=["trapezoid", "trapezoid-decel", "triangle"])
def test_a_straight_line_takes_the_hand_computed_trapezoid_time(length, lim, expected):
    traj = time_parameterise([[0.0, 0.0], [length, 0.0]], lim)
    print(f"line {length} m: {traj.duration:.12f} s, by hand {expected:.12f} s")
    assert traj.duration == pytest.approx(expected, abs=1e-9)
    assert traj.sample(0.5 * traj.duration).y == 0.0
    peak = max(abs(traj.sample(t).v) for t in np.linspace(0, traj.duration, 2001))
    assert peak == pytest.approx(min(lim.v_max, math.sqrt(length * lim.a_max * lim.decel * 2
                                                          / (lim.a_max + lim.decel))), rel=1e-6)


def test_the_trapezoid_accelerates_cruises_and_brakes_at_the_limits():
    traj = time_parameterise([[0.0, 0.0], [5.0, 0.0]], LIMITS)
    s = traj.sample(1.0)            # accelerating: 0.5 m/s after 1 s, 0.25 m done
    assert (s.x, s.v, s.dv) == pytest.approx((0.25, 0.5, 0.5), abs=1e-12)
    s = traj.sample(4.0)            # cruising
    assert (s.v, s.dv) == pytest.approx((0.8, 0.0), abs=1e-12)
    s = traj.sample(traj.duration - 1.0)   # braking: 0.5 m/s 1 s before the end
    assert (s.v, s.dv) == pytest.approx((0.5, -0.5), abs=1e-9)


# --- every limit at every sample -----------------------------------------------------------

PATHS = {
    "corners-cusp": np.loadtxt(TEST_PATH, delimiter=",", comments="#", skiprows=5),
    "zigzag": [[0, 0], [1, 0.5], [2, 0], [3, 0.5], [4, 0], [5, 0.5]],
    "angled-cusp": [[0, 0], [2, 0], [1, 0.6], [0, 1.5]],
    "dense-arc": [[math.sin(a) * 1.5, 1.5 - math.cos(a) * 1.5]
                  for a in np.linspace(0, 1.5 * math.pi, 120)],
    "short-legs": [[0, 0], [0.1, 0], [0.1, 0.1], [0.2, 0.1], [0.2, 0.2]],
}
LIMIT_SETS = {
    "issue": LIMITS,
    "tight-w": Limits(v_max=1.0, a_max=0.8, decel_max=0.4, w_max=0.3, a_lat_max=2.0),
    "tight-lat": Limits(v_max=1.5, a_max=1.0, w_max=3.0, a_lat_max=0.2, alpha_max=0.5),
}


@pytest.mark.parametrize("lim_name", LIMIT_SETS)
@pytest.mark.parametrize("path_name", PATHS)
def test_every_limit_holds_at_every_sample(path_name, lim_name):
    lim = LIMIT_SETS[lim_name]
    traj = time_parameterise(PATHS[path_name], lim)
    worst = _check_limits(traj, lim, f"{path_name}/{lim_name}")
    print(f"{path_name}/{lim_name}: {traj.duration:.2f} s, " +
          ", ".join(f"{k} {v:.4g}" for k, v in worst.items()))


@pytest.mark.parametrize("path_name", PATHS)
def test_it_ends_at_rest_on_the_last_point(path_name):
    pts = np.asarray(PATHS[path_name], dtype=float)
    traj = time_parameterise(pts, LIMITS)
    end = traj.sample(traj.end)
    assert (end.v, end.w, end.dv, end.dw) == (0.0, 0.0, 0.0, 0.0)
    assert (end.x, end.y) == pytest.approx(tuple(pts[-1]), abs=1e-9)
    late = traj.sample(traj.end - 1e-3)         # braking into it, not stopping dead
    assert abs(late.v) <= LIMITS.decel * 1e-3 * (1 + 1e-6) + 1e-12
    assert traj.sample(traj.end + 5.0)[1:] == end[1:]


@pytest.mark.parametrize("path_name", PATHS)
def test_velocities_are_the_derivatives_of_the_pose(path_name):
    traj = time_parameterise(PATHS[path_name], LIMITS)
    h = 1e-6
    knots = [p.t0 for p in traj.phases]
    for t in np.linspace(1e-3, traj.duration - 1e-3, 400):
        if min(abs(t - k) for k in knots) < 10 * h:
            continue
        a, s, b = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        assert (b.x - a.x) / (2 * h) == pytest.approx(s.v * math.cos(s.theta), abs=1e-6)
        assert (b.y - a.y) / (2 * h) == pytest.approx(s.v * math.sin(s.theta), abs=1e-6)
        assert wrap_angle(b.theta - a.theta) / (2 * h) == pytest.approx(s.w, abs=1e-6)
        assert (b.v - a.v) / (2 * h) == pytest.approx(s.dv, abs=1e-5)
        assert (b.w - a.w) / (2 * h) == pytest.approx(s.dw, abs=1e-4)


@pytest.mark.parametrize("path_name", PATHS)
def test_pose_and_turn_rate_are_continuous(path_name):
    """No jump in the reference: the pose moves at most v_max dt, w changes smoothly (the
    blends ramp the curvature), at every 1 ms step."""
    traj = time_parameterise(PATHS[path_name], LIMITS)
    t = np.arange(0.0, traj.duration, 1e-3)
    s = sample_many(traj, t)
    step = np.hypot(np.diff(s[:, 1]), np.diff(s[:, 2]))
    assert step.max() <= LIMITS.v_max * 1e-3 * (1 + 1e-6)
    assert np.abs(wrap_angle_array(np.diff(s[:, 3]))).max() <= LIMITS.w_max * 1e-3 * (1 + 1e-6)
    dw = np.abs(np.diff(s[:, 5]))
    assert dw.max() <= np.abs(s[:, 7]).max() * 1e-3 * 1.01 + 1e-9
    print(f"{path_name}: largest |dw_r/dt| {np.abs(s[:, 7]).max():.3f} rad/s^2")


def wrap_angle_array(a):
    return np.mod(a + math.pi, 2 * math.pi) - math.pi


def test_heading_is_the_tangent_forward_and_reversed_in_reverse():
    traj = time_parameterise(PATHS["corners-cusp"], LIMITS)
    t, s = _samples(traj, 0.01)
    moving = np.abs(s[:, 4]) > 1e-3
    h = 1e-6
    for ti, row in zip(t[moving][::7], s[moving][::7], strict=True):
        a, b = traj.sample(ti - h), traj.sample(ti + h)
        travel = math.atan2(b.y - a.y, b.x - a.x)
        expect = travel if row[4] > 0 else travel + math.pi
        assert abs(wrap_angle(row[3] - expect)) < 1e-5


# --- cusps and corners ----------------------------------------------------------------------

def test_a_cusp_stops_and_reverses_on_the_same_heading():
    traj = time_parameterise([[0, 0], [2, 0], [1, 0]], LIMITS)
    assert traj.directions == {1, -1} and traj.cusps == 1
    t, s = _samples(traj, 0.005)
    forward, reverse = s[s[:, 4] > 1e-9], s[s[:, 4] < -1e-9]
    assert forward[-1, 1] < reverse[0, 1] + 0.05 and forward[:, 0].max() < reverse[:, 0].min()
    at_cusp = s[np.argmax(s[:, 1])]
    assert at_cusp[1] == pytest.approx(2.0, abs=1e-9) and abs(at_cusp[4]) < 1e-9
    assert np.all(np.abs(wrap_angle_array(s[:, 3])) < 1e-12)      # faces +x throughout


def test_an_angled_cusp_turns_in_place_at_rest_between_the_directions():
    traj = time_parameterise(PATHS["angled-cusp"], LIMITS)
    t, s = _samples(traj, 0.005)
    in_place = (np.abs(s[:, 4]) < 1e-12) & (np.abs(s[:, 5]) > 1e-6)
    assert in_place.any()
    spot = s[in_place][:, 1:3]
    assert np.ptp(spot, axis=0).max() < 1e-12             # not moving while it turns
    assert spot[0] == pytest.approx((2.0, 0.0), abs=1e-9)
    assert traj.cusps == 1


@pytest.mark.parametrize("tol", [0.02, 0.1, 0.4], ids=["2cm", "10cm", "40cm"])
def test_corners_are_cut_within_the_tolerance(tol):
    pts = np.array([[0, 0], [3, 0], [3, 3], [0, 3], [0, 1]], dtype=float)
    traj = time_parameterise(pts, LIMITS, corner_tolerance=tol)
    _, s = _samples(traj, 0.005)
    xy = s[:, 1:3]
    off = _polyline_distance(pts, xy).max()
    cut = max(np.hypot(*(xy - p).T).min() for p in pts)
    print(f"tolerance {tol} m: path within {off:.4f} m of the polyline, passes "
          f"{cut:.4f} m from the farthest corner")
    assert off <= tol and cut <= tol
    assert cut > 0.3 * tol       # the corners are rounded, not driven as stops


def test_a_larger_tolerance_makes_a_faster_path():
    pts = PATHS["zigzag"]
    times = [time_parameterise(pts, LIMITS, corner_tolerance=tol).duration
             for tol in (0.02, 0.1, 0.3)]
    assert times[0] > times[1] > times[2]


def test_dense_points_on_a_straight_run_are_simplified_and_said_so():
    pts = [[x, 0.001 * math.sin(7 * x)] for x in np.linspace(0, 4, 200)]
    traj = time_parameterise(pts, LIMITS)
    assert any("within" in n and "dropped" in n for n in traj.notes)
    assert traj.duration == pytest.approx(4 / 0.8 + 0.8 / 0.5, abs=1e-6)


def test_explicit_reverse_headings_drive_backward():
    pts = [[0, 0], [1, 0], [2, 0]]
    traj = time_parameterise(pts, LIMITS, headings=[math.pi] * 3)
    assert traj.directions == {-1}
    s = traj.sample(1.0)
    assert s.v < 0 and abs(wrap_angle(s.theta - math.pi)) < 1e-12
    assert traj.sample(traj.end).x == pytest.approx(2.0)


# --- the start and the end -------------------------------------------------------------------

def test_a_robot_at_rest_facing_elsewhere_turns_in_place_first():
    traj = time_parameterise([[0, 0], [2, 0]], LIMITS, start_heading=math.pi / 2)
    s0 = traj.sample(0.0)
    assert (s0.theta, s0.v, s0.w) == pytest.approx((math.pi / 2, 0.0, 0.0))
    t, s = _samples(traj, 0.005)
    turning = s[np.abs(s[:, 5]) > 1e-9]
    assert np.all(turning[:, 4] == 0.0) and np.all(turning[:, 1:3] == 0.0)
    # 90 degrees at w_max 1, alpha_max 1: w_max^2 / alpha 1 < pi/2, so a trapezoid:
    # 2 w/alpha + (pi/2 - w^2/alpha) / w = 2 + 0.5708 s before it moves.
    first_move = t[np.argmax(np.abs(s[:, 4]) > 0)]
    assert first_move == pytest.approx(2.0 + (math.pi / 2 - 1.0), abs=1e-6)
    _check_limits(traj, LIMITS, "turn first")


def test_a_moving_robot_joins_the_path_at_its_speed():
    traj = time_parameterise([[0, 0], [4, 0]], LIMITS, start_heading=0.05, v0=0.4)
    assert traj.sample(1e-9).v == pytest.approx(0.4, abs=1e-6)
    assert traj.sample(0.0).v == 0.0 or traj.sample(0.0).v == pytest.approx(0.4)
    _check_limits(traj, LIMITS, "join at speed")
    assert not traj.notes


def test_a_moving_robot_too_fast_for_the_path_is_slowed_with_a_note():
    traj = time_parameterise([[0, 0], [0.1, 0]], LIMITS, start_heading=0.0, v0=0.8)
    assert any("lowered" in n for n in traj.notes)
    _check_limits(traj, LIMITS, "too fast")


def test_a_moving_robot_heading_away_brakes_turns_and_then_follows():
    traj = time_parameterise([[0, 0], [0, 3]], LIMITS, start_heading=0.0, v0=0.5)
    assert any("brakes" in n for n in traj.notes)
    assert traj.sample(1e-9).v == pytest.approx(0.5, abs=1e-6)
    stop = 0.5 ** 2 / (2 * LIMITS.decel)
    t, s = _samples(traj, 0.005)
    at_rest = s[(np.abs(s[:, 4]) < 1e-12) & (t > 0.1)][0]
    assert (at_rest[1], at_rest[2]) == pytest.approx((stop, 0.0), abs=1e-9)
    assert traj.sample(traj.end).x == pytest.approx(0.0) and traj.sample(traj.end).y == 3.0
    _check_limits(traj, LIMITS, "brake first")


def test_final_heading_turns_in_place_at_the_end():
    traj = time_parameterise([[0, 0], [2, 0]], LIMITS, final_heading=-math.pi / 2)
    end = traj.sample(traj.end)
    assert end.theta == pytest.approx(-math.pi / 2) and (end.x, end.y) == (2.0, 0.0)
    _check_limits(traj, LIMITS, "final heading")


# --- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("points, message", [
    ([], "empty"),
    ([[1.0, 2.0]], "at least two distinct points, got 1"),
    ([[0, 0], [0, 0], [0.0001, 0]], "at least two distinct points, got 1 (2 duplicates dropped)"),
    ([[0, 0], [math.nan, 1.0], [2, 0]], "point 1 of the path is not finite"),
    ([[0, 0], [1, math.inf]], "point 1 of the path is not finite"),
    ([[0, 0, 0], [1, 0, 0]], "list of (x, y) points"),
    ([[0, 0], [1e300, 0], [0, 1]], "point 1 of the path is more than 1e+09 m from the origin"),
    ([[0, 0], [1e7, 0]], "the path takes 1.25e+07 s, more than 8388608 s"),
], ids=["empty", "one-point", "all-duplicates", "nan", "inf", "wrong-shape", "coordinate-1e300",
        "too-long"])
@pytest.mark.filterwarnings("error")        # an overflow on the way is no refusal
def test_unusable_paths_are_refused_in_one_line(points, message):
    with pytest.raises(TrajectoryError) as info:
        time_parameterise(points, LIMITS)
    print(info.value)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_longest_path_is_accepted_up_to_its_bound():
    length = 0.99 * MAX_DURATION * LIMITS.v_max        # the time to accelerate is extra
    traj = time_parameterise([[0, 0], [length, 0]], LIMITS)
    print(f"{length:.4g} m in {traj.duration:.6g} s (bound {MAX_DURATION:.0f} s)")
    assert 0.99 * MAX_DURATION < traj.duration <= MAX_DURATION


def test_duplicate_points_are_dropped_with_a_reason():
    traj = time_parameterise([[0, 0], [1, 0], [1, 0], [1 + 0.5 * DUPLICATE_DISTANCE, 0],
                              [2, 0]], LIMITS)
    assert traj.notes[:2] == ["point 2 dropped: a duplicate of point 1 (0.000 mm away)",
                              "point 3 dropped: a duplicate of point 1 (0.500 mm away)"]
    assert traj.duration == pytest.approx(2 / 0.8 + 0.8 / 0.5, abs=1e-9)


@pytest.mark.parametrize("kwargs", [dict(v0=math.nan), dict(start_heading=math.inf),
                                    dict(final_heading=math.nan), dict(v0=-0.3),
                                    dict(corner_tolerance=0.0)],
                         ids=["v0-nan", "heading-inf", "final-nan", "v0-negative-no-heading",
                              "zero-tolerance"])
def test_bad_options_are_config_errors(kwargs):
    with pytest.raises(ConfigError):
        time_parameterise([[0, 0], [1, 0]], LIMITS, **kwargs)


@pytest.mark.parametrize("name, value", [("v_max", 0.0), ("a_max", -1.0), ("w_max", math.nan),
                                         ("a_lat_max", math.inf)])
def test_limits_out_of_range_are_refused(name, value):
    with pytest.raises(ConfigError):
        Limits(**{name: value})


# --- files and the rest of the core ----------------------------------------------------------

@pytest.mark.parametrize("text, points, headings", [
    ("x,y\n0,0\n1,0\n", [[0, 0], [1, 0]], None),
    ("0,0\n1,0\n1,1\n", [[0, 0], [1, 0], [1, 1]], None),
    ("# a comment\ny,x,theta\n0,0,0\n0,1,0.5\n", [[0, 0], [1, 0]], [0, 0.5]),
], ids=["header", "two-columns", "named-columns-with-theta"])
def test_untimed_csv_files_are_read(tmp_path, text, points, headings):
    f = tmp_path / "p.csv"
    f.write_text(text)
    pts, heads = read_path_csv(f)
    assert pts.tolist() == points
    assert (heads is None) if headings is None else heads.tolist() == headings


@pytest.mark.parametrize("text", ["t,x,y\n0,0,0\n1,1,0\n", "0,0,0\n1,1,0\n"],
                         ids=["timed-header", "three-columns"])
def test_timed_csv_files_stay_timed_waypoints(tmp_path, text):
    f = tmp_path / "w.csv"
    f.write_text(text)
    assert read_path_csv(f) is None
    assert type(make_trajectory(str(f))).__name__ == "Waypoints"
    load_waypoints(f)


def test_make_trajectory_time_parameterises_an_untimed_csv():
    traj = make_trajectory(str(TEST_PATH), v=0.4, accel_limit=0.3)
    assert type(traj).__name__ == "TimedTrajectory"
    assert traj.directions == {1, -1}
    _check_limits(traj, Limits(v_max=0.4, a_max=0.3), "make_trajectory")


def test_a_bad_row_in_an_untimed_csv_names_the_line(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("x,y\n0,0\n1,nan\n")
    with pytest.raises(TrajectoryError, match=r"p.csv:3: non-finite value"):
        load_path(f)


def test_the_closed_loop_follows_the_test_path_to_rest_within_the_goal_tolerance():
    """The offline core on config/trajectories/corners_cusp.csv: STSMC at the paper's gains
    (the k2 sign rule on, Theorem 2) on the nominal Powerbot."""
    traj = load_path(TEST_PATH, LIMITS)
    start = traj.sample(traj.start)
    plant = Powerbot(PowerbotParams(), PROFILES["nominal"], pose=start.pose)
    result = run_closed_loop(traj, make_controller("stsmc"), plant, duration=traj.duration + 2)
    e = np.hypot(result.column("x_e"), result.column("y_e"))
    end = result.data[-1]
    last = traj.sample(traj.end)
    print(f"corners_cusp.csv offline: {traj.duration:.2f} s, e max {e.max() * 1e3:.2f} mm, "
          f"e_rms {result.metrics['e_rms'] * 1e3:.2f} mm, theta_e max "
          f"{np.abs(result.column('theta_e')).max():.4f} rad; at the end "
          f"{math.hypot(end[1] - last.x, end[2] - last.y) * 1e3:.2f} mm, v {end[4]:.2e} m/s")
    assert e.max() < 0.02
    assert math.hypot(end[1] - last.x, end[2] - last.y) < 0.01
    assert abs(wrap_angle(end[3] - last.theta)) < 0.02 and abs(end[4]) < 1e-3
