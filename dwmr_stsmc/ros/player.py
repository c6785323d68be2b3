"""The DDS side of ``dwmr play``: a :class:`~dwmr_stsmc.bag.playback.Playlist` published.

:class:`Player` creates one publisher per topic -- the message class imported for its type
support (:func:`dwmr_stsmc.ros.nodes.recorder.import_message_type`), the QoS of
:func:`dwmr_stsmc.bag.playback.play_qos` -- and publishes the recorded CDR bytes as they
are (rclpy's ``publish(bytes)``, ``publish_raw``). A topic whose message package is not
installed here is left out (:attr:`Player.skipped`).

Timing: message ``i`` is due ``(log_i - log_0) / rate`` after the start, on the steady
clock (``time.monotonic_ns``); the loop sleeps until then (on the stop event, so a signal
ends the wait at once) and publishes, never spinning an executor (publishers need none).
``rate = 0`` publishes as fast as the subscribers take the messages: after every
:data:`ACK_EVERY` messages of a reliable topic it waits until its subscribers have
acknowledged them (``wait_for_all_acked``), so a KEEP_LAST history never overwrites what a
slow subscriber has not received. With ``clock_hz`` it publishes ``/clock``
(rosgraph_msgs/Clock, reliable, which matches the best-effort subscription of
``use_sim_time`` nodes) from the bag's time: every ``1/clock_hz`` s of bag time and before
each message (:func:`dwmr_stsmc.bag.playback.timeline`). With ``loop`` the bag starts over
at the end of its window, and its time (and ``/clock``) jumps back: a pass lasts the
window's span of bag time (``/clock`` goes on to its end), and never less than
:data:`LOOP_PASS_MIN_S` of wall time, so a window of one message -- a latched reference
alone -- is republished at a bounded rate, not in a busy loop. At the end the player
waits (at most :data:`FLUSH_TIMEOUT_S`) until reliable subscribers have every message.

rclpy runs on a context of the player's own (no signal handlers: the caller owns SIGINT),
in the environment's ``ROS_DOMAIN_ID`` and discovery range, and without the process's
command line: ``dwmr play --remap FROM:=TO`` is the player's, and rcl would read the
``FROM:=TO`` there as a remap of its own and apply it a second time.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from dwmr_stsmc.bag.playback import Playlist, PlayQos, clock_period_ns, timeline
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.ros.nodes.recorder import import_message_type

ACK_EVERY = 100            # rate 0: wait for the acknowledgements after this many messages
ACK_TIMEOUT_S = 5.0        # ... at most this long at a time
FLUSH_TIMEOUT_S = 5.0      # at the end: for the last messages to be acknowledged
LOOP_PASS_MIN_S = 0.1      # loop: the shortest pass over the bag, s of wall time
CLOCK_TOPIC = "/clock"


# Fast DDS answers a reliable writer's heartbeat with the acknowledgements, and sends one
# every 3 s by default: wait_for_all_acked then waits up to 3 s, which made --rate 0 crawl
# (1,469 messages in 30 s) and the end of every play wait. The player's writers send one
# every HEARTBEAT_MS instead (a Fast DDS profile of the player process only; left alone
# when the environment names a profile of its own).
HEARTBEAT_MS = 10
_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="dwmr_player" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>{ns}</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
"""


def _fast_acknowledgements() -> str | None:
    """Point Fast DDS at the player's profile (see :data:`HEARTBEAT_MS`); its path, to be
    removed once the participant exists, or None."""
    import tempfile

    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or os.environ.get(
            "FASTDDS_DEFAULT_PROFILES_FILE"):
        return None
    fd, path = tempfile.mkstemp(prefix="dwmr_player_", suffix=".xml")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(_PROFILE.format(ns=HEARTBEAT_MS * 1_000_000))
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
    return path


class PlayerError(DwmrError, RuntimeError):
    """The player cannot start (a topic name rclpy refuses, rclpy cannot initialise)."""


