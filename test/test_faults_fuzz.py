"""Hypothesis fuzz of the message-to-core conversions (adapters) and of every controller.

Messages are built with arbitrary floats (NaN, infinities, huge and tiny values),
quaternions of any norm, stamps anywhere in their range, frame ids of any length. The
properties: a conversion either returns values the core can use (finite, a yaw in
[-pi, pi)) or raises :class:`BadMessage`; the fast CDR reading of a reference Path agrees
with the message route exactly; and no controller, fed anything finite, ever commands a
non-finite value or one beyond its limits -- nor does the controller node's loop, fed any
odometry at all. Seeded (``derandomize``) so that a run is repeatable.
"""

import math

import pytest
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message

from dwmr_stsmc.core.controllers import CONTROLLER_KINDS, PARAMETERS, make_controller
from dwmr_stsmc.core.errors import NonFiniteInputError
from dwmr_stsmc.core.geometry import TrackingError, yaw_to_quaternion
from dwmr_stsmc.core.timed_path import TimedPath
from dwmr_stsmc.core.trajectories import RefSample
from dwmr_stsmc.ros.nodes.control_loop import ControlLoop
from dwmr_stsmc.ros.params import controller_config
from dwmr_stsmc.ros.wire import adapters
from dwmr_stsmc.ros.wire import tick as wire
from dwmr_stsmc.ros.wire.adapters import BadMessage

FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
any_float = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
stamp_sec = st.integers(min_value=-2 ** 31, max_value=2 ** 31 - 1)
stamp_nsec = st.integers(min_value=0, max_value=2 ** 32 - 1)


def _odometry(x, y, qx, qy, qz, qw, v, w, sec, nsec) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    p = msg.pose.pose
    p.position.x, p.position.y = x, y
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
    return msg


# --- odometry ---------------------------------------------------------------------------

@FUZZ
@given(x=any_float, y=any_float, qx=any_float, qy=any_float, qz=any_float, qw=any_float,
       v=any_float, w=any_float, sec=stamp_sec, nsec=stamp_nsec)
def test_odometry_is_usable_or_refused(x, y, qx, qy, qz, qw, v, w, sec, nsec):
    msg = _odometry(x, y, qx, qy, qz, qw, v, w, sec, nsec)
    values = (x, y, qx, qy, qz, qw, v, w)
    norm = math.sqrt(sum(q * q for q in (qx, qy, qz, qw))) if all(map(math.isfinite, values)) \
        else math.nan
    try:
        sample = adapters.odometry_from_msg(msg)
    except BadMessage:
        assert not (math.isfinite(norm) and abs(norm - 1.0) <= adapters.QUATERNION_TOLERANCE)
        return
    assert all(map(math.isfinite, values)) and abs(norm - 1.0) <= adapters.QUATERNION_TOLERANCE
    assert sample.t_ns == sec * 1_000_000_000 + nsec
    assert (sample.x, sample.y, sample.v, sample.w) == (x, y, v, w)
    assert -math.pi <= sample.theta <= math.pi


@FUZZ
@given(x=any_float, y=any_float, qx=any_float, qy=any_float, qz=any_float, qw=any_float,
       v=any_float, w=any_float, sec=stamp_sec, nsec=stamp_nsec,
       frame=st.text(max_size=12), child=st.text(max_size=12))
def test_odometry_read_in_place_equals_the_message_route(x, y, qx, qy, qz, qw, v, w, sec,
                                                         nsec, frame, child):
    """The controller's raw odometry reader (struct, where the fields lie) and the message
    route give the same sample, or the same refusal."""
    msg = _odometry(x, y, qx, qy, qz, qw, v, w, sec, nsec)
    msg.header.frame_id, msg.child_frame_id = frame, child
    fast = _convert(wire.odometry_from_cdr, serialize_message(msg))
    slow = _convert(adapters.odometry_from_msg, msg)
    if isinstance(slow, BadMessage):
        assert isinstance(fast, BadMessage) and str(fast) == str(slow)
    else:
        assert fast == slow


@FUZZ
@given(data=st.binary(max_size=800))
def test_arbitrary_bytes_as_odometry_are_refused_or_usable(data):
    result = _convert(wire.odometry_from_cdr, data)
    assert isinstance(result, (BadMessage, adapters.OdomSample))


