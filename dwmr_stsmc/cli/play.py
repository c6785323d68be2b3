"""``dwmr play BAG``: a bag's messages published over DDS with their recorded timing.

What ``ros2 bag play`` does on a robot computer (there is no rosbag2 on PyPI): every bag
kind ``dwmr eval`` reads -- rosbag2 MCAP or sqlite3, a bare ``.mcap``, a ROS 1 ``.bag``
(converted to ROS 2 types), a truncated MCAP as far as it goes -- played as the recorded
CDR bytes with the recorded QoS (a latched reference stays latched), into the real nodes:
with ``--clock`` a node on ``use_sim_time`` runs on the bag's time. The bag layer decides
what goes out and when (:mod:`dwmr_stsmc.bag.playback`), :mod:`dwmr_stsmc.ros.player`
publishes it.

Progress (bag time, messages sent) goes to stderr, throttled; the last line is a summary.
The command exits 0 at the end of the bag and on SIGINT / SIGTERM (it stops publishing,
then prints the summary); a missing or corrupt bag, an unknown topic, a bad ``--rate`` is
one line on stderr and exit 1. rclpy runs in the environment's ``ROS_DOMAIN_ID`` and
discovery range (set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` to keep it on this
machine).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time

from dwmr_stsmc.core.errors import ConfigError

PROGRESS_TTY_S = 0.25     # a progress update this often on a terminal (one line, redrawn)
PROGRESS_LOG_S = 1.0      # ... and a line this often when stderr is a file or a pipe


def _rate(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    return value


def add_arguments(parser) -> None:
    from dwmr_stsmc.bag.playback import DEFAULT_CLOCK_HZ

    parser.add_argument("bag", help="rosbag2 directory (MCAP or sqlite3), .mcap, .db3 or ROS 1 "
                                    ".bag (any bag `dwmr eval` reads)")
    parser.add_argument("--rate", type=_rate, default=1.0, metavar="R",
                        help="speed factor (default 1: as recorded; 2: twice as fast; 0: as "
                             "fast as the subscribers take the messages)")
    parser.add_argument("--start", type=float, default=0.0, metavar="S",
                        help="start S seconds into the bag (the last message of a latched "
                             "topic before it goes out first)")
    parser.add_argument("--duration", type=float, default=None, metavar="D",
                        help="play D seconds of the bag")
    parser.add_argument("--topics", nargs="+", metavar="T",
                        help="play only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", action="extend", default=[], metavar="FROM:=TO",
                        help="publish topic FROM as TO (repeatable)")
    parser.add_argument("--loop", action="store_true",
                        help="start over at the end (bag time and /clock jump back)")
    parser.add_argument("--clock", type=float, nargs="?", const=DEFAULT_CLOCK_HZ, default=0.0,
                        metavar="HZ", help="publish /clock from the bag's time, HZ times per "
                        f"second of bag time (default {DEFAULT_CLOCK_HZ:g}) and before each "
                        "message, for nodes with use_sim_time")
    parser.add_argument("--header-time", action="store_true",
                        help="time each message that has a header by its stamp, not its log "
                             "time (a bag recorded on sim time: the recorder's clock lags the "
                             "stamps)")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S",
                        help="wait S seconds of wall time before playing (for discovery)")
    parser.add_argument("--wait-for-subscribers", type=float, nargs="?", const=60.0,
                        default=None, metavar="S",
                        help="before playing, wait until every topic has a subscriber (at "
                             "most S s, default 60)")
    parser.add_argument("--quiet", action="store_true", help="no progress, only the summary")


def check_options(args) -> None:
    """Every option checked before the bag is read or rclpy starts (one line each)."""
    from dwmr_stsmc.bag.playback import clock_period_ns

    if not (math.isfinite(args.rate) and args.rate >= 0):
        raise ConfigError(f"--rate must be a finite number >= 0, got {args.rate:g}")
    clock_period_ns(args.clock)
    for name in ("start", "delay"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"--{name} must be >= 0 s, got {value:g}")
    # The delay is waited for with a threading timeout, which ends at TIMEOUT_MAX.
    if args.delay > threading.TIMEOUT_MAX:
        raise ConfigError(f"--delay must be at most {threading.TIMEOUT_MAX:.0f} s (292 years), "
                          f"got {args.delay:g}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be > 0 s, got {args.duration:g}")
    wait = args.wait_for_subscribers
    if wait is not None and not (math.isfinite(wait) and wait >= 0):
        raise ConfigError(f"--wait-for-subscribers must be >= 0 s, got {wait:g}")


class Progress:
    """Bag time and messages sent on stderr, throttled: redrawn on a terminal, a line every
    few seconds otherwise."""

    def __init__(self, playlist, stream=None, *, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = PROGRESS_TTY_S if self.tty else PROGRESS_LOG_S
        self.quiet = quiet
        self.t0 = playlist.start_ns
        self.span = (playlist.end_ns - playlist.start_ns) * 1e-9
        self.total = len(playlist)
        self.next = time.monotonic() + self.every
        self.drawn = False

    def line(self, stats) -> str:
        loop = f", loop {stats.loops + 1}" if stats.loops else ""
        return (f"dwmr play: bag time {(stats.bag_ns - self.t0) * 1e-9:8.3f} / "
                f"{self.span:.3f} s, {stats.sent} of {self.total} messages sent{loop}")

    def __call__(self, stats) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.every
        if self.tty:
            self.stream.write("\r" + self.line(stats))
            self.drawn = True
        else:
            self.stream.write(self.line(stats) + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.drawn:
            self.stream.write("\n")


def run(args) -> int:
    from dwmr_stsmc.bag.playback import load_playlist

    check_options(args)
    playlist = load_playlist(args.bag, topics=args.topics, start=args.start,
                             duration=args.duration, remap=args.remap,
                             header_time=args.header_time)
    for w in playlist.warnings:
        print(f"dwmr play: warning: {w}", file=sys.stderr)

    from dwmr_stsmc.ros.player import Player

    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    player = None
    try:
        player = Player(playlist, rate=args.rate, loop=args.loop, clock_hz=args.clock)
        if player.skipped:
            print("dwmr play: warning: not played (no ROS 2 equivalent here): " + "; ".join(
                f"{name} ({why})" for name, why in player.skipped.items()), file=sys.stderr)
        played = player.playlist
        if not played.topics:
            raise ConfigError(f"{args.bag}: nothing left to play")
        out = ", ".join(t.out if t.out == t.name else f"{t.name} as {t.out}"
                        for t in played.topics)
        print(f"dwmr play: {args.bag} ({played.kind}): {len(played)} messages on "
              f"{len(played.topics)} topics ({out}), {(played.end_ns - played.start_ns) * 1e-9:.3f}"
              f" s of bag time at rate {args.rate:g}"
              + (f", /clock at {args.clock:g} Hz" if args.clock else ""), file=sys.stderr)
        if args.wait_for_subscribers is not None:
            missing = player.wait_for_subscribers(args.wait_for_subscribers, stop)
            if missing and not stop.is_set():
                print(f"dwmr play: warning: no subscriber after {args.wait_for_subscribers:g} s "
                      f"on {', '.join(missing)}; playing anyway", file=sys.stderr)
        if args.delay and not stop.is_set():
            stop.wait(args.delay)
        progress = Progress(played, quiet=args.quiet)
        stats = player.play(stop, progress)
        progress.end()
    finally:
        if player is not None:
            player.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    how = "stopped" if stats.stopped else "done"
    reached = (stats.bag_ns - played.start_ns) * 1e-9 if stats.bag_ns else 0.0
    loops = f", {stats.loops} loop(s) completed" if args.loop else ""
    clocks = f", {stats.clocks} /clock" if args.clock else ""
    print(f"dwmr play: {how}: {stats.sent} messages{clocks} in {stats.wall_s:.3f} s, bag time "
          f"{reached:.3f} of "
          f"{(played.end_ns - played.start_ns) * 1e-9:.3f} s{loops}", file=sys.stderr)
    if stats.unacked:
        print(f"dwmr play: warning: not every subscriber acknowledged the last messages on "
              f"{', '.join(stats.unacked)}", file=sys.stderr)
    return 0
