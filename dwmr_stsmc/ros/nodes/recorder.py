"""Recorder node: record topics of any type to a rosbag2 MCAP bag, crash-safe to 1 s.

Parameters (all read-only after start; the table is
:data:`dwmr_stsmc.ros.params.RECORDER_NODE_PARAMETERS`, with descriptions and ranges; see
``config/recorder.yaml``):

- ``output`` (string): bag directory to create (default ``rosbag2_<date>-<time>``).
- ``topics`` (string array): topics to record, relative names resolved and remapped as
  usual; ``["*"]`` records every topic. Default: what the controller, simulator and
  reference publish plus ``cmd_vel``, ``odom``, ``/tf``, ``/diagnostics``, ``/clock``.
- ``flush_period`` (s, in (0, 1], default 0.5): the open chunk is written and fsynced at
  least this often, so a SIGKILL or power loss loses at most the last second
  (``dwmr repair BAG`` then rebuilds the index and ``metadata.yaml``).
- ``max_duration_s``, ``max_size_mb`` (0 = never): split into ``<name>_<i>.mcap`` files.
- ``discovery_period`` (s, default 0.5): how often the graph is polled for the topics;
  types come from the graph, subscriptions are raw (CDR bytes stored as received) with
  the publishers' reliability and durability (so a transient-local ``reference`` published
  before the recorder started is recorded too).
- ``compression`` (``none``, ``zstd``, ``lz4``), ``fsync`` (bool; done by a thread of the
  writer, so the executor never waits for the disk), ``queue_depth`` (default 20000),
  ``diagnostics_period`` (s), ``strict_parameters`` (as every node: refuse to start on a
  parameter or params file that does not apply to it, instead of warning).

Stalls: a recorder stopped for a while (SIGSTOP, a frozen VM, starved of CPU) misses no
message as long as the publishers' writers keep what it has not acknowledged (the nodes'
per-tick topics: 5000, :data:`dwmr_stsmc.ros.wire.qos.DATA`); once it goes on they send it
all at once, and ``queue_depth`` is deeper than they are so that it fits, with what comes
while the recorder catches up (at 2000, a 1 s stall at 3000 odometry messages a second lost
the oldest 1734 of them). A longer stall loses the oldest messages of a topic, counted in
``dropped``.

Bad values stop the node at start with one line and exit code 2 (as every node; it runs
through :func:`dwmr_stsmc.ros.process.runtime.run_node`). While it records, the bag directory holds
the writer's lock (``.dwmr-recording.lock``, :class:`~dwmr_stsmc.bag.writer.McapBagWriter`):
``dwmr repair`` refuses the bag and ``dwmr eval`` says that it is being recorded.

Ready when matched: the node logs ``recording <topic> [<type>]`` when it subscribes to a
topic and ``matched <topic> (<n> publishers)`` once DDS has matched that subscription with
the topic's publishers (a subscription made is not yet one that receives: what is published
in between is not recorded), and reports ``recording`` / ``waiting_for`` on
``/diagnostics``. A tool that runs an experiment should start the recorder first and wait
for the ``matched`` lines before it lets time run (a lockstep simulation at 20x real time
is over in seconds).

Log times are the time of the message's arrival (the DDS reception time), or under
``use_sim_time`` the sim time it was published at, so they line up with the header stamps
of a simulated run. The recorder subscribes to ``/clock`` itself (with its publishers' QoS,
at least ``CLOCK_DEPTH`` deep; recorded only if it is among ``topics``) and logs each
message at the value of the last ``/clock`` published before it, by their DDS source
timestamps (:class:`~dwmr_stsmc.bag.clock_map.SimClockMap`). By publication, not by
arrival: a recorder starved of CPU in a fast lockstep run, stopped for seconds, or draining
its queues at shutdown gets what it missed from the writers all at once, each writer's in
order but the writers' interleaved anyhow (a dropped ``/clock`` sent again after the
odometry published behind it), and an arrival-based log time was then up to 0.4 s early or
0.9 s late. A message published after the newest ``/clock`` that has come waits for the
next one (one writer delivers in order: once a ``/clock`` published after the message has
come, so has every one before it), or :data:`CLOCK_WAIT_S` of wall time, then takes the
newest (a ``/clock`` that stopped; a publisher whose clock runs ahead of this machine's).
It logs ``following /clock for the log times`` and
``matched /clock`` for that subscription; what arrives before its first ``/clock`` is
logged at that first sim time (a paused simulator sends its clock again every 0.2 s).
``dropped`` counts gaps in the publishers' sequence numbers on topics with one publisher
(messages DDS lost before the recorder saw them); the writer itself never drops. Counts and
drops go to ``/diagnostics`` every ``diagnostics_period`` and to the log and
``metadata.yaml`` (``custom_data``) at the end. SIGINT and SIGTERM finish the file and its metadata.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections import deque
from datetime import datetime

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from dwmr_stsmc.bag import McapBagWriter, SimClockMap, message_definition
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.ros.param_files import check_parameters
from dwmr_stsmc.ros.params import RECORDER_NODE_PARAMETERS, coerce, declare
from dwmr_stsmc.ros.process.runtime import run_node
from dwmr_stsmc.ros.wire import tick as wire
from dwmr_stsmc.ros.wire.adapters import BadMessage
from dwmr_stsmc.ros.wire.qos import offered_qos, subscription_qos

# Pause after a callback that took fewer than BATCH_MIN messages: each wake-up of the
# recorder competes for a core with the nodes it records (in lockstep 5 ms cost a fifth of
# the recorded run's speed against 50 ms). Messages wait in their DDS queues
# (queue_depth) meanwhile, and log times are those of arrival (SimClockMap).
BATCH_PAUSE_S = 0.05
BATCH_MIN = 20
MATCH_CHECK_S = 0.02    # how often new subscriptions are checked for a matched publisher
# Types whose definitions are built at start-up, not when their topic first shows up (that
# first build loads rosbags' type store, long enough to overflow a queue at 10 kHz).
PRELOAD_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/msg/Path", "geometry_msgs/msg/Twist",
                 "geometry_msgs/msg/TwistStamped", "std_msgs/msg/Float64MultiArray",
                 "diagnostic_msgs/msg/DiagnosticArray", "rosgraph_msgs/msg/Clock",
                 "tf2_msgs/msg/TFMessage")
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
CLOCK_DEPTH = 20_000    # /clock updates kept queued (at least): 10 s of a 2 kHz lockstep clock
# Wall time a message published after the newest /clock waits for the next one (a paused
# simulator sends its /clock again every 0.2 s).
CLOCK_WAIT_S = 1.0


def import_message_type(msgtype: str):
    """The Python class of ``pkg/msg/Name`` (needed for the type support of a raw subscription)."""
    pkg, _, name = msgtype.partition("/msg/")
    if not name:
        raise ConfigError(f"not a message type: {msgtype!r}")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"message type {msgtype} is not installed: {err}") from err


class TopicStats:
    """What the recorder saw on one topic."""

    __slots__ = ("name", "msgtype", "count", "dropped", "last_seq", "single_publisher")

    # single_publisher: gaps in sequence numbers mean losses only while one publisher
    # writes the topic (the numbers are per publisher and rclpy does not say whose).

    def __init__(self, name: str, msgtype: str) -> None:
        self.name = name
        self.msgtype = msgtype
        self.count = 0
        self.dropped = 0
        self.last_seq = None
        self.single_publisher = True


class Recorder(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        values = declare(self, RECORDER_NODE_PARAMETERS, read_only=RECORDER_NODE_PARAMETERS)
        check_parameters(self)
        for name, spec in RECORDER_NODE_PARAMETERS.items():
            values[name] = coerce(name, spec, values[name])   # choices, and (0, 1] below
        stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
        output = values["output"] or f"rosbag2_{stamp}"
        topics = values["topics"]
        self.flush_period = values["flush_period"]
        if not 0.0 < self.flush_period <= 1.0:
            raise ConfigError(f"flush_period must be in (0, 1] s, got {self.flush_period}")
        max_duration, max_size = values["max_duration_s"], values["max_size_mb"]
        compression, fsync = values["compression"], values["fsync"]
        self.depth = values["queue_depth"]
        discovery, diag_period = values["discovery_period"], values["diagnostics_period"]
        self.record_all = "*" in topics
        self.wanted = sorted({self.resolve_topic_name(t) for t in topics if t != "*"})
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.writer = McapBagWriter(output, max_duration_ns=int(max_duration * 1e9),
                                    max_size_bytes=int(max_size * 1e6), compression=compression,
                                    fsync="background" if fsync else False,
                                    library="dwmr_stsmc recorder (mcap-python)")
        for msgtype in PRELOAD_TYPES:
            try:
                message_definition(msgtype)
            except DwmrError:
                pass  # not installed here; found (or reported) when a topic uses it
        self.taken = 0
        self._before_clock: list = []    # (topic, data, publish_ns, seq) before any /clock
        # Under sim time, published after the newest /clock come: (topic, data, publish_ns,
        # seq, wall ns when taken), in the order taken.
        self._after_clock: deque = deque()
        self._clock_map = SimClockMap()
        self._clock_sub = None           # under use_sim_time: the /clock of the log times
        self._clock_taken_at = 0         # wall ns: every /clock that arrived before is mapped
        self._bad_clock = 0
        self.stats: dict[str, TopicStats] = {}
        self._subs = {}
        self._warned: set[str] = set()
        self._last_flush = time.monotonic()
        self._taken_before_spin = 0
        self.finished = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(discovery, self.discover, clock=steady)
        self._unmatched: set[str] = set()
        self.create_timer(MATCH_CHECK_S, self._check_matched, clock=steady)
        self.create_timer(self.flush_period, self.flush, clock=steady)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(diag_period, self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"recording to {self.writer.path} "
                               f"({'every topic' if self.record_all else ', '.join(self.wanted)})")
        self.discover()

    # -- discovery
    def discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if not (self.record_all or name in self.wanted):
                if (name == CLOCK_TOPIC and self.sim_time and self._clock_sub is None
                        and types[0] == CLOCK_TYPE):
                    pubs = self.get_publishers_info_by_topic(name)
                    if pubs:
                        self._clock_sub = self._follow_clock(name, pubs)
                        self._unmatched.add(name)
                        self.get_logger().info(f"following {name} for the log times")
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if name in self.stats:
                if len(pubs) > 1:
                    self.stats[name].single_publisher = False   # for good: see TopicStats
                continue
            if not pubs:
                continue  # only subscribers so far: the offered QoS is not known yet
            if len(types) > 1 and name not in self._warned:
                self._warned.add(name)
                self.get_logger().warning(f"{name} has several types {types}; recording {types[0]}")
            self._subscribe(name, types[0], pubs)

    def _subscribe(self, name: str, msgtype: str, pubs) -> None:
        try:
            cls = import_message_type(msgtype)
            self.writer.add_topic(name, msgtype, qos=[offered_qos(p.qos_profile) for p in pubs])
        except DwmrError as err:
            if name not in self._warned:
                self._warned.add(name)
                self.get_logger().error(f"cannot record {name}: {err}")
            return
        digest = self.writer.topics[-1].digest
        graph_hash = str(pubs[0].topic_type_hash)
        if digest and graph_hash.startswith("RIHS01_") and graph_hash != digest:
            self.get_logger().warning(f"{name}: publisher type hash {graph_hash} differs from "
                                      f"the recorded definition's {digest}")
        stats = TopicStats(name, msgtype)
        stats.single_publisher = len(pubs) <= 1
        self.stats[name] = stats
        def callback(data, info, stats=stats):
            self._take_clock()
            self.on_message(stats, data, info)
            self._drain(stats, self._subs[stats.name], cls)

        if self.sim_time and name == CLOCK_TOPIC and msgtype == CLOCK_TYPE:
            self._subs[name] = self._clock_sub = self._follow_clock(name, pubs)
        else:
            self._subs[name] = self.create_subscription(
                cls, name, callback, subscription_qos([p.qos_profile for p in pubs],
                                                      self.depth), raw=True)
        self._unmatched.add(name)
        self.get_logger().info(f"recording {name} [{msgtype}]")
        self.publish_diagnostics()   # tell whoever waits for the recorder at once

    def _follow_clock(self, name: str, pubs):
        """The subscription to ``/clock`` by which messages get their log times (recorded
        too if ``/clock`` is among the topics: :meth:`_on_clock`)."""
        return self.create_subscription(
            import_message_type(CLOCK_TYPE), name, self._on_clock,
            subscription_qos([p.qos_profile for p in pubs], max(self.depth, CLOCK_DEPTH)),
            raw=True)

    def _check_matched(self) -> None:
        """Log each subscription once it is matched with a publisher (see the docstring)."""
        for name in sorted(self._unmatched):
            count = self._subs.get(name, self._clock_sub).get_publisher_count()
            if count:
                self._unmatched.discard(name)
                self.get_logger().info(f"matched {name} ({count} publishers)")

    # -- data path
    def _on_clock(self, data: bytes, info: dict) -> None:
        """A /clock update: into the map of log times (and the bag, if /clock is recorded),
        with whatever else of /clock is queued."""
        # The executor hands over the oldest queued: every /clock before it is mapped.
        self._clock_taken_at = max(self._clock_taken_at, info["received_timestamp"])
        self._clock_arrived(data, info)
        self._take_clock()

    def _clock_arrived(self, data: bytes, info: dict) -> None:
        try:
            self._clock_map.add(info["source_timestamp"], wire.clock_from_cdr(data))
        except BadMessage as err:
            self._bad_clock += 1
            if self._bad_clock == 1:
                self.get_logger().warning(f"{CLOCK_TOPIC}: {err}; log times ignore it")
        self._write_after_clock()
        if CLOCK_TOPIC in self.stats:
            self.on_message(self.stats[CLOCK_TOPIC], data, info)

    def _write_after_clock(self, *, older_than_ns: int | None = None) -> None:
        """Write what waited for a /clock published after it, now that one has come (with
        ``older_than_ns``: also what was taken before that wall time, at the newest)."""
        newest = self._clock_map.newest_ns
        pending = self._after_clock
        while pending and newest is not None:
            name, data, publish_ns, seq, taken_ns = pending[0]
            if publish_ns >= newest and (older_than_ns is None or taken_ns >= older_than_ns):
                break
            pending.popleft()
            self.writer.write(name, self._clock_map.at(publish_ns), data,
                              publish_ns=publish_ns, sequence=seq)

    def _take_clock(self) -> None:
        """Take every /clock update that has arrived, before any message that came after
        it is logged (the other topics' queues are taken in batches, out of step)."""
        sub = self._clock_sub
        if sub is None or self.finished:
            return
        self._clock_taken_at = time.time_ns()   # DDS stamps receptions on the system clock
        with sub.handle:
            while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                self._clock_arrived(*taken)

    def _log_time(self, info: dict) -> int | None:
        """The log time of a message with DDS ``info``; under sim time None before any
        /clock, and -1 for one published after the newest /clock come (it waits)."""
        received = info["received_timestamp"]
        if not self.sim_time:
            return received
        if received > self._clock_taken_at:     # a /clock may have come since the last take
            self._take_clock()
        published = info["source_timestamp"]
        newest = self._clock_map.newest_ns
        if newest is not None and published > newest:
            return -1
        # None before the first /clock of the recorder's own subscription: the message then
        # waits for that first sim time (the node clock, when it is taken, may be far on).
        return self._clock_map.at(published)

    def on_message(self, stats: TopicStats, data: bytes, info: dict) -> None:
        if self.finished:
            return
        log_ns = self._log_time(info)
        seq = info.get("publication_sequence_number") or 0
        if stats.single_publisher and stats.last_seq is not None:
            if seq > stats.last_seq + 1:
                stats.dropped += seq - stats.last_seq - 1
            elif seq <= stats.last_seq:          # another publisher (or a restart)
                stats.single_publisher = False
        stats.last_seq = seq
        if log_ns is None:
            # No /clock yet: held, and logged at the first sim time there is (a log time of
            # 0 would put the bag's start at 1970, decades before its run).
            self._before_clock.append((stats.name, data, info["source_timestamp"], seq))
        elif log_ns < 0:
            self._after_clock.append((stats.name, data, info["source_timestamp"], seq,
                                      time.time_ns()))
        else:
            if self._before_clock:
                self._write_before_clock(self._clock_map.first)   # the first sim time
            self.writer.write(stats.name, log_ns, data, publish_ns=info["source_timestamp"],
                              sequence=seq)
        stats.count += 1
        self.taken += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period:
            self.flush(now)

    def _write_before_clock(self, log_ns: int) -> None:
        for name, data, publish_ns, seq in self._before_clock:
            self.writer.write(name, log_ns, data, publish_ns=publish_ns, sequence=seq)
        self._before_clock.clear()

    def _drain(self, stats: TopicStats, sub, cls, limit: int = 1000) -> None:
        """Take what else is queued on ``sub`` right away.

        The executor rebuilds its wait set for every message it hands over, which at
        1000 msg/s costs more than the recording itself; taking the queue in one go with
        the subscription's own ``take_message`` (what the executor calls) keeps the
        recorder well under 20 % of a core.
        """
        with sub.handle:
            for _ in range(limit):
                taken = sub.handle.take_message(cls, True)
                if taken is None:
                    return
                self.on_message(stats, *taken)

    def flush(self, now: float | None = None) -> None:
        if not self.finished:
            if self._after_clock:
                self._write_after_clock(older_than_ns=time.time_ns() - int(CLOCK_WAIT_S * 1e9))
            self.writer.flush()
            self._last_flush = time.monotonic() if now is None else now

    # -- reporting
    def summary(self) -> dict:
        return {name: (s.count, s.dropped) for name, s in sorted(self.stats.items())}

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self.stats.values())

    def publish_diagnostics(self) -> None:
        status = DiagnosticStatus(name=f"{self.get_name()}: recorder",
                                  hardware_id=str(self.writer.path))
        status.level = DiagnosticStatus.WARN if self.dropped else DiagnosticStatus.OK
        status.message = (f"{self.writer.message_count} messages, {self.dropped} dropped, "
                          f"{len(self.writer.files)} file(s)")
        status.values = [KeyValue(key="bag", value=str(self.writer.path)),
                         KeyValue(key="messages", value=str(self.writer.message_count)),
                         KeyValue(key="dropped", value=str(self.dropped)),
                         KeyValue(key="recording", value=",".join(sorted(self.stats))),
                         KeyValue(key="waiting_for", value=",".join(
                             t for t in self.wanted if t not in self.stats))]
        for name, (count, dropped) in self.summary().items():
            status.values.append(KeyValue(key=f"{name} count", value=str(count)))
            status.values.append(KeyValue(key=f"{name} dropped", value=str(dropped)))
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    # -- the spin loop's hooks (runtime.run_node)
    def after_spin_once(self) -> None:
        """After a trickle, let messages queue for a moment (``queue_depth`` deep): the next
        callback then takes a batch (:meth:`_drain`), which keeps the CPU load low. Under a
        flood every callback takes a batch anyway, and no time is lost."""
        if self.taken - self._taken_before_spin < BATCH_MIN:
            time.sleep(BATCH_PAUSE_S)
        self._taken_before_spin = self.taken

    def on_shutdown(self, reason: str) -> int:
        """Finish the bag; the exit status (1 if it could not be finished)."""
        try:
            self.finish()
        except (DwmrError, OSError) as err:
            self.get_logger().fatal(f"could not finish the bag: {err}")
            return 1
        return 0

    def destroy_node(self):
        # However the node ends (an error in a callback, the context gone), the bag is
        # finished, as the controller's destroy_node publishes its zero command.
        if not getattr(self, "finished", True):
            self.on_shutdown("destroyed")
        return super().destroy_node()

    def finish(self) -> None:
        """Close the bag (summary, index, ``metadata.yaml``) and log what was recorded."""
        if self.finished:
            return
        # What DDS delivered before the signal but the executor had not handed over yet
        # (the /clock first: the others' log times come from it).
        try:
            self._take_clock()
        except Exception as err:  # noqa: BLE001 - as below
            self.get_logger().warning(f"could not take the last {CLOCK_TOPIC}: {err}")
        for name, sub in list(self._subs.items()):
            try:
                self._drain(self.stats[name], sub, sub.msg_type, limit=1_000_000)
            except Exception as err:  # noqa: BLE001 - a destroyed context must not lose the bag
                self.get_logger().warning(f"could not take the last messages of {name}: {err}")
        self._write_before_clock(self._clock_map.first or 0)   # 0 if no /clock came
        self._write_after_clock(older_than_ns=time.time_ns() + 1)   # at the newest /clock
        self.finished = True
        self.writer.custom_data.update({"dwmr_recorder_dropped": str(self.dropped),
                                        **{f"dwmr_recorder_dropped{n}": str(d)
                                           for n, (_, d) in self.summary().items() if d}})
        self.writer.close()
        if rclpy.ok():
            self.publish_diagnostics()
        lines = [f"  {name}: {count} messages, {dropped} dropped"
                 for name, (count, dropped) in self.summary().items()]
        missing = [t for t in self.wanted if t not in self.stats]
        self.get_logger().info(f"closed {self.writer.path}: {self.writer.message_count} messages "
                               f"in {len(self.writer.files)} file(s), {self.dropped} dropped\n"
                               + "\n".join(lines)
                               + (f"\n  never seen: {', '.join(missing)}" if missing else ""))


def main(args=None) -> int:
    # runtime.run_node: SIGINT/SIGTERM only stop the spin loop (rclpy's own handler would
    # shut the context down before the bag is finished, and an exception thrown into a
    # write could corrupt it); on_shutdown then finishes the bag, reports on /diagnostics
    # and the log, and the process exits (1 if the bag could not be finished).
    return run_node(Recorder, args)


if __name__ == "__main__":
    sys.exit(main())
