"""The emulated Powerbot: velocity loop (5)-(7), torque limit, watchdog, uncertainties."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import (
    Powerbot,
    PowerbotParams,
    Uncertainty,
    forward_dynamics,
    nominal_inverse_dynamics,
    profile,
)


def step_response(bot: Powerbot, v: float, w: float, seconds: float, resend: float = 0.1):
    """Hold command (v, w) for ``seconds``, re-sent every ``resend`` s; return t, v, w, torques."""
    rows = []
    n = int(round(seconds / bot.params.loop_period))
    for k in range(n):
        t = k * bot.params.loop_period
        if k % int(round(resend / bot.params.loop_period)) == 0:
            bot.command(t, v, w)
        bot.advance(t + bot.params.loop_period)
        rows.append((bot.t, bot.v, bot.w, *bot.tau))
    return np.array(rows)


def test_inverse_dynamics_gives_eta_dot_equal_u_on_the_nominal_model():
    """(5) applied to (2) without uncertainty gives (6): eta' = u."""
    p = PowerbotParams(com_offset=0.1)
    v, w, u_v, u_w = 0.8, 0.4, 0.3, -0.2
    tau_r, tau_l = nominal_inverse_dynamics(p, v, w, u_v, u_w)
    dv, dw = forward_dynamics(p.mass, p.inertia, p.com_offset, p.wheel_radius, p.track / 2,
                              v, w, tau_r, tau_l, 0.0, 0.0)
    assert (dv, dw) == pytest.approx((u_v, u_w), abs=1e-12)


def test_velocity_step_settles_on_the_command():
    data = step_response(Powerbot(), 0.5, 0.0, 4.0)
    t, v = data[:, 0], data[:, 1]
    assert v[-1] == pytest.approx(0.5, abs=0.01)
    t90 = t[np.argmax(v >= 0.45)]
    # The PD (7) with kp = 40, kd = 20 behaves like a lag of (1 + kd) / kp = 0.5 s at low
    # frequency; with the derivative kick the 90 % point comes well before that.
    assert 0.0 < t90 < 1.5
    assert np.max(v) < 0.5 * 1.1  # no large overshoot


def test_torque_saturates_at_the_limit_on_a_big_step():
    bot = Powerbot()
    p = bot.params
    data = step_response(bot, p.v_max, 0.0, 2.0)
    torques = data[:, 3:5]
    assert np.max(np.abs(torques)) == pytest.approx(p.torque_max)
    assert bot.saturated_loops > 0
    # Limited by 2 x 20.45 N m / 0.1325 m on 120 kg: at most 2.57 m/s^2.
    accel = np.diff(data[:, 1]) / p.loop_period
    assert np.max(accel) <= 2 * p.torque_max / p.wheel_radius / p.mass + 1e-9


def test_payload_slows_the_torque_limited_start():
    light = step_response(Powerbot(), 2.0, 0.0, 0.5)[-1, 1]
    heavy = step_response(Powerbot(uncertainty=Uncertainty(payload=100.0)), 2.0, 0.0, 0.5)[-1, 1]
    assert heavy < 0.7 * light


def test_commands_are_limited_to_the_powerbot_speeds():
    data = step_response(Powerbot(), 5.0, 9.0, 6.0)
    limits = PowerbotParams()               # 2.1 m/s, 5.24 rad/s: paper, Section 4.1
    assert np.max(data[:, 1]) <= limits.v_max + 1e-3
    assert np.max(data[:, 2]) <= limits.w_max + 1e-3


def test_watchdog_brings_robot_to_rest_without_commands():
    bot = Powerbot()
    step_response(bot, 1.0, 0.5, 2.0)
    assert bot.v > 0.9
    last = bot.last_command_t          # re-sent every 0.1 s until the end of the step
    bot.advance(last + 0.45)
    assert bot.v > 0.9                 # within the 0.5 s timeout it keeps going
    t0 = bot.t
    bot.advance(t0 + 4.0)
    assert abs(bot.v) < 0.02 and abs(bot.w) < 0.02


def test_non_finite_command_is_a_stop():
    bot = Powerbot()
    step_response(bot, 1.0, 0.0, 2.0)
    bot.command(bot.t, math.nan, 0.0)
    bot.advance(bot.t + 3.0)
    assert abs(bot.v) < 0.02


def test_command_latency_delays_the_response():
    fast = step_response(Powerbot(), 0.5, 0.0, 0.2)
    slow = step_response(Powerbot(uncertainty=Uncertainty(command_latency=0.1)), 0.5, 0.0, 0.2)
    assert np.all(slow[slow[:, 0] < 0.1 - 1e-9, 1] == 0.0)
    assert fast[19, 1] > 0.0


@pytest.mark.parametrize("period", [0.005, 0.02, 0.1], ids=["5ms", "20ms", "SIP-100ms"])
def test_odometry_comes_at_its_period(period):
    bot = Powerbot(uncertainty=Uncertainty(odom_period=period))
    bot.command(0.0, 0.3, 0.0)
    bot.advance(1.0)
    stamps = np.array([o.t for o in bot.take_odometry()])
    np.testing.assert_allclose(np.diff(stamps), period, atol=1e-9)


def test_odometry_is_quantised_to_sip_units():
    bot = Powerbot()
    bot.command(0.0, 0.37, 0.1)
    bot.advance(2.0)
    for o in bot.take_odometry():
        assert o.x * 1000 == pytest.approx(round(o.x * 1000), abs=1e-6)


@pytest.mark.parametrize("overrides,match", [
    ({"payload": 150.0}, "100 kg"), ({"odom_period": 0.0}, "odom_period"),
    ({"actuator_lag": -1.0}, "actuator_lag"), ({"odom_noise_xy": math.nan}, "odom_noise_xy"),
    ({"nope": 1.0}, "bad profile override")],
    ids=["payload", "odom-period", "lag", "noise-nan", "unknown-field"])
def test_bad_uncertainty_is_refused(overrides, match):
    with pytest.raises(ConfigError, match=match):
        profile("nominal", **overrides)


def test_bad_physical_parameter_is_refused():
    with pytest.raises(ConfigError, match="mass"):
        PowerbotParams(mass=0.0)


def test_unknown_profile_lists_the_known_ones():
    with pytest.raises(ConfigError, match="nominal"):
        profile("gentle")
