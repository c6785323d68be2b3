"""``dwmr play``: bags played over DDS, as real processes, into a subscriber that counts.

Three kinds of recording -- a run of ``dwmr experiment`` (this package's recorder), a
rosbag2 bag written by rosbags, a ROS 1 bag with ``/RosAria/pose`` -- each reach a probe
whole, in order, byte for byte (ROS 1 converted to ROS 2), at the requested rate. Then the
options, the latched reference, ``/clock`` driving a ``use_sim_time`` node, SIGINT, a
truncated bag, and the one-line errors. The pure half (``bag/playback.py``) is tested
without ROS at the end.
"""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.bag.playback import (
    PLAY_DEPTH,
    PlayQos,
    load_playlist,
    parse_remap,
    play_qos,
    timeline,
)
from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.ros.process.rosenv import isolated_env
from dwmr_stsmc.ros.wire.qos import REFERENCE as LATCHED
from dwmr_stsmc.testing.synthetic_bags import synthesize_run
from support.paths import DWMR

pytestmark = [pytest.mark.filterwarnings("ignore::DeprecationWarning"),
              pytest.mark.usefixtures("isolated_process")]

RELIABLE = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
PLAY_TIMEOUT = 60.0        # s of wall time for a play of a few seconds on a busy machine
# Timing on this loaded 2-core machine: the fitted wall-time slope within 5 % of 1/rate and
# 95 % of the messages within 30 ms of the line (measured: slope error < 0.5 %, p95 < 3 ms).
SLOPE_TOLERANCE = 0.05
LATENESS_P95_S = 0.030


# --- recordings ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def experiment_bag(tmp_path_factory):
    """A run recorded by `dwmr experiment` (C1, STSMC, 3 s of sim time) in lockstep at full
    speed: its log times are the sim times of arrival (these tests take them as the timing
    to reproduce)."""
    out = tmp_path_factory.mktemp("play_experiment")
    run_experiment(RunSpec(RunConfig.of("C1", "stsmc", duration=3.0)), out, plots=False)
    return out / "C1_stsmc" / "bag"


@pytest.fixture(scope="module")
def rosbag2_bag(tmp_path_factory):
    """A rosbag2 MCAP bag written by rosbags: odometry, commands and a reference Path."""
    path = tmp_path_factory.mktemp("play_rosbag2") / "bag"
    synthesize_run(path, duration=2.0, reference="path")
    return path


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):
    """A ROS 1 bag of a RosAria run: /RosAria/pose, /cmd_vel, /reference_sample."""
    path = tmp_path_factory.mktemp("play_ros1") / "run.bag"
    synthesize_run(path, duration=2.0, storage="ros1", odom_topic="/RosAria/pose")
    return path


def on_the_wire(data) -> list[bytes]:
    """Recorded messages as a subscriber receives them: Fast DDS pads a serialized message
    it is handed (publish_raw) with zero bytes to a multiple of 4, which every CDR reader
    ignores; otherwise byte for byte."""
    return [bytes(d) + bytes((-len(d)) % 4) for d in data]


def recorded(bag) -> dict:
    """Per topic: the type, log times and raw messages as the bag holds them."""
    with open_bag(bag) as b:
        raw = b.read(list(b.topics))
    return {n: r for n, r in raw.items()}


MSG_TYPES = {"nav_msgs/msg/Odometry": ("nav_msgs.msg", "Odometry"),
             "geometry_msgs/msg/Twist": ("geometry_msgs.msg", "Twist"),
             "geometry_msgs/msg/TwistStamped": ("geometry_msgs.msg", "TwistStamped"),
             "nav_msgs/msg/Path": ("nav_msgs.msg", "Path"),
             "std_msgs/msg/Float64MultiArray": ("std_msgs.msg", "Float64MultiArray"),
             "diagnostic_msgs/msg/DiagnosticArray": ("diagnostic_msgs.msg", "DiagnosticArray"),
             "rosgraph_msgs/msg/Clock": ("rosgraph_msgs.msg", "Clock")}


def msg_class(msgtype: str):
    import importlib

    module, name = MSG_TYPES[msgtype]
    return getattr(importlib.import_module(module), name)


# --- the player as a process -----------------------------------------------------------

class Play:
    """``dwmr play`` as a child process in the probe's domain; its stderr in a file."""

    def __init__(self, bag, *options, domain: int, tmp_path, name: str = "play") -> None:
        self.err_path = tmp_path / f"{name}.stderr"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in wait()
        self.proc = subprocess.Popen(
            [DWMR, "play", str(bag), *map(str, options)],
            stdout=subprocess.DEVNULL, stderr=self._err, stdin=subprocess.DEVNULL,
            env=isolated_env(domain), start_new_session=True)

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float = 30.0) -> int:
        try:
            code = self.proc.wait(timeout)
        finally:
            self._err.close()
        return code

    def kill(self) -> None:
        if self.running():
            self.proc.kill()
            self.proc.wait(5.0)


