"""The recorder node as a real process over DDS on loopback, read back by independent readers.

A publisher process sends ``odom`` (``pose.position.x = k``) and ``cmd_vel``
(``linear.x = k``) once the recorder subscribes, plus a transient-local ``reference`` it
published before the recorder started. Each recording gets its own ROS_DOMAIN_ID.
"""

import signal

import pytest

from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.ros.process.procs import signal_then_kill
from dwmr_stsmc.ros.process.runtime import EXIT_CONFIG
from support.bags import anyreader_values, bag_info, metadata_counts
from support.nodes import own_env, start_recorder
from support.scenarios import record_and_signal

TOPICS = ["odom", "cmd_vel", "reference", "/diagnostics"]


@pytest.fixture
def env():
    """An environment with a domain id of its own, released after the test."""
    with own_env() as e:
        yield e


def record(tmp, *, sig=signal.SIGINT, rate=200.0, duration=1.5, **params):
    """Record a publisher run, stop the recorder with ``sig``; return (bag, events, recorder)."""
    run = record_and_signal(tmp, sig, rate=rate, duration=duration, topics=TOPICS,
                            publisher={"path": True}, **params)
    rec = run["recorder"]
    assert run["start"]["subscribed"], "the recorder never subscribed: " + rec.log_tail(5)
    return run["bag"], run["done"], rec, run["code"]


@pytest.fixture(scope="module")
def sigint_run(tmp_path_factory):
    return record(tmp_path_factory.mktemp("sigint"))


def test_recorder_exits_zero_on_sigint(sigint_run):
    _, _, rec, rc = sigint_run
    assert rc == 0, rec.log_tail(10)


def test_rosbags_anyreader_reads_every_published_odometry_message(sigint_run):
    bag, done, _, _ = sigint_run
    xs = anyreader_values(bag, "/odom", lambda m: m.pose.pose.position.x)
    assert xs == [float(k) for k in range(done["count"])]


def test_rosbags_anyreader_reads_every_published_command(sigint_run):
    bag, done, _, _ = sigint_run
    vs = anyreader_values(bag, "/cmd_vel", lambda m: m.linear.x)
    assert vs == [float(k) for k in range(done["count"])]


def test_mcap_reader_decodes_the_file_independently(sigint_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag, done, _, _ = sigint_run
    files = sorted(bag.glob("*.mcap"))
    xs = []
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _, msg in reader.iter_decoded_messages(topics=["/odom"]):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            xs.append(msg.pose.pose.position.x)
    assert xs == [float(k) for k in range(done["count"])]


def test_metadata_yaml_counts_match_the_messages(sigint_run):
    bag, done, _, _ = sigint_run
    info = bag_info(bag)
    counts = metadata_counts(bag)
    assert (info["version"], info["storage_identifier"]) == (9, "mcap")
    assert counts["/odom"] == counts["/cmd_vel"] == done["count"]
    assert info["message_count"] == sum(counts.values())


def test_transient_local_reference_published_before_start_is_recorded(sigint_run):
    bag, _, _, _ = sigint_run
    lengths = anyreader_values(bag, "/reference", lambda m: len(m.poses))
    assert lengths == [3]


def test_reference_subscription_is_recorded_as_transient_local(sigint_run):
    bag, _, _, _ = sigint_run
    info = bag_info(bag)
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
           for t in info["topics_with_message_count"]}
    assert qos["/reference"]["durability"] == "transient_local"
    assert qos["/odom"]["durability"] == "volatile"


def test_diagnostics_report_the_recorder_counts(sigint_run):
    bag, done, _, _ = sigint_run

    def recorder_status(msg):
        for status in msg.status:
            if status.name.endswith("recorder"):
                return {kv.key: kv.value for kv in status.values}
        return None

    reports = [r for r in anyreader_values(bag, "/diagnostics", recorder_status) if r]
    assert reports, "no recorder status on /diagnostics"
    assert int(reports[-1]["/odom count"]) <= done["count"]
    assert reports[-1]["dropped"] == "0"


def test_final_log_reports_per_topic_counts_and_drops(sigint_run):
    _, done, rec, _ = sigint_run
    assert f"/odom: {done['count']} messages, 0 dropped" in rec.log_text()


def test_sigterm_also_finishes_the_bag(tmp_path):
    bag, done, rec, rc = record(tmp_path, sig=signal.SIGTERM, duration=1.0)
    assert rc == 0, rec.log_tail(10)
    with open_bag(bag) as b:
        assert not b.warnings and b.counts["/odom"] == done["count"]


@pytest.mark.parametrize("topics", [["odom", "cmd_vel", "/clock"], ["odom", "cmd_vel"]],
                         ids=["clock-recorded", "clock-not-recorded"])
