"""Does the robot follow its commands? The rule by which the controller node tells a robot
held (something between it and the base stops it: nav2's collision_monitor, an e-stop) or
slowed (a monitor's slowdown) from its odometry, stated once for the node, which acts on it
(:mod:`dwmr_stsmc.ros.nodes.control_loop`), and for the offline closed loops, which count
where it would have fired (:func:`spell_ticks`).

At each control instant with fresh odometry the previous instant's command is judged by the
odometry's twist: a channel commanded at least :data:`HOLD_MIN_V` (m/s) or
:data:`HOLD_MIN_W` (rad/s) is *followed* at ``fraction`` when the measured velocity along
the command is at least that fraction of it. The paper has none of this: these are this
package's choices.

- **Held**: not every judged channel followed at :data:`HOLD_FRACTION` for
  :data:`HOLD_DETECT_TIME`, without gaining speed towards the command meanwhile (a spell
  starts again at each gain of :data:`HOLD_GAIN` in the share followed); released once
  every judged channel is followed at :data:`RELEASE_FRACTION`, or no channel can be
  judged.
- **Slowed**: the linear channel followed below :data:`SLOW_FRACTION` for
  :data:`HOLD_DETECT_TIME`, without a gain in the linear share meanwhile; over once it is
  followed at :data:`SLOW_RELEASE_FRACTION`. A linear command too small to judge ends a
  spell below the fraction.
"""

from __future__ import annotations

import math

import numpy as np

# A fifth: a robot at its torque limit still moves at well above half of the command, a
# collision monitor's stop brings it to rest; the fake robots of the tests move on the
# reference whatever the command (at least 0.5 / 2.1 of it on C1 once STSMC's integral has
# wound up to v_max). Commands below the minimums say nothing (a robot at rest next to the
# reference, odometry quantisation).
HOLD_FRACTION = 0.2
# Held, it follows again at half of the command: a robot coasting to rest, the command
# falling, is not released by its last motion.
RELEASE_FRACTION = 0.5
HOLD_MIN_V = 0.05       # m/s
HOLD_MIN_W = 0.1        # rad/s
# Below this share of the linear command a robot is slowed (a collision monitor's slowdown
# or limit); above it the feedback makes up for the share (at most 1/0.6 of the command).
# In Table 1's runs a spell below it lasts at most 0.09 s (harsh, the robot lagging its own
# ramp-in), inside HOLD_DETECT_TIME.
SLOW_FRACTION = 0.6
SLOW_RELEASE_FRACTION = 0.9
# A spell starts again when the share of the command the robot follows at (its measured
# velocity along the command over the command) has risen this much since the spell began:
# a robot accelerating at its torque limit (a heavy payload, a sagging battery), or whose
# odometry lags its motion (100 ms samples, 50 ms of latency), closes on its command and is
# not held; one that a monitor stops comes to rest, and one that a monitor slows follows a
# fixed share, however the feedback raises the command.
HOLD_GAIN = 0.1
# How long a spell of not following lasts before the robot is held or slowed, s: three times
# the longest spell in Table 1's runs (0.09 s, harsh FOSMC-BL), and short beside a collision
# monitor's stop (the reference runs on 0.15 m on C1 meanwhile).
HOLD_DETECT_TIME = 0.3


def follows(cmd: tuple[float, float], measured: tuple[float, float],
            fraction: float) -> bool | None:
    """Whether the robot follows the command ``cmd = (v, w)`` by its measured twist, every
    judged channel at ``fraction`` at least; None when no channel is large enough to judge."""
    judged = [m * math.copysign(1.0, c) >= fraction * abs(c)
              for c, m, least in ((cmd[0], measured[0], HOLD_MIN_V),
                                  (cmd[1], measured[1], HOLD_MIN_W))
              if abs(c) >= least]
    return all(judged) if judged else None


def linear_share(v_cmd: float, v_measured: float) -> float | None:
    """The share of the linear command the robot follows at, None if too small to judge."""
    if abs(v_cmd) < HOLD_MIN_V:
        return None
    return v_measured * math.copysign(1.0, v_cmd) / abs(v_cmd)


def shares(cmd: tuple, measured: tuple) -> tuple:
    """Per channel, the share of the command followed (the measured velocity along the
    command over the command); 0 for a channel too small to judge. Scalars or arrays."""
    out = []
    for c, m, least in ((cmd[0], measured[0], HOLD_MIN_V), (cmd[1], measured[1], HOLD_MIN_W)):
        size = np.abs(c)
        out.append(np.where(size >= least, m * np.where(np.asarray(c) < 0.0, -1.0, 1.0)
                            / np.maximum(size, least), 0.0))
    return tuple(out)


