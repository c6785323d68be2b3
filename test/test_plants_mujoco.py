"""The Powerbot on MuJoCo: the emulated plant's firmware on contact physics.

Each test runs both plants through the same commands and compares what contact adds or
leaves alone: step responses, slip, the torque limit, a ramp, determinism, the model's
mass and inertia, and the errors of bad input.
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import Powerbot, PowerbotParams, Uncertainty, profile
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.plants import check_plant, make_plant, run
from dwmr_stsmc.plants.mujoco import GRAVITY, MujocoPowerbot, World, load_world, max_ramp_angle

# A dry floor with the grip of rubber on concrete and more: the tyres do not slide.
HIGH_FRICTION = World(floor_friction=1.2)


def drive(bot: Powerbot, v: float, w: float, seconds: float, resend: float = 0.015):
    """Hold command ``(v, w)`` for ``seconds``, re-sent every ``resend`` s like the
    controller does; per loop: t, v, w, the wheels' force (tau_r + tau_l) / r."""
    period = bot.params.loop_period
    every = int(round(resend / period))
    rows = [(bot.t, bot.v, bot.w, (bot.tau[0] + bot.tau[1]) / bot.params.wheel_radius)]
    for k in range(int(round(seconds / period))):
        t = bot.t
        if k % every == 0:
            bot.command(t, v, w)
        bot.advance(t + period)
        rows.append((bot.t, bot.v, bot.w, (bot.tau[0] + bot.tau[1]) / bot.params.wheel_radius))
    return np.array(rows)


def rise_time(t: np.ndarray, y: np.ndarray, final: float) -> float:
    """10 % to 90 % of ``final``, each crossing interpolated between loops."""
    def crossing(level):
        i = int(np.argmax(y >= level))
        assert i > 0 and y[i] >= level, f"never reaches {level}"
        return t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1])

    return crossing(0.9 * final) - crossing(0.1 * final)


def drift(bot: Powerbot) -> tuple[float, float]:
    """How far the odometry's pose is from the truth: distance, heading."""
    return (math.hypot(bot.pose.x - bot.odom_pose.x, bot.pose.y - bot.odom_pose.y),
            abs(math.remainder(bot.pose.theta - bot.odom_pose.theta, math.tau)))


@pytest.mark.parametrize("v, w", [(0.5, 0.0), (0.0, 1.0)], ids=["v", "w"])
def test_step_responses_on_a_high_friction_floor_follow_the_emulated_plants(v, w):
    column = 1 if v else 2
    target = v or w
    figures = {}
    for name, bot in (("emulated", Powerbot()), ("mujoco", MujocoPowerbot(world=HIGH_FRICTION))):
        rows = drive(bot, v, w, 6.0)
        steady = float(np.mean(rows[-100:, column]))  # the last 0.5 s
        figures[name] = (rise_time(rows[:, 0], rows[:, column], target), steady)
    (rise_e, steady_e), (rise_m, steady_m) = figures["emulated"], figures["mujoco"]
    assert steady_e == pytest.approx(target, rel=1e-3)
    assert rise_m == pytest.approx(rise_e, rel=0.05), figures
    assert steady_m == pytest.approx(steady_e, rel=0.05), figures


def test_a_hard_turn_on_a_slippery_floor_drifts_the_odometry_and_the_emulation_does_not():
    """1 m/s at 2 rad/s asks 2 m/s^2 of the tyres sideways: more than a floor of friction
    0.1 gives (1 m/s^2), well within 1.2. The emulated plant has no slip at all."""
    slippery = MujocoPowerbot(world=World(floor_friction=0.1))
    grippy = MujocoPowerbot(world=HIGH_FRICTION)
    emulated = Powerbot()
    for bot in (slippery, grippy, emulated):
        drive(bot, 1.0, 2.0, 4.0)
    assert drift(emulated) == (0.0, 0.0)
    assert drift(slippery)[0] > 0.2 and drift(slippery)[1] > 0.3, drift(slippery)
    assert drift(grippy)[0] < 0.25 * drift(slippery)[0], (drift(grippy), drift(slippery))
    assert drift(grippy)[1] < 0.25 * drift(slippery)[1], (drift(grippy), drift(slippery))