def test_under_sim_time_log_times_are_the_simulated_clock(tmp_path, topics):
    record_and_signal(tmp_path, signal.SIGINT, rate=200.0, duration=1.0,
                      topics=topics, use_sim_time=True,
                      publisher={"clock": True, "sim_t0_s": 1000.0})
    with open_bag(tmp_path / "bag") as bag:
        raw = bag.read(["/odom"])["/odom"]
        stamps = [bag.deserialize(d, raw.msgtype).header.stamp for d in raw.data]
    sim = [s.sec * 10 ** 9 + s.nanosec for s in stamps]
    assert 1000e9 <= min(raw.log_ns) and max(raw.log_ns) < 1002e9   # sim time, not wall time
    # /clock goes out just before each odometry message, so the sim time at its arrival is
    # its stamp, whenever the recorder takes it (measured: 0 s; before, the recorder's own
    # clock at take time, up to a few ticks off); one 5 ms tick allowed.
    lag = [(s - log) / 1e9 for s, log in zip(sim, raw.log_ns.tolist(), strict=True)]
    print(f"sim-time lag of log times: max {max(lag):.4f} s, min {min(lag):.4f} s")
    assert max(abs(x) for x in lag) <= 0.005


def test_sim_clock_map_gives_the_last_clock_that_arrived_before():
    from dwmr_stsmc.bag import SimClockMap

    clock = SimClockMap(keep=3)
    assert clock.at(5) is None and clock.first is None    # no /clock yet: no time
    for received, sim in [(100, 1000), (200, 1015), (300, 1030)]:
        clock.add(received, sim)
    assert [clock.at(t) for t in (50, 100, 199, 200, 250, 300, 10 ** 12)] == \
        [None, 1000, 1000, 1015, 1015, 1030, 1030]         # before the first: not known
    assert clock.first == 1000
    clock.add(290, 1045)                            # the reception clock stepped back
    assert clock.at(300) == 1045 and clock.at(299) == 1015
    for k in range(5):                              # beyond 2 * keep: the oldest go
        clock.add(400 + k, 2000 + k)
    assert clock.at(0) == clock.first > 1000 and clock.at(402) == 2002


def test_under_sim_time_messages_before_the_first_clock_are_logged_at_it(tmp_path, env):
    """Under use_sim_time a message that arrives before any /clock is kept and logged at the
    first sim time, not at 0 (which put a bag's start in 1970)."""
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock

    from dwmr_stsmc.ros.probe import Probe

    rec = start_recorder(tmp_path / "bag", env, log_dir=tmp_path, topics=["odom", "/clock"],
                         use_sim_time=True)
    try:
        with Probe(int(env["ROS_DOMAIN_ID"])) as probe:
            odom = probe.publisher("odom", Odometry, 100)
            clock = probe.publisher("/clock", Clock, 10)
            rec.wait_for_log(r"matched /odom \(", 60.0)
            assert probe.spin_until(lambda: odom.get_subscription_count() > 0, 30.0)
            for _ in range(3):
                odom.publish(Odometry())
                probe.spin_for(0.05)
            probe.spin_for(0.5)
            tick = Clock()
            tick.clock.sec = 500
            for _ in range(5):          # until the recorder has matched /clock, too
                clock.publish(tick)
                probe.spin_for(0.2)
            odom.publish(Odometry())
            probe.spin_for(0.5)
        assert rec.stop(signal_then_kill(signal.SIGINT)) == 0
    finally:
        rec.stop()
    with open_bag(tmp_path / "bag") as bag:
        raw = bag.read(["/odom"])["/odom"]
    print(f"odometry log times: {(raw.log_ns * 1e-9).tolist()} s")
    assert len(raw.data) == 4
    assert raw.log_ns.min() >= 500e9


def test_split_by_duration_gives_several_files_rosbags_reads_as_one(tmp_path):
    bag, done, _, rc = record(tmp_path, duration=2.6, max_duration_s=1.0)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 3, files
    xs = anyreader_values(bag, "/odom", lambda m: m.pose.pose.position.x)
    assert xs == [float(k) for k in range(done["count"])]


@pytest.mark.parametrize("param,value", [("flush_period", 2.0), ("flush_period", 0.0),
                                         ("max_size_mb", -1.0), ("compression", "brotli")],
                         ids=["flush-too-long", "flush-zero", "negative-size", "bad-compression"])
def test_bad_parameter_is_one_line_error_and_exit_2(tmp_path, env, param, value):
    with start_recorder(tmp_path / "bag", env, log_dir=tmp_path, **{param: value}) as rec:
        rc = rec.wait(30.0)
    text = rec.log_text()
    assert rc == EXIT_CONFIG, text      # a start-up error, as for every node
    assert len([ln for ln in rec.log_lines() if ln.strip()]) == 1, text
    assert "Traceback" not in text
    assert param in text
    assert not (tmp_path / "bag").exists()


def test_existing_output_is_refused(tmp_path, env):
    (tmp_path / "bag").mkdir()
    with start_recorder(tmp_path / "bag", env, log_dir=tmp_path) as rec:
        rc = rec.wait(30.0)
    assert rc == EXIT_CONFIG and "exists already" in rec.log_text()
    assert "Traceback" not in rec.log_text()
