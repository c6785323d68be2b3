"""Does the robot follow its commands? The rule by which the controller node tells a robot
held (something between it and the base stops it: nav2's collision_monitor, an e-stop) or
slowed (a monitor's slowdown) from its odometry, stated once for the node, which acts on it
(:mod:`dwmr_stsmc.ros.nodes.control_loop`), and for the offline closed loops, which count
where it would have fired (:func:`spell_ticks`). The paper has none of this: these are this
package's choices.

At each control instant with fresh odometry the previous instant's command is judged by the
odometry's twist, as the wheels see them: a twist ``(v, w)`` moves the wheels at
``v +- w b`` (``b`` half the track), and the **share** of the command followed is the
measured wheel speeds' projection on the commanded ones over the commanded ones' size,

    share = (v_m v_c + b^2 w_m w_c) / (v_c^2 + b^2 w_c^2),

judged when the commanded wheel speeds are at least :data:`HOLD_MIN_V` (m/s) in size. A
robot that drives but cannot turn (at its torque limit in a hard turn) follows most of it; a
robot coasting to rest, or stopped by a monitor, follows little of it. The **linear share**
is the measured ``v`` over a commanded ``v`` of at least :data:`HOLD_MIN_V`.

- **Held**: the share below :data:`HOLD_FRACTION` for :data:`HOLD_DETECT_TIME`, without
  rising by :data:`HOLD_GAIN` meanwhile (a spell starts again at each such rise: a robot
  closing on its command is not held); released once the share is :data:`RELEASE_FRACTION`,
  or the command too small to judge.
- **Slowed**: the linear share below :data:`SLOW_FRACTION` for :data:`HOLD_DETECT_TIME`,
  without rising by :data:`HOLD_GAIN` meanwhile; over once it is
  :data:`SLOW_RELEASE_FRACTION`. A linear command too small to judge ends a spell.
"""

from __future__ import annotations

import numpy as np

from dwmr_stsmc.core.plant import PowerbotParams

# A fifth: a robot at its torque limit still moves at well above half of the command, a
# collision monitor's stop brings it to rest; the fake robots of the tests move on the
# reference whatever the command (at least 0.5 / 2.1 of it on C1 once STSMC's integral has
# wound up to v_max). Commands below the minimum say nothing (a robot at rest next to the
# reference, odometry quantisation).
HOLD_FRACTION = 0.2
# Held, it follows again at half of the command: a robot coasting to rest, the command
# falling, is not released by its last motion.
RELEASE_FRACTION = 0.5
HOLD_MIN_V = 0.05       # m/s of the commanded wheel speeds (or of v, for the linear share)
# The Powerbot's: the wheels' speeds are v +- w b.
HALF_TRACK = PowerbotParams().track / 2.0
# Below this linear share a robot is slowed (a collision monitor's slowdown or limit); above
# it the feedback makes up for the share (at most twice the command). In the harsh study's
# 18,000 runs a robot turning hard at its torque limit followed 0.55 of its linear command
# for 0.3 s, which 0.6 would have slowed.
SLOW_FRACTION = 0.5
SLOW_RELEASE_FRACTION = 0.9
# A spell starts again when the share has risen this much since it began (from a share
# below 0, above 0): a robot accelerating at its torque limit (a heavy payload, a sagging
# battery), or whose odometry lags its motion (100 ms samples, 50 ms of latency), closes on
# its command and is not held; one that a monitor stops comes to rest, and one that a
# monitor slows follows a fixed share, however the feedback raises the command.
HOLD_GAIN = 0.1
# How long a spell lasts before the robot is held or slowed, s: over the longest spell in
# the harsh study's 18,000 runs (0.18 s; Table 1's: 0.09 s), and short beside a collision
# monitor's stop (the reference runs on 0.15 m on C1 meanwhile).
HOLD_DETECT_TIME = 0.3


def shares(cmd: tuple, measured: tuple) -> tuple:
    """``(linear share, share)`` of the command ``cmd = (v, w)`` the measured twist follows
    (module docstring), each 0 where the command is too small to judge. Scalars or arrays."""
    (v_c, w_c), (v_m, w_m) = cmd, measured
    b2 = HALF_TRACK * HALF_TRACK
    size2 = v_c * v_c + b2 * w_c * w_c
    least2 = HOLD_MIN_V * HOLD_MIN_V
    share = np.where(size2 >= least2, (v_m * v_c + b2 * w_m * w_c) / np.maximum(size2, least2),
                     0.0)
    speed = np.abs(v_c)
    linear = np.where(speed >= HOLD_MIN_V, v_m * np.sign(v_c) / np.maximum(speed, HOLD_MIN_V),
                      0.0)
    return linear, share


def judged(cmd: tuple) -> tuple:
    """``(linear, whole)``: whether the command is large enough to judge each share by."""
    v_c, w_c = cmd
    size2 = v_c * v_c + HALF_TRACK * HALF_TRACK * w_c * w_c
    return np.abs(v_c) >= HOLD_MIN_V, size2 >= HOLD_MIN_V * HOLD_MIN_V


