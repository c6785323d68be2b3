"""Plans in the map frame, end to end: FollowPath goals whose path is in ``map`` while the
controller tracks in ``odom``, with ``map -> odom`` from the test process on ``/tf_static``
and ``/tf`` (tf2_msgs/TFMessage, the stand-in of scripts/build-test-interfaces), against the
simulator (which broadcasts ``odom -> base_link`` on ``/tf``), the controller and the
reference node as processes over DDS (sim time, lockstep; the rig of
``test_ros_follow_path``).

``map -> odom`` is 30 degrees and a 2 m offset, as a localiser's correction would be; mid-run
it moves by 5 cm on ``/tf`` once, sideways to the robot's leg. The robot must end within the
goal tolerance of the plan's end *in map* (as the newest transform puts it), with every
command within the controller's rate limits and the reference without a jump; with no
transform the goal ends ``TF_ERROR`` after ``tf_timeout`` and the robot does not move; bad
transforms are refused and counted by the reference node, and do not move the robot.
Without tf2_msgs at all (checked in this process) a plan in another frame is ``TF_ERROR``,
with the one line that says why."""

from __future__ import annotations

import math
import re
import sys
import time

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from test_ros_follow_path import GOAL_XY, LIMITS, SPEED_UP, Rig, _check_commands

from dwmr_stsmc.core.geometry import Transform2D, yaw_to_quaternion
from dwmr_stsmc.ros.nodes.follow_logic import FOLLOW_PARAMETERS
from dwmr_stsmc.ros.nodes.plan_frames import TF_PARAMETERS
from dwmr_stsmc.ros.wire import adapters, qos
from support.defaults import ACCEL_V, ACCEL_W, PERIOD
from support.nav2 import plan_msg, skip_without_nav2_msgs

MAP_ODOM = Transform2D(2.0, 0.0, math.radians(30.0))   # odom in map
SHIFT = 0.05                                            # m: the one correction on /tf
TF_TIMEOUT = TF_PARAMETERS["tf_timeout"].default
FEEDBACK = FOLLOW_PARAMETERS["feedback_period"].default
# A static broadcaster's QoS (tf2_ros StaticBroadcasterQoS: depth 1, transient-local).
STATIC_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _tf_msg(parent, child, tf: Transform2D, stamp_ns: int = 0, *, quat=None, x=None):
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    ts = TransformStamped()
    ts.header.frame_id, ts.child_frame_id = parent, child
    ts.header.stamp.sec, ts.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    ts.transform.translation.x = tf.x if x is None else x
    ts.transform.translation.y = tf.y
    q = yaw_to_quaternion(tf.yaw) if quat is None else quat
    (ts.transform.rotation.x, ts.transform.rotation.y, ts.transform.rotation.z,
     ts.transform.rotation.w) = q
    return TFMessage(transforms=[ts])


class TfRig(Rig):
    """The follow_path rig with publishers of /tf_static and /tf in the test process."""

    def __init__(self, tmp_path) -> None:
        super().__init__(tmp_path)
        if self.nav2_missing is not None:
            return
        from tf2_msgs.msg import TFMessage

        self.static_pub = self.probe.publisher("/tf_static", TFMessage, STATIC_QOS)
        self.tf_pub = self.probe.publisher("/tf", TFMessage, qos.TF)
        # The reference node's subscriptions matched (the simulator's /tf has its own).
        assert self.probe.spin_until(lambda: self.static_pub.get_subscription_count() >= 1
                                     and self.tf_pub.get_subscription_count() >= 1, 30.0), \
            self.run.logs()

    def sim_ns(self) -> int:
        """The newest sim time the probe has seen (it may lag the lockstep)."""
        return adapters.time_to_ns(self.truth.last.header.stamp)

    def log_since(self, at: int) -> str:
        return self.ref.log_text()[at:]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    rig = TfRig(tmp_path_factory.mktemp("follow_path_tf"))
    yield rig
    rig.close()


@pytest.fixture
def action(rig):
    skip_without_nav2_msgs(rig.nav2_missing)


needs_action = pytest.mark.usefixtures("action")


