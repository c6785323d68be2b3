"""Messages published as patched CDR bytes (dwmr_stsmc.ros.wire.patched, adapters.*Cdr) hold
exactly what the message builders build, for any values and frame ids."""

import math

import pytest
from geometry_msgs.msg import Twist, TwistStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.bag.decode import path_columns
from dwmr_stsmc.bag.state import STATE_FIELDS
from dwmr_stsmc.ros.wire import adapters
from dwmr_stsmc.ros.wire import tick as wire
from dwmr_stsmc.ros.wire.patched import PatchedMessage, TemplateError

FUZZ = settings(max_examples=300, deadline=None, derandomize=True)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
stamps = st.integers(min_value=0, max_value=(2 ** 31 - 1) * 10 ** 9 + 999_999_999)
frames = st.sampled_from(["odom", "", "map", "a_much_longer_frame_name/with/slashes"])


@FUZZ
@given(t=stamps, x=finite, y=finite, theta=st.floats(-10.0, 10.0), v=finite, w=finite,
       frame=frames, child=frames)
def test_odometry_bytes_hold_the_odometry_message(t, x, y, theta, v, w, frame, child):
    cdr = wire.OdometryCdr(frame_id=frame, child_frame_id=child)
    got = deserialize_message(cdr(t, x, y, theta, v, w), Odometry)
    assert got == adapters.odometry_msg(t, x, y, theta, v, w, frame_id=frame,
                                        child_frame_id=child)


@FUZZ
@given(v=finite, w=finite, t=stamps, stamped=st.booleans(), frame=frames)
def test_twist_bytes_hold_the_twist_message(v, w, t, stamped, frame):
    got = deserialize_message(wire.TwistCdr(stamped=stamped, frame_id=frame)(v, w, t),
                              TwistStamped if stamped else Twist)
    assert got == adapters.twist_msg(v, w, stamped=stamped, stamp_ns=t, frame_id=frame)


@FUZZ
@given(values=st.lists(st.floats(width=64), min_size=len(STATE_FIELDS),
                       max_size=len(STATE_FIELDS)))
def test_state_bytes_hold_the_state_message(values):
    got = deserialize_message(wire.StateCdr()(values), Float64MultiArray)
    want = adapters.controller_state_msg(values)
    assert got.layout == want.layout
    assert [math.isnan(a) and math.isnan(b) or a == b
            for a, b in zip(got.data, want.data, strict=True)] == [True] * len(values)



def test_state_bytes_refuse_a_row_of_the_wrong_length():
    """The bytes keep the last tick's values: a short row would publish some of them again,
    a long one would lose its last values."""
    cdr = wire.StateCdr()
    cdr([1.0] * len(STATE_FIELDS))
    for n in (len(STATE_FIELDS) - 1, len(STATE_FIELDS) + 1):
        with pytest.raises(ValueError, match="zip"):
            cdr([2.0] * n)

@settings(max_examples=120, deadline=None, derandomize=True)
@given(poses=st.lists(st.tuples(stamps, finite, finite, st.floats(-10.0, 10.0)), max_size=40),
       frame=st.sampled_from(["odom", "", "m", "map", "world", "odom_1", "world_12",
                              "a_much_longer_frame_name/with/slashes"]),
       stamp=stamps)
def test_path_bytes_hold_the_path_message(poses, frame, stamp):
    """Any number of poses (a template of three is repeated) in any frame (the strings set
    the padding): the bytes hold what adapters.path_msg builds."""
    cols = [list(c) for c in zip(*poses, strict=True)] or [[], [], [], []]
    got = deserialize_message(wire.path_cdr(*cols, frame_id=frame, stamp_ns=stamp), Path)
    assert got == adapters.path_msg(*cols, frame_id=frame, stamp_ns=stamp)


def test_a_long_path_in_bytes_reads_back_as_published():
    n = 15_001
    t = [10**9 + k * 20_000_000 for k in range(n)]
    x, y, yaw = [0.001 * k for k in range(n)], [0.0] * n, [0.0001 * k for k in range(n)]
    data = wire.path_cdr(t, x, y, yaw, frame_id="map", stamp_ns=5)
    assert len(data) == len(serialize_message(adapters.path_msg(t, x, y, yaw, frame_id="map")))
    cols = path_columns(data)
    assert cols.stamps_ns.tolist() == t and cols.x.tolist() == x and cols.frame_id == "map"


def test_clock_bytes_hold_the_time():
    got = deserialize_message(wire.ClockCdr()(1_797_000_000_123_456_789), Clock)
    assert (got.clock.sec, got.clock.nanosec) == (1_797_000_000, 123_456_789)


def test_a_field_that_is_not_there_is_refused():
    with pytest.raises(AttributeError):
        PatchedMessage(Twist(), {"v": ("linear.q", float)})


def test_a_field_of_the_wrong_kind_cannot_be_located():
    with pytest.raises(TemplateError, match="holds int"):
        PatchedMessage(Clock(), {"sec": ("clock.sec", float)})
