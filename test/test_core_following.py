"""The rule by which the controller node tells a held or slowed robot from its odometry
(core/following.py), as the offline closed loops count it: spells measured on constructed
series, and the node's own hold at the instant the rule says."""

import numpy as np
import pytest

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.following import (
    HOLD_DETECT_TIME,
    HOLD_FRACTION,
    SLOW_FRACTION,
    follows,
    linear_share,
    spell_ticks,
)

T = CONTROL_PERIOD
DETECT = round(HOLD_DETECT_TIME / T)      # 20 instants


def _series(n=100, v=0.5, w=0.0):
    return np.full(n, v), np.full(n, w), np.full(n, v), np.full(n, w)


def test_a_robot_at_rest_under_a_command_is_a_spell_and_held_after_the_detect_time():
    v_c, w_c, v_m, w_m = _series()
    v_m[10:40] = 0.0                     # instants 10..39 judge commands they did not follow
    out = spell_ticks(v_c, w_c, v_m, w_m, T)
    assert out["hold_spell_s"] == pytest.approx(29 * T)
    assert out["held_ticks"] == 30 - DETECT     # from DETECT instants into the spell on
    assert out["slow_spell_s"] == pytest.approx(29 * T) and out["slowed_ticks"] == 30 - DETECT


def test_a_spell_shorter_than_the_detect_time_never_holds_and_a_small_command_ends_one():
    v_c, w_c, v_m, w_m = _series()
    v_m[10:10 + DETECT] = 0.0            # DETECT instants: the last one DETECT - 1 in
    assert spell_ticks(v_c, w_c, v_m, w_m, T)["held_ticks"] == 0
    v_m[10:60] = 0.0
    v_c[29] = 0.01                       # judged at instant 30: too small to say
    out = spell_ticks(v_c, w_c, v_m, w_m, T)
    assert out["hold_spell_s"] == pytest.approx(28 * T)     # 10..29 (20), then 31..59 (29)
    assert out["held_ticks"] == 29 - DETECT


def test_a_share_between_the_fractions_is_slow_and_not_held():
    v_c, w_c, v_m, w_m = _series()
    v_m[10:60] = 0.3 * 0.5
    out = spell_ticks(v_c, w_c, v_m, w_m, T)
    assert out["held_ticks"] == 0 and out["hold_spell_s"] == 0.0
    assert out["slowed_ticks"] == 50 - DETECT
    assert linear_share(0.5, 0.15) == pytest.approx(0.3)
    assert HOLD_FRACTION < 0.3 < SLOW_FRACTION


def test_a_turn_in_place_not_followed_is_judged_on_w_alone():
    assert follows((0.0, 1.0), (0.0, 0.0), HOLD_FRACTION) is False
    assert follows((0.01, 0.05), (0.0, 0.0), HOLD_FRACTION) is None     # too small to say
    assert follows((-0.5, 0.0), (-0.4, 0.0), HOLD_FRACTION) is True     # backwards too
    v_c, w_c, v_m, w_m = _series(v=0.0, w=1.0)
    w_m[5:50] = 0.0
    assert spell_ticks(v_c, w_c, v_m, w_m, T)["held_ticks"] == 45 - DETECT


def test_the_node_holds_at_the_instant_the_offline_count_says():
    """The controller node's loop on the core's plant, the commands not reaching it from
    8 s: its first HELD tick is the first instant spell_ticks counts as held."""
    from test_ros_control_loop import T_NS, _on_plant

    from dwmr_stsmc.ros.nodes.control_loop import ControlLoop
    from dwmr_stsmc.ros.nodes.control_status import Status
    from dwmr_stsmc.ros.params import controller_config

    # Without acting on it (a detect time the run never reaches): the series to count.
    probe = ControlLoop(controller_config({"hold_detect_time": 10.0}))
    twist = []
    ticks = _on_plant(probe, 9.0, gate=lambda t: 0.0 if t >= 8.0 else 1.0,
                      each=lambda lp, k: twist.append((lp.odom.v, lp.odom.w) if lp.odom
                                                      else (0.0, 0.0)))
    v = np.array([tick.v for tick, _ in ticks])
    w = np.array([tick.w for tick, _ in ticks])
    tw = np.array(twist)
    # The twist a tick judges by is the odometry after that tick's samples: one step on.
    out = spell_ticks(v, w, np.append(tw[1:, 0], tw[-1, 0]), np.append(tw[1:, 1], tw[-1, 1]),
                      T)
    loop = ControlLoop(controller_config({}))
    held = [k for k, (tick, _) in enumerate(_on_plant(
        loop, 9.0, gate=lambda t: 0.0 if t >= 8.0 else 1.0)) if tick.status is Status.HELD]
    print(f"offline: {out}; the node's first HELD tick {held[0]} "
          f"({(held[0] * T_NS) * 1e-9:.3f} s), {len(held)} held")
    assert out["held_ticks"] > 0
    assert len(v) - out["held_ticks"] == held[0]


def test_a_robot_closing_on_its_command_at_its_torque_limit_is_never_held():
    """From rest, 2 s to reach the command (0.25 m/s^2): below a fifth of it for 0.4 s, which
    alone would hold it, but its share rises all the while, so each spell starts again."""
    v_c, w_c, v_m, w_m = _series(n=200)
    t = np.arange(200) * T
    v_m[:] = np.minimum(0.5, 0.25 * t)
    out = spell_ticks(v_c, w_c, v_m, w_m, T)
    print(f"closing on the command: {out}")
    assert out["held_ticks"] == 0 and out["slowed_ticks"] == 0
    assert out["hold_spell_s"] < HOLD_DETECT_TIME


def test_a_robot_at_rest_with_a_noisy_twist_is_still_held():
    v_c, w_c, v_m, w_m = _series()
    rng = np.random.default_rng(0)
    v_m[10:] = rng.uniform(-0.005, 0.005, 90)      # encoder noise about rest
    out = spell_ticks(v_c, w_c, v_m, w_m, T)
    assert out["held_ticks"] == 90 - DETECT