def _in_map(rig, odom_points, tf=MAP_ODOM) -> np.ndarray:
    return tf.apply(odom_points)


def _no_motion(rig, since_ns: int) -> None:
    cmds = rig.commands(since_ns)
    moving = cmds[np.any(cmds[:, 1:] != 0.0, axis=1)]
    tw = rig.truth.last.twist.twist
    print(f"{len(cmds)} commands since, {len(moving)} not zero; robot at "
          f"{tw.linear.x:+.4f} m/s, {tw.angular.z:+.4f} rad/s")
    assert len(cmds) >= 3 and len(moving) == 0, moving[:5]
    assert abs(tw.linear.x) < 1e-3 and abs(tw.angular.z) < 1e-3


@needs_action
def test_a_plan_in_map_without_a_transform_ends_tf_error_after_the_timeout_without_motion(rig):
    """(First in the module: nothing has published map -> odom yet.)"""
    from action_msgs.msg import GoalStatus

    rig.settle()
    at = len(rig.ref.log_text())
    plan = plan_msg(_in_map(rig, rig.on_robot([[0.0, 0.0], [2.0, 0.0]])), frame="map")
    since = time.time_ns()
    answer = rig.result(rig.send(plan))
    waited_wall = (time.time_ns() - since) * 1e-9
    # The node's own count, on its clock (sim time): from the goal to the refusal.
    waited_sim = float(re.search(r"\(waited ([0-9.]+) s\)", answer.result.error_msg).group(1))
    rig.probe.spin_for(0.5)
    print(f"no transform: status {answer.status}, error_code {answer.result.error_code}: "
          f"{answer.result.error_msg}; answered {waited_sim:.3f} s (sim) / {waited_wall:.3f} s "
          f"(wall) after the goal was sent; tf_timeout {TF_TIMEOUT} s")
    assert answer.status == GoalStatus.STATUS_ABORTED
    assert answer.result.error_code == rig.FollowPath.Result.TF_ERROR
    assert f"no transform from 'map' to 'odom' within tf_timeout {TF_TIMEOUT:g} s" \
        in answer.result.error_msg
    assert "frame 'map' is not in the tree" in answer.result.error_msg
    # Not before the timeout; after it, within the feedback period that looks, and what a
    # node starved on a shared machine takes to run its timer (0.8 s of sim time seen with
    # two other suites running: 0.4 s of wall time at SPEED_UP). The lockstep runs at most
    # SPEED_UP x real time.
    assert TF_TIMEOUT <= waited_sim <= TF_TIMEOUT + FEEDBACK + 1.0
    assert waited_wall >= TF_TIMEOUT / SPEED_UP * 0.9
    assert "waiting up to 0.3 s (tf_timeout)" in rig.log_since(at)
    _no_motion(rig, since)


def _straight_left(theta: float) -> np.ndarray:
    return np.array([-math.sin(theta), math.cos(theta)])