@FUZZ
@given(yaw=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_yaw_survives_the_quaternion_round_trip(yaw):
    msg = _odometry(0.0, 0.0, *yaw_to_quaternion(yaw), 0.0, 0.0, 0, 0)
    theta = adapters.odometry_from_msg(msg).theta
    assert math.cos(theta - yaw) == pytest.approx(1.0, abs=1e-9)


@FUZZ
@given(t_ns=st.integers(min_value=0, max_value=2 ** 62), x=finite, y=finite,
       yaw=st.floats(min_value=-100.0, max_value=100.0, allow_nan=False), v=finite, w=finite)
def test_odometry_message_round_trips(t_ns, x, y, yaw, v, w):
    back = adapters.odometry_from_msg(adapters.odometry_msg(t_ns, x, y, yaw, v, w))
    assert (back.t_ns, back.x, back.y, back.v, back.w) == (t_ns, x, y, v, w)
    assert math.cos(back.theta - yaw) == pytest.approx(1.0, abs=1e-9)


@FUZZ
@given(v=any_float, w=any_float, stamped=st.booleans(),
       t_ns=st.integers(min_value=0, max_value=2 ** 62))
def test_command_round_trips_bit_for_bit(v, w, stamped, t_ns):
    msg = adapters.twist_msg(v, w, stamped=stamped, stamp_ns=t_ns)
    assert isinstance(msg, TwistStamped if stamped else Twist)
    back_v, back_w, stamp = adapters.twist_from_msg(msg)
    assert (math.isnan(back_v) and math.isnan(v)) or back_v == v
    assert (math.isnan(back_w) and math.isnan(w)) or back_w == w
    assert stamp == (t_ns if stamped else None)


@FUZZ
@given(v=any_float, w=any_float, stamped=st.booleans(),
       t_ns=st.integers(min_value=0, max_value=2 ** 62),
       frame=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/", max_size=12))
def test_raw_command_reader_and_the_message_route_agree(v, w, stamped, t_ns, frame):
    """The simulator's raw command reader (struct, where the fields lie) gives what the
    message route gives, for every frame_id length (the twist's alignment moves)."""
    msg = adapters.twist_msg(v, w, stamped=stamped, stamp_ns=t_ns, frame_id=frame)
    fast = wire.twist_from_cdr(serialize_message(msg), stamped)
    slow = adapters.twist_from_msg(msg)
    assert str(fast) == str(slow)       # (nan == nan as text)


@FUZZ
@given(data=st.binary(max_size=200), stamped=st.booleans())
def test_arbitrary_bytes_as_a_command_are_refused_or_read(data, stamped):
    try:
        v, w, stamp = wire.twist_from_cdr(data, stamped)
    except BadMessage:
        return
    assert isinstance(v, float) and isinstance(w, float)
    assert (stamp is None) != stamped


@FUZZ
@given(t_ns=st.integers(min_value=0, max_value=2 ** 31 * 10 ** 9 - 1))
def test_clock_reader_reads_what_rclpy_serializes(t_ns):
    """The recorder's /clock reader (for its log times) reads rclpy's bytes and the
    simulator's patched ones alike."""
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 10 ** 9)
    assert wire.clock_from_cdr(serialize_message(msg)) == t_ns
    assert wire.ClockCdr()(t_ns) == serialize_message(msg)


@FUZZ
@given(data=st.binary(max_size=40))
def test_arbitrary_bytes_as_a_clock_are_refused_or_read(data):
    try:
        t_ns = wire.clock_from_cdr(data)
    except BadMessage:
        return
    assert len(data) == 12 and isinstance(t_ns, int)


# --- the reference Path ------------------------------------------------------------------

frame_ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/", max_size=12)
pose_values = st.one_of(moderate, any_float)


@st.composite
def paths(draw):
    """Paths of 0-40 poses: stamps increasing or not, any frame ids, any pose values."""
    n = draw(st.integers(min_value=0, max_value=40))
    msg = Path()
    msg.header.frame_id = draw(frame_ids)
    msg.header.stamp.sec = draw(st.integers(min_value=0, max_value=2 ** 31 - 1))
    same_frame = draw(st.booleans())
    frame = draw(frame_ids)
    increasing = draw(st.booleans())
    t_ns = draw(st.integers(min_value=0, max_value=10 ** 12))
    poses = []
    for _ in range(n):
        pose = PoseStamped()
        pose.header.frame_id = frame if same_frame else draw(frame_ids)
        t_ns = (t_ns + draw(st.integers(min_value=1, max_value=10 ** 9)) if increasing
                else draw(st.integers(min_value=0, max_value=10 ** 12)))
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        pose.pose.position.x = draw(pose_values)
        pose.pose.position.y = draw(pose_values)
        pose.pose.position.z = draw(pose_values)
        if draw(st.booleans()):
            yaw = draw(st.floats(min_value=-10.0, max_value=10.0))
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        else:
            q = pose.pose.orientation
            q.x, q.y, q.z, q.w = (draw(pose_values) for _ in range(4))
        poses.append(pose)
    msg.poses = poses
    return msg


def _convert(fn, *args):
    try:
        return fn(*args)
    except BadMessage as err:
        return err


@FUZZ
@given(msg=paths())
def test_path_read_in_place_equals_the_message_route(msg):
    data = serialize_message(msg)
    fast = _convert(adapters.path_from_cdr, data)
    slow = _convert(adapters.path_from_msg, deserialize_message(data, Path))
    if isinstance(slow, BadMessage):
        assert isinstance(fast, BadMessage) and str(fast) == str(slow)
        return
    assert isinstance(fast, TimedPath), fast
    assert fast.stamps_ns.tolist() == slow.stamps_ns.tolist()
    assert fast.x.tolist() == slow.x.tolist() and fast.y.tolist() == slow.y.tolist()
    assert fast.theta == pytest.approx(slow.theta, abs=1e-12)
    assert fast.direction == slow.direction
    assert (fast.frame_id, fast.relative) == (slow.frame_id, slow.relative)


@FUZZ
@given(data=st.binary(max_size=400))
def test_arbitrary_bytes_as_a_path_are_refused_or_usable(data):
    result = _convert(adapters.path_from_cdr, data)
    if isinstance(result, TimedPath):
        assert result.size >= 1 and all(map(math.isfinite, result.x)) \
            and all(map(math.isfinite, result.theta))


@FUZZ
@given(msg=paths())
def test_truncated_path_bytes_are_refused_or_usable(msg):
    data = serialize_message(msg)
    for cut in (len(data) - 1, len(data) // 2, 12):
        if 0 < cut < len(data):
            result = _convert(adapters.path_from_cdr, data[:cut])
            assert isinstance(result, (BadMessage, TimedPath))


# --- controller_state and diagnostics -----------------------------------------------------

@FUZZ
@given(values=st.lists(any_float, min_size=len(adapters.STATE_FIELDS),
                       max_size=len(adapters.STATE_FIELDS)))
def test_controller_state_round_trips_by_name(values):
    msg = adapters.controller_state_msg(values)
    back = adapters.controller_state_from_msg(deserialize_message(serialize_message(msg),
                                                                  type(msg)))
    assert list(back) == list(adapters.STATE_FIELDS)
    assert all((math.isnan(a) and math.isnan(b)) or a == b
               for a, b in zip(back.values(), values, strict=True))


# --- every controller ---------------------------------------------------------------------

def _gains(draw, kind):
    """Any gains PARAMETERS accepts (positive where the paper needs them), k2 either sign."""
    params = {}
    for name, spec in PARAMETERS.items():
        if spec.choices:
            params[name] = draw(st.sampled_from(spec.choices))
        elif isinstance(spec.default, bool):
            params[name] = draw(st.booleans())
        else:
            value = draw(st.floats(min_value=spec.low, max_value=spec.high))
            if name == "k2" and abs(value) < 1e-6:
                value = 1e-6
            params[name] = value
    return params


# Any finite value, the overflowing ends (a gain times 1e308 is infinite) drawn often.
big = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                st.sampled_from([1.7e308, -1.7e308, 1e300, -1e300, 5e-324, -0.0]))


@FUZZ
@given(data=st.data(), kind=st.sampled_from(CONTROLLER_KINDS))
def test_every_controller_commands_finite_values_within_its_limits(data, kind):
    """Finite input: a finite command within the limits, of the sign of its raw value
    (or NonFiniteInputError when the law's terms overflow against each other)."""
    params = _gains(data.draw, kind)
    ctrl = make_controller(kind, **params)
    for _ in range(data.draw(st.integers(min_value=1, max_value=20))):
        err = TrackingError(data.draw(big), data.draw(big),
                            data.draw(st.floats(min_value=-4.0, max_value=4.0)))
        ref = RefSample(0.0, 0.0, 0.0, 0.0, data.draw(big), data.draw(big), data.draw(finite),
                        data.draw(finite))
        try:
            out = ctrl.step(err, ref, data.draw(st.floats(min_value=0.0, max_value=10.0)))
        except NonFiniteInputError:
            ctrl.reset()        # what the controller node does on a stop
            continue
        assert math.isfinite(out.v) and abs(out.v) <= params["v_max"], out
        assert math.isfinite(out.w) and abs(out.w) <= params["w_max"], out
        assert out.v * out.v_raw >= 0.0 and out.w * out.w_raw >= 0.0, out
        assert math.isfinite(out.int_v) and math.isfinite(out.int_w), out


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@pytest.mark.parametrize("x_e", [1.7e308, -1.7e308], ids=["far-behind", "far-ahead"])
def test_overflowing_error_saturates_towards_the_reference(kind, x_e):
    """k1 x_e overflows: the command is the limit in the error's direction, never +v_max
    for both (a NaN clipped by max/min was +v_max)."""
    out = make_controller(kind, k1=100.0, feedforward="none").step(
        TrackingError(x_e, 0.0, 0.0), RefSample(0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0), 0.015)
    assert math.copysign(1.0, out.v) == math.copysign(1.0, x_e) and abs(out.v) > 0.0


@FUZZ
@given(kind=st.sampled_from(CONTROLLER_KINDS),
       err=st.tuples(any_float, any_float, any_float), v_r=any_float, w_r=any_float,
       dt=any_float)
def test_every_controller_refuses_non_finite_input(kind, err, v_r, w_r, dt):
    ctrl = make_controller(kind)
    ref = RefSample(0.0, 0.0, 0.0, 0.0, v_r, w_r, 0.0, 0.0)
    if all(map(math.isfinite, (*err, v_r, w_r, dt))) and dt >= 0.0:
        return
    with pytest.raises(NonFiniteInputError):
        ctrl.step(TrackingError(*err), ref, dt)


# The configured frames mostly, sometimes others (refused).
FRAMES = [("odom", "base_link")] * 3 + [("map", "base_link"), ("odom", "")]


@FUZZ
@given(data=st.data(), kind=st.sampled_from(CONTROLLER_KINDS))
def test_controller_loop_commands_finite_values_within_limits_for_any_odometry(data, kind):
    """The node's decisions (ControlLoop) fed odometry of any content and stamp, ticks at
    any spacing, with dist_stop on or off."""
    from dwmr_stsmc.core.timed_path import sample_times, sample_trajectory
    from dwmr_stsmc.core.trajectories import make_trajectory

    config = controller_config({"controller": kind,
                                "dist_stop": data.draw(st.sampled_from([0.0, 1.0]))})
    loop = ControlLoop(config)
    traj = make_trajectory(data.draw(st.sampled_from(["C1", "C2", "line", "figure8"])))
    times = sample_times(traj, horizon=30.0)
    x, y, yaw = sample_trajectory(traj, times)
    start = 10 ** 12
    loop.set_reference(TimedPath(times + start, x, y, yaw))
    t = start + data.draw(st.integers(min_value=-10 ** 9, max_value=31 * 10 ** 9))
    for _ in range(data.draw(st.integers(min_value=1, max_value=30))):
        if data.draw(st.booleans()):
            odom = adapters.OdomSample(t + data.draw(st.integers(-10 ** 9, 10 ** 9)),
                                       data.draw(big), data.draw(big),
                                       data.draw(st.floats(-10.0, 10.0)),
                                       data.draw(big), data.draw(big),
                                       *data.draw(st.sampled_from(FRAMES)))
            loop.on_odometry(odom, t)
        t += data.draw(st.integers(min_value=0, max_value=10 ** 9))
        tick = loop.tick(t)
        assert math.isfinite(tick.v) and abs(tick.v) <= PARAMETERS["v_max"].default, tick
        assert math.isfinite(tick.w) and abs(tick.w) <= PARAMETERS["w_max"].default, tick
