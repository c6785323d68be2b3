"""`dwmr experiment --trajectory path.csv` with an untimed x,y CSV (issue 11): the path with
straight runs, 90-degree corners and a cusp is time-parameterised and followed through the
nodes (simulator, reference, controller, recorder in lockstep) to rest within the goal
tolerance, the limits held, millimetres from the reference throughout."""

import json
import math
from pathlib import Path

import numpy as np

from dwmr_stsmc.analysis.evaluate import load_run
from dwmr_stsmc.core.timeparam import Limits, load_path
from support.paths import TEST_PATH, run_dwmr


def test_experiment_follows_an_untimed_csv_to_rest(tmp_path):
    out = run_dwmr("experiment", "--trajectory", TEST_PATH, "--controller", "stsmc",
                   "--duration", "36", "--out", tmp_path, "--json")
    assert out.returncode == 0, out.stderr[-3000:]
    row = json.loads(out.stdout)
    traj = load_path(TEST_PATH, Limits())          # dwmr experiment's defaults: v 0.5, a 0.5
    end = traj.sample(traj.end)
    run = load_run(row["bag"], odom_topic="ground_truth", reference_topic="reference_sample",
                   cmd_source="controller_state")
    dist = math.hypot(run.x[-1] - end.x, run.y[-1] - end.y)
    dth = abs(math.remainder(run.theta[-1] - end.theta, 2 * math.pi))
    dt = np.diff(run.cmd_t)
    print(f"corners_cusp.csv through ROS: {traj.duration:.2f} s path, e_rms "
          f"{row['e_rms'] * 1e3:.3f} mm (core {row['core']['e_rms'] * 1e3:.3f} mm), e_max "
          f"{row['e_max'] * 1e3:.3f} mm, theta_rms {row['theta_rms']:.5f} rad; at the end "
          f"{dist * 1e3:.2f} mm / {dth:.4f} rad from the last pose; |v_cmd| max "
          f"{np.abs(run.v_cmd).max():.3f} m/s; run folder {Path(row['out']).name}")
    assert Path(row["out"]).name == "corners_cusp_stsmc"
    assert row["e_max"] < 0.01
    # The offline core has no goal check: it goes on closing the last 0.1 mm after the end,
    # where the controller commands zero within the goal tolerance and the robot coasts a
    # few millimetres (its velocity loop decays slowly): millimetres apart, not more.
    assert row["e_rms"] < 0.003 and row["core"]["e_rms"] < 0.001
    assert dist < 0.05 and dth < 0.1                        # the goal tolerance
    assert np.abs(run.v_cmd[-20:]).max() == 0.0             # at rest, zero commands
    assert np.abs(run.v_cmd).max() <= 0.5 * 1.1     # v_max of the reference, + the feedback
    assert np.all(dt > 0)
