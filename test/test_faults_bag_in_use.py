"""``dwmr repair`` and ``dwmr eval`` on a bag that is still being recorded.

A real recorder process records ``odom`` and ``cmd_vel`` from a publisher process (250 Hz
each, 500 msg/s, ``pose.position.x`` / ``linear.x`` = k) over DDS; 1.5 s into the run
``dwmr repair`` and ``dwmr eval`` are run on its bag (the installed command's code, as a
subprocess). Repair must refuse in one line naming the recorder's pid and touch nothing;
eval must read as far as the last flush and say that the bag is being recorded. After the
recorder finishes (SIGINT), rosbags' ``AnyReader`` (an independent reader) must find every
message the publisher sent, as many as ``metadata.yaml`` counts. A killed recorder's lock
is free (the kernel releases it): its bag is repaired. A bag another program writes (rosbags'
own MCAP writer, holding the file open) is refused too, naming that program's pid.
"""

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dwmr_stsmc.bag import RECORDING_LOCK
from support.bags import anyreader_counts, anyreader_values, metadata_counts
from support.paths import timed_dwmr
from support.scenarios import record_and_signal

RATE = 250.0            # per topic
RUN_S = 4.0
ATTEMPT_AFTER_S = 1.5   # into the publishing: the recorder has flushed a few times


def _snapshot(bag: Path) -> dict:
    """Names in the bag directory, and metadata.yaml's text."""
    return {"names": sorted(p.name for p in bag.iterdir()),
            "metadata": (bag / "metadata.yaml").read_text()}


def _attempt(bag: Path):
    """Repair and eval of ``bag`` while it is being recorded, ATTEMPT_AFTER_S into it."""
    def attempt(rec, pub) -> dict:
        time.sleep(ATTEMPT_AFTER_S)
        run = {"before": _snapshot(bag)}
        lock = bag / RECORDING_LOCK
        run["lock_pid"] = lock.read_text().strip() if lock.exists() else None
        run["repair"], run["repair_s"] = timed_dwmr("repair", bag)
        run["after"] = _snapshot(bag)
        run["eval"], run["eval_s"] = timed_dwmr("eval", bag, "--trajectory", "line", "--json")
        return run
    return attempt


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """Run the recorder; attempt repair and eval on its bag while it records; SIGINT once
    the publisher is done."""
    tmp = tmp_path_factory.mktemp("bag_in_use")
    run = record_and_signal(tmp, signal.SIGINT, rate=RATE, duration=RUN_S,
                            while_recording=_attempt(tmp / "bag"))
    bag = run["bag"]
    run.update(pid=run["recorder"].pid, published=run["done"]["count"],
               counts=anyreader_counts(bag), xs=anyreader_values(bag, "/odom"),
               metadata_counts=metadata_counts(bag))
    return run


def test_repair_of_a_live_bag_is_refused_in_one_line_naming_the_recorder(live):
    proc = live["repair"]
    print(f"dwmr repair of the live bag: exit {proc.returncode} in {live['repair_s']:.2f} s: "
          f"{proc.stderr.strip()}")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"dwmr repair: error: {live['bag']} is being recorded (pid {live['pid']} holds its "
        "lock): stop the recorder first"]
    assert live["lock_pid"] == str(live["pid"])


def test_repair_of_a_live_bag_touches_nothing(live):
    print(f"bag directory before: {live['before']['names']}, after: {live['after']['names']}")
    assert live["after"] == live["before"]
    assert live["running_at_signal"] and live["code"] == 0


def test_every_message_the_live_recorder_wrote_is_in_the_bag(live):
    n = live["published"]
    print(f"published {n} odom + {n} cmd_vel; rosbags AnyReader: {live['counts']}; "
          f"metadata.yaml: {live['metadata_counts']}")
    assert live["counts"] == live["metadata_counts"] == {"/odom": n, "/cmd_vel": n}
    assert live["xs"] == [float(k) for k in range(n)]     # each one, in order
    assert not (live["bag"] / RECORDING_LOCK).exists()   # removed when the bag was closed


def test_eval_of_a_live_bag_says_it_is_being_recorded(live):
    proc = live["eval"]
    doc = json.loads(proc.stdout)
    samples = doc["runs"][0]["samples"]
    warning = [ln for ln in proc.stderr.splitlines() if "being recorded" in ln]
    print(f"dwmr eval of the live bag: exit {proc.returncode}, {samples} odometry samples "
          f"(of {live['published']} published by the end): {warning}")
    assert proc.returncode == 0 and 0 < samples < live["published"]
    assert len(warning) == 1 and warning[0].startswith(
        f"dwmr eval: warning: {live['bag']} is being recorded (pid {live['pid']} holds its "
        "lock): read up to the last flush (")
    assert "dwmr repair" not in proc.stderr and "truncated" not in proc.stderr


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    run = record_and_signal(tmp_path_factory.mktemp("bag_killed"), signal.SIGKILL, rate=RATE,
                            duration=2.0, after_s=1.2)
    bag = run["bag"]
    run["lock_left"] = (bag / RECORDING_LOCK).exists()
    run["repair"], _ = timed_dwmr("repair", bag)
    run["lock_after"] = (bag / RECORDING_LOCK).exists()
    run["counts"] = anyreader_counts(bag)
    return run


def test_a_killed_recorders_lock_is_free_and_its_bag_is_repaired(killed):
    proc = killed["repair"]
    print(f"after SIGKILL: lock file left {killed['lock_left']}; dwmr repair exit "
          f"{proc.returncode}: {proc.stdout.strip().splitlines()[:1]}; AnyReader "
          f"{killed['counts']}")
    assert killed["lock_left"]                 # the file stays, the kernel freed the lock
    assert proc.returncode == 0 and "rewrote" in proc.stdout
    assert not killed["lock_after"] and killed["counts"]["/odom"] > 0


FOREIGN_WRITER = textwrap.dedent("""
    import sys
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types["std_msgs/msg/String"]
    n = int(sys.argv[2])
    with Writer(sys.argv[1], version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", String.__msgtype__, typestore=store)
        for k in range(n):
            writer.write(conn, 1_000_000 * (k + 1), store.serialize_cdr(String(data=str(k)),
                                                                        String.__msgtype__))
        print("written", flush=True)
        sys.stdin.readline()      # the file stays open for writing until told
""")


def test_a_bag_another_program_writes_is_refused_naming_its_pid(tmp_path):
    bag, n = tmp_path / "foreign", 2000
    writer = subprocess.Popen([sys.executable, "-c", FOREIGN_WRITER, str(bag), str(n)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "written"
        before = sorted(p.name for p in bag.iterdir())
        proc, took = timed_dwmr("repair", bag)
        after = sorted(p.name for p in bag.iterdir())
        writer.stdin.write("\n")
        writer.stdin.flush()
        assert writer.wait(30) == 0
    finally:
        if writer.poll() is None:
            writer.kill()
    counts = anyreader_counts(bag)
    print(f"dwmr repair while rosbags writes {bag.name}: exit {proc.returncode} in {took:.2f} s: "
          f"{proc.stderr.strip()}; files {before} -> {after}; AnyReader after: {counts}")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"dwmr repair: error: {bag} is being recorded (pid {writer.pid} has foreign.mcap "
        "open for writing): stop the recorder first"]
    assert after == before
    assert counts == {"/chatter": n}
