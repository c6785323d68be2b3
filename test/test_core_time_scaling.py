"""The reference followed at a progress time s(t), ds/dt in [0, 1] (core.time_scaling)."""

import numpy as np
import pytest

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.geometry import RefSample
from dwmr_stsmc.core.time_scaling import (
    TimeScaling,
    rate_change_bounds,
    scale,
    target_rate,
)
from dwmr_stsmc.core.trajectories import make_trajectory

DT_NS = round(CONTROL_PERIOD * 1e9)
ACCEL_V, ACCEL_W = 0.5, 25.0


def _run(limit, *, seconds=30.0, start_limit_at=0.0, name="C1"):
    """s(t) along a core trajectory under ``limit`` from ``start_limit_at`` on: per tick
    the rate, its change and the scaled reference."""
    traj = make_trajectory(name)
    scaling = TimeScaling(ACCEL_V, ACCEL_W)
    rows, t_ns = [], 0
    for _ in range(int(seconds / CONTROL_PERIOD)):
        t_ns += DT_NS
        scaling.advance(DT_NS)
        s = (t_ns - scaling.delay_ns) * 1e-9
        ref = traj.sample(traj.start + s)
        on = t_ns * 1e-9 >= start_limit_at
        before = scaling.rate
        scaled = scaling.update(ref, target_rate(ref.v, limit if on else 0.0), CONTROL_PERIOD)
        rows.append((t_ns, before, scaling.rate, scaling.rate_dot, ref, scaled))
    return rows, scaling


def test_target_rate_is_the_largest_that_keeps_the_speed_within_the_limit():
    assert target_rate(0.5, 0.0) == 1.0          # 0: no limit (nav2's encoding)
    assert target_rate(0.5, 0.6) == 1.0
    assert target_rate(0.5, 0.3) == pytest.approx(0.6)
    assert target_rate(-0.5, 0.3) == pytest.approx(0.6)     # backwards as forwards
    assert target_rate(0.0, 0.3) == 1.0          # at rest: nothing to slow


@pytest.mark.parametrize("limit_at", [0.0, 10.0], ids=["from-the-start", "at-speed"])
def test_rate_changes_are_bounded_by_the_acceleration_limits(limit_at):
    rows, _ = _run(0.3, start_limit_at=limit_at)
    changed = [r for r in rows if r[2] != r[1]]
    assert changed, "the limit never changed the rate"
    for _, before, rate, rate_dot, ref, scaled in rows:
        lo, hi = rate_change_bounds(before, ref, ACCEL_V, ACCEL_W)
        assert lo - 1e-12 <= rate_dot <= hi + 1e-12
        assert 0.0 <= rate <= 1.0
        # The scaled reference's acceleration by the chain rule, within the bound (the
        # bound is taken at the step's start rate: a step's change of rate^2 is O(dt)).
        assert abs(scaled.dv) <= ACCEL_V + 2 * abs(ref.dv) * abs(rate_dot) * CONTROL_PERIOD \
            + 1e-9
        assert scaled.v == rate * ref.v and scaled.w == rate * ref.w


@pytest.mark.parametrize("limit_at", [0.0, 10.0], ids=["from-the-start", "at-speed"])
def test_the_scaled_speed_stays_within_the_limit(limit_at):
    rows, scaling = _run(0.3, start_limit_at=limit_at)
    if limit_at == 0.0:
        # The ramp-in passes the limit within the rate's bounds: never above it.
        assert max(abs(r[5].v) for r in rows) <= 0.3 * (1 + 1e-12)
    else:
        # At speed, the limit is reached at accel_v: 0.2 m/s of braking at 0.5 m/s^2.
        after = [r for r in rows if r[0] * 1e-9 >= limit_at + 0.2 / ACCEL_V + 0.1]
        assert max(abs(r[5].v) for r in after) <= 0.3 * (1 + 1e-12)
        braking = [r[5].v for r in rows if limit_at <= r[0] * 1e-9 <= limit_at + 0.5]
        assert np.all(np.diff(braking) <= 1e-12)
    assert scaling.rate == pytest.approx(0.6)            # C1: 0.5 m/s under 0.3
    assert scaling.delay_ns > 0


def test_s_and_the_delay_are_exact_for_a_constant_rate():
    scaling = TimeScaling(ACCEL_V, ACCEL_W)
    scaling.rate = 0.5
    at_rest = RefSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(1, 1001):
        scaling.advance(DT_NS)
        scaling.update(at_rest, 0.5, CONTROL_PERIOD)
        assert scaling.delay_ns == k * DT_NS // 2         # s = t / 2, to the nanosecond
    scaling.rate = 0.25
    scaling.advance(DT_NS)
    assert scaling.delay_ns == 1000 * DT_NS // 2 + DT_NS - DT_NS // 4   # 15 ms: 4 | DT_NS


def test_rate_one_is_bitwise_the_unscaled_reference():
    scaling = TimeScaling(ACCEL_V, ACCEL_W)
    traj = make_trajectory("C2")
    for k in range(2000):
        scaling.advance(DT_NS)
        ref = traj.sample(traj.start + k * CONTROL_PERIOD)
        scaled = scaling.update(ref, target_rate(ref.v, 0.0), CONTROL_PERIOD)
        assert scaling.idle
        assert tuple(scaled) == tuple(ref)
    assert scaling.delay_ns == 0 and scaling.rate == 1.0


def test_chain_rule_of_the_scaled_reference():
    ref = RefSample(1.0, 2.0, 3.0, 0.4, 0.5, 0.2, 0.3, 0.1)
    out = scale(ref, 0.5, -0.2)
    assert out[:4] == ref[:4]                     # the pose at s is the pose at s
    assert (out.v, out.w) == (0.25, 0.1)
    assert out.dv == pytest.approx(0.25 * 0.3 - 0.2 * 0.5)
    assert out.dw == pytest.approx(0.25 * 0.1 - 0.2 * 0.2)


def test_a_reference_beyond_the_bound_never_forces_a_change():
    # The reference alone accelerates at 0.8 > accel_v: 0 stays allowed, so a rate of 1
    # follows the reference as it was built instead of being pushed off it.
    ref = RefSample(0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.8, 0.0)
    lo, hi = rate_change_bounds(1.0, ref, ACCEL_V, ACCEL_W)
    assert lo <= 0.0 <= hi
    assert lo == pytest.approx((-ACCEL_V - 0.8) / 0.5)
    scaling = TimeScaling(ACCEL_V, ACCEL_W)
    scaling.update(ref, 1.0, CONTROL_PERIOD)
    assert scaling.rate == 1.0 and scaling.rate_dot == 0.0
