"""Gain condition (26) with the bounds (24)."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.controllers import g_w
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.gains import (
    ChannelBounds,
    Envelope,
    a_bound,
    check_channel,
    check_gains,
    estimate_bounds,
)
from dwmr_stsmc.core.trajectories import make_trajectory


def test_a_bound_hand_computed():
    # C = 0.05, Psi_m = Psi_M = 1, b = 0.1: a^2 >= 4 * 0.05 * (0.15) / (0.05) = 0.6
    assert a_bound(0.1, ChannelBounds(0.05, 1.0, 1.0)) == pytest.approx(math.sqrt(0.6))


@pytest.mark.parametrize("a,b,ok", [(0.8, 0.1, True), (0.7, 0.1, False), (0.8, 0.05, False),
                                    (5.0, 0.04, False)],
                         ids=["satisfied", "a-too-small", "b-equals-C", "b-below-C"])
def test_check_channel(a, b, ok):
    check = check_channel(a, b, ChannelBounds(0.05, 1.0, 1.0))
    assert check.ok is ok
    assert check.b_min == pytest.approx(0.05)


def test_smallest_gains_are_admissible_limits():
    bounds = ChannelBounds(0.02, 0.9, 1.1)
    check = check_channel(1.0, 0.1, bounds)
    assert check_channel(check.a_min * 1.0001, 0.1, bounds).ok
    assert not check_channel(check.a_min * 0.999, 0.1, bounds).ok


def test_bad_bounds_are_refused():
    with pytest.raises(ConfigError, match="Psi_m"):
        check_channel(1.0, 1.0, ChannelBounds(0.1, 0.0, 1.0))


def test_g_w_is_15():
    assert g_w(5.0, 2.0, 0.1, 0.4) == pytest.approx(0.5 + math.cos(0.2))


def test_paper_gains_satisfy_26_in_steady_state_on_both_circles():
    """After the transient (errors within 5 mm / 0.01 rad) the paper's STSMC gains satisfy
    (26) on C1 and C2; that they do not during a 0.5 m/s^2 ramp is why this package adds the
    velocity feed-forward."""
    env = Envelope(x_e=0.005, y_e=0.005, theta_e=0.01, wc_dot=0.02)
    for name in ("C1", "C2"):
        traj = make_trajectory(name, ramp_in=False)
        vb, wb = estimate_bounds(traj, k1=1.0, k2=5.0, k3=2.0, envelope=env,
                                 times=np.arange(0.0, 20.0, 0.1))
        result = check_gains(0.7, 0.1, 0.5, 0.1, vb, wb)
        print(name, vb, wb,
              {k: (c.ok, round(c.a_min, 3), round(c.b_min, 4)) for k, c in result.items()})
        assert result["v"].ok and result["w"].ok
        ramp = estimate_bounds(make_trajectory(name), k1=1.0, k2=5.0, k3=2.0, envelope=env,
                               times=np.arange(0.0, 5.0, 0.05))
        assert not check_gains(0.7, 0.1, 0.5, 0.1, *ramp)["v"].ok
