"""The batch engine (core/batch.py): each run's metrics are the scalar core's; chunks agree.

The scalar core (``RunConfig.run()``) is the reference: the batch must give each run's
metrics within 1e-9 relative (the issue's requirement) and, by construction, bit for bit.
"""

import json
import math
import pickle
import random

import numpy as np
import pytest

from dwmr_stsmc.analysis.batch_pool import run_pool
from dwmr_stsmc.core.batch import (
    gauss_sequence,
    odometry_states,
    run_batch,
    run_chunk,
    split_chunks,
)
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import (
    Pose,
    apply_math,
    unicycle_step,
    unicycle_steps,
    wrap_angle,
    wrap_angles,
)
from dwmr_stsmc.core.plant import Powerbot, Uncertainty
from dwmr_stsmc.core.trajectories import make_trajectory, sample_many
from support.experiments import run_config

# Harsh-class values and every new uncertainty, non-zero (plant.PROFILES["harsh"] and more).
HARSH = (("payload", 80.0), ("disturbance_force", 25.0), ("disturbance_moment", -4.0),
         ("disturbance_freq", 0.3), ("actuator_lag", 0.02), ("command_latency", 0.03),
         ("odom_period", 0.1), ("odom_noise_xy", 0.002), ("odom_noise_theta", 0.002), ("seed", 7))
REAL_ROBOT = (("friction_coulomb", 30.0), ("friction_viscous", 8.0), ("wheel_slip", 0.02),
              ("odom_radius_error", 0.01), ("odom_track_error", -0.008),
              ("start_offset_x", -0.05), ("start_offset_y", 0.12), ("start_offset_theta", 0.1),
              ("torque_reduction", 0.25))
TEXTBOOK = (("feedforward", "none"), ("integral_init", "zero"))
REFERENCE_INIT = (("feedforward", "reference"), ("integral_init", "reference"))
GAINS = (("a_v", 1.1), ("b_v", 0.3), ("a_w", 0.8), ("b_w", 0.25), ("k2", 4.0), ("k3", 2.5))

