"""Plans in another frame, without ROS: the planar transform's algebra, the frames' tree of
``/tf`` and ``/tf_static`` (what it refuses, and why), and the running reference carried
onto a plan that a newer transform has moved, without a jump in the reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dwmr_stsmc.core.geometry import Transform2D, quaternion_to_yaw, yaw_to_quaternion
from dwmr_stsmc.core.trajectories import sample_many
from dwmr_stsmc.ros.nodes.follow_logic import FOLLOW_PARAMETERS, Plan, RobotState, timed_plan
from dwmr_stsmc.ros.nodes.plan_frames import (
    MAX_JOIN_TURN,
    TF_PARAMETERS,
    FrameBuffer,
    TfLookupError,
    correction,
    plan_progress,
    retransformed_plan,
    transform_plan,
)

DEG30 = math.radians(30.0)
MAP_ODOM = Transform2D(2.0, 0.0, DEG30)     # odom in map: 30 degrees and a 2 m offset


def _values(tf: Transform2D, z: float = 0.0):
    qx, qy, qz, qw = yaw_to_quaternion(tf.yaw)
    return (tf.x, tf.y, z, qx, qy, qz, qw)


# --- Transform2D -------------------------------------------------------------------------

def test_a_transform_composed_with_its_inverse_is_the_identity_and_apply_agrees():
    a, b = MAP_ODOM, Transform2D(-1.0, 0.5, 2.5)
    for t in (a.compose(a.inverse()), a.inverse().compose(a)):
        assert max(abs(t.x), abs(t.y), abs(t.yaw)) < 1e-12
    p = np.array([[0.3, -0.7], [4.0, 1.0]])
    np.testing.assert_allclose(a.compose(b).apply(p), a.apply(b.apply(p)), atol=1e-12)
    # By hand: the point (1, 0) of odom is 30 degrees round and 2 m along x in map.
    np.testing.assert_allclose(a.apply([[1.0, 0.0]]), [[2.0 + math.cos(DEG30), math.sin(DEG30)]])
    _, yaw = a.apply([[0.0, 0.0]], [math.pi])
    assert yaw[0] == pytest.approx(-math.pi + DEG30)      # wrapped


# --- the frames' tree ------------------------------------------------------------------

def test_the_tree_looks_a_frame_up_through_the_common_root_both_ways():
    buf = FrameBuffer()
    assert buf.add("map", "odom", 0, _values(MAP_ODOM), static=True) is None
    base = Transform2D(1.0, 1.0, 0.3)
    assert buf.add("odom", "base_link", 5, _values(base), static=False) is None
    odom_from_map = buf.lookup("odom", "map")
    expect = MAP_ODOM.inverse()
    assert odom_from_map == pytest.approx(expect, abs=1e-12)
    assert buf.lookup("map", "base_link") == pytest.approx(MAP_ODOM.compose(base), abs=1e-12)
    assert buf.lookup("/odom", "odom") == (0.0, 0.0, 0.0)
    # A plan in map, carried into odom and back.
    plan = Plan("map", np.array([[3.0, 1.0], [5.0, 2.0]]), np.array([0.1, 0.2]))
    there = transform_plan(plan, odom_from_map, "odom")
    back = transform_plan(there, buf.lookup("map", "odom"), "map")
    np.testing.assert_allclose(back.xy, plan.xy, atol=1e-12)
    np.testing.assert_allclose(back.yaw, plan.yaw, atol=1e-12)


@pytest.mark.parametrize("parent, child, values, why", [
    ("map", "odom", (2.0, 0.0, 0.0, 0.0, 0.0, math.nan, 1.0), "a non-finite value"),
    ("map", "odom", (math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), "a non-finite value"),
    ("map", "odom", (2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "a quaternion of norm 0,"),
    ("map", "odom", (2.0, 0.0, 0.0, 0.0, 0.0, 0.6, 0.6), "a quaternion of norm 0.8485"),
    ("odom", "odom", _values(MAP_ODOM), "frame_id and child_frame_id are both 'odom'"),
    ("", "odom", _values(MAP_ODOM), "no frame_id"),
    ("map", "", _values(MAP_ODOM), "no child_frame_id"),
], ids=["nan", "inf", "zero-norm", "not-unit", "self", "no-parent", "no-child"])
def test_a_bad_transform_is_refused_with_its_reason_counted_and_the_held_one_kept(
        parent, child, values, why):
    buf = FrameBuffer()
    assert buf.add("map", "odom", 1, _values(MAP_ODOM), static=True) is None
    got = buf.add(parent, child, 2, values, static=False)
    assert got is not None and got.startswith(why), got
    assert sum(buf.refused.values()) == 1 and buf.accepted == 1
    assert buf.lookup("odom", "map") == pytest.approx(MAP_ODOM.inverse(), abs=1e-12)


def test_an_older_transform_a_second_parent_and_a_loop_are_refused():
    buf = FrameBuffer()
    assert buf.add("map", "odom", 10_000_000_000, _values(MAP_ODOM), static=False) is None
    moved = Transform2D(3.0, 0.0, DEG30)
    why = buf.add("map", "odom", 9_000_000_000, _values(moved), static=False)
    assert why.startswith("older (9.000 s) than the transform held (10.000 s)")
    why = buf.add("world", "odom", 11_000_000_000, _values(moved), static=False)
    assert why == "'odom' already has the parent 'map'"
    assert buf.add("odom", "base_link", 0, _values(moved), static=False) is None
    why = buf.add("base_link", "map", 0, _values(moved), static=False)
    assert why == "'map' is an ancestor of 'base_link': a loop"
    assert buf.lookup("odom", "map") == pytest.approx(MAP_ODOM.inverse(), abs=1e-12)
    assert dict(buf.refused) == {"older": 1, "'odom' already has the parent 'map'": 1,
                                 "'map' is an ancestor of 'base_link': a loop": 1}
    # A newer one, or a static one, replaces it; the static one whatever its stamp.
    assert buf.add("map", "odom", 12_000_000_000, _values(moved), static=False) is None
    assert buf.lookup("map", "odom") == pytest.approx(moved, abs=1e-12)
    assert buf.add("map", "odom", 0, _values(MAP_ODOM), static=True) is None
    assert buf.lookup("map", "odom") == pytest.approx(MAP_ODOM, abs=1e-12)


def test_a_frame_not_in_the_tree_or_not_connected_is_a_lookup_error_that_says_so():
    buf = FrameBuffer()
    with pytest.raises(TfLookupError, match=r"frame 'map' is not in the tree \(no transform"):
        buf.lookup("odom", "map")
    buf.add("map", "odom", 0, _values(MAP_ODOM), static=True)
    buf.add("earth", "moon", 0, _values(MAP_ODOM), static=True)
    with pytest.raises(TfLookupError, match="'moon' and 'odom' are not connected"):
        buf.lookup("odom", "moon")


def test_the_quaternion_of_a_tilted_transform_gives_its_heading():
    # 30 degrees about z after a small roll: the planar part keeps the heading.
    half = 0.5 * 0.05
    roll = (math.sin(half), 0.0, 0.0, math.cos(half))
    z = yaw_to_quaternion(DEG30)
    # q = z * roll (Hamilton product)
    x1, y1, z1, w1 = z
    x2, y2, z2, w2 = roll
    q = (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)
    assert quaternion_to_yaw(*q) == pytest.approx(DEG30, abs=1e-9)
    buf = FrameBuffer()
    assert buf.add("map", "odom", 0, (2.0, 0.0, 0.3, *q), static=True) is None
    assert buf.lookup("map", "odom").yaw == pytest.approx(DEG30, abs=1e-9)


# --- the parameters ----------------------------------------------------------------------

def test_the_tf_parameters_are_the_reference_nodes_with_ranges_that_hold_their_defaults():
    for name, spec in TF_PARAMETERS.items():
        assert FOLLOW_PARAMETERS[name] is spec
        assert spec.low <= spec.default <= spec.high, name
    # A correction ignored keeps the robot's end well inside the goal tolerance.
    assert TF_PARAMETERS["retransform_distance"].default \
        <= 0.5 * FOLLOW_PARAMETERS["goal_xy_tolerance"].default
    assert TF_PARAMETERS["retransform_angle"].default \
        <= 0.5 * FOLLOW_PARAMETERS["goal_theta_tolerance"].default


# --- the remaining plan carried again -----------------------------------------------------

def test_progress_along_a_plan_tells_the_legs_of_a_cusp_apart_by_the_direction():
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 2.0]])   # out, back, up
    assert plan_progress(xy, (1.5, 0.01), (1.0, 0.0), 0, 10.0) == (0, pytest.approx(0.75))
    leg, u = plan_progress(xy, (1.5, 0.01), (-1.0, 0.0), 0, 10.0)
    assert (leg, u) == (1, pytest.approx(0.5))
    # At rest on the cusp's vertex: the later leg.
    assert plan_progress(xy, (2.0, 0.0), (0.0, 0.0), 0, 10.0)[0] == 1
    # Never behind first_leg.
    assert plan_progress(xy, (0.5, 0.0), (1.0, 0.0), 2, 10.0)[0] >= 2


def test_correction_measures_the_largest_move_of_the_remaining_plan():
    xy = np.array([[0.0, 0.0], [10.0, 0.0]])
    d, turn = correction(MAP_ODOM, Transform2D(2.0, 0.05, DEG30), xy)
    assert d == pytest.approx(0.05) and turn == pytest.approx(0.0, abs=1e-12)
    d, turn = correction(Transform2D(0, 0, 0), Transform2D(0, 0, 0.01), xy)
    assert d == pytest.approx(10 * 2 * math.sin(0.005)) and turn == pytest.approx(0.01)


LIMITS = {**{k: p.default for k, p in FOLLOW_PARAMETERS.items()},
          "v_max": 0.8, "a_max": 0.5, "w_max": 1.0, "a_lat_max": 0.5}


def _running(plan_map, used):
    """A reference of ``plan_map`` carried into odom by ``used``, from rest at its start."""
    odom = transform_plan(plan_map, used, "odom")
    robot = RobotState(0, float(odom.xy[0, 0]), float(odom.xy[0, 1]), 0.0, 0.0, 0.0)
    traj, _ = timed_plan(odom, robot, LIMITS, frame_id="odom", now_ns=0, start_ns=0)
    return traj


@pytest.mark.parametrize("lateral", [0.05, -0.05, 0.1])
def test_a_moved_plan_is_taken_up_from_the_running_reference_without_a_jump(lateral):
    """The reference mid-leg at speed; the map -> odom correction moves the plan sideways
    in odom: the new reference starts on the old one (pose, heading, speed, turn rate) and
    ends on the moved plan's end."""
    used = MAP_ODOM.inverse()                                 # odom from map
    odom_pts = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 3.0]])
    plan = Plan("map", MAP_ODOM.apply(odom_pts), np.zeros(3))
    traj = _running(plan, used)
    t_c = 4.0                                                  # s: mid-way on the first leg
    ref = traj.sample(t_c)
    assert ref.v > 0.5 and 1.0 < ref.x < 5.0
    # map -> odom moved: in odom the plan is `lateral` m to the left.
    now = Transform2D(0.0, lateral, 0.0).compose(used)
    here = RobotState(int(t_c * 1e9), ref.x, ref.y, ref.theta, ref.v, ref.w)
    moved = retransformed_plan(plan, now, used, here, 0, 10.0, 0.1)
    assert moved is not None and moved.leg == 0
    np.testing.assert_allclose(moved.xy[0], (ref.x, ref.y))
    new, _ = timed_plan(Plan("odom", moved.xy, moved.yaw), here, LIMITS, frame_id="odom",
                        now_ns=here.t_ns, start_ns=here.t_ns, current=traj)
    a, b = traj.sample(t_c + 1e-6), new.sample(new.start + 1e-6)    # (at rest before start)
    print(f"lateral {lateral} m: at the splice old {a[1:6]} new {b[1:6]}")
    assert math.hypot(a.x - b.x, a.y - b.y) < 1e-6
    assert abs(a.v - b.v) < 1e-6 and abs(a.w - b.w) < 1e-6
    # The heading: straight on along the lead-in, or (a lead-in the simplification drops)
    # along the leg to the moved plan, at most MAX_JOIN_TURN off.
    assert abs(a.theta - b.theta) <= MAX_JOIN_TURN
    # Along it, no step: consecutive samples 10 ms apart, within the limits.
    times = np.arange(new.start + 1e-6, new.end, 0.01)
    rows = sample_many(new, times)
    step = np.hypot(np.diff(rows[:, 1]), np.diff(rows[:, 2]))
    dv = np.abs(np.diff(rows[:, 4])) / 0.01
    print(f"lateral {lateral} m: largest step {step.max() * 1e3:.2f} mm per 10 ms, "
          f"largest |dv/dt| {dv.max():.3f} m/s^2, |w| max {np.abs(rows[:, 5]).max():.3f}")
    assert step.max() <= LIMITS["v_max"] * 0.01 * 1.01
    assert dv.max() <= LIMITS["a_max"] * 1.05
    assert np.abs(rows[:, 5]).max() <= LIMITS["w_max"] * 1.005
    end = new.sample(new.end)
    goal = now.apply(plan.xy[-1:])[0]
    assert math.hypot(end.x - goal[0], end.y - goal[1]) < 1e-6


