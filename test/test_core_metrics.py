"""The metrics of issue 9 in summarize: settling, effort, chattering power, divergence."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.metrics import (
    DIST_STOP_M,
    SETTLE_E_M,
    command_metrics,
    divergence,
    increment_power,
    settling_time,
    summarize,
)

T = np.arange(11) * 0.5   # 0 .. 5 s


def test_settling_time_is_the_first_instant_after_which_the_band_holds():
    e = np.array([0.3, 0.2, 0.1, 0.04, 0.06, 0.04, 0.03, 0.02, 0.01, 0.01, 0.0])
    # Last sample outside 5 cm is t = 2.0 s; settled from the next one, 2.5 s.
    assert settling_time(T, e, np.zeros_like(e)) == 2.5


def test_settling_needs_the_heading_in_its_band_too():
    e = np.zeros(11)
    theta = np.where(T < 4.0, 0.1, 0.0)
    assert settling_time(T, e, theta) == 4.0


@pytest.mark.parametrize("e,expected", [(np.zeros(11), 0.0), (np.full(11, 0.2), math.nan)],
                         ids=["always-inside", "never-inside"])
def test_settling_edge_cases(e, expected):
    got = settling_time(T, e, np.zeros(11))
    assert got == expected or (math.isnan(got) and math.isnan(expected))


def test_increment_power_is_the_squared_increments_per_second():
    u = np.array([0.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    # 1 + 9 x 4 = 37 over 5 s.
    assert increment_power(T, u) == pytest.approx(37.0 / 5.0)


def test_a_chattering_command_has_two_orders_more_power_than_a_smooth_one():
    t = np.arange(4001) * 0.015
    smooth = np.sin(0.2 * math.pi * t)
    chatter = smooth + 0.05 * (-1.0) ** np.arange(4001)
    # 4 A^2 / dt = 0.67 against mean(u'^2) dt = 0.003: two orders of magnitude.
    assert increment_power(t, chatter) > 100 * increment_power(t, smooth)


def test_command_metrics_has_effort_as_rms():
    figures = command_metrics(T, np.full(11, -2.0), "v")
    assert figures["effort_v_rms"] == 2.0 and figures["tv_v"] == 0.0
    assert set(figures) == {"tv_v", "chatter_v_hz", "chatter_power_v", "effort_v_rms"}


@pytest.mark.parametrize("e,expected", [
    (np.full(11, 0.5), (False, math.nan)),
    (np.where(T >= 3.0, 1.2, 0.5), (True, 3.0)),
    (np.where(T >= 1.5, math.nan, 0.1), (True, 1.5))],
    ids=["inside", "beyond-dist-stop", "not-finite"])
def test_divergence_flags_the_first_instant_beyond_dist_stop_or_not_finite(e, expected):
    flag, when = divergence(T, e, np.zeros(11))
    assert flag == expected[0]
    assert when == expected[1] or (math.isnan(when) and math.isnan(expected[1]))


def test_summarize_keeps_the_old_keys_and_adds_the_new():
    e = np.linspace(0.2, 0.0, 11)
    out = summarize(T, e, np.zeros(11), np.ones(11), np.zeros(11))
    old = {"e_rms", "theta_rms", "e_ss", "theta_ss", "e_max", "theta_max", "duration_s",
           "samples", "tv_v", "tv_w", "chatter_v_hz", "chatter_w_hz"}
    new = {"settling_s", "diverged", "diverged_at_s", "chatter_power_v", "chatter_power_w",
           "effort_v_rms", "effort_w_rms"}
    assert set(out) == old | new
    assert out["settling_s"] == 4.0 and out["diverged"] is False   # e <= 5 cm from t = 4 s
    assert DIST_STOP_M == 1.0 and SETTLE_E_M == 0.05