# name -> RunConfig; 20 s each (the ramp-in and the steady state), mixed time grids.
MIXED = {
    "C1-stsmc-nominal": run_config("C1", "stsmc", "nominal", 20.0),
    "C2-stsmc-harsh": run_config("C2", "stsmc", "harsh", 20.0),
    "C2-stsmc-textbook-no-ramp": run_config("C2", "stsmc", "nominal", 20.0, ramp_in=False,
                                            controller_params=TEXTBOOK),
    "C1-stsmc-reference-init-gains": run_config("C1", "stsmc", "sip100", 20.0,
                                                controller_params=REFERENCE_INIT + GAINS),
    "C2-stsmc-textbook-harsh-real": run_config("C2", "stsmc", "nominal", 20.0,
                                               controller_params=TEXTBOOK + GAINS,
                                               uncertainty_params=HARSH + REAL_ROBOT),
    "backward-stsmc-harsh-real": run_config("backward_circle", "stsmc", "nominal", 20.0,
                                            uncertainty_params=HARSH + REAL_ROBOT),
    "figure8-stsmc-latency-7ms": run_config("figure8", "stsmc", "nominal", 20.0,
                                            uncertainty_params=(("command_latency", 0.007),
                                                                ("odom_period", 0.02))),
    "C1-fosmc-nominal": run_config("C1", "fosmc_bl", "nominal", 20.0),
    "C2-fosmc-harsh-real": run_config("C2", "fosmc_bl", "nominal", 20.0,
                                      controller_params=(("eps_v", 0.05), ("rho_w", 1.5)),
                                      uncertainty_params=HARSH + REAL_ROBOT),
    "figure8-fosmc-sip100": run_config("figure8", "fosmc_bl", "sip100", 20.0),
    "backward-fosmc-odom-37ms": run_config("backward_circle", "fosmc_bl", "nominal", 20.0,
                                           uncertainty_params=(("odom_period", 0.037),
                                                               ("friction_coulomb", 20.0))),
    "C1-kanayama-harsh": run_config("C1", "kanayama", "harsh", 20.0),
    "C2-kanayama-real-gains": run_config("C2", "kanayama", "nominal", 20.0,
                                         controller_params=(("kx", 3.0), ("ky", 6.0)),
                                         uncertainty_params=REAL_ROBOT),
    "figure8-kanayama-harsh-real": run_config("figure8", "kanayama", "nominal", 20.0,
                                              uncertainty_params=HARSH + REAL_ROBOT),
    "backward-kanayama-latency-15ms": run_config("backward_circle", "kanayama", "nominal", 20.0,
                                                 uncertainty_params=(("command_latency", 0.015),
                                                                     ("odom_period", 0.015))),
    "C2-stsmc-odom-3ms": run_config("C2", "stsmc", "nominal", 20.0,
                                    uncertainty_params=(("odom_period", 0.003),
                                                        ("odom_noise_theta", 0.001))),
    "C1-stsmc-no-predict": run_config("C1", "stsmc", "harsh", 20.0, predict=False),
    "C2-stsmc-rate-limited-com": run_config("C2", "stsmc", "nominal", 20.0,
                                            controller_params=(("accel_v_max", 1.0),
                                                               ("accel_w_max", 2.0)),
                                            plant_params=(("com_offset", 0.08),)),
    "C1-stsmc-period-10ms": run_config("C1", "stsmc", "harsh", 12.34, period=0.01),
    "C2-kanayama-period-20ms-watchdog": run_config("C2", "kanayama", "nominal", 20.0,
                                                   period=0.02,
                                                   plant_params=(("command_timeout", 0.01),)),
    "C1-stsmc-period-2ms-ticks-without-loops": run_config("C1", "stsmc", "harsh", 5.0,
                                                          period=0.002),
    "C2-fosmc-latency-beyond-watchdog": run_config("C2", "fosmc_bl", "nominal", 5.0,
                                                   uncertainty_params=(("command_latency", 0.2),
                                                                       ("odom_period", 2.0)),
                                                   plant_params=(("command_timeout", 0.1),)),
    # Pure switching (eps = 0: rho sign(sigma), sign(0) = 0) beside a boundary layer in the
    # same batch, and the baselines with and without the reference feed-forward.
    "C1-fosmc-pure-switching": run_config("C1", "fosmc_bl", "nominal", 20.0,
                                          controller_params=(("eps_v", 0.0), ("eps_w", 0.0))),
    "C2-fosmc-pure-switching-w-harsh": run_config("C2", "fosmc_bl", "harsh", 20.0,
                                                  controller_params=(("eps_w", 0.0),)),
    "C2-fosmc-feedforward-harsh": run_config("C2", "fosmc_bl", "harsh", 20.0,
                                             controller_params=(("feedforward_bl", "reference"),)),
    "figure8-fosmc-feedforward-pure-switching": run_config(
        "figure8", "fosmc_bl", "nominal", 20.0,
        controller_params=(("feedforward_bl", "reference"), ("eps_v", 0.0), ("eps_w", 0.0))),
    "C1-kanayama-no-feedforward-harsh": run_config(
        "C1", "kanayama", "harsh", 20.0, controller_params=(("feedforward_kanayama", "none"),)),
    "backward-kanayama-no-feedforward": run_config(
        "backward_circle", "kanayama", "nominal", 20.0,
        controller_params=(("feedforward_kanayama", "none"),)),
}


def close(a, b, rel=1e-9) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    if isinstance(a, bool) or isinstance(a, int):
        return a == b
    return math.isclose(a, b, rel_tol=rel, abs_tol=0.0)


def same_bits(a, b) -> bool:
    return close(a, b, rel=0.0)


@pytest.fixture(scope="module")
def scalar():
    return {name: exp.run().metrics for name, exp in MIXED.items()}


@pytest.fixture(scope="module")
def batch():
    return dict(zip(MIXED, run_batch(list(MIXED.values())).metrics, strict=True))


@pytest.mark.parametrize("name", list(MIXED), ids=list(MIXED))
def test_every_metric_within_1e9_relative_of_the_scalar_core(scalar, batch, name):
    assert set(batch[name]) == set(scalar[name]), f"{name}: other keys"
    bad = {k: (scalar[name][k], batch[name][k]) for k in scalar[name]
           if not close(scalar[name][k], batch[name][k])}
    assert not bad, f"{name}: scalar vs batch {bad}"


@pytest.mark.parametrize("name", list(MIXED), ids=list(MIXED))
def test_every_metric_bit_for_bit_the_scalar_core(scalar, batch, name):
    """The same operations in the same order: not one bit apart (one flipped sign(sigma)
    would move the STSMC integral by 2 b dt and every figure after it)."""
    bad = [k for k in scalar[name] if not same_bits(scalar[name][k], batch[name][k])]
    assert not bad, f"{name}: metrics differ in the last bits: {bad}"


