"""The reference as a timed Path: interpolation against the core's Trajectory.sample.

No ROS: the encoding's math (dwmr_stsmc.core.timed_path) on both sides. Prints the maximum
errors it asserts (pose, v_r, w_r), over the whole run and during the ramp-in.
"""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.timed_path import PathError, TimedPath, sample_times, sample_trajectory
from dwmr_stsmc.core.trajectories import load_waypoints, make_trajectory

TOLERANCE = 1e-6  # issue 3: the controller reproduces the core's reference to 1e-6
START_NS = 7_000_000_000
SHAPES = ["C1", "C2", "line", "figure8", "backward_circle"]


def _path(traj, horizon=40.0, **kw):
    times = sample_times(traj, horizon=horizon, **kw)
    x, y, yaw = sample_trajectory(traj, times)
    return TimedPath(times + START_NS, x, y, yaw)


def _max_errors(traj, path, times_ns):
    worst = np.zeros(5)
    for t_ns in times_ns:
        ref = traj.sample(t_ns * 1e-9)
        got = path.sample(START_NS + int(t_ns))
        worst = np.maximum(worst, np.abs([got.x - ref.x, got.y - ref.y,
                                          math.remainder(got.theta - ref.theta, 2 * math.pi),
                                          got.v - ref.v, got.w - ref.w]))
    return worst


def _query_ns(traj, horizon, n=2500, seed=0):
    """Instants on the nanosecond grid (as the controller's clock gives them), off the poses."""
    rng = np.random.default_rng(seed)
    return np.unique(rng.integers(0, int(horizon * 1e9) - 1, n))


@pytest.mark.parametrize("ramp_in", [True, False], ids=["ramp", "no-ramp"])
@pytest.mark.parametrize("shape", SHAPES)
def test_path_reproduces_the_core_reference(shape, ramp_in):
    traj = make_trajectory(shape, ramp_in=ramp_in)
    path = _path(traj)
    worst = _max_errors(traj, path, _query_ns(traj, 40.0))
    print(f"{shape} ramp_in={ramp_in}: max |dx| {worst[0]:.1e} |dy| {worst[1]:.1e} "
          f"|dtheta| {worst[2]:.1e} |dv| {worst[3]:.1e} |dw| {worst[4]:.1e} ({path.size} poses)")
    assert worst.max() < TOLERANCE, worst


@pytest.mark.parametrize("shape", SHAPES)
def test_path_reproduces_the_core_reference_during_the_ramp(shape):
    traj = make_trajectory(shape)
    ramp = traj.warp.ramp
    path = _path(traj)
    dense = np.arange(0, int((ramp + 0.5) * 1e9), 1_000_003)  # every ~1 ms, past its end
    worst = _max_errors(traj, path, dense)
    print(f"{shape} ramp of {ramp:.2f} s: max |dx| {worst[0]:.1e} |dtheta| {worst[2]:.1e} "
          f"|dv| {worst[3]:.1e} |dw| {worst[4]:.1e}")
    assert worst.max() < TOLERANCE, worst


@pytest.mark.parametrize("shape", ["C1", "C2", "line"])
def test_constant_speed_arcs_are_exact_with_coarse_poses(shape):
    traj = make_trajectory(shape, ramp_in=False)
    path = _path(traj, sample_period=0.5)
    worst = _max_errors(traj, path, _query_ns(traj, 40.0, n=500))
    assert worst.max() < 1e-9, worst


def test_backward_path_has_negative_speed_and_direction():
    traj = make_trajectory("backward_circle")
    path = _path(traj)
    sample = path.sample(START_NS + 10_000_000_000)
    assert path.direction == -1
    assert sample.v == pytest.approx(traj.sample(10.0).v, abs=1e-9)
    assert sample.v < 0


def test_past_the_end_the_reference_rests_on_its_last_pose():
    traj = make_trajectory("C2", duration=5.0)
    path = _path(traj)
    end = path.sample(path.end_ns)
    later = path.sample(path.end_ns + 3_000_000_000)
    assert (later.x, later.y, later.v, later.w) == pytest.approx((end.x, end.y, 0.0, 0.0))
    assert (end.x, end.y) == pytest.approx(traj.sample(5.0)[1:3], abs=1e-9)


