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
