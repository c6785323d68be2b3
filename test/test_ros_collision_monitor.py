"""The controller node hears nav2's collision_monitor state (nav2_msgs/CollisionMonitorState on
``collision_monitor_state``, reliable and volatile as the monitor publishes it): STOP holds the
reference at once (``HELD`` on ``/diagnostics``, ``collision_monitor`` naming the state), an
action type nav2 does not define is refused and counted with the state in force kept, and
DO_NOTHING lets the robot, which follows its commands, be released. Real nodes over DDS
(wall time); nothing here stops the simulated robot, so the release is seen at once.
"""

import pytest

from dwmr_stsmc.ros.wire import qos
from support.nav2 import provide_nav2_msgs, skip_without_nav2_msgs
from support.nodes import start_pose
from support.watch import Watch


@pytest.fixture(scope="module")
def nav2_missing():
    """nav2_msgs importable here and in the nodes (module scope: before ``ros_run`` makes
    their environment), or why not."""
    return provide_nav2_msgs()


def test_a_monitor_stop_holds_a_bad_state_is_counted_and_do_nothing_releases(
        nav2_missing, ros_run):
    skip_without_nav2_msgs(nav2_missing)
    from nav2_msgs.msg import CollisionMonitorState

    ros_run.start("controller")
    watch = Watch(ros_run.probe)
    ros_run.start("reference", params={"trajectory": "C1"})
    ros_run.start("simulator", params=start_pose("C1"))
    probe = ros_run.probe
    assert ros_run.spin_until(watch.moving, 30.0), ros_run.logs()
    pub = probe.publisher("collision_monitor_state", CollisionMonitorState,
                          qos.COLLISION_MONITOR_STATE)
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)

    def diag_says(**wanted):
        return lambda: all(watch.last_diagnostics().get(k) == v for k, v in wanted.items())

    pub.publish(CollisionMonitorState(action_type=CollisionMonitorState.STOP,
                                      polygon_name="FootprintApproach"))
    assert probe.spin_until(diag_says(status="HELD", collision_monitor="STOP"), 5.0), \
        watch.last_diagnostics()
    pub.publish(CollisionMonitorState(action_type=9, polygon_name="x"))
    assert probe.spin_until(diag_says(collision_monitor_states_refused=1.0), 5.0), \
        watch.last_diagnostics()
    probe.spin_for(0.5)
    held = watch.last_diagnostics()
    assert held["status"] == "HELD" and held["collision_monitor"] == "STOP"
    assert held["ds_dt"] == 0.0
    pub.publish(CollisionMonitorState(action_type=CollisionMonitorState.DO_NOTHING))
    assert probe.spin_until(diag_says(status="TRACKING", collision_monitor="DO_NOTHING"), 5.0), \
        watch.last_diagnostics()
    released = watch.last_diagnostics()
    print(f"held with ds/dt {held['ds_dt']}, delay {held['delay_s']:.2f} s, "
          f"{held['collision_monitor_states_refused']:.0f} state refused; released: "
          f"{released['status']}, delay {released['delay_s']:.2f} s")
    assert released["delay_s"] > 0.4            # the reference waited while held
