"""Bad parameter sets through the real parameter services of a running, driving controller.

Each set goes through ``rcl_interfaces/srv/SetParameters`` (rclpy's AsyncParameterClient,
from the probe) to the controller node while it tracks a forward reference with
``k2_sign_rule`` off (so the sign of k2 is the user's to get right, Theorem 2). Every one
must be refused with a reason, and every parameter read back with ``GetParameters`` must
keep its value; the controller keeps driving.
"""

import math

import pytest

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS
from support.defaults import PERIOD, V_MAX
from support.nodes import ros_runs
from support.robots import start_tracking

NAMES = sorted(set(PARAMETERS) | set(CONTROLLER_NODE_PARAMETERS))

# (changes, a fragment of the reason). The paper needs k1 > 0 (Remark 3), k3 > 0 and k2 of
# v_r's sign (Theorem 2), a, b > 0 for (26), rho, eps > 0 for (27); the loop needs a period.
BAD_SETS = {
    "k1-zero": ({"k1": 0.0}, "k1 out of range"),
    "k1-negative": ({"k1": -1.0}, "k1 out of range"),
    "k1-nan": ({"k1": math.nan}, "k1 out of range"),
    "k1-inf": ({"k1": math.inf}, "k1 out of range"),
    "k1-string": ({"k1": "high"}, "Wrong parameter type"),
    "k2-zero": ({"k2": 0.0}, "k2 must be non-zero"),
    "k2-wrong-sign": ({"k2": -5.0}, "wrong sign for a forward trajectory"),
    "k3-zero": ({"k3": 0.0}, "k3 out of range"),
    "k3-negative": ({"k3": -2.0}, "k3 out of range"),
    "a_v-negative": ({"a_v": -0.7}, "a_v out of range"),
    "b_v-zero": ({"b_v": 0.0}, "b_v out of range"),
    "a_w-zero": ({"a_w": 0.0}, "a_w out of range"),
    "b_w-negative": ({"b_w": -0.1}, "b_w out of range"),
    "rho_v-negative": ({"rho_v": -1.0}, "rho_v out of range"),
    "eps_w-negative": ({"eps_w": -0.1}, "eps_w out of range"),   # 0 is pure switching
    "period-zero": ({"period": 0.0}, "period out of range"),
    "period-negative": ({"period": -PERIOD}, "period out of range"),
    "odom_timeout-zero": ({"odom_timeout": 0.0}, "odom_timeout out of range"),
    "v_max-negative": ({"v_max": -V_MAX}, "v_max out of range"),
    "controller-unknown": ({"controller": "pid"}, "controller must be one of"),
}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with ros_runs(tmp_path_factory.mktemp("faults_params")) as run:
        _, watch, _ = start_tracking(run, {"k2_sign_rule": False}, timeout=30.0)
        yield run, watch


def _all(run) -> dict:
    return run.probe.get_parameters("controller", NAMES)


def _same(a: dict, b: dict) -> bool:
    return all(a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
               for k in a)


@pytest.mark.parametrize("case", list(BAD_SETS), ids=list(BAD_SETS))
def test_bad_set_is_refused_with_a_reason_and_nothing_changes(rig, case):
    run, watch = rig
    changes, reason = BAD_SETS[case]
    before = _all(run)
    (result,) = run.probe.set_parameters("controller", changes)
    run.probe.spin_for(0.05)          # a few ticks: a pending change would be applied now
    after = _all(run)
    print(f"{case}: refused: {result.reason}")
    assert not result.successful and reason in result.reason
    assert _same(before, after)
    assert watch.moving()


def test_atomic_set_with_one_bad_value_changes_nothing(rig):
    run, watch = rig
    before = _all(run)
    (result,) = run.probe.set_parameters("controller", {"k1": 2.0, "a_v": 1.0, "k3": -2.0},
                                         atomic=True)
    after = _all(run)
    print(f"atomic k1=2, a_v=1, k3=-2: refused: {result.reason}")
    assert not result.successful and "k3 out of range" in result.reason
    assert _same(before, after)


def test_sign_rule_off_is_refused_when_k2_would_then_be_wrong(rig):
    run, watch = rig
    (on,) = run.probe.set_parameters("controller", {"k2_sign_rule": True})
    (k2,) = run.probe.set_parameters("controller", {"k2": -5.0})   # fine under the rule
    before = _all(run)
    (off,) = run.probe.set_parameters("controller", {"k2_sign_rule": False})
    after = _all(run)
    (k2_back,) = run.probe.set_parameters("controller", {"k2": 5.0})
    (off_back,) = run.probe.set_parameters("controller", {"k2_sign_rule": False})
    print(f"k2 = -5 under the sign rule, then the rule off: refused: {off.reason}")
    assert on.successful and k2.successful and k2_back.successful and off_back.successful
    assert not off.successful and "wrong sign" in off.reason
    assert _same(before, after) and after["k2_sign_rule"] is True


def test_good_set_after_refusals_still_applies(rig):
    run, watch = rig
    (result,) = run.probe.set_parameters("controller", {"k1": 1.5})
    value = _all(run)["k1"]
    run.probe.set_parameters("controller", {"k1": PARAMETERS["k1"].default})
    assert result.successful and value == 1.5


# An integer set at run time where a node declares a double (``ros2 param set /controller k1
# 2`` sends an INTEGER value): taken as that double, as a params file's ``k1: 2`` is. Each
# node's dynamic double; the recorder has none (all read-only), so its refusal must say that,
# not name the type.
RUN_TIME_INTEGER = {"controller": ("k1", 2), "simulator": ("real_time_factor", 2),
                    "reference": ("size", 3), "recorder": ("flush_period", 1)}
START_PARAMS = {"controller": {}, "simulator": {}, "reference": {"horizon": 5.0},
                "recorder": {"topics": ["odom"]}}


@pytest.mark.parametrize("node", list(RUN_TIME_INTEGER), ids=list(RUN_TIME_INTEGER))
def test_an_integer_set_for_a_double_at_run_time_is_that_double(ros_run, tmp_path, node):
    name, value = RUN_TIME_INTEGER[node]
    params = dict(START_PARAMS[node])
    if node == "recorder":
        params["output"] = str(tmp_path / "bag")
    proc = ros_run.nodes.start(node, params=params)
    proc.wait_for_log(r"\]: ready\b" if node != "recorder" else r"\]: recording to ", 60.0)
    (result,) = ros_run.probe.set_parameters(node, {name: value})
    back = ros_run.probe.get_parameters(node, [name])[name]
    print(f"{node}: set {name} {value} (INTEGER): successful {result.successful} "
          f"'{result.reason}', read back {back!r}")
    assert "Wrong parameter type" not in result.reason
    if node == "recorder":
        assert not result.successful and "read-only" in result.reason
        return
    assert result.successful and type(back) is float and back == float(value)
    (bad,) = ros_run.probe.set_parameters(node, {name: True})     # a bool stays refused
    assert not bad.successful and "Wrong parameter type" in bad.reason
