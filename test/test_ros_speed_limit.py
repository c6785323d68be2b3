"""Speed limits on the controller node over DDS: the ``speed_limit`` parameter and nav2's
``speed_limit`` topic (nav2_msgs/msg/SpeedLimit) slow the reference down instead of letting
it run ahead.

Real nodes (simulator, reference C1, controller) on the wall clock. The run tracks C1
undisturbed first, then under the limit: the commands stay within it, the error against the
slowed reference (the controller's own ``e``) stays within twice the undisturbed one, and
bad limits are refused, the last good one staying. Figures printed (``pytest -s``).
"""

import math
import time

import numpy as np
import pytest

from dwmr_stsmc.ros.wire import qos
from support.nav2 import provide_nav2_msgs, skip_without_nav2_msgs
from support.nodes import start_pose
from support.watch import Watch

UNDISTURBED_S = 5.0     # s of tracking before the limit
LIMITED_S = 6.0         # ... and under it
SETTLE_S = 1.5          # after the limit: the slowed reference brakes to it (0.43 s on C1)
RAMP_S = 2.5            # the ramp-in of C1 (1.57 s) and its transient, left out
LIMIT = 0.3             # m/s


@pytest.fixture(scope="module")
def nav2_missing():
    """nav2_msgs importable here and in the nodes (module scope: before ``ros_run`` makes
    their environment), or why not."""
    return provide_nav2_msgs()


def _track(ros_run, params):
    ctrl = ros_run.start("controller", params=params)
    watch = Watch(ros_run.probe)
    ros_run.start("reference", params={"trajectory": "C1"})
    ros_run.start("simulator", params=start_pose("C1"))
    assert ros_run.spin_until(watch.moving, 30.0), ros_run.logs()
    started_ns = time.time_ns()
    ros_run.probe.spin_for(UNDISTURBED_S)
    return ctrl, watch, started_ns


def _figures(watch, started_ns, limited_ns, label):
    rows = [r for r in watch.state_rows() if math.isfinite(r["e"])]
    free = [r for r in rows if started_ns + RAMP_S * 1e9 <= r["t_ns"] < limited_ns]
    under = [r for r in rows if r["t_ns"] >= limited_ns + SETTLE_S * 1e9]
    assert len(free) > 100 and len(under) > 100, (len(free), len(under))
    v_max = max(abs(r["v_cmd"]) for r in under)
    e_free = float(np.sqrt(np.mean([r["e"] ** 2 for r in free])))
    e_under = float(np.sqrt(np.mean([r["e"] ** 2 for r in under])))
    rate = under[-1]["ds_dt"]
    delay = (under[-1]["t_ns"] - (under[-1]["s_sec"] * 1e9 + under[-1]["s_nsec"])) * 1e-9
    print(f"{label}: max |v_cmd| {v_max:.4f} m/s under the limit {LIMIT} m/s; e_rms against "
          f"the slowed reference {e_under:.2e} m, undisturbed {e_free:.2e} m; ds/dt {rate:.3f}, "
          f"delay {delay:.2f} s")
    assert v_max <= LIMIT * 1.02
    assert e_under <= 2.0 * e_free
    assert rate < 0.6 and delay > 1.0       # slowed: 0.285 m/s of C1's 0.5 (headroom 5 %)
    return under


def test_the_speed_limit_parameter_slows_the_reference_and_bad_values_are_refused(ros_run):
    _, watch, started_ns = _track(ros_run, {})
    probe = ros_run.probe
    limited_ns = time.time_ns()
    (good,) = probe.set_parameters("controller", {"speed_limit": LIMIT})
    assert good.successful, good.reason
    probe.spin_for(LIMITED_S / 2)
    for bad in (-0.1, math.nan, math.inf):
        (result,) = probe.set_parameters("controller", {"speed_limit": bad})
        print(f"speed_limit = {bad!r}: {result.reason}")
        assert not result.successful and result.reason
    assert probe.get_parameters("controller", ["speed_limit"])["speed_limit"] == LIMIT
    probe.spin_for(LIMITED_S / 2)
    _figures(watch, started_ns, limited_ns, "parameter 0.3 m/s")
    diag = watch.last_diagnostics()
    assert diag["speed_limit_mps"] == pytest.approx(LIMIT) and diag["delay_s"] > 1.0


def test_a_speed_limit_message_in_percent_slows_the_reference_and_bad_ones_are_counted(
        nav2_missing, ros_run):
    skip_without_nav2_msgs(nav2_missing)
    try:
        from nav2_msgs.msg import SpeedLimit
    except ImportError:
        pytest.skip("the nav2_msgs test build has no SpeedLimit: run "
                    "scripts/build-test-interfaces")
    # 50 % of v_max 0.6 m/s is 0.3 m/s (of 2.1 it would be above C1's 0.5 m/s).
    ctrl, watch, started_ns = _track(ros_run, {"v_max": 0.6})
    probe = ros_run.probe
    pub = probe.publisher("speed_limit", SpeedLimit, qos.SPEED_LIMIT)
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)

    def send(value, percentage=True):
        msg = SpeedLimit()
        msg.percentage, msg.speed_limit = percentage, value
        pub.publish(msg)

    limited_ns = time.time_ns()
    send(50.0)
    probe.spin_for(LIMITED_S / 2)
    for bad in (-10.0, math.nan):
        send(bad, percentage=False)
    assert probe.spin_until(lambda: watch.last_diagnostics().get("speed_limits_refused") == 2,
                            5.0), watch.last_diagnostics()
    ctrl.wait_for_log("speed_limit ignored", 5.0)
    probe.spin_for(LIMITED_S / 2)
    _figures(watch, started_ns, limited_ns, "message 50 % of 0.6 m/s")
    diag = watch.last_diagnostics()
    print(f"refused messages: {diag['speed_limits_refused']:.0f}, limit in force "
          f"{diag['speed_limit_mps']} m/s")
    assert diag["speed_limit_mps"] == pytest.approx(LIMIT)       # the last good one
