"""The recorder stopped during a run at 1,000 messages per second: SIGKILL and SIGINT.

A publisher process sends ``odom`` (header stamp = the wall time it is sent,
``pose.position.x = k``) and ``cmd_vel`` at 500 Hz each. SIGKILL: what ``dwmr eval`` reads
from the bag as left (truncated) and after ``dwmr repair``, as a fraction of the odometry
published before the kill, and the time span lost before the kill (at most 1 s: the
recorder flushes every 0.5 s). SIGINT: every message published before the signal is in
the bag. ``dwmr`` runs as the installed console script.
"""

import json
import signal

import pytest

from dwmr_stsmc.bag import open_bag
from support.paths import run_dwmr
from support.scenarios import MID_RUN, own_copy, record_and_signal

LOSS_BOUND_S = 1.0     # issue 4: a SIGKILL loses at most the last second


def _eval(bag) -> tuple[int, dict, str]:
    proc = run_dwmr("eval", bag, "--trajectory", "line", "--json")
    doc = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}
    return proc.returncode, (doc.get("runs") or [{}])[0], proc.stderr


@pytest.fixture(scope="module")
def killed(killed_recording, tmp_path_factory):
    run = own_copy(killed_recording, tmp_path_factory.mktemp("recorder_kill"))
    run["eval_truncated"] = _eval(run["bag"])
    run["repair"] = run_dwmr("repair", run["bag"])
    run["eval_repaired"] = _eval(run["bag"])
    return run


def _recovered(run, key):
    code, res, _ = run[key]
    last_ns = res["start_ns"] + round(res["duration_s"] * 1e9)
    return res["samples"] / run["published_before"], (run["signal_ns"] - last_ns) * 1e-9


def test_eval_reads_the_killed_bag_as_far_as_it_goes_and_says_so(killed):
    code, res, err = killed["eval_truncated"]
    fraction, lost_s = _recovered(killed, "eval_truncated")
    print(f"SIGKILL at 1,000 msg/s, dwmr eval of the bag as left: {res['samples']} of "
          f"{killed['published_before']} odometry samples ({fraction:.1%}), the last "
          f"{lost_s:.3f} s before the kill lost; stderr: {err.strip()}")
    assert code == 0 and res["truncated"] is True and "truncated" in err
    assert lost_s <= LOSS_BOUND_S


def test_repair_then_eval_recovers_all_but_the_last_second(killed):
    code, res, err = killed["eval_repaired"]
    fraction, lost_s = _recovered(killed, "eval_repaired")
    print(f"after dwmr repair ({killed['repair'].stdout.strip().splitlines()[0]}): dwmr eval "
          f"{res['samples']} of {killed['published_before']} samples ({fraction:.1%}), "
          f"the last {lost_s:.3f} s lost")
    assert killed["repair"].returncode == 0
    assert code == 0 and res["truncated"] is False and "truncated" not in err
    assert res["samples"] == killed["eval_truncated"][1]["samples"]   # nothing more, nothing less
    assert lost_s <= LOSS_BOUND_S


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    run = record_and_signal(tmp_path_factory.mktemp("recorder_sigint"), signal.SIGINT,
                            **MID_RUN)
    with open_bag(run["bag"]) as bag:
        raw = bag.read(["/odom", "/cmd_vel"])
        run["xs"] = [bag.deserialize(d, raw["/odom"].msgtype).pose.pose.position.x
                     for d in raw["/odom"].data]
        run["vs"] = [bag.deserialize(d, raw["/cmd_vel"].msgtype).linear.x
                     for d in raw["/cmd_vel"].data]
        run["truncated"] = bag.truncated
    return run


@pytest.mark.parametrize("topic", ["xs", "vs"], ids=["odom", "cmd_vel"])
def test_sigint_keeps_every_message_published_before_it(interrupted, topic):
    values = interrupted[topic]
    n = interrupted["published_before"]
    print(f"SIGINT at 1,000 msg/s: {len(values)} messages in the bag, {n} published before "
          f"the signal; recorder exit {interrupted['code']}")
    assert interrupted["code"] == 0 and not interrupted["truncated"]
    assert values[:n] == [float(k) for k in range(n)]     # each one, in order, none missing
