"""Surfaces (12), STSMC (25), FOSMC-BL (27), Kanayama: hand-computed steps and properties."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwmr_stsmc.core.controllers import (
    CONTROLLER_KINDS,
    PARAMETERS,
    POWERBOT_V_MAX,
    POWERBOT_W_MAX,
    check_k2_direction,
    k2_for_direction,
    make_controller,
    sliding_surfaces,
    validate_params,
)
from dwmr_stsmc.core.errors import ConfigError, NonFiniteInputError
from dwmr_stsmc.core.geometry import TrackingError
from dwmr_stsmc.core.trajectories import RefSample

PRINTED = {"feedforward": "none", "integral_init": "zero"}  # the paper's law as printed


def ref(v=0.5, w=0.3):
    return RefSample(0.0, 0.0, 0.0, 0.0, v, w, 0.0, 0.0)


def test_sliding_surfaces_hand_computed():
    # sigma_v = 1 * 0.2; sigma_w = 5 * (-0.1) + 2 sin(0.3)
    sv, sw = sliding_surfaces(TrackingError(0.2, -0.1, 0.6), 1.0, 5.0, 2.0)
    assert sv == pytest.approx(0.2)
    assert sw == pytest.approx(-0.5 + 2 * math.sin(0.3))


def test_stsmc_first_step_and_integral_hand_computed():
    ctrl = make_controller("stsmc", **PRINTED)
    err = TrackingError(0.04, 0.0, 0.0)  # sigma_v = 0.04, sigma_w = 0
    out = ctrl.step(err, ref(), 0.015)
    assert out.v == pytest.approx(0.7 * 0.2)        # a_v sqrt(0.04), v_2 still 0
    assert out.w == 0.0                              # sign(0) = 0
    assert out.int_v == pytest.approx(0.1 * 0.015)   # dv_2/dt = b_v sign(sigma_v)
    assert out.int_w == 0.0
    out2 = ctrl.step(err, ref(), 0.030)              # integral stepped with the real dt
    assert out2.v == pytest.approx(0.14 + 0.0015)
    assert out2.int_v == pytest.approx(0.0015 + 0.003)


def test_stsmc_two_steps_of_each_channel_hand_computed_with_distinct_gains():
    """Every gain distinct and the surfaces of opposite signs, so that a gain, a surface or
    a sign taken from the other channel changes a figure (at the paper's gains b_v = b_w)."""
    ctrl = make_controller("stsmc", **PRINTED, k1=2.0, k2=3.0, k3=4.0,
                           a_v=0.6, b_v=0.2, a_w=0.9, b_w=0.05)
    err = TrackingError(0.09, -0.3, 0.4)
    sigma_v = 2.0 * 0.09                               # k1 x_e = 0.18
    sigma_w = 3.0 * -0.3 + 4.0 * math.sin(0.2)         # k2 y_e + k3 sin(theta_e/2) = -0.105
    assert sigma_v > 0.0 > sigma_w
    out = ctrl.step(err, ref(0.5, 0.3), 0.015)
    assert (out.sigma_v, out.sigma_w) == pytest.approx((sigma_v, sigma_w), rel=1e-12)
    assert out.v == pytest.approx(0.6 * math.sqrt(sigma_v), rel=1e-12)     # v_2 still 0
    assert out.w == pytest.approx(-0.9 * math.sqrt(-sigma_w), rel=1e-12)   # w_2 still 0
    assert out.int_v == pytest.approx(0.2 * 0.015, rel=1e-12)               # + b_v dt
    assert out.int_w == pytest.approx(-0.05 * 0.015, rel=1e-12)             # - b_w dt
    out2 = ctrl.step(err, ref(0.5, 0.3), 0.020)
    assert out2.v == pytest.approx(0.6 * math.sqrt(sigma_v) + 0.003, rel=1e-12)
    assert out2.w == pytest.approx(-0.9 * math.sqrt(-sigma_w) - 0.00075, rel=1e-12)
    assert out2.int_v == pytest.approx(0.003 + 0.2 * 0.020, rel=1e-12)
    assert out2.int_w == pytest.approx(-0.00075 - 0.05 * 0.020, rel=1e-12)


def test_stsmc_feedforward_adds_reference_velocity():
    ctrl = make_controller("stsmc", feedforward="reference")
    out = ctrl.step(TrackingError(0.0, 0.0, 0.2), ref(0.5, 0.3), 0.015)
    sigma_w = 2 * math.sin(0.1)
    assert out.v == pytest.approx(0.5 * math.cos(0.2))
    assert out.w == pytest.approx(0.3 + 0.5 * math.sqrt(sigma_w))


def test_integral_init_reference_starts_at_reference_velocities():
    ctrl = make_controller("stsmc", **{**PRINTED, "integral_init": "reference"})
    out = ctrl.step(TrackingError(0.0, 0.0, 0.0), ref(0.5, 0.3), 0.0)
    assert (out.v, out.w) == pytest.approx((0.5, 0.3))


def test_fosmc_bl_hand_computed():
    ctrl = make_controller("fosmc_bl")
    out = ctrl.step(TrackingError(0.1, 0.02, 0.0), ref(), 0.015)
    assert out.v == pytest.approx(0.1 / 0.2)                   # rho sigma / (|sigma| + eps)
    assert out.w == pytest.approx(0.1 / (0.1 + 0.1))           # sigma_w = 5 * 0.02


def test_kanayama_hand_computed():
    ctrl = make_controller("kanayama", kx=2.0, ky=4.0, ktheta=4.0)
    out = ctrl.step(TrackingError(0.1, 0.05, 0.1), ref(0.5, 0.3), 0.015)
    assert out.v == pytest.approx(0.5 * math.cos(0.1) + 0.2)
    assert out.w == pytest.approx(0.3 + 0.5 * (0.2 + 4 * math.sin(0.1)))


def test_no_windup_while_saturated():
    """A long saturation does not charge the integral: the output leaves the limit at once."""
    ctrl = make_controller("stsmc", **PRINTED)
    big = TrackingError(50.0, 0.0, 0.0)  # a_v sqrt(50) = 4.9 m/s > 2.1
    for _ in range(2000):  # 30 s saturated
        out = ctrl.step(big, ref(), 0.015)
        assert out.v == POWERBOT_V_MAX
    assert abs(out.int_v) < 0.1 * 0.015 + 1e-12  # at most the first step's increment
    back = ctrl.step(TrackingError(-0.01, 0.0, 0.0), ref(), 0.015)
    assert back.v < 0.0  # sign follows the error immediately, no unwinding needed


def test_integral_is_clamped_to_the_limit():
    ctrl = make_controller("stsmc", **PRINTED, b_v=50.0, a_v=1e-6)
    for _ in range(1000):
        out = ctrl.step(TrackingError(1e-8, 0.0, 0.0), ref(), 0.015)
    assert abs(out.int_v) <= POWERBOT_V_MAX


@pytest.mark.parametrize("v_r,expected", [(0.5, 5.0), (-0.5, -5.0), (0.0, 5.0)],
                         ids=["forward", "backward", "at-rest"])
def test_k2_follows_sign_of_v_r(v_r, expected):
    assert k2_for_direction(5.0, v_r) == expected
    assert k2_for_direction(5.0, v_r, sign_rule=False) == 5.0


def test_wrong_k2_sign_without_rule_is_refused():
    with pytest.raises(ConfigError, match="Theorem 2"):
        check_k2_direction(5.0, -1, sign_rule=False)
    check_k2_direction(-5.0, -1, sign_rule=False)  # right sign: accepted


@pytest.mark.parametrize("params,match", [
    ({"k1": 0.0}, "k1"), ({"k3": -1.0}, "k3"), ({"a_v": -0.7}, "a_v"), ({"b_w": 0.0}, "b_w"),
    ({"eps_v": math.nan}, "eps_v"), ({"k2": 0.0}, "k2"), ({"feedforward": "maybe"}, "feedforward"),
    ({"k2_sign_rule": 1}, "k2_sign_rule"), ({"gain": 1.0}, "unknown"),
    ({"v_max": "fast"}, "v_max")],
    ids=["k1-zero", "k3-negative", "a_v-negative", "b_w-zero", "eps-nan", "k2-zero",
         "bad-choice", "bool-as-int", "unknown", "string"])
def test_bad_parameters_are_refused_with_reason(params, match):
    with pytest.raises(ConfigError, match=match):
        validate_params(params)


def test_unknown_kind_is_refused():
    with pytest.raises(ConfigError, match="unknown controller"):
        make_controller("pid")


def test_every_parameter_has_a_description_and_range():
    for name, spec in PARAMETERS.items():
        assert spec.description, name
        if not spec.choices and not isinstance(spec.default, bool):
            assert spec.low <= spec.default <= spec.high, name


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@settings(max_examples=300, deadline=None, derandomize=True)  # seeded: repeatable runs
@given(x=finite, y=finite, th=st.floats(-math.pi, math.pi), v=finite, w=finite,
       dt=st.floats(0.0, 1.0), steps=st.integers(1, 5))
def test_commands_finite_and_within_limits_for_any_finite_input(kind, x, y, th, v, w, dt, steps):
    ctrl = make_controller(kind)
    for _ in range(steps):
        out = ctrl.step(TrackingError(x, y, th), ref(v, w), dt)
        assert math.isfinite(out.v) and math.isfinite(out.w)
        assert abs(out.v) <= POWERBOT_V_MAX and abs(out.w) <= POWERBOT_W_MAX


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@settings(derandomize=True)
@given(bad=st.sampled_from([math.nan, math.inf, -math.inf]), where=st.integers(0, 5))
def test_non_finite_input_raises_clear_error(kind, bad, where):
    values = [0.1, 0.1, 0.1, 0.5, 0.3, 0.015]
    values[where] = bad
    ctrl = make_controller(kind)
    with pytest.raises(NonFiniteInputError, match="non-finite"):
        ctrl.step(TrackingError(*values[:3]), ref(*values[3:5]), values[5])


def test_reset_clears_integral_state():
    ctrl = make_controller("stsmc")
    ctrl.step(TrackingError(0.5, 0.5, 0.0), ref(), 0.5)
    assert ctrl.int_v != 0.0
    ctrl.reset()
    assert (ctrl.int_v, ctrl.int_w) == (0.0, 0.0)


def test_integral_init_stays_finite_for_huge_reference_speeds():
    """v_r - v_r cos(theta_e) overflows for v_r near the float limit and theta_e = pi;
    the initial integral is clipped like every later one."""
    ctrl = make_controller("stsmc", integral_init="reference")
    out = ctrl.step(TrackingError(0.0, 0.0, -math.pi), ref(1.7e308, 0.0), 0.0)
    assert math.isfinite(out.int_v) and abs(out.int_v) <= POWERBOT_V_MAX
