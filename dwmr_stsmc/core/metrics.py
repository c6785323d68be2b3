"""Metrics of Section 4: RMS of ``e`` and ``theta_e`` (Table 1), steady state, chattering.

Functions take numpy arrays sampled at the controller's instants and return floats; the
same code serves the offline closed loop (scalar and batch) and the evaluation of
recordings. Beyond Table 1: settling time, control effort, chattering as the
power of the command's increments, and a divergence flag.
"""

from __future__ import annotations

import math

import numpy as np

# Steady state: the RMS over the last this many seconds of a run (the paper's figures
# report values "converged to" after the transient; the window is this package's choice).
STEADY_WINDOW_S = 20.0
# Command changes smaller than this do not count as reversals (numerical noise).
CHATTER_DEADBAND = 1e-4
# Settling band (a choice of this package): settled once e <= 5 cm and |theta_e| <= 0.05 rad
# (3 deg) hold to the end of the run: 5 % of dist_stop, and wide enough that the harsh
# profile's odometry noise and quantisation do not leave it for STSMC (its theta_e peaks at
# 0.03 rad there); FOSMC-BL at the paper's gains (e about 0.1 m on C1) never enters it.
SETTLE_E_M = 0.05
SETTLE_THETA_RAD = 0.05
# A run has diverged once e exceeds this or a value is not finite: the controller node's
# default dist_stop (its safety stop), 1 m.
DIST_STOP_M = 1.0


def rms(values) -> float:
    """Root mean square; NaN for an empty array."""
    a = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def reversals_per_second(t, u, deadband: float = CHATTER_DEADBAND) -> float:
    """Chattering index: sign reversals of the command's increments per second.

    A smooth command reverses its slope a few times per period of the trajectory; a
    chattering one reverses at up to half the sampling rate (33 Hz at 15 ms). Increments
    within ``deadband`` are ignored.
    """
    t = np.asarray(t, dtype=float)
    du = np.diff(np.asarray(u, dtype=float))
    du = du[np.abs(du) > deadband]
    if t.size < 2 or du.size < 2:
        return 0.0
    flips = int(np.count_nonzero(np.signbit(du[1:]) != np.signbit(du[:-1])))
    return flips / float(t[-1] - t[0])


def total_variation_rate(t, u) -> float:
    """Chattering index: total variation of a command per second, ``sum |du| / T``.

    It grows as a boundary layer shrinks (the paper's trade-off between robustness and
    chattering, Section 1) and is blind to slow, smooth motion.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2 or t[-1] <= t[0]:
        return 0.0
    return float(np.sum(np.abs(np.diff(np.asarray(u, dtype=float)))) / (t[-1] - t[0]))


def increment_power(t, u) -> float:
    """Chattering as averaged power: the squared increments of a command per second,
    ``sum (du)^2 / T``, in (unit)^2/s.

    A smooth command contributes about ``mean(u'^2) dt`` (it vanishes as the sampling
    gets finer); chattering of amplitude ``A`` at the sampling rate contributes
    ``4 A^2 / dt``, so the index separates the two by orders of magnitude.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2 or t[-1] <= t[0]:
        return 0.0
    du = np.diff(np.asarray(u, dtype=float))
    return float(np.sum(du * du) / (t[-1] - t[0]))


def settling_time(t, e, theta_e, *, e_band: float = SETTLE_E_M,
                  theta_band: float = SETTLE_THETA_RAD) -> float:
    """Settling time: the first time (from ``t[0]``) after which ``e <= e_band`` and
    ``|theta_e| <= theta_band`` hold to the end of the run; 0 if they always hold, NaN if
    the last sample is outside the band (not settled)."""
    t = np.asarray(t, dtype=float)
    inside = (np.asarray(e, dtype=float) <= e_band) & (np.abs(np.asarray(theta_e, dtype=float))
                                                        <= theta_band)
    if not inside.size or not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    return float(t[outside[-1] + 1] - t[0]) if outside.size else 0.0


def divergence(t, e, theta_e, *, dist_stop: float = DIST_STOP_M) -> tuple[bool, float]:
    """``(diverged, when)``: whether ``e`` exceeded ``dist_stop`` or a value was not
    finite, and the first such time from ``t[0]`` (NaN if never)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    bad = ~(np.isfinite(e) & np.isfinite(np.asarray(theta_e, dtype=float))) | (e > dist_stop)
    hits = np.flatnonzero(bad)
    return (True, float(t[hits[0]] - t[0])) if hits.size else (False, math.nan)


def command_metrics(t, u, channel: str) -> dict:
    """Chattering and effort of one command channel (``v`` or ``w``) sampled at ``t``:
    ``tv_*`` (:func:`total_variation_rate`), ``chatter_*_hz`` (:func:`reversals_per_second`),
    ``chatter_power_*`` (:func:`increment_power`) and the control effort ``effort_*_rms``,
    the RMS of the command (m/s or rad/s)."""
    return {f"tv_{channel}": total_variation_rate(t, u),
            f"chatter_{channel}_hz": reversals_per_second(t, u),
            f"chatter_power_{channel}": increment_power(t, u),
            f"effort_{channel}_rms": rms(u)}


def summarize(t, e, theta_e, v_cmd=None, w_cmd=None, *,
              steady_window: float = STEADY_WINDOW_S, dist_stop: float = DIST_STOP_M) -> dict:
    """The figures of one run: Table 1's RMS, steady-state RMS, maxima, settling, divergence,
    and the commands' chattering and effort.

    ``t`` in seconds, ``e`` in metres, ``theta_e`` in radians (wrapped), commands in m/s and
    rad/s. Keys: ``e_rms``, ``theta_rms``, ``e_ss``, ``theta_ss``, ``e_max``, ``theta_max``,
    ``duration_s``, ``samples``, ``settling_s`` (:func:`settling_time`), ``diverged`` and
    ``diverged_at_s`` (:func:`divergence` against ``dist_stop``) and, per command given,
    the keys of :func:`command_metrics` (``tv_v``, ``chatter_v_hz``, ``chatter_power_v``,
    ``effort_v_rms``, and the same for ``w``).
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    theta_e = np.asarray(theta_e, dtype=float)
    out = {"e_rms": rms(e), "theta_rms": rms(theta_e)}
    if t.size:
        tail = t >= t[-1] - steady_window
        out.update(e_ss=rms(e[tail]), theta_ss=rms(theta_e[tail]),
                   e_max=float(np.max(np.abs(e))), theta_max=float(np.max(np.abs(theta_e))),
                   duration_s=float(t[-1] - t[0]))
    else:
        out.update(e_ss=math.nan, theta_ss=math.nan, e_max=math.nan, theta_max=math.nan,
                   duration_s=0.0)
    out["samples"] = int(t.size)
    out["settling_s"] = settling_time(t, e, theta_e)
    out["diverged"], out["diverged_at_s"] = divergence(t, e, theta_e, dist_stop=dist_stop)
    if v_cmd is not None:
        out.update(command_metrics(t, v_cmd, "v"))
    if w_cmd is not None:
        out.update(command_metrics(t, w_cmd, "w"))
    return out
