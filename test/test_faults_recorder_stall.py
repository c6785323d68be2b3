"""A recorder stopped (SIGSTOP) for 1 s in the middle of a lockstep ``dwmr experiment``
loses no message.

A real run as a subprocess (four node processes over DDS, as fast as the machine goes: up
to about 25x real time with the recorder stopped, odometry every 5 ms of sim time, so some
5,000 odometry messages and 1,700 of each per-tick topic a second of wall time); its
recorder is stopped for ``STALL_S`` once the run is running, and continued while the run
still runs. Then every control instant must be in the bag on every per-tick topic (and
every 5 ms odometry sample), read with the package's reader and with the ``mcap`` library
on its own; the recorder's ``dropped`` is 0 in the run's ``--json`` row
(``recorder_dropped``) and in each of its reports on ``/diagnostics`` (recorded in the bag).
How many messages a stall holds up depends on how fast the lockstep runs, which on a
machine busy with other work can be a few times real time only; so the same stall is also
made at a set rate: the load publisher sending ``odom`` and ``cmd_vel`` at 3,000 messages a
second each, reliable and as deep as the nodes' per-tick publishers (``qos.DATA``), so that
a 1 s stall holds up more than the 2,000 a subscription of the recorder used to keep.

``DWMR_RECORDER_STALL_S`` stalls it for longer, to measure what a longer stall loses
(docs/reliability.md); the tests then print the figures and assert nothing of them.
"""

import json
import os
import signal
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from dwmr_stsmc.analysis.ros_run import START_TIME
from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.bag.decode import decode_controller_state, decode_poses
from dwmr_stsmc.core.closed_loop import control_steps
from dwmr_stsmc.ros.wire.qos import DATA
from support.nodes import wait_for
from support.paths import DWMR
from support.scenarios import record_and_signal

DURATION = 60.0            # s of sim time: 2.4 s of wall time at 25x, so the stall is inside
PERIOD_NS = 15_000_000     # the control period
ODOM_NS = 5_000_000        # the simulator's odometry period
STALL_S = float(os.environ.get("DWMR_RECORDER_STALL_S", "1.0"))
MEASURE = STALL_S != 1.0
RUN = ["experiment", "--trajectory", "C1", "--controller", "stsmc", "--duration",
       f"{DURATION:g}", "--no-plots", "--no-compare", "--json"]
HEADER_TOPICS = ("/odom", "/ground_truth", "/reference_sample", "/cmd_vel")


