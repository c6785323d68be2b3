"""The MuJoCo plant through ROS: ``dwmr experiment --plant mujoco`` (the simulator node's
``plant`` parameter) gives the offline MuJoCo run's figures, and its bad input is one line."""

import json

import pytest

from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
from dwmr_stsmc.cli import main as cli
from dwmr_stsmc.core.run_config import RunConfig

DURATION = 10.0  # s of sim time: long enough for the turns that make the tyres creep
TOLERANCE = 1e-6  # the same loop in lockstep: only the bag's rounding stays

pytestmark = pytest.mark.usefixtures("isolated_process")


def test_a_ros_run_on_mujoco_matches_the_offline_mujoco_run(tmp_path):
    spec = RunSpec(RunConfig.of("C2", "stsmc", duration=DURATION), plant="mujoco")
    ros = run_experiment(spec, tmp_path)
    offline = spec.offline_metrics()
    emulated = spec.offline().run().metrics
    for key in ("e_rms", "theta_rms", "e_max"):
        rel = abs(ros[key] - offline[key]) / offline[key]
        print(f"C2 stsmc mujoco {key}: ROS {ros[key]:.6g}, offline {offline[key]:.6g}, "
              f"relative difference {rel:.1e}; emulated {emulated[key]:.6g}")
        assert rel < TOLERANCE, (key, ros[key], offline[key])
        assert abs(emulated[key] / offline[key] - 1.0) > 0.1   # the plant matters
    assert ros["samples"] == offline["samples"] == spec.steps + 1
    assert ros["lockstep_timeouts"] == 0 and ros["plant"] == "mujoco"
    assert (tmp_path / "C2_stsmc_mujoco" / "bag").is_dir()
    print(f"real-time factor {ros['rtf']:.1f}")


def test_experiment_json_on_mujoco_carries_the_offline_mujoco_figures(tmp_path, capsys):
    code = cli.main(["experiment", "--plant", "mujoco", "--trajectory", "C1", "--controller",
                     "fosmc_bl", "--duration", "3", "--out", str(tmp_path), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    row = json.loads(out.out)
    spec = RunSpec(RunConfig.of("C1", "fosmc_bl", duration=3.0), plant="mujoco")
    offline = spec.offline_metrics()
    assert row["core"]["e_rms"] == pytest.approx(offline["e_rms"], rel=TOLERANCE)
    assert row["e_rms"] == pytest.approx(offline["e_rms"], rel=TOLERANCE)


@pytest.mark.parametrize("argv, message", [
    (["--plant", "gazebo"], "unknown plant 'gazebo'"),
    (["--world", "floor.yaml"], "--world needs --plant mujoco"),
    (["--plant", "mujoco", "--world", "missing.yaml"], "cannot read world file"),
], ids=["plant", "world-without-mujoco", "world-missing"])
def test_bad_plant_arguments_are_one_line_errors(tmp_path, capsys, argv, message):
    code = cli.main(["experiment", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 1
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
