"""Tracking error (10), angle wrapping and the kinematics (1), by hand-computed cases."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.errors import NonFiniteInputError
from dwmr_stsmc.core.geometry import (
    Pose,
    TrackingError,
    error_dynamics,
    quaternion_to_yaw,
    tracking_error,
    tracking_errors,
    unicycle_step,
    wrap_angle,
    wrap_angles,
    yaw_to_quaternion,
)

# (robot pose, reference pose, expected (x_e, y_e, theta_e)) worked out by hand from (10).
CASES = [
    (Pose(0, 0, 0), Pose(1, 0, 0), (1, 0, 0)),
    (Pose(0, 0, 0), Pose(0, 1, 0), (0, 1, 0)),
    (Pose(0, 0, math.pi / 2), Pose(0, 1, math.pi / 2), (1, 0, 0)),   # ahead of a robot facing +y
    (Pose(0, 0, math.pi / 2), Pose(1, 0, math.pi / 2), (0, -1, 0)),  # to its right
    (Pose(1, 1, math.pi), Pose(0, 1, 0), (1, 0, -math.pi)),         # behind in world,
                                                                    # ahead in robot
    (Pose(2, -1, math.pi / 4), Pose(3, 0, math.pi / 2),
     (math.sqrt(2), 0, math.pi / 4)),
]


@pytest.mark.parametrize("pose,ref,expected", CASES,
                         ids=["ahead", "left", "facing-y-ahead", "facing-y-right", "flipped",
                              "diagonal"])
def test_tracking_error_matches_hand_computation(pose, ref, expected):
    err = tracking_error(pose, ref)
    assert err == pytest.approx(TrackingError(*expected), abs=1e-12)


def test_vectorised_error_equals_scalar():
    rng = np.random.default_rng(3)
    a = rng.uniform(-5, 5, (50, 6))
    xe, ye, te = tracking_errors(*a.T)
    for row, exe, eye, ete in zip(a, xe, ye, te, strict=True):
        expected = tracking_error(Pose(*row[:3]), Pose(*row[3:]))
        assert (exe, eye, ete) == pytest.approx(expected, abs=1e-12)


def test_distance_is_norm_of_position_error():
    assert TrackingError(3.0, 4.0, 0.1).distance == pytest.approx(5.0)


@pytest.mark.parametrize("angle,expected", [
    (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi, -math.pi),
    (math.pi - 1e-9, math.pi - 1e-9), (2 * math.pi, 0.0), (-2.5 * math.pi, -0.5 * math.pi),
    (7.0, 7.0 - 2 * math.pi)],
    ids=["+pi", "-pi", "3pi", "below-pi", "2pi", "-2.5pi", "7"])
def test_wrap_angle_into_half_open_interval(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


def test_wrap_is_idempotent_and_in_range():
    angles = np.linspace(-50, 50, 2001)
    wrapped = wrap_angles(angles)
    assert np.all(wrapped >= -math.pi) and np.all(wrapped < math.pi)
    np.testing.assert_allclose(wrap_angles(wrapped), wrapped, atol=1e-12)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-9)


def test_non_finite_pose_raises_clear_error():
    with pytest.raises(NonFiniteInputError, match="non-finite"):
        tracking_error(Pose(math.nan, 0, 0), Pose(0, 0, 0))


def test_unicycle_step_follows_the_arc():
    # Quarter circle of radius 1: v = 1, w = 1, dt = pi/2 from the origin facing +x.
    end = unicycle_step(Pose(0, 0, 0), 1.0, 1.0, math.pi / 2)
    assert end == pytest.approx(Pose(1.0, 1.0, math.pi / 2), abs=1e-12)


def test_error_dynamics_agree_with_finite_difference():
    """(9) is the derivative of (10) when robot and reference move by (1) and (8)."""
    pose, ref = Pose(0.3, -0.2, 0.4), Pose(1.0, 0.5, 0.9)
    v, w, v_r, w_r, h = 0.7, -0.3, 0.5, 0.2, 1e-6
    d = np.subtract(tracking_error(unicycle_step(pose, v, w, h), unicycle_step(ref, v_r, w_r, h)),
                    tracking_error(pose, ref)) / h
    expected = error_dynamics(tracking_error(pose, ref), v, w, v_r, w_r)
    np.testing.assert_allclose(d, expected, atol=1e-5)


YAWS = [0.0, 1.0, -2.0, math.pi - 1e-9, -math.pi + 1e-9]
YAW_IDS = ["zero", "one", "minus-two", "near-pi", "near-minus-pi"]


@pytest.mark.parametrize("yaw", YAWS, ids=YAW_IDS)
def test_yaw_quaternion_round_trip_on_floats(yaw):
    q = yaw_to_quaternion(yaw)
    assert q[:2] == (0.0, 0.0) and math.hypot(*q) == pytest.approx(1.0, abs=1e-15)
    assert math.remainder(quaternion_to_yaw(*q) - yaw, 2 * math.pi) == pytest.approx(0.0,
                                                                                   abs=1e-12)


def test_yaw_and_quaternion_of_arrays_are_each_elements_conversion():
    """sin and cos agree bit for bit between numpy and math; atan2 to the last bit (numpy's
    arctan2 and libm's differ there for a few per cent of inputs)."""
    yaws = np.linspace(-3.0, 3.0, 61)
    qx, qy, qz, qw = yaw_to_quaternion(yaws)
    assert qx.shape == yaws.shape and not np.any(qx) and not np.any(qy)
    assert [(z, w) for z, w in zip(qz, qw, strict=True)] == [yaw_to_quaternion(y)[2:] for y in yaws]
    back = quaternion_to_yaw(qx, qy, qz, qw)
    assert isinstance(back, np.ndarray)
    np.testing.assert_array_max_ulp(back, [quaternion_to_yaw(0.0, 0.0, z, w)
                                           for z, w in zip(qz, qw, strict=True)], maxulp=1)
    np.testing.assert_allclose(back, yaws, atol=1e-12)
