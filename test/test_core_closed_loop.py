"""The offline closed loop reproduces Table 1, converges backwards, and slides on (13)."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core import paper
from dwmr_stsmc.core.closed_loop import run_closed_loop
from dwmr_stsmc.core.controllers import (
    equivalent_control,
    make_controller,
    sliding_mode_rate,
    sliding_surfaces,
)
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import TrackingError, error_dynamics, tracking_error, unicycle_step
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.core.trajectories import make_trajectory

CELLS = [(traj, key) for traj in paper.TRAJECTORIES for key in ("e_rms", "theta_rms")]
IDS = [f"{traj}-{key}" for traj, key in CELLS]


@pytest.fixture(scope="module")
def nominal():
    return {(traj, kind): RunConfig.of(traj, kind, "nominal").run().metrics
            for traj in paper.TRAJECTORIES for kind in paper.CONTROLLERS}


@pytest.mark.parametrize("traj,key", CELLS, ids=IDS)
def test_fosmc_bl_within_15_percent_of_the_paper(nominal, traj, key):
    sim, published = nominal[traj, "fosmc_bl"][key], paper.TABLE1[traj]["fosmc_bl"][key]
    print(f"{traj} {key}: FOSMC-BL sim {sim:.4g} paper {published:.4g} ratio {sim / published:.3f}")
    assert abs(sim / published - 1.0) <= 0.15


@pytest.mark.parametrize("traj,key", CELLS, ids=IDS)
def test_stsmc_at_or_below_the_paper(nominal, traj, key):
    sim, published = nominal[traj, "stsmc"][key], paper.TABLE1[traj]["stsmc"][key]
    print(f"{traj} {key}: STSMC sim {sim:.3g} paper {published:.3g}")
    assert sim <= published


@pytest.mark.parametrize("traj,key", CELLS, ids=IDS)
def test_stsmc_ten_times_better_than_fosmc_bl(nominal, traj, key):
    ratio = nominal[traj, "fosmc_bl"][key] / nominal[traj, "stsmc"][key]
    print(f"{traj} {key}: FOSMC-BL / STSMC = {ratio:.1f}")
    assert ratio >= 10.0


def run_backward(kind, duration=40.0):
    """Backward circle at C1 speeds, starting 0.15 m beside the reference and 0.1 rad off."""
    exp = RunConfig.of("backward_circle", kind, "nominal", duration)
    traj, ctrl, plant = exp.build()
    plant.pose = plant.pose._replace(y=plant.pose.y + 0.15, theta=plant.pose.theta + 0.1)
    result = run_closed_loop(traj, ctrl, plant, duration=duration)
    return np.hypot(result.column("x_e"), result.column("y_e")), result.column("theta_e")


@pytest.mark.parametrize("kind", ["stsmc", "kanayama"])
def test_backward_circle_converges_with_the_sign_rule(kind):
    e, theta_e = run_backward(kind)
    print(f"backward {kind}: e(0) = {e[0]:.3f} m, e(end) = {e[-1]:.4f} m")
    assert e[-1] < 0.05 * e[0]
    assert abs(theta_e[-1]) < 0.02


def test_backward_fosmc_bl_settles_like_forward():
    """FOSMC-BL has a steady error set by rho and eps; backwards it is the forward one."""
    e, _ = run_backward("fosmc_bl")
    forward = RunConfig.of("C1", "fosmc_bl", "nominal", 40.0).run().metrics["e_ss"]
    print(f"FOSMC-BL steady e: backward {e[-1]:.4f} m, forward {forward:.4f} m")
    assert e[-1] == pytest.approx(forward, rel=0.1)


def test_backward_circle_without_sign_rule_and_positive_k2_is_refused():
    exp = RunConfig.of("backward_circle", "stsmc", gains={"k2_sign_rule": False})
    with pytest.raises(ConfigError, match="Theorem 2"):
        exp.run()


@pytest.mark.parametrize("v_r,theta0", [(0.5, 0.8), (1.0, -1.0), (-0.5, 0.6), (0.5, 3.0)],
                         ids=["C1-speed", "C2-speed", "backward", "near-pi"])
def test_on_the_manifold_theta_e_follows_13(v_r, theta0):
    """Integrate (9) under the equivalent control (14) from a point with sigma = 0 and
    compare theta_e(t) with the integral of the sliding dynamics (13)."""
    k1, k3 = 1.0, 2.0
    k2 = 5.0 if v_r > 0 else -5.0
    w_r = 0.3
    err = np.array([0.0, -k3 * math.sin(theta0 / 2) / k2, theta0])
    theta_13 = theta0
    h = 1e-4

    def f(e):
        te = TrackingError(*e)
        v, w = equivalent_control(te, v_r, w_r, k2, k3)
        return np.array(error_dynamics(te, v, w, v_r, w_r))

    for _ in range(20000):  # 2 s, RK4
        a = f(err)
        b = f(err + h / 2 * a)
        c = f(err + h / 2 * b)
        d = f(err + h * c)
        err = err + h / 6 * (a + 2 * b + 2 * c + d)
        r1 = sliding_mode_rate(theta_13, v_r, k2, k3)
        r2 = sliding_mode_rate(theta_13 + h / 2 * r1, v_r, k2, k3)
        r3 = sliding_mode_rate(theta_13 + h / 2 * r2, v_r, k2, k3)
        r4 = sliding_mode_rate(theta_13 + h * r3, v_r, k2, k3)
        theta_13 += h / 6 * (r1 + 2 * r2 + 2 * r3 + r4)
    sigma = sliding_surfaces(TrackingError(*err), k1, k2, k3)
    assert sigma == pytest.approx((0.0, 0.0), abs=1e-6)  # stays on the manifold
    assert err[2] == pytest.approx(theta_13, abs=1e-6)
    assert abs(err[2]) < abs(theta0)                       # and converges (Theorem 2)


def test_stsmc_reaches_the_manifold_in_finite_time():
    """Ideal kinematic loop (eta = eta_c) at 1 ms: the printed STSMC (25) drives both
    surfaces into a band of O(dt) and keeps them there (second-order sliding)."""
    traj = make_trajectory("C1", ramp_in=False)
    ctrl = make_controller("stsmc", feedforward="none", integral_init="reference")
    pose = traj.sample(0.0).pose._replace(y=-0.05, theta=0.5)
    dt = 1e-3
    sigmas = []
    for k in range(15000):
        r = traj.sample(k * dt)
        out = ctrl.step(tracking_error(pose, r.pose), r, dt)
        sigmas.append((k * dt, out.sigma_v, out.sigma_w))
        pose = unicycle_step(pose, out.v, out.w, dt)
    s = np.array(sigmas)
    late = s[s[:, 0] > 12.0]
    print(f"|sigma| at t=0: {np.abs(s[0, 1:]).max():.3f}; max after 12 s: "
          f"{np.abs(late[:, 1:]).max():.2e}")
    assert np.abs(s[0, 1:]).max() > 0.2
    assert np.abs(late[:, 1:]).max() < 1e-3


@pytest.mark.parametrize("eps", [0.01, 0.003], ids=["eps-0.01", "eps-0.003"])
def test_thinner_boundary_layer_trades_error_for_chattering(eps):
    """The paper's trade-off (Section 1): shrinking eps of (27) lowers the error and raises
    the chattering index (total variation of w_c per second)."""
    wide = RunConfig.of("C1", "fosmc_bl", "nominal", 30.0).run().metrics
    thin = RunConfig.of("C1", "fosmc_bl", "nominal", 30.0,
                         gains={"eps_v": eps, "eps_w": eps}).run().metrics
    print(f"eps 0.1 -> {eps}: e_rms {wide['e_rms']:.3g} -> {thin['e_rms']:.3g} m, "
          f"tv_w {wide['tv_w']:.3g} -> {thin['tv_w']:.3g} rad/s^2")
    assert thin["e_rms"] < 0.5 * wide["e_rms"]
    assert thin["tv_w"] > 5.0 * wide["tv_w"]


def test_prediction_helps_with_100ms_odometry():
    with_pred = RunConfig.of("C2", "stsmc", "sip100", 30.0).run().metrics
    without = RunConfig.of("C2", "stsmc", "sip100", 30.0,
                            settings={"run.predict": False}).run().metrics
    print(f"SIP 100 ms, C2 STSMC e_rms: predicted {with_pred['e_rms']:.4g} m, "
          f"held {without['e_rms']:.4g} m")
    assert with_pred["e_rms"] < without["e_rms"]


def test_a_run_is_deterministic():
    a = RunConfig.of("C2", "stsmc", "harsh", 10.0).run()
    b = RunConfig.of("C2", "stsmc", "harsh", 10.0).run()
    np.testing.assert_array_equal(a.data, b.data)