def test_the_torque_limit_reduced_by_battery_sag_is_never_exceeded():
    """A full-speed step with the heaviest payload saturates the firmware's torque limit;
    MuJoCo never applies more than that limit, and does apply it."""
    bot = MujocoPowerbot(uncertainty=Uncertainty(payload=100.0, torque_reduction=0.3),
                         world=HIGH_FRICTION)
    limit = bot.torque_limit
    assert limit == pytest.approx(0.7 * bot.params.torque_max)
    drive(bot, 2.0, 0.0, 2.0)
    drive(bot, -2.0, 1.0, 2.0)
    assert bot.saturated_loops > 0
    assert bot.max_applied_torque <= limit * (1.0 + 1e-12)   # to MuJoCo's last bit
    assert bot.max_applied_torque == pytest.approx(limit, rel=1e-9)


@pytest.mark.parametrize("angle, payload", [(5.0, 0.0), (8.0, 60.0)])
def test_on_a_ramp_the_steady_force_deficit_is_m_g_sin_a(angle, payload):
    """At 0.3 m/s up a ramp the wheels push harder than on the flat by the weight's
    component along the slope; the firmware's PD holds a velocity error for it."""
    u = Uncertainty(payload=payload)
    window = slice(2001, 2801)  # 10 s to 14 s: the whole robot on the slope
    flat = drive(MujocoPowerbot(uncertainty=u, world=HIGH_FRICTION), 0.3, 0.0, 14.0)
    bot = MujocoPowerbot(uncertainty=u, world=World(floor_friction=1.2, ramp_angle=angle,
                                                    ramp_x=0.5, ramp_length=6.0))
    ramp = drive(bot, 0.3, 0.0, 14.0)
    assert 0.5 + 1.0 < bot.pose.x < 0.5 + 6.0 * math.cos(math.radians(angle))  # still on it
    deficit = float(np.mean(ramp[window, 3]) - np.mean(flat[window, 3]))
    weight = (bot.params.mass + payload) * GRAVITY * math.sin(math.radians(angle))
    assert deficit == pytest.approx(weight, rel=0.10), (deficit, weight)
    assert float(np.mean(ramp[window, 1])) < float(np.mean(flat[window, 1])) - 0.01


def test_two_runs_with_one_seed_are_bitwise_equal_and_another_seed_differs():
    config = RunConfig.of("C2", "stsmc", "harsh", 6.0)
    first = run(config, "mujoco").data
    second = run(config, "mujoco").data
    other = run(RunConfig.of("C2", "stsmc", "harsh", 6.0,
                             settings={"uncertainty.seed": 2}), "mujoco").data
    assert first.tobytes() == second.tobytes()
    assert first.tobytes() != other.tobytes()


def test_the_model_has_the_robots_mass_and_inertia_from_one_source():
    """Mass and inertia about z (wheels and casters included) are PowerbotParams', the
    payload's added as the emulation adds it."""
    for params, payload in ((PowerbotParams(), 0.0), (PowerbotParams(), 40.0),
                            (PowerbotParams(mass=150.0, inertia=5.0, com_offset=0.05), 0.0)):
        bot = MujocoPowerbot(params, Uncertainty(payload=payload))
        emulated = Powerbot(params, Uncertainty(payload=payload))
        model, data = bot.model, bot.data
        assert float(np.sum(model.body_mass)) == pytest.approx(emulated.true_mass, rel=1e-9)
        # The inertia about the vertical through the robot's centre of mass, every body's
        # own (turned into the world) plus its mass's distance from that vertical.
        com = data.subtree_com[model.body("chassis").id]
        izz = 0.0
        for body in range(1, model.nbody):
            turn = data.ximat[body].reshape(3, 3)
            own = turn @ np.diag(model.body_inertia[body]) @ turn.T
            izz += own[2, 2] + model.body_mass[body] * float(
                np.sum((data.xipos[body][:2] - com[:2]) ** 2))
        axle = data.xpos[model.body("chassis").id]
        assert izz == pytest.approx(emulated.true_inertia, rel=2e-3)
        assert float(np.hypot(*(com[:2] - axle[:2]))) == pytest.approx(
            emulated.true_com, abs=2e-3)
        assert bot.model.actuator_ctrlrange[0, 1] == params.torque_max


def test_the_start_pose_and_its_offset_are_the_emulated_plants():
    pose = RunConfig.of("C1").build()[0].sample(0.0).pose
    u = Uncertainty(start_offset_x=0.3, start_offset_theta=0.5)
    bot = make_plant("mujoco", PowerbotParams(), u, pose)
    emulated = make_plant("emulated", PowerbotParams(), u, pose)
    assert bot.odom_pose == emulated.odom_pose
    assert bot.pose == pytest.approx(emulated.pose, abs=1e-4)
    assert bot.take_odometry() == emulated.take_odometry()