def _recorder(parent: int) -> psutil.Process:
    """The recorder process of the ``dwmr experiment`` ``parent`` (forked from its zygote,
    ros/process/procs.py)."""
    (rec,) = [p for p in psutil.Process(parent).children(recursive=True)
              if p.name() == "recorder"]
    return rec


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    """(exit code, --json row, stderr, bag, figures of the stall) of the stalled run."""
    out = tmp_path_factory.mktemp("recorder_stall")
    proc = subprocess.Popen([DWMR, *RUN, "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    logs = out / "C1_stsmc" / "logs"
    try:
        assert wait_for(lambda: (logs / "simulator.log").is_file()
                        and "running" in (logs / "simulator.log").read_text(), 120.0), \
            "the run never started"
        rec = _recorder(proc.pid)
        time.sleep(0.3)                      # the run under way
        rss0 = rec.memory_info().rss
        rec.send_signal(signal.SIGSTOP)
        time.sleep(STALL_S)
        rec.send_signal(signal.SIGCONT)
        ended_in_stall = "reached" in (logs / "simulator.log").read_text()
        rss1 = rec.memory_info().rss
        out_text, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    figures = dict(ended_in_stall=ended_in_stall, rss_mb=(rss0 / 1e6, rss1 / 1e6))
    return proc.returncode, out_text, err, out / "C1_stsmc" / "bag", figures


def _grid(period_ns: int) -> set[int]:
    start = int(round(START_TIME * 1e9))
    return set(range(start, start + control_steps(DURATION, PERIOD_NS * 1e-9) * PERIOD_NS + 1,
                     period_ns))


def _stamps_mcap(bag: Path) -> dict[str, list[int]]:
    """Header stamps per topic (controller_state: none), read with the mcap library alone."""
    from mcap.reader import make_reader

    stamps: dict[str, list[int]] = {t: [] for t in HEADER_TOPICS}
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=list(HEADER_TOPICS)):
                sec, nsec = struct.unpack_from("<iI", message.data, 4)   # header.stamp
                stamps[channel.topic].append(sec * 1_000_000_000 + nsec)
    return stamps


def _stamps_package(bag: Path) -> tuple[dict[str, list[int]], np.ndarray, list]:
    """Header stamps per topic, the controller's tick instants and the recorder's
    ``dropped`` in each of its /diagnostics reports, read with the package's reader."""
    with open_bag(bag) as b:
        raws = b.read([*HEADER_TOPICS, "/controller_state", "/diagnostics"])
        stamps = {t: [struct.unpack_from("<iI", d, 4) for d in raws[t].data]
                  for t in HEADER_TOPICS}
        ticks = decode_controller_state(raws["/controller_state"], b).t_ns
        dropped = []
        for data in raws["/diagnostics"].data:
            for status in b.deserialize(data, raws["/diagnostics"].msgtype).status:
                if status.name.endswith(": recorder"):
                    dropped += [int(kv.value) for kv in status.values if kv.key == "dropped"]
    return ({t: [s * 1_000_000_000 + n for s, n in v] for t, v in stamps.items()}, ticks,
            dropped)


def _missing(stamps: dict[str, list[int]], ticks) -> dict[str, list[int]]:
    """Per topic, the instants of the run not in the bag (odometry: every 5 ms)."""
    want = {t: _grid(ODOM_NS if t == "/odom" else PERIOD_NS) for t in HEADER_TOPICS}
    missing = {t: sorted(want[t] - set(stamps[t])) for t in HEADER_TOPICS}
    missing["/controller_state"] = sorted(_grid(PERIOD_NS) - set(int(t) for t in ticks))
    return missing


def _describe(missing: dict[str, list[int]]) -> str:
    return "; ".join(f"{t}: {len(m)} missing" + (f" ({m[0] * 1e-9:.3f}-{m[-1] * 1e-9:.3f} s)"
                                                  if m else "")
                     for t, m in missing.items())


def test_a_stalled_recorder_loses_no_message(stalled):
    code, out, err, bag, figures = stalled
    assert code == 0, err[-3000:]
    row = json.loads(out)
    stamps, ticks, dropped = _stamps_package(bag)
    missing = _missing(stamps, ticks)
    log = (bag.parent / "logs" / "recorder.log").read_text()
    print(f"\nrecorder stalled {STALL_S:g} s (run ended during the stall: "
          f"{figures['ended_in_stall']}); rtf {row['rtf']:.1f}; recorder RSS "
          f"{figures['rss_mb'][0]:.1f} MB before, {figures['rss_mb'][1]:.1f} MB after; "
          f"recorder_dropped {row['recorder_dropped']}, lockstep timeouts "
          f"{row['lockstep_timeouts']}\n{_describe(missing)}\n"
          + log[log.rfind("closed "):].strip())
    if MEASURE:
        return
    assert not figures["ended_in_stall"], "the run was over before the recorder went on"
    assert row["recorder_dropped"] == 0
    assert dropped and set(dropped) == {0}, dropped   # and on /diagnostics
    assert all(not m for m in missing.values()), _describe(missing)
    assert row["missed_ticks"] == 0 and row["lockstep_timeouts"] == 0


def test_an_independent_reader_finds_the_same_messages(stalled):
    code, _, err, bag, _ = stalled
    assert code == 0, err[-3000:]
    theirs = _stamps_mcap(bag)
    ours, ticks, _ = _stamps_package(bag)
    for topic in HEADER_TOPICS:
        assert sorted(theirs[topic]) == sorted(ours[topic]), topic
    if not MEASURE:
        assert all(not m for t, m in _missing(theirs, ticks).items()
                   if t != "/controller_state")


RATE = 3000.0              # messages a second on each of odom and cmd_vel


def test_a_stalled_recorder_loses_nothing_at_a_set_rate(tmp_path):
    def stall(rec, pub):
        time.sleep(1.0)                      # publishing at full rate
        os.kill(rec.pid, signal.SIGSTOP)
        stopped = time.time_ns()
        time.sleep(STALL_S)
        os.kill(rec.pid, signal.SIGCONT)
        return {"stall_ns": (stopped, time.time_ns()), "publishing_after_stall": pub.running}

    run = record_and_signal(tmp_path, signal.SIGINT, rate=RATE, duration=2.0 + STALL_S + 1.0,
                            while_recording=stall, publisher={"depth": DATA.depth})
    assert run["code"] == 0
    sent = run["done"]["count"]
    log = run["recorder"].log_text()
    with open_bag(run["bag"]) as bag:
        raws = bag.read(["/odom", "/cmd_vel"])
        ks = decode_poses(raws["/odom"], bag).x          # the publisher's k, 0 .. sent - 1
    counts = {t: len(r.data) for t, r in raws.items()}
    lost = sorted(set(range(sent)) - set(int(k) for k in ks))
    stopped, went_on = run["stall_ns"]
    held = sum(stopped <= t <= went_on for t in run["done"]["stamps"])
    print(f"\nrecorder stalled {STALL_S:g} s at {RATE:g} msg/s a topic: {sent} sent a topic, "
          f"{held} during the stall; in the bag {counts}, odometry missing {len(lost)}"
          + (f" (k {lost[0]}-{lost[-1]})" if lost else "") + "; "
          + log[log.rfind("closed "):].strip())
    if MEASURE:
        return
    assert run["publishing_after_stall"], "the stall was not inside the publishing"
    assert counts == {"/odom": sent, "/cmd_vel": sent}
    assert not lost
    assert ", 0 dropped" in log[log.rfind("closed "):]
