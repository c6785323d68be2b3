"""SIGKILL the recorder mid-run at 1000 msg/s: what survives, and repair makes it whole.

The publisher stamps each odometry message with the wall time it was sent and numbers it
(``pose.position.x = k``); the recorder's log times are DDS reception times on the same
clock. The recorder flushes and fsyncs every 0.5 s (``flush_period``), so at most about
the last second before the kill may be missing, and nothing before it.
"""

import signal

import pytest
from rosproc import record_and_signal

from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.tools.repair import repair_bag

RATE = 500.0          # per topic: odom + cmd_vel = 1000 msg/s
RUN_S = 4.0
KILL_AFTER_S = 2.5


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kill")
    run = record_and_signal(tmp, signal.SIGKILL, rate=RATE, duration=RUN_S,
                            after_s=KILL_AFTER_S)
    with open_bag(tmp / "bag") as bag:
        raw = bag.read(["/odom"])["/odom"]
        warnings = list(bag.warnings)
        xs = [bag.deserialize(d, raw.msgtype).pose.pose.position.x for d in raw.data]
    return {**run, "kill_ns": run["signal_ns"], "xs": xs, "log_ns": raw.log_ns,
            "warnings": warnings}


def test_reading_a_killed_bag_warns_that_it_is_truncated(killed):
    assert any("truncated" in w and "dwmr repair" in w for w in killed["warnings"])


def test_survivors_are_every_message_up_to_the_last_flush(killed):
    xs = killed["xs"]
    assert xs, "nothing survived"
    assert xs == [float(k) for k in range(len(xs))]


def test_at_most_the_last_second_before_the_kill_is_lost(killed, record_property):
    lost_s = (killed["kill_ns"] - int(killed["log_ns"].max())) / 1e9
    fraction = len(killed["xs"]) / killed["published_before"]
    record_property("lost_s", lost_s)
    record_property("survived_fraction", fraction)
    print(f"survived {len(killed['xs'])}/{killed['published_before']} odometry messages "
          f"({fraction:.1%}); lost the last {lost_s:.3f} s before the kill")
    assert lost_s <= 1.0


def test_repair_makes_the_bag_readable_by_rosbags(killed):
    from rosbags.highlevel import AnyReader

    report = repair_bag(killed["bag"])
    assert [r.rewritten for r in report] == [True]
    with AnyReader([killed["bag"]]) as reader:
        conns = [c for c in reader.connections if c.topic == "/odom"]
        xs = [reader.deserialize(raw, c.msgtype).pose.pose.position.x
              for c, _, raw in reader.messages(connections=conns)]
    assert xs == killed["xs"]


def test_repaired_metadata_counts_what_survived(killed):
    import yaml

    repair_bag(killed["bag"])   # idempotent: a complete file is left as is
    info = yaml.safe_load((killed["bag"] / "metadata.yaml").read_text())
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]}
    assert counts["/odom"] == len(killed["xs"])