@pytest.mark.parametrize("fields, named", [
    ({"floor_friction": -0.2}, "floor_friction"),
    ({"patch_friction": 0.0, "patch_size": 1.0}, "patch_friction"),
    ({"ramp_length": -1.0}, "ramp_length"),
    ({"bump_height": float("nan")}, "bump_height"),
])
def test_a_bad_world_is_an_error_naming_its_field(fields, named):
    with pytest.raises(ConfigError, match=named) as err:
        World(**fields)
    assert "\n" not in str(err.value)


def test_a_ramp_steeper_than_the_nominal_robot_climbs_is_an_error_naming_it():
    limit = max_ramp_angle(PowerbotParams())
    assert limit == pytest.approx(math.degrees(math.asin(2 * 20.45 / 0.1325 / (120 * GRAVITY))))
    MujocoPowerbot(world=World(ramp_angle=limit - 0.5))
    with pytest.raises(ConfigError, match="ramp_angle") as err:
        MujocoPowerbot(world=World(ramp_angle=limit + 0.5))
    assert "\n" not in str(err.value)


def test_a_world_file_is_read_and_its_unknown_field_named(tmp_path):
    good = tmp_path / "wet.yaml"
    good.write_text("floor_friction: 0.9\npatch_size: 2\npatch_friction: 0.05\n")
    assert load_world(good) == World(floor_friction=0.9, patch_size=2.0, patch_friction=0.05)
    bad = tmp_path / "bad.yaml"
    bad.write_text("floor_fricton: 0.9\n")
    with pytest.raises(ConfigError, match="floor_fricton"):
        load_world(bad)
    negative = tmp_path / "negative.yaml"
    negative.write_text("floor_friction: -1\n")
    with pytest.raises(ConfigError, match="floor_friction"):
        load_world(negative)


def test_an_unknown_plant_and_the_emulations_own_slip_are_errors_naming_them():
    with pytest.raises(ConfigError, match="plant 'gazebo'"):
        check_plant("gazebo")
    with pytest.raises(ConfigError, match="wheel_slip"):
        MujocoPowerbot(uncertainty=profile("nominal", wheel_slip=0.05))


def test_a_low_friction_patch_slips_only_where_it_lies():
    """A wet patch across the path lets the tyres spin under a hard start there, and
    nowhere else: the same start beside it keeps the odometry on the truth."""
    patch = World(floor_friction=1.2, patch_size=1.0, patch_friction=0.05)
    on = MujocoPowerbot(world=patch)
    beside = MujocoPowerbot(world=patch, pose=type(on.pose)(0.0, 3.0, 0.0))
    for bot in (on, beside):
        drive(bot, 0.0, 3.0, 1.0)
        drive(bot, 2.0, 0.0, 0.4)
    assert drift(on)[0] > 5 * drift(beside)[0] + 0.005, (drift(on), drift(beside))


MISSING = """
import sys
sys.modules['mujoco'] = None   # as on a machine without the extra: `import mujoco` fails
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.plants import run
try:
    run(RunConfig.of('C1', 'stsmc', 'nominal', 1.0), 'mujoco')
except ConfigError as err:
    print('error:', err)
print('emulated e_rms', run(RunConfig.of('C1', 'stsmc', 'nominal', 1.0)).metrics['e_rms'])
"""


def test_without_mujoco_the_error_names_the_extra_and_the_emulated_plant_runs():
    out = subprocess.run([sys.executable, "-c", MISSING], capture_output=True, text=True,
                         check=True, timeout=60).stdout.splitlines()
    assert out[0].startswith("error: ") and "'mujoco'" in out[0] and ".[mujoco]" in out[0]
    assert out[1].startswith("emulated e_rms ")


def test_a_robot_that_cannot_climb_the_ramp_stalls_and_its_run_says_so():
    """12 degrees is within the nominal robot's torque (15.2); with 100 kg and 30 % battery
    sag it asks 449 N of 216 N and stalls at the foot, its wheels against the slope."""
    floor = World(ramp_angle=12.0, ramp_x=1.5, ramp_length=5.0)
    nominal = run(RunConfig.of("line", "kanayama", duration=20.0), "mujoco", floor).metrics
    weak = run(RunConfig.of("line", "kanayama", duration=20.0,
                            settings={"uncertainty.payload": 100.0,
                                      "uncertainty.torque_reduction": 0.3}),
               "mujoco", floor).metrics
    assert nominal["stalled_s"] < 0.5, nominal["stalled_s"]
    assert weak["stalled_s"] > 5.0, weak["stalled_s"]
    assert weak["e_rms"] > 5 * nominal["e_rms"]
