"""The batch engine's state-independent inputs, computed once per run up front with the
scalar code's own float comparisons (``plant.py``): the loops at which :class:`Powerbot`
samples its odometry and the Gaussian noise of each sample (CPython's
``random.Random(seed).gauss`` sequence, vectorised). Used by :mod:`dwmr_stsmc.core.batch`.
"""

from __future__ import annotations

import math
import random

import numpy as np

from dwmr_stsmc.core.geometry import apply_math

SLACK = 1e-9       # s, the scalar loop's tolerance on time comparisons (plant.py)
TWO_PI = 2.0 * math.pi


def gauss_sequence(seed: int, count: int, *,
                   generator: np.random.Generator | None = None) -> np.ndarray:
    """The first ``count`` values ``z`` of ``random.Random(seed).gauss(0, 1)``, vectorised.

    CPython draws two uniforms per pair (Box-Muller): ``x = 2 pi u1``,
    ``g = sqrt(-2 log(1 - u2))``, then ``cos(x) g`` and ``sin(x) g``. numpy's MT19937, set
    to the state ``random.Random(seed)`` starts from, gives the same uniforms;
    ``math.log`` is applied element-wise (``np.log`` differs in the last bit here).
    ``generator``: an MT19937 ``Generator`` to reuse (its state is overwritten).
    """
    pairs = (count + 1) // 2
    state = random.Random(seed).getstate()[1]
    if generator is None:
        generator = np.random.Generator(np.random.MT19937(0))
    generator.bit_generator.state = {
        "bit_generator": "MT19937",
        "state": {"key": np.array(state[:624], dtype=np.uint32), "pos": state[624]}}
    u = generator.random(2 * pairs)
    x2pi = u[0::2] * TWO_PI
    g2rad = np.sqrt(-2.0 * apply_math(math.log, 1.0 - u[1::2]))
    z = np.empty(2 * pairs)
    z[0::2] = np.cos(x2pi) * g2rad
    z[1::2] = np.sin(x2pi) * g2rad
    return z[:count]


def odometry_states(times: np.ndarray, period: float) -> np.ndarray:
    """State indices (0 = the start) at which :class:`Powerbot` samples its odometry.

    ``times[i]`` is the plant's time after ``i`` loops. The scalar rule: after each loop,
    sample if ``t + 1e-9 >= next`` and then ``next += period`` (reset to ``t + period`` if
    still behind). The running ``next`` is a sequential sum (``np.add.accumulate``, the
    same additions); the exact loop below is the fallback when samples would collide
    (a period shorter than the loop, or a tie)."""
    thresholds = times[1:] + SLACK
    count = int((times[-1] - times[0]) / period) + 3
    nexts = np.full(count, period)
    nexts[0] = times[0] + period
    nexts = np.add.accumulate(nexts)
    states = np.searchsorted(thresholds, nexts, side="left") + 1
    states = states[states < len(times)]
    if np.all(np.diff(states) > 0):
        return np.concatenate(([0], states))
    out, nxt = [0], float(times[0]) + period
    for i in range(1, len(times)):
        t = float(times[i])
        if t + SLACK >= nxt:
            out.append(i)
            nxt += period
            if nxt < t + SLACK:
                nxt = t + period
    return np.array(out)


def odometry_noise(u, samples: int, generator: np.random.Generator) -> np.ndarray:
    """``(3, samples)``: the noise added to x, y, theta of each odometry sample, drawn in
    Powerbot._measure's order (x, y if ``odom_noise_xy``, then theta if ``odom_noise_theta``)
    as ``gauss(0, sigma) = 0 + z sigma``; zeros where a noise is off."""
    out = np.zeros((3, samples))
    per = 2 * (u.odom_noise_xy > 0.0) + (u.odom_noise_theta > 0.0)
    if per:
        z = gauss_sequence(u.seed, per * samples, generator=generator).reshape(samples, per)
        if u.odom_noise_xy > 0.0:
            out[0] = 0.0 + z[:, 0] * u.odom_noise_xy
            out[1] = 0.0 + z[:, 1] * u.odom_noise_xy
        if u.odom_noise_theta > 0.0:
            out[2] = 0.0 + z[:, per - 1] * u.odom_noise_theta
    return out


__all__ = ["SLACK", "gauss_sequence", "odometry_noise", "odometry_states"]
