"""``dwmr replay BAG --node``: recordings of ``dwmr experiment`` fed to a real controller node
in lockstep on the bag's clock reproduce the recorded commands to the rounding of the
arithmetic, as the offline replay does; another controller or other gains change them.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from dwmr_stsmc.analysis.replay.node import split_params
from dwmr_stsmc.analysis.replay.node_clock import (
    odometry_due,
    shift_inputs,
    tick_shift,
    timer_fires,
)
from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.testing.synthetic_bags import synthesize_closed_loop
from support.defaults import PERIOD
from support.nodes import ros_runs, start_pose

DURATION = 5.0          # s of sim time per recording: 334 ticks
EXACT = 1e-9            # the rounding of the arithmetic (measured: 0 and 1.3e-14)
WALL_TICKS = 250        # ticks tracked on wall time (3.75 s)
RUNS = [("C1", "stsmc"), ("C1", "fosmc_bl"), ("C2", "stsmc"), ("C2", "fosmc_bl")]

pytestmark = pytest.mark.usefixtures("isolated_process")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """``recording(trajectory, controller)``: the bag of a `dwmr experiment` run (made once)."""
    out = tmp_path_factory.mktemp("replay_node")
    made = {}

    def get(trajectory: str, kind: str):
        if (trajectory, kind) not in made:
            run_experiment(RunSpec(RunConfig.of(trajectory, kind, duration=DURATION)), out,
                           plots=False)
            made[trajectory, kind] = out / f"{trajectory}_{kind}" / "bag"
        return made[trajectory, kind]

    return get


def replay(capsys, bag, *options) -> tuple[int, dict]:
    code = dwmr(["replay", str(bag), "--node", "--json", *options])
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out.strip() else {"err": captured.err}


def explain(doc: dict) -> str:
    return (f"clock watchdog {doc.get('clock_watchdog')}, odometry mismatches "
            f"{doc.get('odometry_mismatch')}, not run {doc.get('not_run')}: {doc.get('warnings')}")


@pytest.mark.parametrize("trajectory,kind", RUNS, ids=[f"{t}-{k}" for t, k in RUNS])
def test_the_node_reproduces_the_recorded_commands(recording, capsys, trajectory, kind):
    code, doc = replay(capsys, recording(trajectory, kind))    # its controller: figures.json
    print(f"{trajectory} {kind}: {doc['ticks']} ticks at {doc['ticks_per_s']:.0f} ticks/s; "
          f"node - recorded: v {doc['max_abs_diff_v']:.2e} m/s, w {doc['max_abs_diff_w']:.2e} "
          f"rad/s; node - offline {doc['vs_offline_max_abs_diff']:.2e}; offline - recorded "
          f"{doc['offline_max_abs_diff']:.2e}; /clock sent again {doc['clock_resent']} time(s)")
    assert code == 0 and doc["controller"] == kind
    assert doc["ticks"] == round(DURATION / PERIOD) + 1 and doc["not_run"] == 0, explain(doc)
    # Say what went wrong if the machine was too busy for the lockstep, rather than a number.
    assert doc["clock_watchdog"] == 0 and doc["odometry_mismatch"] == 0, explain(doc)
    assert doc["max_abs_diff_v"] <= EXACT and doc["max_abs_diff_w"] <= EXACT, explain(doc)
    assert doc["rms_diff_v"] <= EXACT and doc["rms_diff_w"] <= EXACT
    assert doc["vs_offline_max_abs_diff"] <= EXACT


def _record_on_wall_time(tmp):
    """The bag, and how often the controller saw its clock go back while tracking."""
    with ros_runs(tmp / "logs") as run:
        rec = run.start("recorder", wait=False, params={
            "output": str(tmp / "bag"), "topics": ["odom", "reference", "reference_sample",
                                                   "controller_state", "cmd_vel",
                                                   "/diagnostics"]})
        run.start("simulator", params=start_pose("C1"))
        ctrl = run.start("controller", params={"dist_stop": 0.0, "diagnostics_period": 0.5})
        for topic in ("/odom", "/controller_state", "/cmd_vel"):
            rec.wait_for_log(rf"recording {topic} \[", 60.0)
        from std_msgs.msg import Float64MultiArray

        states = run.probe.subscribe("/controller_state", Float64MultiArray, 1000)
        run.start("reference", params={"trajectory": "C1", "horizon": 30.0})
        rec.wait_for_log(r"recording /reference_sample \[", 60.0)
        assert run.spin_until(lambda: sum(np.isfinite(m.data[2]) for m in states.messages)
                              >= WALL_TICKS, 60.0)
        time.sleep(0.2)
        log = ctrl.log_text()
        jumps = log[log.find("reference:"):].count("clock jumped back")
    return tmp / "bag", jumps


@pytest.fixture(scope="module")
def wall_time_recording(tmp_path_factory):
    """C1 with STSMC recorded as on the robot: every node on the system clock, the reference
    relative (the controller starts it), the recorder logging reception times. This
    machine's system clock sometimes steps back by 1-10 ms, which the controller takes for
    the clock corrected, not a jump (``CLOCK_JUMP_NS``); should it still see a jump (a step
    back over 0.2 s), the recording is made again, up to three times."""
    steps = []
    for attempt in range(3):
        bag, jumps = _record_on_wall_time(tmp_path_factory.mktemp(f"wall_time{attempt}"))
        steps.append(jumps)
        if not jumps:
            return bag
        print(f"recording {attempt}: the controller saw the system clock go back {jumps} "
              "time(s) while tracking")
    pytest.fail(f"the system clock jumped back during each of three recordings ({steps})")


def test_a_wall_time_recording_is_reproduced_on_a_shifted_clock(wall_time_recording, capsys):
    code, doc = replay(capsys, wall_time_recording, "--controller", "stsmc")
    print(f"wall time: {doc['ticks']} ticks, time shifted by {doc['time_shift_ns'] / 1e6:.3f} ms;"
          f" node - recorded: v {doc['max_abs_diff_v']:.2e}, w {doc['max_abs_diff_w']:.2e}; "
          f"node - offline {doc['vs_offline_max_abs_diff']:.2e}; offline - recorded "
          f"{doc['offline_max_abs_diff']:.2e}; {explain(doc)}")
    assert code == 0 and doc["ticks"] >= WALL_TICKS and doc["not_run"] == 0, explain(doc)
    assert doc["clock_watchdog"] == 0 and doc["odometry_mismatch"] == 0, explain(doc)
    assert doc["max_abs_diff_v"] <= EXACT and doc["max_abs_diff_w"] <= EXACT, explain(doc)
    assert doc["vs_offline_max_abs_diff"] <= EXACT


def test_another_controller_gives_other_commands_the_core_agrees_with(recording, capsys):
    code, doc = replay(capsys, recording("C1", "stsmc"), "--controller", "fosmc_bl")
    print(f"C1 STSMC recording through FOSMC-BL: node - recorded v {doc['max_abs_diff_v']:.3g}, "
          f"w {doc['max_abs_diff_w']:.3g}; node - offline {doc['vs_offline_max_abs_diff']:.2e}")
    assert code == 0 and doc["controller"] == "fosmc_bl"
    assert max(doc["max_abs_diff_v"], doc["max_abs_diff_w"]) > 0.01
    assert doc["vs_offline_max_abs_diff"] <= EXACT, explain(doc)


def test_other_gains_change_the_commands_and_the_tolerance_says_so(recording, capsys):
    code, doc = replay(capsys, recording("C1", "stsmc"), "--param", "a_v=0.8", "--tolerance",
                       "1e-9")
    print(f"a_v = 0.8: node - recorded v {doc['max_abs_diff_v']:.3g} m/s, w "
          f"{doc['max_abs_diff_w']:.3g} rad/s; node - offline {doc['vs_offline_max_abs_diff']:.2e}")
    assert code == 2 and doc["params"] == {"a_v": 0.8}
    assert doc["max_abs_diff_v"] > 1e-4
    assert doc["vs_offline_max_abs_diff"] <= EXACT, explain(doc)


def test_a_node_parameter_reaches_only_the_node(recording, capsys):
    """``dist_stop`` is the node's: 0.1 mm latches the far-away stop at once there, while the
    offline replay (the core, no such stop) goes on."""
    code, doc = replay(capsys, recording("C1", "stsmc"), "--param", "dist_stop=0.0001")
    print(f"dist_stop 0.1 mm: node - offline {doc['vs_offline_max_abs_diff']:.3g}")
    assert code == 0 and doc["vs_offline_max_abs_diff"] > 0.1


def test_a_bag_without_the_timed_reference_is_one_line_error(tmp_path, capsys):
    bag = synthesize_closed_loop(tmp_path / "bag", duration=2.0, state=True)["path"]
    code = dwmr(["replay", bag, "--node", "--controller", "stsmc"])
    err = capsys.readouterr().err.strip().splitlines()
    print(err)
    assert code == 1 and len(err) == 1 and "needs its timed reference" in err[0]


def test_an_unknown_parameter_is_one_line_error_with_the_closest_name(recording, capsys):
    assert dwmr(["replay", str(recording("C1", "stsmc")), "--node", "--param",
                 "dist_stp=1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did you mean 'dist_stop'" in err[0]


def test_a_bag_without_figures_needs_the_controller_named(tmp_path, capsys):
    bag = synthesize_closed_loop(tmp_path / "bag", duration=1.0)["path"]
    assert dwmr(["replay", bag, "--node"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "give --controller" in err[0]


# --- pure parts --------------------------------------------------------------------------

P = 15_000_000


def test_the_timer_fires_once_at_each_tick_one_period_apart():
    ticks = 2_000_000_000 + P * np.arange(-1, 400)
    assert np.all(timer_fires(ticks, P) == 1)


def test_a_tick_closer_than_a_period_to_the_previous_may_not_fire():
    # The timer is due on multiples of P (created at 0): 1.995 s, 2.010 s, ...
    clocks = [1_985_000_000, 2_000_000_000, 2_009_000_000, 2_011_000_000, 2_012_000_000]
    assert timer_fires(clocks, P).tolist() == [1, 1, 0, 1, 0]


def test_odometry_due_follows_the_recorded_age_and_never_goes_back():
    ticks = np.array([100, 200, 300, 400], dtype=np.int64)
    age = np.array([np.nan, 50e-9, 250e-9, 0.0])
    assert odometry_due(ticks, age).tolist() == [100, 150, 150, 400]


def test_parameters_are_split_between_the_controller_and_the_node():
    gains, node = split_params({"a_v": 0.8, "dist_stop": 1.0, "realtime_priority": 5.0,
                                "check_frames": 0.0})
    assert gains == {"a_v": 0.8}
    assert node == {"dist_stop": 1.0, "realtime_priority": 5, "check_frames": False}
    assert type(node["realtime_priority"]) is int
    with pytest.raises(ConfigError, match="did you mean 'dist_stop'"):
        split_params({"dist_stp": 1.0})


def test_a_clock_that_goes_back_restarts_the_timer():
    clocks = [2_000_000_000, 2_015_000_000, 2_007_000_000, 2_015_000_000, 2_022_000_000]
    assert timer_fires(clocks, P).tolist() == [1, 1, 0, 0, 1]


def test_a_wall_time_recordings_ticks_are_shifted_to_just_after_the_timer_instants():
    rng = np.random.default_rng(3)
    base = 1_797_000_000_000_000_000
    phase = P - base % P - 1_000_000         # the robot's timer 1 ms before the node's
    ticks = base + phase + P * np.arange(300) + rng.integers(
        0, 2_000_000, 300)                   # up to 2 ms late, as on a busy computer
    assert np.any(timer_fires(np.concatenate(([ticks[0] - P], ticks)), P)[1:] != 1)
    shift = tick_shift(ticks, P)
    moved = ticks - shift
    assert 0 <= shift < P
    assert np.all(timer_fires(np.concatenate(([moved[0] - P], moved)), P)[1:] == 1)
    assert np.min(moved % P) >= 100_000     # after the node's instants, within the period


def test_the_shift_moves_every_stamp_the_node_sees():
    from rosbags.typesys import Stores, get_typestore

    from dwmr_stsmc.testing.synthetic_bags import message_builders

    store = get_typestore(Stores.ROS2_JAZZY)
    build = message_builders(store)
    odom = bytes(store.serialize_cdr(build["odometry"](5_000_000_123, 1.0, 2.0, 0.3, 0.5, 0.1),
                                     "nav_msgs/msg/Odometry"))
    poses = [build["pose_stamped"](t, 0.1 * t / 1e9, 0.0, 0.0)
             for t in (4_000_000_000, 4_020_000_000)]
    path = bytes(store.serialize_cdr(build["path"](4_000_000_000, poses), "nav_msgs/msg/Path"))
    inputs = {"ticks": np.array([5_000_000_500]), "due": np.array([5_000_000_123]),
              "odom_stamps": np.array([5_000_000_123]), "odom_data": [odom],
              "ref_log": np.array([3_000_000_000]), "ref_data": [path], "recorded_age": None}
    out = shift_inputs(inputs, 1_000_000_200)
    m = store.deserialize_cdr(out["odom_data"][0], "nav_msgs/msg/Odometry")
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (3, 999_999_923)
    assert m.pose.pose.position.x == 1.0 and len(out["odom_data"][0]) == len(odom)
    p = store.deserialize_cdr(out["ref_data"][0], "nav_msgs/msg/Path")
    assert [(q.header.stamp.sec, q.header.stamp.nanosec) for q in p.poses] == [
        (2, 999_999_800), (3, 19_999_800)]
    assert out["ticks"].tolist() == [4_000_000_300] and inputs["ticks"].tolist() == [5_000_000_500]


def test_clock_jumps_the_recorded_node_saw_are_read_from_its_diagnostics(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dwmr_stsmc.analysis.replay.node_clock import recorded_clock_jumps
    from dwmr_stsmc.bag import open_bag

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    path = tmp_path / "bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                             typestore=store)
        for k, (name, jumps) in enumerate([("simulator: Powerbot", 9),
                                           ("controller: trajectory tracking", 1),
                                           ("controller: trajectory tracking", 3),
                                           ("simulator: Powerbot", 0)]):
            status = T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=0, name=name, message="", hardware_id="",
                values=[T["diagnostic_msgs/msg/KeyValue"](key="clock_jumps", value=str(jumps))])
            msg = T["diagnostic_msgs/msg/DiagnosticArray"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                    sec=k, nanosec=0), frame_id=""), status=[status])
            w.write(c, k + 1, bytes(store.serialize_cdr(msg, msg.__msgtype__)))
    with open_bag(path) as bag:
        assert recorded_clock_jumps(bag) == 2


def test_ticks_late_by_most_of_a_period_still_find_the_recorded_grid():
    """A loaded robot computer: ticks up to 13 ms after their instants (one period 15 ms)."""
    rng = np.random.default_rng(5)
    base = 1_797_000_000_000_000_000
    due = base + 4_321_000 + P * np.arange(400)
    ticks = due + rng.integers(0, 13_000_000, 400)
    assert np.any(timer_fires(np.concatenate(([ticks[0] - P], ticks)), P)[1:] != 1)
    moved = ticks - tick_shift(ticks, P)
    assert np.all(timer_fires(np.concatenate(([moved[0] - P], moved)), P)[1:] == 1)