@needs_action
def test_a_plan_in_map_is_followed_to_its_end_in_map_through_a_correction_without_a_step(rig):
    from action_msgs.msg import GoalStatus

    rig.settle()
    rig.static_pub.publish(_tf_msg("map", "odom", MAP_ODOM))
    at = len(rig.ref.log_text())
    x0, y0, th0 = rig.pose()
    odom_pts = rig.on_robot([[0.0, 0.0], [6.0, 0.0], [6.0, 2.5]])
    map_pts = _in_map(rig, odom_pts)
    rig.probe.spin_for(0.3)          # the static transform delivered (transient-local)
    since = time.time_ns()
    handle = rig.send(plan_msg(map_pts, frame="map"))
    # Mid-way along the first leg, map -> odom moves by SHIFT: the plan, in odom, to the
    # robot's left (m in map shifts odom points by -R(-30 deg) m).
    assert rig.probe.spin_until(lambda: math.hypot(rig.pose()[0] - x0, rig.pose()[1] - y0) > 1.8,
                                60.0, check=rig.run.nodes.check_alive), rig.run.logs()
    s_odom = SHIFT * _straight_left(th0)
    c, s = math.cos(MAP_ODOM.yaw), math.sin(MAP_ODOM.yaw)
    m = -np.array([c * s_odom[0] - s * s_odom[1], s * s_odom[0] + c * s_odom[1]])
    moved = Transform2D(MAP_ODOM.x + m[0], MAP_ODOM.y + m[1], MAP_ODOM.yaw)
    corrected_at = time.time_ns()
    rig.tf_pub.publish(_tf_msg("map", "odom", moved, rig.sim_ns()))
    answer = rig.result(handle)
    rig.settle()
    log = rig.log_since(at)
    print("\n".join(ln for ln in log.splitlines() if "tf" in ln or "from 'map'" in ln))
    assert answer.status == GoalStatus.STATUS_SUCCEEDED, answer.result.error_msg
    assert "moved the remaining plan by 50.0 mm" in log
    # Where the robot ended, in map as the newest transform has it, and as the first.
    x, y, th = rig.pose()
    end_map = moved.apply([[x, y]])[0]
    dist = math.hypot(*(end_map - map_pts[-1]))
    stale = math.hypot(*(MAP_ODOM.apply([[x, y]])[0] - map_pts[-1]))
    print(f"map plan: the robot ended {dist * 1e3:.2f} mm from the plan's end in map "
          f"(goal_xy_tolerance {GOAL_XY * 1e3:.0f} mm); {stale * 1e3:.1f} mm from where the "
          "first transform put it")
    assert dist < GOAL_XY
    assert stale > SHIFT * 0.6          # it did follow the correction
    # The command: within the rate limits throughout, and no step at the correction.
    cmds = rig.commands(since)
    step = _check_commands(cmds, "map plan")
    dw = np.abs(np.diff(cmds[:, 2]))
    assert dw.max() <= ACCEL_W * PERIOD * 1.01
    after = cmds[(cmds[:, 0] >= corrected_at) & (cmds[:, 0] <= corrected_at + 3e9 / SPEED_UP)]
    before = cmds[(cmds[:, 0] < corrected_at) & (cmds[:, 0] >= corrected_at - 3e9 / SPEED_UP)]
    dv_a, dw_a = np.abs(np.diff(after[:, 1])).max(), np.abs(np.diff(after[:, 2])).max()
    dv_b, dw_b = np.abs(np.diff(before[:, 1])).max(), np.abs(np.diff(before[:, 2])).max()
    print(f"map plan: largest command step in the 3 s (sim) after the correction: v "
          f"{dv_a * 1e3:.2f} mm/s, w {dw_a * 1e3:.2f} mrad/s (before it: {dv_b * 1e3:.2f} mm/s, "
          f"{dw_b * 1e3:.2f} mrad/s); the rate limits per tick {ACCEL_V * PERIOD * 1e3:.0f} "
          f"mm/s, {ACCEL_W * PERIOD * 1e3:.0f} mrad/s; largest step of v overall "
          f"{step * 1e3:.2f} mm/s")
    assert dv_a <= 0.5 * ACCEL_V * PERIOD and dw_a <= 0.5 * ACCEL_W * PERIOD
    # The reference: no jump in pose or speed, the tracking error small.
    refs = rig.references(since)
    dt = np.diff(refs[:, 0]) * 1e-9
    jump = np.hypot(np.diff(refs[:, 1]), np.diff(refs[:, 2]))
    ok = (dt > 1e-4) & (dt < 1.5 * PERIOD)
    dv_ref = np.abs(np.diff(refs[:, 4]))[ok]
    e = rig.errors(since)
    # Beyond what v_max covers between two samples: the splice's own offset (the node's
    # idea of when the controller started a relative reference, a few mm), never the 5 cm
    # of the correction.
    excess = jump[ok] - LIMITS["v_max"] * dt[ok]
    print(f"map plan: reference step max {jump[ok].max() * 1e3:.2f} mm per tick, at most "
          f"{excess.max() * 1e3:.2f} mm beyond v_max; speed step max {dv_ref.max() * 1e3:.2f} "
          f"mm/s per tick; tracking error max {e.max() * 1e3:.2f} mm")
    assert excess.max() <= 0.2 * SHIFT
    assert dv_ref.max() <= LIMITS["a_max"] * PERIOD * 1.5 + 1e-3
    assert e.max() < 0.02