@pytest.mark.parametrize("poses", [2, 3, 4, 5, None])
def test_the_segment_kept_between_samples_gives_what_a_fresh_path_gives(poses):
    """``sample`` keeps the last segment's poses for the next tick: in any order of instants
    (backward, jumps, on the stamps, before the start and past the end) every sample equals,
    to the last bit, that of a path that has sampled nothing yet."""
    traj = make_trajectory("C2", duration=8.0)
    times = sample_times(traj, horizon=8.0)[slice(poses)]
    x, y, yaw = sample_trajectory(traj, times)
    args = (times + START_NS, x, y, yaw)
    kept = TimedPath(*args)
    end = int(times[-1])
    rng = np.random.default_rng(3)
    instants = np.concatenate([np.arange(-10**9, end + 10**9, 5_000_000),
                               rng.integers(-10**9, end + 10**9, 1500), times,
                               np.arange(end, 0, -7_000_000)]) + START_NS
    for t_ns in instants.tolist():
        assert kept.sample(t_ns) == TimedPath(*args).sample(t_ns), t_ns


def test_ramp_end_is_a_pose_and_the_ramp_is_sampled_finely():
    traj = make_trajectory("C1")
    times = sample_times(traj, horizon=10.0, sample_period=0.02, ramp_sample_period=0.001)
    ramp_ns = int(round(traj.warp.ramp * 1e9))
    assert ramp_ns in set(times.tolist())
    assert np.diff(times[times < ramp_ns]).max() == 1_000_000
    assert np.diff(times[times > ramp_ns + 10_000_000]).max() == 20_000_000


def test_waypoint_knots_are_poses(tmp_path):
    csv = tmp_path / "wp.csv"
    csv.write_text("t,x,y\n0,0,0\n2,1,0\n4,2,1\n7,2,3\n")
    traj = load_waypoints(csv)
    times = sample_times(traj, horizon=100.0, sample_period=0.3)
    assert {0, 2_000_000_000, 4_000_000_000, 7_000_000_000} <= set(times.tolist())
    assert times[-1] == 7_000_000_000


def test_single_pose_is_a_robot_at_rest():
    path = TimedPath([START_NS], [1.0], [2.0], [0.5])
    sample = path.sample(START_NS)
    assert (sample.x, sample.y, sample.theta, sample.v, sample.w) == (1.0, 2.0, 0.5, 0.0, 0.0)


@pytest.mark.parametrize("stamps, xs, message", [
    ([], [], "empty"),
    ([1, 2, 2], [0, 1, 2], "do not increase at pose 2"),
    ([3, 2, 5], [0, 1, 2], "do not increase at pose 1"),
    ([1, 2, 3], [0, float("nan"), 2], "pose 1 of the reference path is not finite"),
], ids=["empty", "repeated-stamp", "backwards-stamp", "nan"])
def test_unusable_paths_are_refused_with_the_reason(stamps, xs, message):
    with pytest.raises(PathError, match=message):
        TimedPath(stamps, xs, [0.0] * len(xs), [0.0] * len(xs))


@pytest.mark.parametrize("option", ["sample_period", "ramp_sample_period", "horizon"])
def test_sampling_options_must_be_positive(option):
    with pytest.raises(PathError, match=option):
        sample_times(make_trajectory("C1"), **{"horizon": 10.0, option: 0.0})


def test_a_path_of_too_many_poses_is_refused_before_they_are_made():
    """A plan 5e4 m long (1e5 s at 0.5 m/s: 5e6 poses at 20 ms, 40 MB of stamps) and C1 over
    a horizon of 2e13 s (its nanoseconds beyond int64) are refused with the count, and no
    array of that size is made on the way: the peak allocation stays below what
    MAX_POSES stamps take. (A path 1e13 m long no longer gets this far: the
    time-parameterisation refuses its coordinates.)"""
    import tracemalloc

    from dwmr_stsmc.core.timed_path import MAX_POSES
    from dwmr_stsmc.core.timeparam import time_parameterise

    line = time_parameterise(np.array([[0.0, 0.0], [5e4, 0.0]]))
    for traj, horizon in ((line, line.duration), (make_trajectory("C1"), 2e13)):
        tracemalloc.start()
        try:
            with pytest.raises(PathError, match=f"^\\d+ poses .*exceed {MAX_POSES}") as err:
                sample_times(traj, horizon=horizon)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        print(f"{traj.name} over {horizon:g} s: {err.value}; peak allocation {peak} B")
        assert peak < MAX_POSES * 8


def test_the_pose_limit_is_exact():
    """The count made before the poses refuses only what the poses themselves would: a
    horizon giving exactly MAX_POSES poses (ramp-in included) is published, one more is not."""
    from dwmr_stsmc.core.timed_path import MAX_POSES

    traj = make_trajectory("C1")
    horizon = 3000.0 + (MAX_POSES - sample_times(traj, horizon=3000.0).size) * 0.02
    assert sample_times(traj, horizon=horizon).size == MAX_POSES
    with pytest.raises(PathError, match=f"{MAX_POSES + 1} poses"):
        sample_times(traj, horizon=horizon + 0.02)
