"""What the simulator node does with time, without ROS: the plant's sim time and lockstep.

:class:`SimLoop` owns the Powerbot plant (:class:`dwmr_stsmc.core.plant.Powerbot`) and
decides when it advances and what is published: each call returns the events to publish,
in order (:class:`Event`: the odometry samples due, ``/clock``, in lockstep the instant,
then the ground truth of the instant; log lines). The node only converts them to messages.
Three ways of stepping:

* **following the node clock** (no ``publish_clock``): :meth:`follow` runs the plant up to
  the node's time (wall time, or another node's ``/clock``);
* **free run** (``publish_clock``, not ``lockstep``): :meth:`free_run` moves sim time by
  ``clock_period`` per step at ``real_time_factor`` (0: one step per call, as fast as
  possible);
* **lockstep**: :meth:`lockstep_poll` moves the clock from one control instant to the next
  only once the command for the current one has arrived (:meth:`on_command`), or
  ``lockstep_timeout`` of wall time has passed, so a run does not depend on how busy the
  machine is. Before each clock step the odometry of the new instant goes out, then the
  instant itself (``instant``: its time and the stamp of the newest odometry sample
  published by then, -1 while none has been), then ``/clock``; its ground truth last (the
  controller waits for the instant and its odometry, not for the truth: one publication
  less between a command and the next tick). The lockstep controller takes its time from
  the instant, not from ``/clock``, and only once it has the odometry the instant names:
  the odometry and ``/clock`` come from two DDS writers, and a sample DDS has to send again
  (a starved process's full shared-memory port) can arrive after a later one of the other
  writer; one writer's samples arrive in the order they were sent.

The robot is held at rest before ``start_ns`` (the epoch; ``None``: the first step); the
simulation stops advancing at ``stop_ns``; ``paused`` holds it, and the newest odometry is
published again every :data:`HOLD_REPUBLISH_S` meanwhile for late subscribers. Commands
act through the plant (its latency, its 0.5 s watchdog); a non-finite one counts as none
(in lockstep it still releases the wait, which is for the controller's answer, not a good
one). All times are integer nanoseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.plant import Odometry, Powerbot

HOLD_REPUBLISH_S = 0.2
MAX_FREE_STEPS = 100      # free run: at most this many clock steps per call


class Event(NamedTuple):
    """One thing to publish or log: ``kind`` is ``odom`` (``t_ns``, ``sample``: an
    :class:`Odometry`), ``truth`` (``t_ns``, ``sample``: the true pose and twist as an
    :class:`Odometry`), ``clock`` (``t_ns``), ``instant`` (lockstep: ``t_ns`` and
    ``odom_ns``, the stamp of the newest odometry published by then, -1 for none),
    ``stopped`` (the stop time was reached), ``warn`` (``text``: a line for the log,
    throttled: it may repeat at every step) and ``alert`` (a line for the log that comes
    once)."""

    kind: str
    t_ns: int = 0
    sample: Odometry | None = None
    text: str = ""
    odom_ns: int = -1


@dataclass
class SimTiming:
    """How the simulator keeps time (the node's parameters of that name, in ns)."""

    publish_clock: bool = False
    lockstep: bool = False
    control_period_ns: int = round(CONTROL_PERIOD * 1e9)
    clock_period_ns: int = 5_000_000
    real_time_factor: float = 1.0
    lockstep_timeout_ns: int = 500_000_000
    clock_start_ns: int = 1_000_000_000
    start_ns: int | None = None
    stop_ns: int | None = None
    paused: bool = False


class SimLoop:
    """The simulator's time-keeping (see the module docstring)."""

    def __init__(self, plant: Powerbot, timing: SimTiming) -> None:
        self.plant = plant
        self.timing = timing
        self.epoch_ns = timing.start_ns
        self.sim_ns = timing.clock_start_ns if timing.publish_clock else None
        self._pending = plant.take_odometry()    # the first sample, at the start pose
        self.held = self._pending[-1]
        self.newest_odom_ns = -1                 # the stamp of the newest odometry published
        self._cmd = None                         # lockstep: the command for this instant
        self._waiting_since = None               # lockstep: wall time it was published
        self._anchor = None                      # (wall_ns, sim_ns) for pacing and the RTF
        self._last_hold_pub = 0
        self.commands = 0
        self.nonfinite_commands = 0
        self.late_commands = 0
        self.lockstep_timeouts = 0
        self.first_timeout_ns = None             # lockstep: the first instant not answered
        self.watchdog_active = False
        self.stop_reached = False

    # --- configuration ------------------------------------------------------------------
    @property
    def step_period_s(self) -> float:
        """How often the node should call the stepping method (its timer's period)."""
        t = self.timing
        if not t.publish_clock:
            return self.plant.params.loop_period
        if t.lockstep:
            return 0.001 if t.real_time_factor > 0 else 0.005
        if t.real_time_factor <= 0:
            return 0.0
        return min(t.clock_period_ns * 1e-9 / t.real_time_factor, 0.005)

    def set_paused(self, paused: bool) -> None:
        self.timing.paused = paused
        self._anchor = None
        self._waiting_since = None

    def set_real_time_factor(self, rtf: float) -> None:
        self.timing.real_time_factor = rtf
        self._anchor = None

    def set_stop(self, stop_ns: int | None) -> None:
        self.timing.stop_ns = stop_ns
        self.stop_reached = False

    def start(self) -> list[Event]:
        """What to publish at start-up: the first instant when the simulator owns time."""
        return [] if self.sim_ns is None else self._instant(self.sim_ns)

    # --- commands -----------------------------------------------------------------------
    def on_command(self, v: float, w: float, stamp_ns: int | None, node_ns: int,
                   wall_ns: int) -> list[Event]:
        """A command arrived (``stamp_ns`` from a TwistStamped, else None)."""
        finite = math.isfinite(v) and math.isfinite(w)
        events = []
        if not finite:
            self.nonfinite_commands += 1
            events.append(Event("warn", text=f"non-finite command ({v}, {w}) ignored"))
        self.commands += 1
        if self.timing.lockstep:
            if stamp_ns is not None and stamp_ns < self.sim_ns:
                self.late_commands += 1   # for an instant already passed (after a timeout)
                return events
            self._cmd = (v, w) if finite else ()
            return events + self.lockstep_poll(wall_ns)
        if finite:
            t_plant = self._plant_time(self.sim_ns if self.sim_ns is not None else node_ns)
            if t_plant is not None:
                self.plant.command(t_plant, v, w)
        return events

    # --- time ---------------------------------------------------------------------------
    def _plant_time(self, t_ns: int) -> float | None:
        """Plant time (s since the epoch) of node/sim time ``t_ns``; None while held."""
        if self.epoch_ns is None or t_ns < self.epoch_ns:
            return None
        return (t_ns - self.epoch_ns) * 1e-9

    def _advance_to(self, t_ns: int) -> list[Event]:
        """Run the plant up to ``t_ns``; the events of what it produced and of the instant."""
        if self.epoch_ns is None:
            self.epoch_ns = t_ns
        t_plant = self._plant_time(t_ns)
        if t_plant is not None:
            self.plant.advance(t_plant)
            self._pending.extend(self.plant.take_odometry())
        return self._instant(t_ns) + self._watchdog()

    def _odom_stamp(self, sample: Odometry) -> int:
        return self.epoch_ns + int(round(sample.t * 1e9))

    def _odom_event(self, sample: Odometry) -> Event:
        stamp = self._odom_stamp(sample)
        self.newest_odom_ns = stamp
        return Event("odom", stamp, sample)

    def _instant(self, t_ns: int) -> list[Event]:
        """Odometry samples due by ``t_ns``, /clock, in lockstep the instant, then the
        ground truth at ``t_ns``."""
        events = []
        if self.epoch_ns is not None and self._pending:
            keep = []
            for sample in self._pending:
                if self._odom_stamp(sample) <= t_ns or self.sim_ns is None:
                    self.held = sample
                    events.append(self._odom_event(sample))
                else:
                    keep.append(sample)
            self._pending = keep
        # /clock before the instant that releases the controller: the controller's answer
        # is then published after the /clock of its instant, and a recorder that logs by
        # publication logs it at that instant.
        if self.timing.publish_clock:
            events.append(Event("clock", t_ns))
        if self.timing.lockstep:
            events.append(Event("instant", t_ns, odom_ns=self.newest_odom_ns))
        p = self.plant
        held = self._plant_time(t_ns) is None
        v, w = (0.0, 0.0) if held else (p.v, p.w)
        events.append(Event("truth", t_ns, Odometry(t_ns * 1e-9, *p.pose, v, w)))
        return events

    def _hold(self, wall_ns: int) -> list[Event]:
        """While held or paused: the newest odometry again, for late subscribers."""
        if wall_ns - self._last_hold_pub < HOLD_REPUBLISH_S * 1e9:
            return []
        self._last_hold_pub = wall_ns
        if self.epoch_ns is None or self.held is None:
            return []
        events = [self._odom_event(self.held)]
        if self.sim_ns is not None:
            events += self._instant(self.sim_ns)
        return events

    def _stopped(self) -> list[Event] | None:
        """None while running; the events of reaching the stop time (once), else []."""
        stop = self.timing.stop_ns
        if stop is None or self.sim_ns is None or self.sim_ns < stop:
            return None
        if self.stop_reached:
            return []
        self.stop_reached = True
        return [Event("stopped", self.sim_ns)]

    def _last_answer_pending(self, wall_ns: int) -> bool:
        """In lockstep, at the stop time and still waiting (within the lockstep timeout) for
        the controller's answer to that instant: the stop is reported once the run's last
        instant is complete, so whoever waits for it need not guess how long that takes
        (``dwmr experiment`` slept 0.3 s). The answer is kept, not applied, as at any stop."""
        t = self.timing
        return (t.stop_ns is not None and self.sim_ns is not None and self.sim_ns >= t.stop_ns
                and not self.stop_reached and self._waiting_since is not None
                and self._cmd is None and wall_ns - self._waiting_since < t.lockstep_timeout_ns)

    def real_time_factor(self, wall_ns: int) -> float:
        if self._anchor is None or self.sim_ns is None:
            return math.nan
        wall = wall_ns - self._anchor[0]
        return (self.sim_ns - self._anchor[1]) / wall if wall > 0 else math.nan

    # --- the three ways of stepping -----------------------------------------------------
    def follow(self, node_ns: int) -> list[Event]:
        """No /clock of our own: the plant follows the node clock."""
        if self.timing.paused or node_ns == 0:
            return []
        return self._advance_to(node_ns)

    def free_run(self, wall_ns: int) -> list[Event]:
        t = self.timing
        stopped = None if t.paused else self._stopped()
        if t.paused or stopped is not None:
            return (stopped or []) + self._hold(wall_ns)
        step = t.clock_period_ns
        if self._anchor is None:
            self._anchor = (wall_ns, self.sim_ns)
        if t.real_time_factor <= 0:
            target = self.sim_ns + step
        else:
            target = self._anchor[1] + int((wall_ns - self._anchor[0]) * t.real_time_factor)
        events = []
        steps = 0
        while self.sim_ns + step <= target and steps < MAX_FREE_STEPS:
            if t.stop_ns is not None and self.sim_ns >= t.stop_ns:
                break
            self.sim_ns += step
            events += self._advance_to(self.sim_ns)
            steps += 1
        return events

    def lockstep_poll(self, wall_ns: int) -> list[Event]:
        t = self.timing
        if not t.paused and self._last_answer_pending(wall_ns):
            return []
        stopped = None if t.paused else self._stopped()
        if t.paused or stopped is not None:
            return (stopped or []) + self._hold(wall_ns)
        step = t.control_period_ns
        if self._waiting_since is None:  # (re)started
            self._anchor = (wall_ns, self.sim_ns)
            self._cmd = None
            if self._plant_time(self.sim_ns) is None:
                # The robot is held: the controller already answered for this instant (or
                # its answer does not matter), so go on to the next one at once.
                self.sim_ns += step
                events = self._advance_to(self.sim_ns)
            else:
                events = self._instant(self.sim_ns)
            self._waiting_since = wall_ns
            return events
        arrived = self._cmd is not None
        if not arrived and wall_ns - self._waiting_since < t.lockstep_timeout_ns:
            return []
        rtf = t.real_time_factor
        if rtf > 0 and wall_ns < self._anchor[0] + (self.sim_ns + step - self._anchor[1]) / rtf:
            return []
        events = []
        if arrived:
            t_plant = self._plant_time(self.sim_ns)
            if t_plant is not None and self._cmd:
                self.plant.command(t_plant, *self._cmd)
        else:
            self.lockstep_timeouts += 1
            if self.first_timeout_ns is None:
                self.first_timeout_ns = self.sim_ns
            events.append(Event("warn", text=f"no command for t = {self.sim_ns * 1e-9:.3f} s "
                                             f"within {t.lockstep_timeout_ns * 1e-9} s: "
                                             "advancing without"))
        self._cmd = None
        self.sim_ns += step
        events += self._advance_to(self.sim_ns)
        self._waiting_since = wall_ns
        return events

    # --- health -------------------------------------------------------------------------
    def _watchdog(self) -> list[Event]:
        p = self.plant
        active = p.t - p.last_command_t > p.params.command_timeout
        events = []
        if active and not self.watchdog_active and p.last_command_t > -math.inf:
            events.append(Event("alert", text=f"no command for {p.params.command_timeout} s: "
                                              "robot commanded to rest (watchdog)"))
        self.watchdog_active = active
        return events
