"""``dwmr bench eval``: evaluation speed against rosbags, and the recorder under load.

Figures (``run_bench(args) -> dict``):

- ``eval_1h_s``: :func:`evaluate_bag` on a synthetic one-hour recording (odometry and
  commands every 15 ms, 480,000 messages, written once by rosbags into ``--cache``) with
  the reference from the core (``--trajectory C1``); ``eval_e_rms_error`` is how far its
  ``e_rms`` is from the value the recording was built with.
- ``rosbags_read_s``: rosbags' ``AnyReader`` reading and deserializing the same messages,
  in the same run; ``eval_vs_rosbags_read`` = ``eval_1h_s / rosbags_read_s`` (<= 1 wanted).
- ``recorder_*``: the recorder node recording ``--rate`` messages per second (odometry and
  commands from a publisher process) for ``--recorder-seconds``; ``recorder_cpu_pct`` is
  its CPU time over wall time (psutil, % of one core) while the publisher runs,
  ``recorder_dropped`` the messages published but missing from the bag.

The recording comes from :func:`dwmr_stsmc.testing.synthetic_bags.synthesize_run`, the load from
:mod:`dwmr_stsmc.testing.load_publisher`; the recorder and the publisher run as
:class:`~dwmr_stsmc.ros.process.procs.NodeProcess`, as in the tests.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.bag import open_bag
from dwmr_stsmc.cli.bench import add_json_option, report
from dwmr_stsmc.testing.synthetic_bags import synthesize_run


def add_arguments(parser) -> None:
    add_json_option(parser)
    parser.add_argument("--hours", type=float, default=1.0,
                        help="length of the synthetic recording (default 1 h = 480,000 messages)")
    parser.add_argument("--cache", default=os.path.join(os.environ.get("TMPDIR", "/tmp"),
                                                        "dwmr_bench_cache"),
                        help="where the synthetic recording is written once (default /tmp/...)")
    parser.add_argument("--recorder-seconds", type=float, default=10.0,
                        help="how long the recorder records under load (0 skips it)")
    parser.add_argument("--rate", type=float, default=1000.0,
                        help="messages per second sent to the recorder (half odom, half cmd_vel)")


def _cached_bag(cache: Path, hours: float) -> tuple[Path, dict, float]:
    name = f"eval_{hours:g}h_c1"
    bag = cache / name
    info_file = cache / f"{name}.json"
    if bag.exists() and info_file.exists():
        return bag, json.loads(info_file.read_text()), 0.0
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f"{name}.tmp{os.getpid()}"
    t0 = time.perf_counter()
    info = synthesize_run(tmp, duration=hours * 3600.0, reference=None, storage="mcap")
    took = time.perf_counter() - t0
    os.replace(tmp, bag)
    keep = {k: v for k, v in info.items() if not isinstance(v, np.ndarray)}
    keep["path"] = str(bag)
    info_file.write_text(dumps(keep))
    return bag, keep, took


def _rosbags_read(bag: Path) -> tuple[float, int]:
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def bench_recorder(seconds: float, rate: float, workdir: Path) -> dict:
    """Record ``rate`` msg/s for ``seconds``; CPU of the recorder process and drops."""
    import psutil

    from dwmr_stsmc.ros.process.procs import signal_then_kill
    from dwmr_stsmc.ros.process.rosenv import isolated_env, release_domain_id
    from dwmr_stsmc.testing.load_publisher import recording_under_load

    env = isolated_env()
    out = workdir / f"recorder_bench_{os.getpid()}_{time.time_ns()}"
    logs = Path(tempfile.mkdtemp(prefix="dwmr_bench_recorder_"))
    try:     # a process that fails raises NodeProcessError, a DwmrError: one line in the CLI
        with recording_under_load(out, env, log_dir=logs, rate=rate / 2.0,
                                  duration=seconds) as (rec, pub):
            proc = psutil.Process(rec.pid)
            # Skip the first second (subscriptions settling), then measure while it runs.
            time.sleep(min(1.0, seconds / 4))
            c0, w0 = sum(proc.cpu_times()[:2]), time.monotonic()
            pub.wait_for_log(r'"event": "done"', timeout=seconds + 30.0)
            c1, w1 = sum(proc.cpu_times()[:2]), time.monotonic()
            pub.wait(20.0)
            rc = rec.stop(signal_then_kill(signal.SIGINT))
    finally:
        release_domain_id(int(env["ROS_DOMAIN_ID"]))
    done = next((e for e in pub.json_events() if e.get("event") == "done"), {})
    published = 2 * int(done.get("count", 0))
    with open_bag(out) as bag:
        recorded = bag.counts.get("/odom", 0) + bag.counts.get("/cmd_vel", 0)
    reported = 0
    for line in rec.log_lines():
        m = re.search(r"messages in \d+ file\(s\), (\d+) dropped", line)
        if m:
            reported = int(m.group(1))
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(logs, ignore_errors=True)
    return {"recorder_cpu_pct": 100.0 * (c1 - c0) / max(w1 - w0, 1e-9),
            "recorder_dropped": max(published - recorded, 0),
            "recorder_reported_dropped": reported, "recorder_published": published,
            "recorder_recorded": recorded, "recorder_rate_msg_s": rate,
            "recorder_seconds": seconds, "recorder_exit_code": rc}


def run_bench(args) -> dict:
    """All figures of ``dwmr bench eval`` (see the module doc)."""
    from dwmr_stsmc.analysis.evaluate import evaluate_bag
    from dwmr_stsmc.cli.bench import check_options

    check_options(positive={"hours": args.hours, "rate": args.rate},
                  non_negative={"recorder_seconds": args.recorder_seconds})

    cache = Path(args.cache)
    bag, info, synth_s = _cached_bag(cache, args.hours)
    t0 = time.perf_counter()
    result = evaluate_bag(bag, trajectory="C1", start=info["t0_ns"] / 1e9, cmd_topic="cmd_vel")
    eval_s = time.perf_counter() - t0
    read_s, n = _rosbags_read(bag)
    out = {"eval_1h_s": eval_s, "rosbags_read_s": read_s, "eval_vs_rosbags_read": eval_s / read_s,
           "messages": n, "hours": args.hours, "eval_e_rms": result["e_rms"],
           "eval_e_rms_error": abs(result["e_rms"] - info["e_rms"]),
           "eval_theta_rms_error": abs(result["theta_rms"] - info["theta_rms"]),
           "synth_s": synth_s, "bag": str(bag)}
    if args.recorder_seconds > 0:
        out.update(bench_recorder(args.recorder_seconds, args.rate, cache))
    return out


def run(args) -> int:
    return report(run_bench(args), args.json)