def follows(cmd: tuple[float, float], measured: tuple[float, float],
            fraction: float) -> bool | None:
    """Whether the robot follows the command at ``fraction`` of it at least (the share);
    None when the command is too small to judge."""
    if not judged(cmd)[1]:
        return None
    return bool(shares(cmd, measured)[1] >= fraction)


def linear_share(v_cmd: float, v_measured: float) -> float | None:
    """The linear share, None if the linear command is too small to judge."""
    if abs(v_cmd) < HOLD_MIN_V:
        return None
    return float(shares((v_cmd, 0.0), (v_measured, 0.0))[0])


def rose(now: float, start: float) -> bool:
    """Whether a share has risen by :data:`HOLD_GAIN` since a spell began at ``start``;
    from a share below 0, above 0: a robot coming to rest against a command that turned is
    not closing on it."""
    return now - max(start, 0.0) >= HOLD_GAIN


def gained(cmd: tuple, measured: tuple, start: tuple, *, linear: bool = False) -> bool:
    """Whether the share (or with ``linear`` the linear share) of ``cmd`` followed has
    :func:`rose` since a spell began (``start``: the :func:`shares` then)."""
    i = 0 if linear else 1
    return bool(judged(cmd)[i]) and rose(float(shares(cmd, measured)[i]), start[i])


def spell_ticks(v_cmd, w_cmd, v_measured, w_measured, period: float,
                detect_time: float = HOLD_DETECT_TIME) -> dict:
    """Where the rule would have fired over runs whose commands and measured twists are
    given at each control instant (arrays ``(instants,)`` or ``(instants, runs)``; instant
    ``k`` judges the command of ``k - 1`` by the twist of ``k``), the odometry always fresh
    and nothing acting on it: per run, the longest spell of the share below
    :data:`HOLD_FRACTION` (``hold_spell_s``) and of the linear share below
    :data:`SLOW_FRACTION` (``slow_spell_s``), s, and the instants at least ``detect_time``
    into such a spell (``held_ticks``, ``slowed_ticks``: those at which the node would
    have held or slowed the robot). Arrays of one value per run, or scalars for 1-D input."""
    v_c, w_c, v_m, w_m = (np.asarray(a, dtype=float) for a in (v_cmd, w_cmd, v_measured,
                                                                  w_measured))
    flat = v_c.ndim == 1
    if flat:
        v_c, w_c, v_m, w_m = (a[:, None] for a in (v_c, w_c, v_m, w_m))
    cmd, meas = (v_c[:-1], w_c[:-1]), (v_m[1:], w_m[1:])
    judged_v, judged_all = judged(cmd)
    share_v, share = shares(cmd, meas)
    # Whether an instant is in a spell depends on that instant alone; where a spell starts
    # again (a rise since its start) on the spell, so only those instants are walked.
    detect = int(round(detect_time / period))
    n = v_c.shape[1]
    out = {"hold_spell_s": np.zeros(n), "held_ticks": np.zeros(n, dtype=np.int64),
           "slow_spell_s": np.zeros(n), "slowed_ticks": np.zeros(n, dtype=np.int64)}
    for name, mask, values in (("hold", judged_all & (share < HOLD_FRACTION), share),
                               ("slow", judged_v & (share_v < SLOW_FRACTION), share_v)):
        runs, instants = np.nonzero(mask.T)       # by run, then instant
        bounds = np.searchsorted(runs, np.arange(n + 1))
        for i in np.flatnonzero(np.diff(bounds)):
            at = instants[bounds[i]:bounds[i + 1]]
            longest, count = _walk(at.tolist(), values[at, i].tolist(), detect)
            out[f"{name}_spell_s"][i] = longest * period
            out["held_ticks" if name == "hold" else "slowed_ticks"][i] = count
    if flat:
        return {k: (int(v[0]) if v.dtype.kind == "i" else float(v[0])) for k, v in out.items()}
    return out


def _walk(at, values, detect) -> tuple[int, int]:
    """The longest spell (instants) and the instants ``detect`` or more into one, over the
    instants ``at`` (ascending) that are in a spell, with their shares."""
    longest = count = 0
    since, start, last = -1, 0.0, -2
    for k, value in zip(at, values, strict=True):
        if k != last + 1 or rose(value, start):
            since, start = k, value
        last = k
        longest = max(longest, k - since)
        count += k - since >= detect
    return longest, count


__all__ = ["HALF_TRACK", "HOLD_DETECT_TIME", "HOLD_FRACTION", "HOLD_GAIN", "HOLD_MIN_V",
           "RELEASE_FRACTION", "SLOW_FRACTION", "SLOW_RELEASE_FRACTION", "follows", "gained",
           "judged", "linear_share", "rose", "shares", "spell_ticks"]
