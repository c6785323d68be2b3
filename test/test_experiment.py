"""``dwmr experiment``: the closed loop through ROS (three node processes, sim time, lockstep)
gives the offline core's figures, and the command behaves."""

import json

import numpy as np
import pytest

from dwmr_stsmc.rosenv import isolate_this_process
from dwmr_stsmc.tools import cli
from dwmr_stsmc.tools.experiment import RunSpec, run_experiment

DURATION = 20.0  # s of sim time per run: short for CI, long enough for the steady state
TOLERANCE = 0.02  # issue 3: within 2 % of the offline core


@pytest.fixture(scope="module", autouse=True)
def _isolated():
    isolate_this_process()


@pytest.mark.parametrize("controller", ["stsmc", "fosmc_bl"])
@pytest.mark.parametrize("trajectory", ["C1", "C2"])
def test_ros_run_matches_the_offline_core(tmp_path, trajectory, controller):
    spec = RunSpec(trajectory, controller, duration=DURATION)
    ros = run_experiment(spec, tmp_path)
    core = spec.offline().run().metrics
    for key in ("e_rms", "theta_rms", "e_ss", "theta_ss", "e_max"):
        rel = abs(ros[key] - core[key]) / core[key]
        print(f"{trajectory} {controller} {key}: ROS {ros[key]:.6g}, core {core[key]:.6g}, "
              f"relative difference {rel:.1e}")
        assert rel < TOLERANCE, (key, ros[key], core[key])
    assert ros["samples"] == core["samples"] == spec.steps + 1
    assert ros["lockstep_timeouts"] == 0
    assert ros["exit_codes"] == {"controller": 0, "reference": 0, "simulator": 0,
                                 "recorder": 0}
    print(f"real-time factor {ros['rtf']:.1f}")


def test_command_prints_json_figures(tmp_path, capsys):
    code = cli.main(["experiment", "--trajectory", "C2", "--controller", "kanayama",
                     "--duration", "3", "--out", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["trajectory"] == "C2" and out["controller"] == "kanayama"
    assert out["e_rms"] > 0 and out["theta_rms"] > 0 and out["core"]["e_rms"] > 0
    assert (tmp_path / "C2_kanayama" / "figures.json").is_file()
    assert (tmp_path / "C2_kanayama" / "bag" / "metadata.yaml").is_file()
    assert (tmp_path / "plots" / "C2_kanayama_errors.png").is_file()
    assert (tmp_path / "C2_kanayama" / "logs" / "controller.log").is_file()


@pytest.mark.parametrize("argv, message", [
    (["--controller", "pid"], "unknown controller 'pid'"),
    (["--trajectory", "spiral"], "unknown trajectory 'spiral'"),
    (["--duration", "0"], "--duration must be > 0"),
    (["--param", "k9=1"], "--param needs NAME=VALUE"),
], ids=["controller", "trajectory", "duration", "param"])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, argv, message):
    code = cli.main(["experiment", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 1
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