def subscribe_all(probe, bag_topics: dict, *, qos=RELIABLE) -> dict:
    return {name: probe.subscribe(name, msg_class(r.msgtype), qos, raw=True)
            for name, r in bag_topics.items()}


def play_to_end(ros_run, play: Play, inboxes: dict, expected: dict) -> None:
    """Spin the probe until the player has exited and every expected message is in."""
    def done():
        return (not play.running()
                and all(len(inboxes[n]) >= expected[n] for n in expected))
    try:
        ros_run.probe.spin_until(done, PLAY_TIMEOUT)
        ros_run.probe.spin_for(0.2)       # anything beyond what was expected
    finally:
        play.kill()
    assert play.wait(5.0) == 0, play.stderr


def lateness(recv_ns, log_ns, rate: float) -> tuple[float, float]:
    """The slope of reception (wall) time against bag time, and the 95th percentile of the
    distance of the receptions from the fitted line, s."""
    x = (np.asarray(log_ns) - log_ns[0]) * 1e-9
    y = (np.asarray(recv_ns) - recv_ns[0]) * 1e-9
    slope, icept = np.polyfit(x, y, 1)
    return float(slope), float(np.percentile(np.abs(y - (slope * x + icept)), 95))


# --- every message, in order, at the rate asked for ---------------------------------------

def test_a_dwmr_experiment_recording_plays_every_message_in_order(ros_run, experiment_bag,
                                                                  tmp_path):
    bag = recorded(experiment_bag)
    inboxes = subscribe_all(ros_run.probe, bag)
    play = Play(experiment_bag, "--rate", 2, "--wait-for-subscribers", 30,
                domain=ros_run.domain, tmp_path=tmp_path)
    play_to_end(ros_run, play, inboxes, {n: len(r.data) for n, r in bag.items()})
    for name, r in bag.items():
        got = inboxes[name].messages
        print(f"{name}: {len(got)} of {len(r.data)} messages")
        assert got == on_the_wire(r.data), name
    slope, p95 = lateness([t for t, _ in inboxes["/odom"].items], bag["/odom"].log_ns, 2.0)
    print(f"rate 2: wall/bag slope {slope:.4f} (expected 0.5), p95 off the line {p95 * 1e3:.2f} ms")
    assert abs(slope * 2.0 - 1.0) < SLOPE_TOLERANCE and p95 < LATENESS_P95_S
    assert "dwmr play: done: " in play.stderr.splitlines()[-1]


@pytest.mark.parametrize("rate", [1.0, 2.0], ids=["rate1", "rate2"])
def test_a_rosbag2_bag_written_by_rosbags_plays_at_the_requested_rate(ros_run, rosbag2_bag,
                                                                      tmp_path, rate):
    bag = recorded(rosbag2_bag)
    inboxes = subscribe_all(ros_run.probe, bag)
    play = Play(rosbag2_bag, "--rate", rate, "--wait-for-subscribers", 30,
                domain=ros_run.domain, tmp_path=tmp_path)
    play_to_end(ros_run, play, inboxes, {n: len(r.data) for n, r in bag.items()})
    for name, r in bag.items():
        assert inboxes[name].messages == on_the_wire(r.data), name
    for name in ("/odom", "/cmd_vel"):
        recv = [t for t, _ in inboxes[name].items]
        slope, p95 = lateness(recv, bag[name].log_ns, rate)
        span = (recv[-1] - recv[0]) * 1e-9
        bag_span = (bag[name].log_ns[-1] - bag[name].log_ns[0]) * 1e-9
        print(f"{name} at rate {rate:g}: {len(recv)} messages over {span:.3f} s of wall time "
              f"for {bag_span:.3f} s of bag time; slope {slope:.4f} (expected {1 / rate:.4f}), "
              f"p95 off the line {p95 * 1e3:.2f} ms")
        assert abs(slope * rate - 1.0) < SLOPE_TOLERANCE and p95 < LATENESS_P95_S
    if rate == 1.0:                             # 2 s: a progress line every second
        progress = [ln for ln in play.stderr.splitlines() if " messages sent" in ln]
        print(progress)
        assert progress and progress[0].startswith("dwmr play: bag time ")


