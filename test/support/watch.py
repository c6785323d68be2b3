"""What the controller publishes, as the probe receives it, and the figures made of it.

:class:`Watch` subscribes to the controller's ``cmd_vel``, ``controller_state``,
``reference_sample`` and ``/diagnostics``; each message is kept with its reception time
(wall clock), and the figures of a test come from those.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.bag.state import state_time_ns
from dwmr_stsmc.ros.wire import adapters

from .defaults import V_MAX, W_MAX


def state_fields(msg) -> dict:
    """A ``controller_state`` message's fields by name, and ``t_ns``: its tick's time in
    integer ns (:func:`dwmr_stsmc.bag.state.state_time_ns`)."""
    row = adapters.controller_state_from_msg(msg)
    row["t_ns"] = state_time_ns(row)[0]
    return row


def _made_since(stamp_ns: int, since_ns: int) -> bool:
    """Whether a message the controller stamped ``stamp_ns`` was made after ``since_ns``
    (this process's wall time), as far as its stamp tells: a message received after
    ``since_ns`` may have waited in this process's queue on a busy machine. A stamp in sim
    time (not within a day of the wall clock) tells nothing, and the reception decides."""
    return abs(stamp_ns - since_ns) > DAY_NS or stamp_ns >= since_ns


DAY_NS = 86_400 * 1_000_000_000


class Watch:
    """What the controller publishes, as the probe receives it."""

    def __init__(self, probe, cmd_type=Twist) -> None:
        self.probe = probe
        self.cmds = probe.subscribe("cmd_vel", cmd_type, 10000)
        self.states = probe.subscribe("controller_state", Float64MultiArray, 10000)
        self.refs = probe.subscribe("reference_sample", Odometry, 10000)
        self.diags = probe.subscribe("/diagnostics", DiagnosticArray, 10000)

    # --- commands -------------------------------------------------------------------
    def commands(self, since_ns: int = 0) -> np.ndarray:
        """``(received_ns, v, w)`` rows of the commands received after ``since_ns``."""
        rows = [(t, *adapters.twist_from_msg(m)[:2]) for t, m in self.cmds.items if t >= since_ns]
        return np.array(rows, dtype=float).reshape(-1, 3)

    def ready(self) -> bool:
        """Every subscription has heard from the controller (discovery of each pair of
        endpoints is separate, and slow on a loaded machine)."""
        return all(len(inbox) for inbox in (self.cmds, self.states, self.refs, self.diags))

    def moving(self, last: int = 3) -> bool:
        """Driving (the last ``last`` commands non-zero), and heard on every topic."""
        if not self.ready():
            return False
        msgs = self.cmds.messages[-last:]
        return len(msgs) == last and all(abs(adapters.twist_from_msg(m)[0]) > 1e-3 for m in msgs)

    def stopped(self, last: int = 3) -> bool:
        msgs = self.cmds.messages[-last:]
        return len(msgs) == last and all(adapters.twist_from_msg(m)[:2] == (0.0, 0.0)
                                         for m in msgs)

    def first_zero_after(self, t_ns: int):
        """Reception time of the first zero command received after ``t_ns`` (or None)."""
        for t, m in self.cmds.items:
            if t > t_ns and adapters.twist_from_msg(m)[:2] == (0.0, 0.0):
                return t
        return None

    def first_zero_tick_after(self, t_ns: int):
        """The controller's own stamp (``controller_state``) of its first zero command after
        ``t_ns`` (or None): unlike a reception time here, not delayed by this process's lag."""
        return next((r["t_ns"] for r in self.state_rows()
                     if r["t_ns"] > t_ns and r["v_cmd"] == r["w_cmd"] == 0.0), None)

    def longest_gap(self, since_ns: int, until_ns: int) -> float:
        """Longest time between two commands received in ``[since_ns, until_ns]``, s."""
        t = np.array([t for t, _ in self.cmds.items if since_ns <= t <= until_ns], dtype=np.int64)
        return float(np.diff(t).max()) * 1e-9 if t.size > 1 else math.inf

    def first_moving_after(self, t_ns: int):
        """Reception time of the first non-zero command received after ``t_ns`` (or None)."""
        for t, m in self.cmds.items:
            if t > t_ns and adapters.twist_from_msg(m)[:2] != (0.0, 0.0):
                return t
        return None

    # --- state and diagnostics ------------------------------------------------------
    def state_rows(self, since_ns: int = 0) -> list[dict]:
        rows = (state_fields(m) for t, m in self.states.items if t >= since_ns)
        return [r for r in rows if _made_since(r["t_ns"], since_ns)]

    def diagnostics(self, since_ns: int = 0) -> list[dict]:
        out = []
        for t, m in self.diags.items:
            if t < since_ns or not _made_since(adapters.time_to_ns(m.header.stamp), since_ns):
                continue
            values = adapters.diagnostics_values(m, "controller")
            if values is not None:
                values["_received_ns"] = t
                out.append(values)
        return out

    def last_diagnostics(self) -> dict:
        diags = self.diagnostics()
        return diags[-1] if diags else {}

    def statuses(self, since_ns: int = 0) -> set[str]:
        return {d["status"] for d in self.diagnostics(since_ns)}


def finite_and_limited(cmds: np.ndarray, v_max: float = V_MAX, w_max: float = W_MAX) -> bool:
    v, w = cmds[:, 1], cmds[:, 2]
    return bool(np.all(np.isfinite(v)) and np.all(np.isfinite(w))
                and np.all(np.abs(v) <= v_max) and np.all(np.abs(w) <= w_max))


def median_max(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.median(a)), float(a.max())