def test_the_correction_waits_while_turning_in_place_or_close_to_a_vertex():
    used = MAP_ODOM.inverse()
    plan = Plan("map", MAP_ODOM.apply(np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 3.0]])),
                np.zeros(3))
    now = Transform2D(0.0, 0.05, 0.0).compose(used)
    turning = RobotState(0, 0.0, 0.0, 0.0, 0.0, 0.5)
    assert retransformed_plan(plan, now, used, turning, 0, 10.0, 0.1) is None
    near = RobotState(0, 5.9, 0.0, 0.0, 0.5, 0.0)
    assert retransformed_plan(plan, now, used, near, 0, 10.0, 0.1) is None
    # Past it, on the next leg: taken there.
    past = RobotState(0, 6.0, 0.5, math.pi / 2, 0.5, 0.0)
    moved = retransformed_plan(plan, now, used, past, 0, 10.0, 0.1)
    assert moved is not None and moved.leg == 1


def _dense_line():
    x = np.arange(0.0, 8.0001, 0.05)                      # a grid planner's: every 5 cm
    return np.column_stack((x, np.zeros_like(x)))


def _dense_arc():
    a = np.arange(0.0, 1.5, 0.05 / 3.0)                    # radius 3 m, every 5 cm
    return np.column_stack((3.0 * np.sin(a), 3.0 - 3.0 * np.cos(a)))