def qos_profile(q: PlayQos) -> QoSProfile:
    """The rclpy profile of a played topic."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(int(q.depth), 1),
                      reliability=ReliabilityPolicy.RELIABLE if q.reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if q.transient_local
                      else DurabilityPolicy.VOLATILE)


CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)


@dataclass
class PlayStats:
    """What a play sent: messages (and per topic, by published name), ``/clock`` messages,
    the bag time reached, loops completed, whether it was stopped, wall time."""

    sent: int = 0
    per_topic: dict = field(default_factory=dict)
    clocks: int = 0
    bag_ns: int = 0
    loops: int = 0
    stopped: bool = False
    wall_s: float = 0.0
    unacked: list = field(default_factory=list)


class Player:
    """Publishes a playlist (see the module docstring). Call :meth:`close` when done."""

    def __init__(self, playlist: Playlist, *, rate: float = 1.0, loop: bool = False,
                 clock_hz: float = 0.0, node_name: str = "dwmr_player") -> None:
        if not (rate >= 0.0 and rate < float("inf")):
            raise PlayerError(f"rate must be a finite number >= 0, got {rate}")
        self.clock_period_ns = clock_period_ns(clock_hz)
        span_ns = playlist.window_end_ns - playlist.start_ns
        # The wall time of a pass is waited for with threading's timeouts, which end at
        # TIMEOUT_MAX (292 years): a rate that slow is refused, not an OverflowError.
        if rate > 0.0 and span_ns * 1e-9 / rate > threading.TIMEOUT_MAX:
            raise PlayerError(f"rate {rate:g} would play the {span_ns * 1e-9:.3f} s of bag time "
                              f"in {span_ns * 1e-9 / rate:.3g} s: more than the 292 years the "
                              "player times")
        self.rate = float(rate)
        self.loop = bool(loop)
        profile = _fast_acknowledgements()
        self.context = Context()
        try:
            rclpy.init(args=["dwmr_play"], context=self.context,
                       signal_handler_options=SignalHandlerOptions.NO)
        except Exception as err:  # noqa: BLE001 - rclpy raises RCLError and others
            raise PlayerError(f"cannot start rclpy: {' '.join(str(err).split())}") from err
        self.node = None
        try:
            self.node = Node(node_name, context=self.context, start_parameter_services=False)
        except Exception as err:  # noqa: BLE001 - rclpy raises several kinds
            rclpy.try_shutdown(context=self.context)
            raise PlayerError(f"cannot start rclpy: {' '.join(str(err).split())}") from err
        finally:
            if profile is not None:          # read when the participant was created
                os.environ.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
                os.unlink(profile)
        missing = {}
        classes = {}
        for t in playlist.topics:
            try:
                classes[t.name] = import_message_type(t.msgtype)
            except DwmrError:
                missing[t.name] = t.msgtype
        self.playlist = playlist.drop(missing, "message package of {type} not installed here")
        self.skipped = dict(self.playlist.skipped)
        self._pubs = []
        try:
            for t in self.playlist.topics:
                self._pubs.append(self.node.create_publisher(classes[t.name], t.out,
                                                             qos_profile(t.qos)))
            self._clock_pub = None
            if self.clock_period_ns:
                from rosgraph_msgs.msg import Clock

                self._clock_msg = Clock()
                self._clock_pub = self.node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        except Exception as err:  # noqa: BLE001 - rclpy's name and QoS errors
            self.close()
            raise PlayerError(f"cannot publish: {' '.join(str(err).split())}") from err

    # --- before playing -------------------------------------------------------------
    def topics_without_subscribers(self) -> list[str]:
        """The topics played (``/clock`` too) that nobody subscribes to yet."""
        missing = [t.out for t, p in zip(self.playlist.topics, self._pubs, strict=True)
                   if p.get_subscription_count() == 0]
        if self._clock_pub is not None and self._clock_pub.get_subscription_count() == 0:
            missing.append(CLOCK_TOPIC)
        return missing

    def wait_for_subscribers(self, timeout: float, stop) -> list[str]:
        """Wait until every topic played has a subscriber (or ``timeout`` s, or ``stop``);
        the topics still without one."""
        deadline = time.monotonic() + timeout
        while True:
            missing = self.topics_without_subscribers()
            if not missing or time.monotonic() >= deadline or stop.wait(0.05):
                return missing

    # --- playing --------------------------------------------------------------------
    def play(self, stop, progress=None) -> PlayStats:
        """Publish the playlist (``loop``: over and over) until its end or ``stop`` (a
        ``threading.Event``) is set. ``progress(stats)`` is called after each message and
        clock (keep it cheap; it throttles itself)."""
        stats = PlayStats(per_topic={t.out: 0 for t in self.playlist.topics})
        pl = self.playlist
        span_ns = pl.window_end_ns - int(pl.log_ns[0]) if len(pl) else 0
        pass_ns = max(int(span_ns / self.rate) if self.rate > 0.0 else 0,
                      int(LOOP_PASS_MIN_S * 1e9))
        wall0 = time.monotonic()
        start = time.monotonic_ns()
        while not stop.is_set():
            if self._play_once(stop, stats, progress, start):
                break
            if not self.loop:
                break
            stats.loops += 1
            # The next pass starts a pass after this one did (or now, if this one ran
            # late: catching up would send its start in a burst).
            start = max(start + pass_ns, time.monotonic_ns())
            wait = start - time.monotonic_ns()
            if wait > 0 and stop.wait(wait * 1e-9):
                break
        stats.stopped = stop.is_set()
        stats.unacked = self._flush()
        stats.wall_s = time.monotonic() - wall0
        return stats

    def _play_once(self, stop, stats: PlayStats, progress, start: int) -> bool:
        """One pass over the playlist, its first message due at ``start`` (steady clock,
        ns); True if it was stopped."""
        pl = self.playlist
        log, index, data, pubs = pl.log_ns, pl.topic, pl.data, self._pubs
        names = [t.out for t in pl.topics]
        reliable = [t.qos.reliable for t in pl.topics]
        since_ack = [0] * len(pubs)
        counts = stats.per_topic
        rate = self.rate
        clock_pub = self._clock_pub
        t0 = int(log[0])
        end = pl.window_end_ns if self.loop else None
        for t, i in timeline(log, self.clock_period_ns, end):
            if rate > 0.0:
                delay = start + (t - t0) / rate - time.monotonic_ns()
                if delay > 200_000 and stop.wait(delay * 1e-9):
                    return True
            if stop.is_set():
                return True
            if i < 0:
                msg = self._clock_msg
                msg.clock.sec, msg.clock.nanosec = divmod(t, 1_000_000_000)
                clock_pub.publish(msg)
                stats.clocks += 1
            else:
                k = int(index[i])
                pubs[k].publish(data[i])
                stats.sent += 1
                counts[names[k]] += 1
                if rate == 0.0 and reliable[k]:
                    since_ack[k] += 1
                    if since_ack[k] >= ACK_EVERY:
                        since_ack[k] = 0
                        pubs[k].wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
            stats.bag_ns = t
            if progress is not None:
                progress(stats)
        return False

    def _flush(self) -> list[str]:
        """Wait until reliable subscribers have every message; the topics still short."""
        short = []
        deadline = time.monotonic() + FLUSH_TIMEOUT_S
        for t, pub in zip(self.playlist.topics, self._pubs, strict=True):
            if not t.qos.reliable or pub.get_subscription_count() == 0:
                continue
            left = max(deadline - time.monotonic(), 0.01)
            try:
                if not pub.wait_for_all_acked(Duration(seconds=left)):
                    short.append(t.out)
            except Exception:  # noqa: BLE001 - the context may be going away
                short.append(t.out)
        return short

    def close(self) -> None:
        try:
            if getattr(self, "node", None) is not None:
                self.node.destroy_node()
                self.node = None
        finally:
            rclpy.try_shutdown(context=self.context)


__all__ = ["ACK_EVERY", "CLOCK_QOS", "PlayStats", "Player", "PlayerError", "qos_profile"]
