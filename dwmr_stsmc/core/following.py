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

- **Held**: no judged channel followed at :data:`HOLD_FRACTION` for
  :data:`HOLD_DETECT_TIME`; released once every judged channel is followed at
  :data:`RELEASE_FRACTION`, or no channel can be judged.
- **Slowed**: the linear channel followed below :data:`SLOW_FRACTION` for
  :data:`HOLD_DETECT_TIME`; over once it is followed at :data:`SLOW_RELEASE_FRACTION`. A
  linear command too small to judge ends a spell below the fraction.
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
# In Table 1's runs a spell below it lasts at most 0.15 s (harsh STSMC on C1: the robot
# lagging its own ramp-in; 0.28 s below 0.8), inside HOLD_DETECT_TIME.
SLOW_FRACTION = 0.6
SLOW_RELEASE_FRACTION = 0.9
# How long a spell of not following lasts before the robot is held or slowed, s: twice the
# longest spell in Table 1's runs (0.18 s below a fifth, harsh FOSMC-BL), and short beside a
# collision monitor's stop (the reference runs on 0.15 m on C1 meanwhile).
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


def spell_ticks(v_cmd, w_cmd, v_measured, w_measured, period: float,
                detect_time: float = HOLD_DETECT_TIME) -> dict:
    """Where the rule would have fired over a run whose commands and measured twists are
    given at each control instant (arrays; the instant ``k`` judges the command of ``k - 1``
    by the twist of ``k``), the odometry always fresh and nothing acting on it: the longest
    spell of not following at :data:`HOLD_FRACTION` and below :data:`SLOW_FRACTION`, s, and
    the instants in such spells at least ``detect_time`` long (``held_ticks``,
    ``slowed_ticks``: the instants the node would have held or slowed the robot)."""
    v_c, w_c = np.asarray(v_cmd, float)[:-1], np.asarray(w_cmd, float)[:-1]
    v_m, w_m = np.asarray(v_measured, float)[1:], np.asarray(w_measured, float)[1:]
    judged_v, judged_w = np.abs(v_c) >= HOLD_MIN_V, np.abs(w_c) >= HOLD_MIN_W
    sign_v, sign_w = np.where(v_c < 0.0, -1.0, 1.0), np.where(w_c < 0.0, -1.0, 1.0)
    follows_v = v_m * sign_v >= HOLD_FRACTION * np.abs(v_c)
    follows_w = w_m * sign_w >= HOLD_FRACTION * np.abs(w_c)
    # Not following: some channel judged, and not every judged channel followed.
    unfollowed = (judged_v | judged_w) & ~((follows_v | ~judged_v) & (follows_w | ~judged_w))
    slow = judged_v & (v_m * sign_v < SLOW_FRACTION * np.abs(v_c))
    detect = int(round(detect_time / period))
    out = {}
    for name, mask in (("hold", unfollowed), ("slow", slow)):
        runs = _run_lengths(mask)          # ticks into the spell at each instant, 0 outside
        out[f"{name}_spell_s"] = float(max(0, int(runs.max(initial=1)) - 1)) * period
        out[f"{'held' if name == 'hold' else 'slowed'}_ticks"] = int(
            np.count_nonzero(runs > detect))
    return out


def _run_lengths(mask: np.ndarray) -> np.ndarray:
    """At each place, how many places the run of True it is in has lasted (1 at its first),
    0 where False."""
    mask = np.asarray(mask, bool)
    counts = np.cumsum(mask)
    reset = np.maximum.accumulate(np.where(mask, 0, counts))
    return counts - reset


__all__ = ["HOLD_DETECT_TIME", "HOLD_FRACTION", "HOLD_MIN_V", "HOLD_MIN_W", "RELEASE_FRACTION",
           "SLOW_FRACTION", "SLOW_RELEASE_FRACTION", "follows", "linear_share", "spell_ticks"]
