"""Published figures of the paper, with their source, for comparison tables and tests."""

# Table 1 of the paper: RMSE measured on the real Powerbot (e in m, theta_e in rad).
TABLE1 = {
    "C1": {"fosmc_bl": {"e_rms": 0.1010, "theta_rms": 0.0668},
           "stsmc": {"e_rms": 4.1e-3, "theta_rms": 6.1e-3}},
    "C2": {"fosmc_bl": {"e_rms": 0.6785, "theta_rms": 0.4426},
           "stsmc": {"e_rms": 8.8e-3, "theta_rms": 1.31e-2}},
}

TRAJECTORIES = ("C1", "C2")          # Section 4.1
CONTROLLERS = ("fosmc_bl", "stsmc")  # Section 4.2, Table 1 column order

# The uncertainty setting (core.plant.Uncertainty's fields) under which the simulated STSMC
# and FOSMC-BL both land within 15 % of TABLE1 in all eight cells (within 11 %, 60 s runs;
# test/test_analysis_paper_lab.py): profile "paper_lab". Found by study: `python -m
# dwmr_stsmc.analysis.study.paper_lab --out DIR --trials 3072` (search seed 0, noise seed 1),
# a seeded evolution strategy over 18 fields, took it as the 564th of 576 candidates. Its
# noise seed matters: 22 of 40 seeds hold every cell within 15 % (README, Robustness).
PAPER_LAB = dict(
    payload=31.1, odom_period=0.0577, command_latency=0.0568, actuator_lag=0.0322,
    disturbance_force=19.4, disturbance_freq=0.498, odom_noise_xy=0.000844,
    odom_noise_theta=0.00283, friction_coulomb=15.9, friction_viscous=3.11,
    start_offset_x=-0.00347, start_offset_y=0.000657, start_offset_theta=0.0182,
    torque_reduction=0.245, wheel_slip=0.000419, odom_radius_error=-0.000562,
    odom_track_error=6.43e-05, seed=1)