@needs_action
def test_bad_transforms_are_refused_and_counted_and_do_not_move_the_robot(rig):
    """NaN and zero-norm rotations, a transform older than the one held, and a second
    publisher giving odom another parent: each refused in the reference node's log with
    its count; the robot stays still, and a plan in map then ends where the good transform
    puts it."""
    from action_msgs.msg import GoalStatus
    from tf2_msgs.msg import TFMessage

    rig.settle()
    at = len(rig.ref.log_text())
    since = time.time_ns()
    held = Transform2D(MAP_ODOM.x, MAP_ODOM.y, MAP_ODOM.yaw)
    rig.static_pub.publish(_tf_msg("map", "odom", held))     # /tf's newer one is held: see
    rig.probe.spin_for(0.3)
    now = rig.sim_ns()
    rig.tf_pub.publish(_tf_msg("map", "odom", held, now + 1))   # the newest, held
    far = Transform2D(held.x + 1.0, held.y, held.yaw)
    bad = [_tf_msg("map", "odom", held, now + 2, quat=(0.0, 0.0, math.nan, 1.0)),
           _tf_msg("map", "odom", held, now + 3, quat=(0.0, 0.0, 0.0, 0.0)),
           _tf_msg("map", "odom", far, now - 2_000_000_000)]          # older than the held
    for msg in bad:
        rig.tf_pub.publish(msg)
    second = rig.probe.publisher("/tf", TFMessage, qos.TF)
    assert rig.probe.spin_until(lambda: second.get_subscription_count() >= 1, 20.0)
    second.publish(_tf_msg("world", "odom", far, now + 4))
    reasons = ["a non-finite value", "a quaternion of norm 0,", "older (",
               "'odom' already has the parent 'map'"]
    assert rig.probe.spin_until(lambda: all(r in rig.log_since(at) for r in reasons), 20.0), \
        rig.log_since(at)
    lines = [ln for ln in rig.log_since(at).splitlines() if "refused:" in ln]
    print("\n".join(lines))
    assert len(lines) == 4 and all("(1 refused for this reason)" in ln for ln in lines)
    rig.probe.spin_for(0.3)
    _no_motion(rig, since)
    # The good transform is the one in use; a move within retransform_distance mid-run
    # (1 cm) is left alone.
    odom_pts = rig.on_robot([[0.0, 0.0], [1.5, 0.0]])
    map_pts = _in_map(rig, odom_pts, held)
    x0, y0, _ = rig.pose()
    handle = rig.send(plan_msg(map_pts, frame="map"))
    assert rig.probe.spin_until(lambda: math.hypot(rig.pose()[0] - x0, rig.pose()[1] - y0) > 0.4,
                                60.0, check=rig.run.nodes.check_alive), rig.run.logs()
    small = Transform2D(held.x + 0.01, held.y, held.yaw)
    rig.tf_pub.publish(_tf_msg("map", "odom", small, rig.sim_ns() + 1_000_000_000))
    answer = rig.result(handle)
    rig.settle()
    x, y, _ = rig.pose()
    dist = math.hypot(*(held.apply([[x, y]])[0] - map_pts[-1]))
    moved = math.hypot(*(small.apply([[x, y]])[0] - map_pts[-1]))
    print(f"after the bad transforms: status {answer.status}; the robot ended "
          f"{dist * 1e3:.2f} mm from the plan's end in map as the good transform puts it, "
          f"{moved * 1e3:.2f} mm as the 1 cm move (below retransform_distance) does")
    assert answer.status == GoalStatus.STATUS_SUCCEEDED, answer.result.error_msg
    assert dist < GOAL_XY and moved < GOAL_XY
    assert "moved the remaining plan" not in rig.log_since(at)
    # A plan in the refused parent's frame: not connected, TF_ERROR, no motion.
    since = time.time_ns()
    answer = rig.result(rig.send(plan_msg(rig.on_robot([[0.0, 0.0], [1.0, 0.0]]),
                                          frame="world")))
    rig.probe.spin_for(0.5)
    print(f"a plan in 'world': {answer.result.error_msg}")
    assert answer.result.error_code == rig.FollowPath.Result.TF_ERROR
    assert "refused so far" in answer.result.error_msg
    _no_motion(rig, since)