def test_a_run_beyond_dist_stop_is_counted_not_dropped():
    far = run_config("C1", "stsmc", "nominal", 10.0, uncertainty_params=(("start_offset_y", 1.5),))
    near = run_config("C1", "stsmc", "nominal", 10.0)
    got = run_batch([far, near]).metrics
    assert got[0]["diverged"] and got[0]["diverged_at_s"] == 0.0
    assert not got[1]["diverged"] and math.isnan(got[1]["diverged_at_s"])
    assert all(same_bits(far.run().metrics[k], got[0][k]) for k in got[0])


def test_a_run_whose_odometry_drifts_it_out_is_flagged_and_leaves_the_others_alone():
    """10 % slip: the odometry (the encoders) overestimates the distance, the controller
    tracks the reference in the odometry's frame and the true robot falls behind."""
    drifting = run_config("C2", "stsmc", "nominal", 30.0, uncertainty_params=(("wheel_slip", 0.1),))
    calm = run_config("C2", "kanayama", "harsh", 30.0)
    got = run_batch([drifting, calm]).metrics
    assert got[0]["diverged"] and 5.0 < got[0]["diverged_at_s"] < 30.0
    assert not got[1]["diverged"]
    for exp, figures in zip((drifting, calm), got, strict=True):
        reference = exp.run().metrics
        assert all(same_bits(reference[k], figures[k]) for k in reference)


def test_a_bad_run_is_refused_with_its_index():
    runs = [run_config("C1"), run_config("backward_circle", "stsmc",
                                         controller_params=(("k2_sign_rule", False),))]
    with pytest.raises(ConfigError, match=r"run 1: .*Theorem 2"):
        run_batch(runs)


def test_an_empty_batch_is_empty():
    assert run_batch([]).metrics == ()


# --- chunks and the process pool ----------------------------------------------------

POOL_RUNS = [run_config(traj, kind, prof, 6.0, uncertainty_params=(("seed", seed),))
             for seed, (traj, kind, prof) in enumerate(
                 [("C1", "stsmc", "harsh"), ("C2", "fosmc_bl", "nominal"),
                  ("figure8", "kanayama", "harsh"), ("C2", "stsmc", "sip100"),
                  ("backward_circle", "stsmc", "harsh"), ("C1", "kanayama", "nominal"),
                  ("C2", "stsmc", "harsh")])]


def as_bits(metrics) -> str:
    return json.dumps([{k: repr(v) for k, v in m.items()} for m in metrics])


@pytest.mark.parametrize("workers,chunk", [(1, 7), (2, 3), (2, 1)],
                         ids=["1-process-1-chunk", "2-processes-3-per-chunk",
                              "2-processes-1-per-chunk"])
def test_the_pool_gives_the_same_bits_whatever_the_split(workers, chunk):
    reference = as_bits(run_batch(POOL_RUNS).metrics)
    assert as_bits(run_pool(POOL_RUNS, workers=workers, chunk=chunk)) == reference


def test_chunks_keep_the_run_order_and_pickle():
    chunks = split_chunks(POOL_RUNS, 3)
    assert [len(c) for c in chunks] == [3, 3, 1]
    assert sum(chunks, ()) == tuple(POOL_RUNS)
    chunk = pickle.loads(pickle.dumps(chunks[0]))
    result = run_chunk(chunk)
    assert as_bits(pickle.loads(pickle.dumps(result))) == as_bits(run_batch(chunks[0]).metrics)


def test_chunk_size_must_be_positive():
    with pytest.raises(ConfigError, match="chunk size"):
        split_chunks(POOL_RUNS, 0)


def test_a_csv_trajectory_is_sampled_by_the_scalar_code_and_agrees(tmp_path):
    path = tmp_path / "wiggle.csv"
    t = np.arange(0.0, 30.01, 0.5)
    path.write_text("t,x,y\n" + "".join(f"{a},{0.4 * a},{0.5 * math.sin(0.2 * a)}\n" for a in t))
    exp = run_config("csv", "stsmc", "harsh", 10.0, trajectory_params=(("file", str(path)),))
    got, reference = run_batch([exp]).metrics[0], exp.run().metrics
    assert all(same_bits(reference[k], got[k]) for k in reference)


# --- the state-independent parts, each against the scalar code ----------------------