def test_a_ros1_rosaria_bag_plays_as_ros2_messages(ros_run, ros1_bag, tmp_path):
    from rosbags.typesys import Stores, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    with open_bag(ros1_bag) as b:
        raw = b.read(list(b.topics))
        originals = {n: [b.deserialize(d, r.msgtype, False) for d in r.data]
                     for n, r in raw.items()}
    inboxes = subscribe_all(ros_run.probe, raw)
    play = Play(ros1_bag, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    play_to_end(ros_run, play, inboxes, {n: len(r.data) for n, r in raw.items()})
    for name, r in raw.items():
        got = [jazzy.deserialize_cdr(m, r.msgtype) for m in inboxes[name].messages]
        assert len(got) == len(originals[name]), name
        for a, b in zip(got, originals[name], strict=True):
            if r.msgtype == "nav_msgs/msg/Odometry":
                assert a.header.stamp == b.header.stamp and a.header.frame_id == b.header.frame_id
                assert a.child_frame_id == b.child_frame_id
                assert (a.pose.pose.position.x, a.pose.pose.position.y,
                        a.pose.pose.orientation.z, a.pose.pose.orientation.w,
                        a.twist.twist.linear.x, a.twist.twist.angular.z) == (
                        b.pose.pose.position.x, b.pose.pose.position.y,
                        b.pose.pose.orientation.z, b.pose.pose.orientation.w,
                        b.twist.twist.linear.x, b.twist.twist.angular.z)
            else:
                assert (a.linear.x, a.angular.z) == (b.linear.x, b.angular.z)
    recv = [t for t, _ in inboxes["/RosAria/pose"].items]
    slope, p95 = lateness(recv, raw["/RosAria/pose"].log_ns, 1.0)
    print(f"/RosAria/pose at rate 1: slope {slope:.4f}, p95 off the line {p95 * 1e3:.2f} ms")
    assert abs(slope - 1.0) < SLOPE_TOLERANCE and p95 < LATENESS_P95_S


@pytest.mark.parametrize("kind", ["sqlite3", "bare mcap"])
def test_a_sqlite3_bag_and_a_bare_mcap_file_play_too(ros_run, tmp_path, kind):
    folder = tmp_path / "bag"
    synthesize_run(folder, duration=1.0, storage="sqlite3" if kind == "sqlite3" else "mcap")
    path = folder if kind == "sqlite3" else next(folder.glob("*.mcap"))
    bag = recorded(path)
    inboxes = subscribe_all(ros_run.probe, bag)
    play = Play(path, "--rate", 0, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    play_to_end(ros_run, play, inboxes, {n: len(r.data) for n, r in bag.items()})
    for name, r in bag.items():
        assert inboxes[name].messages == on_the_wire(r.data), name
    if kind == "sqlite3":
        assert next(folder.glob("*.db3")) and "(rosbag2)" in play.stderr
    else:
        assert "(mcap)" in play.stderr


def test_rate_0_delivers_every_message_as_fast_as_they_are_taken(ros_run, experiment_bag,
                                                                 tmp_path):
    bag = recorded(experiment_bag)
    inboxes = subscribe_all(ros_run.probe, bag)
    play = Play(experiment_bag, "--rate", 0, "--wait-for-subscribers", 30,
                domain=ros_run.domain, tmp_path=tmp_path)
    t0 = time.monotonic()
    play_to_end(ros_run, play, inboxes, {n: len(r.data) for n, r in bag.items()})
    total = sum(len(r.data) for r in bag.values())
    for name, r in bag.items():
        assert inboxes[name].messages == on_the_wire(r.data), name
    first = min(inboxes[n].items[0][0] for n in bag)
    last = max(inboxes[n].items[-1][0] for n in bag)
    print(f"rate 0: {total} messages in {(last - first) * 1e-9:.3f} s of wall time "
          f"({(time.monotonic() - t0):.1f} s with start-up)")
    bag_span = max(r.log_ns[-1] for r in bag.values()) - min(r.log_ns[0] for r in bag.values())
    assert (last - first) < bag_span / 2      # well faster than recorded


# --- latched topics, options ----------------------------------------------------------------

def test_the_latched_reference_reaches_a_subscriber_that_comes_late(ros_run, experiment_bag,
                                                                    tmp_path):
    bag = recorded(experiment_bag)
    play = Play(experiment_bag, "--topics", "/reference", "/odom", domain=ros_run.domain,
                tmp_path=tmp_path)
    try:
        deadline = time.monotonic() + PLAY_TIMEOUT
        while "bag time" not in play.stderr and time.monotonic() < deadline and play.running():
            time.sleep(0.05)                  # playing for 2 s: the Path went out long ago
        assert play.running(), play.stderr
        late = ros_run.probe.subscribe("/reference", msg_class("nav_msgs/msg/Path"), LATCHED,
                                       raw=True)
        assert ros_run.probe.spin_until(lambda: len(late) >= 1, 20.0), play.stderr
        assert late.messages == on_the_wire(bag["/reference"].data[:1])
        play.proc.send_signal(signal.SIGINT)
        assert play.wait(10.0) == 0
    finally:
        play.kill()


def test_clock_drives_a_use_sim_time_controller(ros_run, experiment_bag, tmp_path):
    """The experiment's odometry and reference played with --clock into a real controller
    on use_sim_time: it ticks on the bag's time and tracks (the recorded robot is on the
    reference, to 0.2 mm)."""
    bag = recorded(experiment_bag)
    ros_run.start("controller", params={"use_sim_time": True, "dist_stop": 0.0,
                                        "diagnostics_period": 1.0})
    states = ros_run.probe.subscribe("/controller_state",
                                     msg_class("std_msgs/msg/Float64MultiArray"), RELIABLE)
    clocks = ros_run.probe.subscribe("/clock", msg_class("rosgraph_msgs/msg/Clock"), RELIABLE,
                                     raw=True)
    play = Play(experiment_bag, "--topics", "/odom", "/reference", "--clock", "--header-time",
                "--wait-for-subscribers", 30, domain=ros_run.domain, tmp_path=tmp_path)
    play_to_end(ros_run, play, {}, {})
    ros_run.probe.spin_for(0.3)
    first = min(int(bag[n].log_ns[0]) for n in bag)
    last = max(int(bag[n].log_ns[-1]) for n in bag)
    stamps = np.array([m.data[0] * 1e9 + m.data[1] for _, m in states.items])
    x_e = np.array([m.data[2] for _, m in states.items])
    tracking = np.isfinite(x_e)
    e = np.abs(x_e[tracking])
    print(f"controller: {len(stamps)} ticks on the bag's clock, {tracking.sum()} tracking, "
          f"|x_e| p50 {np.median(e):.2e} m, p95 {np.percentile(e, 95):.2e} m, max {e.max():.2e} m; "
          f"{len(clocks)} /clock messages")
    assert len(stamps) > 100 and np.all((stamps >= first) & (stamps <= last + 1e9))
    # Free running, the node ticks where its timer meets the played clock, and the odometry
    # arrives at its log time (the recorder's clock when it took it, a little after its
    # stamp): it tracks the recorded robot, not to the recorded 0.2 mm.
    assert tracking.sum() > 100 and np.median(e) < 0.005
    clock_ns = [int.from_bytes(m[4:8], "little", signed=True) * 10**9
                + int.from_bytes(m[8:12], "little") for m in clocks.messages]
    assert clock_ns == sorted(clock_ns) and len(clock_ns) >= (last - first) * 1e-9 * 100 * 0.9


def test_loop_with_clock_takes_a_controller_back_in_time_and_it_tracks_again(ros_run,
                                                                           experiment_bag,
                                                                           tmp_path):
    """``--loop --clock``: at each pass the bag's time jumps back; the controller on
    use_sim_time notices (``clock_jumps``), resets, and tracks again from the next tick."""
    from diagnostic_msgs.msg import DiagnosticArray

    from dwmr_stsmc.ros.wire.adapters import diagnostics_values

    ros_run.start("controller", params={"use_sim_time": True, "dist_stop": 0.0,
                                        "diagnostics_period": 0.2})
    states = ros_run.probe.subscribe("/controller_state",
                                     msg_class("std_msgs/msg/Float64MultiArray"), RELIABLE)
    diags = ros_run.probe.subscribe("/diagnostics", DiagnosticArray, RELIABLE)

    def jumps():
        values = [diagnostics_values(m, "controller") for m in diags.messages]
        return max([int(v["clock_jumps"]) for v in values if v and "clock_jumps" in v] or [0])

    def tracked_after_jump():
        stamps = [m.data[0] * 1e9 + m.data[1] for m in states.messages]
        back = [k for k in range(1, len(stamps)) if stamps[k] < stamps[k - 1]]
        return bool(back) and sum(math.isfinite(m.data[2]) for m in states.messages[back[0]:]) > 50

    play = Play(experiment_bag, "--topics", "/odom", "/reference", "--clock", "--header-time",
                "--loop", "--rate", 2, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    try:
        assert ros_run.probe.spin_until(lambda: jumps() >= 1 and tracked_after_jump(),
                                        PLAY_TIMEOUT), play.stderr
        play.proc.send_signal(signal.SIGINT)
        assert play.wait(10.0) == 0
    finally:
        play.kill()
    print(f"--loop --clock: the controller counted {jumps()} clock jump(s) and tracked again; "
          f"{play.stderr.strip().splitlines()[-1]}")


def test_topics_remap_start_and_duration_select_what_is_played(ros_run, rosbag2_bag, tmp_path):
    bag = recorded(rosbag2_bag)
    odom = bag["/odom"]
    t0 = int(min(r.log_ns[0] for r in bag.values()))
    window = (odom.log_ns >= t0 + 500_000_000) & (odom.log_ns <= t0 + 1_100_000_000)
    expected = on_the_wire([d for d, keep in zip(odom.data, window, strict=True) if keep])
    moved = ros_run.probe.subscribe("/robot/odom", msg_class("nav_msgs/msg/Odometry"), RELIABLE,
                                    raw=True)
    original = ros_run.probe.subscribe("/odom", msg_class("nav_msgs/msg/Odometry"), RELIABLE,
                                       raw=True)
    cmds = ros_run.probe.subscribe("/cmd_vel", msg_class("geometry_msgs/msg/Twist"), RELIABLE,
                                   raw=True)
    play = Play(rosbag2_bag, "--topics", "odom", "--remap", "/odom:=/robot/odom", "--start",
                0.5, "--duration", 0.6, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    play_to_end(ros_run, play, {"/robot/odom": moved}, {"/robot/odom": len(expected)})
    print(f"--start 0.5 --duration 0.6: {len(moved)} of {len(odom.data)} odometry messages")
    assert moved.messages == expected and 0 < len(expected) < len(odom.data)
    assert len(original) == 0 and len(cmds) == 0


def test_loop_plays_the_bag_over_and_over_until_sigint(ros_run, tmp_path):
    path = tmp_path / "short"
    synthesize_run(path, duration=0.3, cmd_topic=None, reference=None)
    data = on_the_wire(recorded(path)["/odom"].data)
    odom = ros_run.probe.subscribe("/odom", msg_class("nav_msgs/msg/Odometry"), RELIABLE,
                                   raw=True)
    play = Play(path, "--loop", "--rate", 2, "--wait-for-subscribers", 30,
                domain=ros_run.domain, tmp_path=tmp_path)
    try:
        assert ros_run.probe.spin_until(lambda: len(odom) >= 3 * len(data) + 5, PLAY_TIMEOUT), \
            play.stderr
        play.proc.send_signal(signal.SIGINT)
        ros_run.probe.spin_until(lambda: not play.running(), 10.0)
    finally:
        play.kill()
    assert play.wait(5.0) == 0
    got = odom.messages
    print(f"--loop: {len(got)} messages = {len(got) / len(data):.2f} passes over the bag; "
          f"{play.stderr.splitlines()[-1]}")
    assert got == [data[i % len(data)] for i in range(len(got))]
    assert "dwmr play: stopped: " in play.stderr and "loop(s) completed" in play.stderr


def test_a_remap_is_applied_once_so_two_topics_can_swap(ros_run, experiment_bag, tmp_path):
    """``--remap`` is the player's alone: rcl, reading the command line too, applied it a
    second time and undid a swap (everything on /truth_odom, nothing on /odom)."""
    bag = recorded(experiment_bag)
    odometry = msg_class("nav_msgs/msg/Odometry")
    inboxes = {name: ros_run.probe.subscribe(name, odometry, RELIABLE, raw=True)
               for name in ("/odom", "/truth_odom", "/ground_truth")}
    play = Play(experiment_bag, "--topics", "/odom", "/ground_truth", "--remap",
                "/odom:=/truth_odom", "--remap", "/ground_truth:=/odom", "--rate", 0,
                "--wait-for-subscribers", 30, domain=ros_run.domain, tmp_path=tmp_path)
    expected = {"/odom": len(bag["/ground_truth"].data), "/truth_odom": len(bag["/odom"].data)}
    play_to_end(ros_run, play, inboxes, expected)
    counts = {name: len(inbox) for name, inbox in inboxes.items()}
    print(f"swap /odom <-> /ground_truth: received {counts}, expected {expected} "
          f"(and none on /ground_truth)")
    assert inboxes["/odom"].messages == on_the_wire(bag["/ground_truth"].data)
    assert inboxes["/truth_odom"].messages == on_the_wire(bag["/odom"].data)
    assert counts["/ground_truth"] == 0


def _loop_for(ros_run, path, topic, msgtype, seconds, tmp_path, *options):
    """``dwmr play PATH --loop`` for about ``seconds`` after its first message arrives;
    the reception times (s) on ``topic``."""
    inbox = ros_run.probe.subscribe(topic, msg_class(msgtype), RELIABLE, raw=True)
    play = Play(path, "--loop", "--wait-for-subscribers", 30, *options,
                domain=ros_run.domain, tmp_path=tmp_path)
    try:
        assert ros_run.probe.spin_until(lambda: len(inbox) >= 1, PLAY_TIMEOUT), play.stderr
        ros_run.probe.spin_for(seconds)
        play.proc.send_signal(signal.SIGINT)
        ros_run.probe.spin_until(lambda: not play.running(), 10.0)
    finally:
        play.kill()
    assert play.wait(5.0) == 0, play.stderr
    return np.array([t for t, _ in inbox.items]) * 1e-9, play


def test_loop_of_a_latched_reference_alone_republishes_it_once_a_pass(ros_run, experiment_bag,
                                                                     tmp_path):
    """``--topics /reference --loop``: one latched Path in a 3 s bag. A pass lasts the bag's
    span (at rate 4: 0.75 s), so the Path goes out once a pass, not in a busy loop (217,050
    times in 3.4 s)."""
    bag = recorded(experiment_bag)
    bag_end = max(int(r.log_ns[-1]) for r in bag.values())
    pass_s = (bag_end - int(bag["/reference"].log_ns[0])) * 1e-9 / 4.0
    recv, play = _loop_for(ros_run, experiment_bag, "/reference", "nav_msgs/msg/Path", 3.0,
                           tmp_path, "--topics", "/reference", "--rate", 4)
    span = recv[-1] - recv[0]
    gaps = np.diff(recv)
    print(f"--loop of /reference alone at rate 4 (a pass {pass_s:.3f} s): {len(recv)} messages "
          f"in {span:.3f} s, gaps {gaps.min():.3f}-{gaps.max():.3f} s; "
          f"{play.stderr.strip().splitlines()[-1]}")
    assert len(recv) >= 3
    assert len(recv) <= span / pass_s + 2
    assert np.median(gaps) > 0.9 * pass_s


def test_loop_of_a_bag_of_one_message_is_republished_at_a_bounded_rate(ros_run, tmp_path):
    """A bag of one message spans no time: each pass lasts LOOP_PASS_MIN_S of wall time."""
    from dwmr_stsmc.ros.player import LOOP_PASS_MIN_S

    path = tmp_path / "one"
    synthesize_run(path, duration=0.0, cmd_topic=None, reference=None)
    assert [len(r.data) for r in recorded(path).values()] == [1]
    recv, play = _loop_for(ros_run, path, "/odom", "nav_msgs/msg/Odometry", 2.0, tmp_path)
    span = recv[-1] - recv[0]
    print(f"--loop of a bag of one message: {len(recv)} messages in {span:.3f} s "
          f"({len(recv) / max(span, 1e-9):.1f} per s; at most one per {LOOP_PASS_MIN_S} s); "
          f"{play.stderr.strip().splitlines()[-1]}")
    assert len(recv) >= 5
    assert len(recv) <= span / LOOP_PASS_MIN_S + 2


def test_sigint_stops_publishing_and_exits_0_with_a_summary(ros_run, rosbag2_bag, tmp_path):
    bag = recorded(rosbag2_bag)
    odom = ros_run.probe.subscribe("/odom", msg_class("nav_msgs/msg/Odometry"), RELIABLE,
                                   raw=True)
    play = Play(rosbag2_bag, "--topics", "/odom", "--rate", 0.5, "--wait-for-subscribers", 30,
                domain=ros_run.domain, tmp_path=tmp_path)
    try:
        assert ros_run.probe.spin_until(lambda: len(odom) >= 20, PLAY_TIMEOUT), play.stderr
        sent_at = time.monotonic()
        play.proc.send_signal(signal.SIGINT)
        ros_run.probe.spin_until(lambda: not play.running(), 10.0)
        exit_s = time.monotonic() - sent_at
    finally:
        play.kill()
    assert play.wait(5.0) == 0
    last = play.stderr.strip().splitlines()[-1]
    print(f"SIGINT after {len(odom)} messages: exit 0 after {exit_s:.3f} s; {last}")
    assert last.startswith("dwmr play: stopped: ") and "Traceback" not in play.stderr
    sent = int(last.split("stopped: ")[1].split()[0])
    assert len(odom) <= sent < len(bag["/odom"].data)
    assert odom.messages == on_the_wire(bag["/odom"].data[:len(odom)])
    assert exit_s < 3.0


def test_a_truncated_bag_plays_as_far_as_it_goes(ros_run, tmp_path):
    path = tmp_path / "cut"
    synthesize_run(path, duration=120.0, reference=None)
    mcap = next(path.glob("*.mcap"))
    size = mcap.stat().st_size
    with open(mcap, "r+b") as f:
        f.truncate(int(size * 0.6))
    with open_bag(path) as b:
        assert b.truncated
        counts = dict(b.counts)
        raw = b.read(list(b.topics))
    inboxes = subscribe_all(ros_run.probe, raw)
    play = Play(path, "--rate", 0, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    play_to_end(ros_run, play, inboxes, counts)
    warnings = [ln for ln in play.stderr.splitlines() if "warning" in ln]
    print(f"truncated at 60 %: played {counts} ({warnings[0]})")
    assert len(warnings) == 1 and "truncated" in warnings[0]
    for name, r in raw.items():
        assert inboxes[name].messages == on_the_wire(r.data) and len(r.data) > 100


def test_a_ros1_topic_without_a_ros2_type_is_named_in_one_warning_and_skipped(ros_run,
                                                                              tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from dwmr_stsmc.testing.synthetic_bags import message_builders

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("std_msgs/Header header\nbool[] front_bumpers\n"
                                      "bool[] rear_bumpers\n", "rosaria/msg/BumperState"))
    build = message_builders(store)
    path = tmp_path / "rosaria.bag"
    with Writer(path) as w:
        pose = w.add_connection("/RosAria/pose", "nav_msgs/msg/Odometry", typestore=store)
        bump = w.add_connection("/RosAria/bumper_state", "rosaria/msg/BumperState",
                                typestore=store)
        T = store.types
        for k in range(20):
            t = 1_700_000_000_000_000_000 + k * 100_000_000
            odom = build["odometry"](t, 0.1 * k, 0.0, 0.0, 1.0, 0.0)
            w.write(pose, t, bytes(store.serialize_ros1(odom, "nav_msgs/msg/Odometry")))
            msg = T["rosaria/msg/BumperState"](
                header=T["std_msgs/msg/Header"](seq=k, stamp=T["builtin_interfaces/msg/Time"](
                    sec=t // 10**9, nanosec=t % 10**9), frame_id=""),
                front_bumpers=np.zeros(5, dtype=bool), rear_bumpers=np.zeros(5, dtype=bool))
            w.write(bump, t, bytes(store.serialize_ros1(msg, "rosaria/msg/BumperState")))
    odom = ros_run.probe.subscribe("/RosAria/pose", msg_class("nav_msgs/msg/Odometry"),
                                   RELIABLE, raw=True)
    play = Play(path, "--rate", 0, "--wait-for-subscribers", 30, domain=ros_run.domain,
                tmp_path=tmp_path)
    play_to_end(ros_run, play, {"/RosAria/pose": odom}, {"/RosAria/pose": 20})
    warnings = [ln for ln in play.stderr.splitlines() if "warning" in ln]
    print(warnings)
    assert len(warnings) == 1 and "/RosAria/bumper_state" in warnings[0]
    assert "rosaria/msg/BumperState" in warnings[0] and len(odom) == 20


# --- one-line errors (no ROS started) ------------------------------------------------------

def _garbage_mcap(tmp_path):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    return path


ERRORS = {
    "missing bag": (lambda p, b: [str(p / "nope")], "no such file"),
    "corrupt bag": (lambda p, b: [str(_garbage_mcap(p))], "not a bag"),
    "unknown topic": (lambda p, b: [str(b), "--topics", "/nope"], "no topic /nope; the bag has"),
    "rate -1": (lambda p, b: [str(b), "--rate", "-1"], "--rate must be a finite number >= 0"),
    "rate nan": (lambda p, b: [str(b), "--rate", "nan"], "--rate must be a finite number >= 0"),
    "start past the end": (lambda p, b: [str(b), "--start", "100"], "no message to play"),
    "duration 0": (lambda p, b: [str(b), "--duration", "0"], "--duration must be > 0"),
    "remap without :=": (lambda p, b: [str(b), "--remap", "odom"], "--remap needs FROM:=TO"),
    "remap of an unknown topic": (lambda p, b: [str(b), "--remap", "/x:=/y"], "no topic /x"),
    "clock nan": (lambda p, b: [str(b), "--clock", "nan"], "--clock must be a finite"),
    "start 1e300": (lambda p, b: [str(b), "--start", "1e300"], "no message to play"),
    "clock 1e-300": (lambda p, b: [str(b), "--clock", "1e-300"],
                     "less than one message in 292 years"),
    "rate 1e-300": (lambda p, b: [str(b), "--rate", "1e-300"], "more than the 292 years"),
    "delay 1e300": (lambda p, b: [str(b), "--delay", "1e300"], "--delay must be at most"),
}


@pytest.mark.parametrize("case", list(ERRORS), ids=list(ERRORS))
def test_bad_input_is_one_line_error(tmp_path, rosbag2_bag, capsys, case):
    make, text = ERRORS[case]
    code = dwmr(["play", *make(tmp_path, rosbag2_bag)])
    err = capsys.readouterr().err.strip().splitlines()
    print(f"{case}: exit {code}: {err}")
    assert code == 1 and len(err) == 1 and err[0].startswith("dwmr play: error: ")
    assert text in err[0]


# --- the pure half ---------------------------------------------------------------------------

def _q(reliability="reliable", durability="volatile", history="unknown", depth=0):
    return {"reliability": reliability, "durability": durability, "history": history,
            "depth": depth}


@pytest.mark.parametrize("profiles,expected", [
    ([], PlayQos(True, False, PLAY_DEPTH)),
    ([_q()], PlayQos(True, False, PLAY_DEPTH)),
    ([_q("best_effort")], PlayQos(False, False, PLAY_DEPTH)),
    ([_q(), _q("best_effort")], PlayQos(False, False, PLAY_DEPTH)),
    ([_q(durability="transient_local")], PlayQos(True, True, 1)),
    ([_q(durability="transient_local", history="keep_last", depth=5)], PlayQos(True, True, 5)),
    ([_q(durability="transient_local"), _q()], PlayQos(True, False, PLAY_DEPTH)),
], ids=["none recorded", "reliable", "best effort", "mixed reliability", "latched",
        "latched depth 5", "latched and volatile"])
def test_play_qos_follows_the_recorded_offers(profiles, expected):
    assert play_qos(profiles) == expected


def test_recorded_qos_is_read_from_every_bag_kind(experiment_bag, tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from dwmr_stsmc.testing.synthetic_bags import message_builders

    with open_bag(experiment_bag) as b:
        assert play_qos(b.qos["/reference"]) == PlayQos(True, True, 1)
        assert play_qos(b.qos["/odom"]) == PlayQos(True, False, PLAY_DEPTH)
    cut = tmp_path / "cut"
    shutil.copytree(experiment_bag, cut)
    mcap = next(cut.glob("*.mcap"))
    with open(mcap, "r+b") as f:
        f.truncate(mcap.stat().st_size - 100)      # its summary gone: salvaged
    with open_bag(cut) as b:
        assert b.truncated and play_qos(b.qos["/reference"]).transient_local
    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "latched.bag"
    with Writer(path) as w:
        c = w.add_connection("/path", "nav_msgs/msg/Path", typestore=store, latching=1)
        w.write(c, 1, bytes(store.serialize_ros1(message_builders(store)["path"](0, []),
                                                 "nav_msgs/msg/Path")))
    with open_bag(path) as b:
        assert play_qos(b.qos["/path"]) == PlayQos(True, True, 1)


def test_timeline_puts_the_clock_on_a_grid_and_before_each_message():
    log = np.array([0, 3, 3, 25, 25, 40], dtype=np.int64) + 1000
    events = list(timeline(log, 10))
    assert events == [(1000, -1), (1000, 0), (1003, -1), (1003, 1), (1003, 2), (1010, -1),
                      (1020, -1), (1025, -1), (1025, 3), (1025, 4), (1030, -1), (1040, -1),
                      (1040, 5)]
    assert list(timeline(log)) == [(int(t), i) for i, t in enumerate(log)]


def test_load_playlist_window_remap_and_latched_first(experiment_bag):
    full = load_playlist(experiment_bag)
    part = load_playlist(experiment_bag, topics=["reference", "/odom"], start=2.5, duration=0.5,
                         remap=["odom:=robot/odom"])
    assert {t.name: t.out for t in part.topics} == {
        "/reference": "/reference", "/odom": "/robot/odom"}
    # The Path, recorded before the window, goes out first at its start.
    assert part.latched_first == 1 and part.topics[part.topic[0]].name == "/reference"
    assert part.log_ns[0] == part.start_ns == full.bag_start_ns + 2_500_000_000
    assert np.all(np.diff(part.log_ns) >= 0) and part.log_ns[-1] <= part.start_ns + 500_000_000
    assert part.counts()["/odom"] == int(np.count_nonzero(
        (full.log_ns >= part.start_ns) & (full.log_ns <= part.start_ns + 500_000_000)
        & (full.topic == [t.name for t in full.topics].index("/odom"))))


def test_a_duration_past_the_end_plays_the_whole_bag(rosbag2_bag):
    """A window longer than int64 ns holds (1e300 s, 1e10 s from 1 s in) is the rest of the
    bag, not an OverflowError."""
    full = load_playlist(rosbag2_bag)
    for start, duration in ((0.0, 1e300), (0.0, 1e10), (1.0, 1e300)):
        part = load_playlist(rosbag2_bag, start=start, duration=duration)
        print(f"--start {start:g} --duration {duration:g}: {len(part)} of {len(full)} messages, "
              f"window to {(part.window_end_ns - full.bag_start_ns) * 1e-9:.3f} s")
        assert part.window_end_ns == full.bag_end_ns and part.end_ns == full.end_ns
        assert np.array_equal(part.log_ns[part.latched_first:],
                              full.log_ns[full.log_ns >= part.start_ns])
        assert (len(part) == len(full)) == (start == 0.0)


def test_timeline_with_an_end_keeps_the_clock_going_to_it():
    log = np.array([0, 3], dtype=np.int64) + 1000
    assert list(timeline(log, 10, 1025)) == [(1000, -1), (1000, 0), (1003, -1), (1003, 1),
                                             (1010, -1), (1020, -1), (1025, -1)]
    assert list(timeline(log, 0, 1025)) == list(timeline(log))


def test_parse_remap_refuses_what_is_not_a_remap():
    assert parse_remap("/odom:=/robot/odom") == ("/odom", "/robot/odom")
    for bad in ("odom", ":=x", "x:=", "x:=bad name", "x:=a//b"):
        with pytest.raises(ConfigError):
            parse_remap(bad)


def test_ros1_conversion_gives_rosbags_cdr(ros1_bag):
    from rosbags.typesys import Stores, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    pl = load_playlist(ros1_bag)
    assert {t.msgtype for t in pl.topics} == {"nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist"}
    i = [t.name for t in pl.topics].index("/RosAria/pose")
    first = pl.data[int(np.flatnonzero(pl.topic == i)[0])]
    msg = jazzy.deserialize_cdr(first, "nav_msgs/msg/Odometry")
    assert msg.header.frame_id == "odom" and math.isfinite(msg.pose.pose.position.x)