def test_without_tf2_msgs_a_plan_in_another_frame_is_tf_error_in_one_line(monkeypatch, capfd):
    """In this process: tf2_msgs made unimportable, a reference node on a context of its
    own. A plan in odom is still followed; one in map is TF_ERROR, saying tf2_msgs is
    missing."""
    import rclpy
    import rclpy.parameter
    from rclpy.context import Context

    from dwmr_stsmc.ros.nodes.follow_logic import TF_ERROR, PlanError, RobotState
    from dwmr_stsmc.ros.nodes.reference import ReferenceNode
    from dwmr_stsmc.ros.process.rosenv import claim_domain_id, release_domain_id
    from dwmr_stsmc.ros.wire.adapters import plan_from_msg

    monkeypatch.setitem(sys.modules, "tf2_msgs", None)
    monkeypatch.setitem(sys.modules, "tf2_msgs.msg", None)
    domain = claim_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        node = ReferenceNode(context=context, parameter_overrides=[
            rclpy.parameter.Parameter("trajectory", value="none")])
        try:
            assert node._tf is None
            node.robot = RobotState(node._now(), 0.0, 0.0, 0.0, 0.0, 0.0)
            points = np.array([[0.0, 0.0], [1.0, 0.0]])
            assert node._start_any(plan_from_msg(plan_msg(points, frame="odom")), "plan",
                                   None) is not None
            with pytest.raises(PlanError) as err:
                node._start_any(plan_from_msg(plan_msg(points, frame="map")), "plan", None)
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        release_domain_id(domain)
    out = capfd.readouterr()
    print(f"without tf2_msgs: {err.value}")
    assert err.value.code == TF_ERROR
    assert "the plan is in frame 'map', not 'odom' (frame_id), and tf2_msgs is missing" \
        in str(err.value)
    assert "tf2_msgs is missing (not importable)" in out.err + out.out


def test_transforms_are_read_from_the_cdr_as_the_message_has_them():
    """The raw reader against rclpy's serialization: any frame ids (empty too), stamps and
    values, several transforms a message; bytes that are no TFMessage a ValueError."""
    from support.nav2 import require_nav2_msgs

    require_nav2_msgs()
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import serialize_message
    from tf2_msgs.msg import TFMessage

    from dwmr_stsmc.ros.nodes.tf_listener import transforms_from_cdr

    rng = np.random.default_rng(7)
    for _ in range(200):
        msgs, expect = [], []
        for _k in range(int(rng.integers(0, 5))):
            ts = TransformStamped()
            ts.header.frame_id = "m" * int(rng.integers(0, 10))
            ts.child_frame_id = "c/" * int(rng.integers(0, 6))
            ts.header.stamp.sec = int(rng.integers(-5, 2 ** 31 - 1))
            ts.header.stamp.nanosec = int(rng.integers(0, 10 ** 9))
            v = [float(x) for x in rng.normal(0.0, 100.0, 7)]
            t, r = ts.transform.translation, ts.transform.rotation
            t.x, t.y, t.z, r.x, r.y, r.z, r.w = v
            msgs.append(ts)
            expect.append((ts.header.frame_id, ts.child_frame_id,
                           ts.header.stamp.sec * 10 ** 9 + ts.header.stamp.nanosec, tuple(v)))
        assert transforms_from_cdr(serialize_message(TFMessage(transforms=msgs)),
                                   TFMessage) == expect
    good = serialize_message(TFMessage(transforms=[TransformStamped()]))
    for bad in (b"", good[:4], good[:-3], b"\x00\x01\x00\x00\xff\xff\xff\x7f"):
        with pytest.raises(ValueError, match="not a tf2_msgs/TFMessage"):
            transforms_from_cdr(bad, TFMessage)