@pytest.mark.parametrize("seed", [0, 1, 12345, 2 ** 31 - 1, 2 ** 40 + 3], ids=str)
def test_gauss_sequence_is_cpythons_random_gauss(seed):
    rng = random.Random(seed)
    expected = np.array([rng.gauss(0.0, 1.0) for _ in range(1001)])
    assert np.array_equal(gauss_sequence(seed, 1001), expected)


@pytest.mark.parametrize("period", [0.005, 0.015, 0.1, 0.037, 0.003, 0.0025, 0.0075, 1.0],
                         ids=lambda p: f"{p * 1000:g}ms")
def test_odometry_instants_are_the_plants(period):
    bot = Powerbot(uncertainty=Uncertainty(odom_period=period))
    bot.advance(3.0)
    stamps = [o.t for o in bot.take_odometry()]
    times = 0.0 + np.arange(601) * 0.005
    times[0] = 0.0
    assert [float(times[i]) for i in odometry_states(times, period)] == stamps


SHAPES = [("C1", {}), ("C2", {"ramp_in": False}), ("circle", {"v": 0.7, "w": -0.4}),
          ("backward_circle", {}), ("line", {"v": -0.3}), ("figure8", {"theta0": -2.0}),
          ("C2", {"duration": 20.0, "start": 1.5}), ("C1", {"x0": 1.0, "y0": -2.0, "theta0": 0.7})]


@pytest.mark.parametrize("name,options", SHAPES, ids=[f"{n}-{len(o)}" for n, o in SHAPES])
def test_sample_array_is_sample_bit_for_bit(name, options):
    traj = make_trajectory(name, **options)
    times = np.concatenate((np.arange(4001) * 0.015, [-1.0, 0.0, 1.5, 21.5, 1e4]))
    assert np.array_equal(traj.sample_array(times), sample_many(traj, times))


def test_unicycle_steps_is_unicycle_step_bit_for_bit():
    rng = np.random.default_rng(3)
    x, y, theta = rng.normal(size=(3, 500))
    theta = wrap_angles(theta * 3.0)
    v = rng.uniform(-1.0, 2.0, 500)
    w = np.where(rng.random(500) < 0.2, 0.0, rng.uniform(-2.0, 2.0, 500))   # some straight
    dt = rng.uniform(0.0, 0.1, 500)
    got = np.array(unicycle_steps(x, y, theta, v, w, dt)).T
    expected = np.array([unicycle_step(Pose(a, b, c), d, e, f)
                         for a, b, c, d, e, f in zip(x, y, theta, v, w, dt, strict=True)])
    assert np.array_equal(got, expected)


def test_wrap_angles_is_wrap_angle_bit_for_bit():
    angles = np.concatenate((np.random.default_rng(4).uniform(-60.0, 60.0, 100_000),
                             [math.pi, -math.pi, 0.0, -0.0, 3 * math.pi, -2 * math.pi,
                              np.nextafter(math.pi, 0.0), np.nextafter(-math.pi, -4.0)]))
    got = wrap_angles(angles)
    expected = np.array([wrap_angle(a) for a in angles])
    assert np.array_equal(got.view(np.int64), expected.view(np.int64))


def test_apply_math_is_the_math_function_element_by_element():
    a = np.random.default_rng(5).uniform(0.1, 3.0, 1000)
    assert np.array_equal(apply_math(math.hypot, a, 0.5), [math.hypot(x, 0.5) for x in a])
    assert np.array_equal(apply_math(pow, a, 3), [x ** 3 for x in a])


# --- the benchmark --------------------------------------------------------------------

def test_bench_study_reports_the_issue_figures(capsys):
    from dwmr_stsmc.cli import main as cli
    assert cli.main(["bench", "study", "--json", "--runs", "4", "--duration", "2",
                     "--scalar-sample", "2", "--repeat", "1", "--workers", "2"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["batch_4x2s_s"] > 0 and figures["scalar_2s_s"] > 0
    assert figures["speedup_vs_scalar"] == pytest.approx(
        4 * figures["scalar_2s_s"] / figures["batch_4x2s_s"])
    assert figures["dask_local_s"] > 0 and len(figures["dask_local_all_s"]) == 1
    assert figures["dask_vs_pool"] == pytest.approx(
        figures["dask_local_s"] / figures["batch_4x2s_s"])
    assert figures["within_targets"] is False   # the targets are for 1,000 x 60 s only
