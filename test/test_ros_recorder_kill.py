"""SIGKILL the recorder mid-run at 1000 msg/s: what survives, and repair makes it whole.

The publisher stamps each odometry message with the wall time it was sent and numbers it
(``pose.position.x = k``); the recorder's log times are DDS reception times on the same
clock. The recorder flushes and fsyncs every 0.5 s (``flush_period``), so at most about
the last second before the kill may be missing, and nothing before it.
"""

import pytest

from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.cli.repair import repair_bag
from support.bags import anyreader_values, metadata_counts
from support.scenarios import own_copy


@pytest.fixture(scope="module")
def killed(killed_recording, tmp_path_factory):
    run = own_copy(killed_recording, tmp_path_factory.mktemp("kill"))
    with open_bag(run["bag"]) as bag:
        raw = bag.read(["/odom"])["/odom"]
        warnings = list(bag.warnings)
        xs = [bag.deserialize(d, raw.msgtype).pose.pose.position.x for d in raw.data]
    return {**run, "xs": xs, "log_ns": raw.log_ns, "warnings": warnings}


def test_reading_a_killed_bag_warns_that_it_is_truncated(killed):
    assert any("truncated" in w and "dwmr repair" in w for w in killed["warnings"])


def test_survivors_are_every_message_up_to_the_last_flush(killed):
    xs = killed["xs"]
    assert xs, "nothing survived"
    assert xs == [float(k) for k in range(len(xs))]


def test_at_most_the_last_second_before_the_kill_is_lost(killed, record_property):
    lost_s = (killed["signal_ns"] - int(killed["log_ns"].max())) / 1e9
    fraction = len(killed["xs"]) / killed["published_before"]
    record_property("lost_s", lost_s)
    record_property("survived_fraction", fraction)
    print(f"survived {len(killed['xs'])}/{killed['published_before']} odometry messages "
          f"({fraction:.1%}); lost the last {lost_s:.3f} s before the kill")
    assert lost_s <= 1.0


def test_repair_makes_the_bag_readable_by_rosbags(killed):
    report = repair_bag(killed["bag"])
    assert [r.rewritten for r in report] == [True]
    assert anyreader_values(killed["bag"], "/odom") == killed["xs"]


def test_repaired_metadata_counts_what_survived(killed):
    repair_bag(killed["bag"])   # idempotent: a complete file is left as is
    assert metadata_counts(killed["bag"])["/odom"] == len(killed["xs"])
