"""Metrics of Section 4: RMS of ``e`` and ``theta_e`` (Table 1), steady state, chattering.

Functions take numpy arrays sampled at the controller's instants and return floats; the
same code serves the offline closed loop and the evaluation of recordings.
"""

from __future__ import annotations

import math

import numpy as np

# Steady state: the RMS over the last this many seconds of a run (the paper's figures
# report values "converged to" after the transient; the window is this package's choice).
STEADY_WINDOW_S = 20.0
# Command changes smaller than this do not count as reversals (numerical noise).
CHATTER_DEADBAND = 1e-4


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


def summarize(t, e, theta_e, v_cmd=None, w_cmd=None, *,
              steady_window: float = STEADY_WINDOW_S) -> dict:
    """The figures of one run: Table 1's RMS, steady-state RMS, maxima, chattering.

    ``t`` in seconds, ``e`` in metres, ``theta_e`` in radians (wrapped), commands in m/s and
    rad/s. Keys: ``e_rms``, ``theta_rms``, ``e_ss``, ``theta_ss``, ``e_max``, ``theta_max``,
    ``duration_s``, ``samples`` and, with commands, the chattering indices ``tv_v``, ``tv_w``
    (:func:`total_variation_rate`) and ``chatter_v_hz``, ``chatter_w_hz`` (reversals).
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
    if v_cmd is not None:
        out["tv_v"] = total_variation_rate(t, v_cmd)
        out["chatter_v_hz"] = reversals_per_second(t, v_cmd)
    if w_cmd is not None:
        out["tv_w"] = total_variation_rate(t, w_cmd)
        out["chatter_w_hz"] = reversals_per_second(t, w_cmd)
    return out
