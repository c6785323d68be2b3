"""The reference node as a process: a latched, time-stamped Path; republished on change."""

import numpy as np
import pytest
from nav_msgs.msg import Path

from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.wire import adapters
from dwmr_stsmc.ros.wire.qos import REFERENCE as LATCHED


def _received(ros_run, inbox, count=1):
    assert ros_run.spin_until(lambda: len(inbox) >= count, 20.0), "no reference path arrived"
    return adapters.path_from_msg(inbox.messages[count - 1])


def test_late_subscriber_gets_the_path_with_due_times(ros_run):
    ros_run.start("reference", params={"trajectory": "C2", "start_time": 100.0, "horizon": 20.0,
                                       "ramp_out": False})   # cut at the horizon, at speed
    ros_run.probe.spin_for(0.5)
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)  # after publication
    path = _received(ros_run, inbox)
    traj = make_trajectory("C2")
    t = 100_000_000_000 + 12_340_000_000
    got, want = path.sample(t), traj.sample(12.34)
    print(f"{path.size} poses from {path.start_ns * 1e-9} s to {path.end_ns * 1e-9} s")
    assert (path.start_ns, path.end_ns) == (100_000_000_000, 120_000_000_000)
    assert (got.x, got.y, got.v, got.w) == pytest.approx((want.x, want.y, want.v, want.w), abs=1e-6)


def test_start_time_zero_stamps_from_zero(ros_run):
    ros_run.start("reference", params={"trajectory": "line", "horizon": 5.0, "ramp_out": False})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    stamps = [adapters.time_to_ns(p.header.stamp) for p in _received_msg(ros_run, inbox).poses]
    assert stamps[0] == 0 and stamps[-1] == 5_000_000_000
    assert np.all(np.diff(stamps) > 0)


def _received_msg(ros_run, inbox, count=1):
    assert ros_run.spin_until(lambda: len(inbox) >= count, 20.0), "no reference path arrived"
    return inbox.messages[count - 1]


@pytest.mark.parametrize("follow_plans", [True, False])
def test_parameter_change_republishes(ros_run, follow_plans):
    """Also with follow_plans false, where the node looks at its parameters only every
    IDLE_PAUSE_S."""
    ros_run.start("reference", params={"trajectory": "C1", "start_time": 10.0, "horizon": 10.0,
                                       "follow_plans": follow_plans})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    first = _received(ros_run, inbox)
    (result,) = ros_run.probe.set_parameters("reference", {"trajectory": "backward_circle"})
    assert result.successful
    second = _received(ros_run, inbox, 2)
    assert (first.direction, second.direction) == (1, -1)


@pytest.mark.parametrize("changes, reason", [
    ({"trajectory": "spiral"}, "unknown trajectory"),
    ({"trajectory": "csv", "file": "/nonexistent.csv"}, "cannot read"),
    ({"sample_period": 0.0}, "out of range"),
], ids=["unknown-shape", "missing-csv", "zero-period"])
def test_bad_change_is_refused_and_nothing_republished(ros_run, changes, reason):
    ros_run.start("reference", params={"horizon": 5.0})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    _received(ros_run, inbox)
    results = ros_run.probe.set_parameters("reference", changes, atomic=True)
    print(f"{changes}: {[r.reason for r in results]}")
    assert not results[0].successful and reason in results[0].reason
    ros_run.probe.spin_for(0.5)
    assert len(inbox) == 1


def test_bad_configuration_at_start_is_a_one_line_error(ros_run):
    node = ros_run.start("reference", params={"trajectory": "spiral"}, wait=False)
    assert node.wait(30.0) == 2
    text = node.log_text()
    assert "cannot start" in text and "unknown trajectory" in text and "Traceback" not in text


def test_csv_waypoints_are_published(ros_run, tmp_path):
    csv = tmp_path / "square.csv"
    csv.write_text("t,x,y\n0,0,0\n4,2,0\n8,2,2\n12,0,2\n")
    ros_run.start("reference", params={"trajectory": "csv", "file": str(csv),
                                       "start_time": 50.0})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    path = _received(ros_run, inbox)
    assert (path.start_ns, path.end_ns) == (50_000_000_000, 62_000_000_000)
    corner = path.sample(58_000_000_000)
    assert (corner.x, corner.y) == pytest.approx((2.0, 2.0), abs=1e-9)


def test_follow_plans_false_publishes_the_trajectory_and_reads_no_odometry(ros_run):
    ros_run.start("reference", params={"trajectory": "C1", "horizon": 5.0,
                                       "follow_plans": False})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    assert len(_received(ros_run, inbox).stamps_ns) > 100
    node = ros_run.probe.node
    names = {(i.node_name, i.topic_type) for topic in ("/odom", "/plan")
             for i in node.get_subscriptions_info_by_topic(topic)}
    assert ("reference", "nav_msgs/msg/Odometry") not in names and not names, names
    (result,) = ros_run.probe.set_parameters("reference", {"follow_plans": True})
    assert not result.successful      # start-up only


def test_follow_plans_false_without_a_trajectory_is_a_one_line_error(ros_run):
    node = ros_run.start("reference", params={"trajectory": "none", "follow_plans": False},
                         wait=False)
    assert node.wait(30.0) == 2
    text = node.log_text()
    assert "nothing to publish" in text and "Traceback" not in text
