"""The uncertainties of issue 9 on the scalar plant: friction, slip, odometry calibration,
start offset, torque reduction; hand-computed where the model allows."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose
from dwmr_stsmc.core.plant import UNCERTAINTY_RANGES, Powerbot, PowerbotParams, Uncertainty, profile
from support.experiments import run_config

T = PowerbotParams.loop_period  # s, the velocity loop (5 ms)
TORQUE_MAX = PowerbotParams.torque_max


def coasting(v0: float, w0: float = 0.0, **fields) -> Powerbot:
    """Motors off (torque_reduction 1: the torque limit is 0), moving at (v0, w0)."""
    bot = Powerbot(uncertainty=Uncertainty(torque_reduction=1.0, **fields))
    bot.v, bot.w = v0, w0
    return bot


def drive(bot: Powerbot, v: float, w: float, seconds: float) -> None:
    """Command (v, w) every control period (15 ms) for ``seconds``."""
    for k in range(int(round(seconds / CONTROL_PERIOD))):
        bot.command(k * CONTROL_PERIOD, v, w)
        bot.advance((k + 1) * CONTROL_PERIOD)


def test_coulomb_friction_decelerates_a_coasting_robot_at_c_over_m():
    bot = coasting(1.0, friction_coulomb=60.0)
    bot.advance(1.0)
    # v' = -c / m = -60 / 120 = -0.5 m/s^2, exact per Euler step while v > 0.
    assert bot.v == pytest.approx(1.0 - 0.5 * 1.0, rel=1e-12)


def test_viscous_friction_decays_a_coasting_robot_geometrically():
    bot = coasting(1.0, friction_viscous=24.0)
    bot.advance(1.0)
    # v_{k+1} = v_k (1 - b T / m): 200 loops of 1 - 24 x 0.005 / 120 = 0.999.
    assert bot.v == pytest.approx(0.999 ** 200, rel=1e-12)


def test_coulomb_friction_brakes_a_turn_on_the_spot_at_L_c_over_I():
    bot = coasting(0.0, 1.0, friction_coulomb=40.0)
    bot.advance(0.2)
    lever = 0.5 * bot.params.track
    # Wheels at +-L w: the moment L c against the turn, on I = 3.68 kg m^2 (2.9 rad/s^2).
    assert bot.w == pytest.approx(1.0 - lever * 40.0 / bot.params.inertia * 0.2, rel=1e-12)
    assert abs(bot.v) < 1e-12


def test_friction_does_not_move_a_robot_at_rest():
    """sign(0) = 0: no Coulomb force at zero wheel speed (and no stiction)."""
    bot = Powerbot(uncertainty=Uncertainty(friction_coulomb=100.0, friction_viscous=50.0))
    bot.advance(2.0)
    assert (bot.v, bot.w, tuple(bot.pose)) == (0.0, 0.0, (0.0, 0.0, 0.0))


def test_slip_moves_the_body_one_minus_s_of_what_the_encoders_count():
    bot = Powerbot(uncertainty=Uncertainty(wheel_slip=0.1, odom_quant_xy=0.0))
    drive(bot, 0.5, 0.0, 3.0)
    odom = bot.take_odometry()[-1]
    assert bot.pose.x == pytest.approx(0.9 * bot.odom_pose.x, rel=1e-12)
    assert odom.x == bot.odom_pose.x and odom.v == bot.v   # the encoders count the wheel


def test_a_one_percent_larger_wheel_radius_makes_the_odometry_one_percent_long():
    bot = Powerbot(uncertainty=Uncertainty(odom_radius_error=0.01, odom_quant_xy=0.0))
    drive(bot, 0.5, 0.0, 3.0)
    assert bot.odom_pose.x == pytest.approx(1.01 * bot.pose.x, rel=1e-12)
    assert bot.take_odometry()[-1].v == pytest.approx(1.01 * bot.v, rel=1e-15)


def test_a_one_percent_wider_track_makes_the_odometry_turn_one_percent_less():
    bot = Powerbot(uncertainty=Uncertainty(odom_track_error=0.01, odom_quant_theta=0.0))
    drive(bot, 0.0, 0.5, 1.5)
    assert bot.odom_pose.theta == pytest.approx(bot.pose.theta / 1.01, rel=1e-12)
    assert bot.pose.theta > 0.3


def test_the_true_pose_is_untouched_by_odometry_calibration():
    exact = Powerbot()
    wrong = Powerbot(uncertainty=Uncertainty(odom_radius_error=0.05, odom_track_error=-0.05))
    for bot in (exact, wrong):
        drive(bot, 0.6, 0.3, 2.0)
    assert wrong.pose == exact.pose and wrong.odom_pose != wrong.pose


def test_a_start_offset_moves_the_robot_and_its_first_odometry():
    bot = Powerbot(uncertainty=Uncertainty(start_offset_x=0.2, start_offset_y=-0.1,
                                           start_offset_theta=0.3, odom_quant_xy=0.0,
                                           odom_quant_theta=0.0), pose=Pose(1.0, 2.0, 3.0))
    assert bot.pose == pytest.approx((1.2, 1.9, 3.3 - 2 * math.pi))
    first = bot.take_odometry()[0]
    assert (first.x, first.y, first.theta) == tuple(bot.pose)


def test_a_start_offset_is_an_initial_tracking_error_of_the_closed_loop():
    got = run_config("C1", "stsmc", "nominal", 30.0,
                     uncertainty_params=(("start_offset_y", 0.3),)).run()
    e = np.hypot(got.column("x_e"), got.column("y_e"))
    assert e[0] == pytest.approx(0.3, abs=1e-9)
    assert e[-1] < 0.01 and got.metrics["settling_s"] > 0.0


def test_torque_reduction_lowers_the_torque_limit():
    bot = Powerbot(uncertainty=Uncertainty(torque_reduction=0.3))
    peak = 0.0
    for k in range(100):                       # a step to 2 m/s: saturated throughout
        bot.command(k * T, 2.0, 0.0)
        bot.advance((k + 1) * T)
        peak = max(peak, *map(abs, bot.tau))
    assert bot.torque_limit == pytest.approx(0.7 * TORQUE_MAX)
    assert peak == pytest.approx(0.7 * TORQUE_MAX, rel=1e-12) and bot.saturated_loops > 50


def test_all_new_fields_at_zero_are_the_plant_without_them():
    zeros = {name: 0.0 for name in UNCERTAINTY_RANGES}
    plain = Powerbot(uncertainty=profile("harsh"))
    explicit = Powerbot(uncertainty=profile("harsh", **zeros))
    for bot in (plain, explicit):
        drive(bot, 0.8, 0.4, 2.0)
    assert (explicit.pose, explicit.v, explicit.w) == (plain.pose, plain.v, plain.w)


BAD = [(name, value) for name, (low, high) in UNCERTAINTY_RANGES.items()
       for value in (low - 1e-3, high + 1e-3, math.nan)]


@pytest.mark.parametrize("name,value", BAD, ids=[f"{n}={v}" for n, v in BAD])
def test_out_of_range_new_uncertainty_is_refused_naming_field_and_range(name, value):
    low, high = UNCERTAINTY_RANGES[name]
    with pytest.raises(ConfigError, match=rf"{name} must be in \[{low:g}, {high:g}\]"):
        Uncertainty(**{name: value})


def test_the_simulator_declares_every_uncertainty_with_the_cores_range():
    from dwmr_stsmc.ros.params import simulator_tables  # no ROS: the tables alone

    _, uncertain = simulator_tables("nominal")
    for name, (low, high) in UNCERTAINTY_RANGES.items():
        spec = uncertain[name]
        assert (spec.low, spec.high, spec.default) == (low, high, 0.0)


def test_powerbot_params_are_untouched():
    assert PowerbotParams().torque_max == 20.45