def gained(cmd: tuple, measured: tuple, start: tuple, *, linear_only: bool = False):
    """Whether the robot, in a spell of not following ``cmd``, follows a judged channel at
    a share :data:`HOLD_GAIN` higher than when the spell began (``start``: the
    :func:`shares` then): it is closing on the command (at its torque limit, or its
    odometry catching up), not held or slowed. Scalars or arrays."""
    now = shares(cmd, measured)
    up = (np.abs(cmd[0]) >= HOLD_MIN_V) & (now[0] - start[0] >= HOLD_GAIN)
    if linear_only:
        return up
    return up | ((np.abs(cmd[1]) >= HOLD_MIN_W) & (now[1] - start[1] >= HOLD_GAIN))


def spell_ticks(v_cmd, w_cmd, v_measured, w_measured, period: float,
                detect_time: float = HOLD_DETECT_TIME) -> dict:
    """Where the rule would have fired over runs whose commands and measured twists are
    given at each control instant (arrays ``(instants,)`` or ``(instants, runs)``; instant
    ``k`` judges the command of ``k - 1`` by the twist of ``k``), the odometry always fresh
    and nothing acting on it: per run, the longest spell of not following at
    :data:`HOLD_FRACTION` (``hold_spell_s``) and below :data:`SLOW_FRACTION`
    (``slow_spell_s``), s, and the instants at least ``detect_time`` into such a spell
    (``held_ticks``, ``slowed_ticks``: those at which the node would have held or slowed
    the robot). Arrays of one value per run, or scalars for 1-D input."""
    v_c, w_c, v_m, w_m = (np.asarray(a, dtype=float) for a in (v_cmd, w_cmd, v_measured,
                                                                  w_measured))
    flat = v_c.ndim == 1
    if flat:
        v_c, w_c, v_m, w_m = (a[:, None] for a in (v_c, w_c, v_m, w_m))
    cmd, meas = (v_c[:-1], w_c[:-1]), (v_m[1:], w_m[1:])
    judged_v, judged_w = np.abs(cmd[0]) >= HOLD_MIN_V, np.abs(cmd[1]) >= HOLD_MIN_W
    share_v, share_w = shares(cmd, meas)
    # Whether an instant is in a spell depends on that instant alone; where a spell starts
    # again (a gain since its start) on the spell, so only those instants are walked.
    unfollowed = (judged_v | judged_w) & ~(((share_v >= HOLD_FRACTION) | ~judged_v)
                                           & ((share_w >= HOLD_FRACTION) | ~judged_w))
    slow = judged_v & (share_v < SLOW_FRACTION)
    detect = int(round(detect_time / period))
    n = v_c.shape[1]
    out = {"hold_spell_s": np.zeros(n), "held_ticks": np.zeros(n, dtype=np.int64),
           "slow_spell_s": np.zeros(n), "slowed_ticks": np.zeros(n, dtype=np.int64)}
    for name, mask, linear in (("hold", unfollowed, False), ("slow", slow, True)):
        rows, cols = np.nonzero(mask.T)       # by run, then instant
        bounds = np.searchsorted(rows, np.arange(n + 1))
        for i in np.flatnonzero(np.diff(bounds)):
            at = cols[bounds[i]:bounds[i + 1]]
            longest, count = _walk(at.tolist(), share_v[at, i].tolist(),
                                   share_w[at, i].tolist(), judged_v[at, i].tolist(),
                                   judged_w[at, i].tolist(), linear, detect)
            out[f"{name}_spell_s"][i] = longest * period
            out["held_ticks" if name == "hold" else "slowed_ticks"][i] = count
    if flat:
        return {k: (int(v[0]) if v.dtype.kind == "i" else float(v[0])) for k, v in out.items()}
    return out


def _walk(at, share_v, share_w, judged_v, judged_w, linear, detect) -> tuple[int, int]:
    """The longest spell (instants) and the instants ``detect`` or more into one, over the
    instants ``at`` (ascending) that are in a spell, with their shares and judged channels."""
    longest = count = 0
    since, start, last = -1, (0.0, 0.0), -2
    for k, sv, sw, jv, jw in zip(at, share_v, share_w, judged_v, judged_w, strict=True):
        gain = ((jv and sv - start[0] >= HOLD_GAIN)
                or (not linear and jw and sw - start[1] >= HOLD_GAIN))
        if k != last + 1 or gain:
            since, start = k, (sv, sw)
        last = k
        longest = max(longest, k - since)
        count += k - since >= detect
    return longest, count


__all__ = ["HOLD_DETECT_TIME", "HOLD_FRACTION", "HOLD_GAIN", "HOLD_MIN_V", "HOLD_MIN_W",
           "RELEASE_FRACTION", "SLOW_FRACTION", "SLOW_RELEASE_FRACTION", "follows", "gained",
           "linear_share", "shares", "spell_ticks"]
