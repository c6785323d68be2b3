"""Message <-> core conversions (dwmr_stsmc.ros.wire.adapters), without rclpy.init()."""

import math

import pytest
from geometry_msgs.msg import Twist, TwistStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message

from dwmr_stsmc.ros.wire import adapters

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=200, deadline=None, derandomize=True)  # seeded: repeatable runs
@given(t=st.integers(0, 2 ** 62), x=coords, y=coords, theta=angles, v=coords, w=coords)
def test_odometry_round_trip(t, x, y, theta, v, w):
    got = adapters.odometry_from_msg(adapters.odometry_msg(t, x, y, theta, v, w))
    assert (got.t_ns, got.x, got.y, got.v, got.w) == (t, x, y, v, w)
    assert math.remainder(got.theta - theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_odometry_follows_rep105_frames():
    msg = adapters.odometry_msg(5, 1.0, 2.0, 0.3, 0.4, 0.1)
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (0.4, 0.1)


def test_reused_message_is_refilled():
    msg = Odometry()
    first = adapters.odometry_msg(1, 1.0, 0.0, 0.0, 0.0, 0.0, out=msg)
    second = adapters.odometry_msg(2, 5.0, 0.0, 0.0, 0.0, 0.0, out=msg)
    assert first is second is msg and msg.pose.pose.position.x == 5.0


@pytest.mark.parametrize("field, value, reason", [
    ("x", math.nan, "non-finite odometry"),
    ("v", math.inf, "non-finite odometry"),
    ("qw", 2.0, "not a rotation"),
    ("qz", math.nan, "non-finite quaternion"),
], ids=["nan-x", "inf-v", "non-unit-q", "nan-q"])
def test_unusable_odometry_is_refused_with_the_reason(field, value, reason):
    msg = adapters.odometry_msg(1, 0.0, 0.0, 0.0, 0.0, 0.0)
    target = {"x": msg.pose.pose.position, "v": msg.twist.twist.linear,
              "qw": msg.pose.pose.orientation, "qz": msg.pose.pose.orientation}[field]
    setattr(target, {"x": "x", "v": "x", "qw": "w", "qz": "z"}[field], value)
    with pytest.raises(adapters.BadMessage, match=reason):
        adapters.odometry_from_msg(msg)


def test_twist_and_twist_stamped():
    plain = adapters.twist_msg(0.5, -0.2)
    stamped = adapters.twist_msg(0.5, -0.2, stamped=True, stamp_ns=3_000_000_001)
    assert isinstance(plain, Twist) and isinstance(stamped, TwistStamped)
    assert adapters.twist_from_msg(plain) == (0.5, -0.2, None)
    assert adapters.twist_from_msg(stamped) == (0.5, -0.2, 3_000_000_001)
    assert stamped.header.frame_id == "base_link"


def test_path_round_trip_with_absolute_stamps():
    stamps = [10_000_000_000 + k * 20_000_000 for k in range(5)]
    msg = adapters.path_msg(stamps, [0, 1, 2, 3, 4], [0] * 5, [0.0] * 5)
    path = adapters.path_from_msg(msg)
    assert (path.start_ns, path.end_ns, path.size) == (stamps[0], stamps[-1], 5)
    assert not path.relative and path.frame_id == "odom"


def test_path_from_zero_is_relative():
    msg = adapters.path_msg([0, 20_000_000], [0, 0.01], [0, 0], [0.0, 0.0], frame_id="map")
    for path in (adapters.path_from_msg(msg), adapters.path_from_cdr(serialize_message(msg))):
        assert (path.start_ns, path.end_ns, path.relative) == (0, 20_000_000, True)
        assert path.frame_id == "map"


@pytest.mark.parametrize("stamps, reason", [([], "empty"), ([5, 5], "do not increase")],
                         ids=["empty", "repeated"])
def test_unusable_path_is_refused(stamps, reason):
    msg = adapters.path_msg(stamps, [0.0] * len(stamps), [0.0] * len(stamps), [0.0] * len(stamps))
    with pytest.raises(adapters.BadMessage, match=reason):
        adapters.path_from_msg(msg)


def test_path_with_a_bad_quaternion_names_the_pose():
    msg = adapters.path_msg([1, 2, 3], [0, 1, 2], [0, 0, 0], [0.0, 0.0, 0.0])
    msg.poses[1].pose.orientation.w = 0.0
    with pytest.raises(adapters.BadMessage, match="pose 1"):
        adapters.path_from_msg(msg)


def test_controller_state_is_labelled_with_its_fields():
    values = list(range(len(adapters.STATE_FIELDS)))
    msg = adapters.controller_state_msg(values)
    assert msg.layout.dim[0].label == ",".join(adapters.STATE_FIELDS)
    assert adapters.controller_state_from_msg(msg) == dict(zip(adapters.STATE_FIELDS, values,
                                                               strict=True))


def test_diagnostics_values_read_back():
    msg = adapters.diagnostics_msg(0, "controller: x", "WARN", "hello",
                                   {"a": 1.5, "flag": True, "kind": "stsmc"})
    values = adapters.diagnostics_values(msg, "controller")
    assert values["a"] == 1.5 and values["flag"] == "True" and values["kind"] == "stsmc"
    assert values["_level"] == 1 and values["_message"] == "hello"