@pytest.mark.parametrize("shape", ["dense-line", "dense-arc"])
def test_a_dense_plan_moved_is_joined_well_ahead_without_a_jump(shape):
    """A planner's plan with a vertex every 5 cm, moved 5 cm sideways mid-run: joined at a
    vertex far enough ahead that the reference's heading steps by at most MAX_JOIN_TURN
    (along a straight run) or not at all (a curve: the lead-in along its heading kept)."""
    used = MAP_ODOM.inverse()
    odom_pts = _dense_line() if shape == "dense-line" else _dense_arc()
    plan = Plan("map", MAP_ODOM.apply(odom_pts), np.zeros(len(odom_pts)))
    traj = _running(plan, used)
    t_c = 0.5 * (traj.start + traj.end)
    ref = traj.sample(t_c)
    assert abs(ref.v) > 0.3
    now = Transform2D(0.0, 0.05, 0.0).compose(used)
    here = RobotState(int(t_c * 1e9), ref.x, ref.y, ref.theta, ref.v, ref.w)
    moved = retransformed_plan(plan, now, used, here, 0, 100.0, LIMITS["corner_tolerance"])
    assert moved is not None
    new, _ = timed_plan(Plan("odom", moved.xy, moved.yaw), here, LIMITS, frame_id="odom",
                        now_ns=here.t_ns, start_ns=here.t_ns, current=traj)
    a, b = traj.sample(t_c + 1e-6), new.sample(new.start + 1e-6)
    rows = sample_many(new, np.arange(new.start + 1e-6, new.end, 0.01))
    step = np.hypot(np.diff(rows[:, 1]), np.diff(rows[:, 2]))
    print(f"{shape}: joined {math.hypot(*(moved.xy[2] - moved.xy[0])):.2f} m ahead; heading "
          f"step {abs(a.theta - b.theta):.4f} rad, speed {a.v:.3f} -> {b.v:.3f} m/s; "
          f"largest step {step.max() * 1e3:.2f} mm per 10 ms; |w| max "
          f"{np.abs(rows[:, 5]).max():.3f} rad/s")
    assert math.hypot(a.x - b.x, a.y - b.y) < 1e-6 and abs(a.v - b.v) < 1e-6
    assert abs(math.remainder(a.theta - b.theta, 2 * math.pi)) <= MAX_JOIN_TURN
    assert step.max() <= LIMITS["v_max"] * 0.01 * 1.01
    assert np.abs(rows[:, 5]).max() <= LIMITS["w_max"] * 1.005
    end = new.sample(new.end)
    goal = now.apply(plan.xy[-1:])[0]
    assert math.hypot(end.x - goal[0], end.y - goal[1]) < 1e-6
