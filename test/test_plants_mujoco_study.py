"""``dwmr study --plant mujoco``: sampled robots on the MuJoCo plant, one run a task through
the process pool; each row is that run's offline MuJoCo figures, and bad input is one line."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from dwmr_stsmc.analysis.study import run_study
from dwmr_stsmc.analysis.study.parse import spec_from_mapping
from dwmr_stsmc.cli import main as cli
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.plants import run
from dwmr_stsmc.plants.mujoco import World

WORLD = {"ramp_angle": 4.0, "ramp_x": 2.0, "patch_size": 2.0, "patch_x": 0.8,
         "patch_y": 0.3, "patch_friction": 0.2}
STUDY = {"trajectories": ["C1"], "controllers": ["stsmc", "fosmc_bl"], "runs": 3,
         "duration": 4.0, "seed": 5, "vary": {"payload": {"uniform": [0.0, 100.0]}},
         "plant": "mujoco", "world": WORLD}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    spec = spec_from_mapping(STUDY)
    out = tmp_path_factory.mktemp("mujoco-study")
    summary = run_study(spec, out, workers=2, plots=True)
    return spec, out, summary


def test_each_row_is_its_runs_offline_mujoco_figures(study):
    spec, out, summary = study
    rows = pd.read_csv(out / "runs.csv")
    robots = spec.robots_sampled()
    experiments = spec.experiments(robots, 0, spec.total)
    assert len(rows) == len(experiments) == 6
    floor = World(**WORLD)
    for i, exp in enumerate(experiments):
        metrics = run(exp, "mujoco", floor).metrics
        for key in ("e_rms", "theta_rms", "odom_drift_m"):
            assert rows[key][i] == metrics[key], (i, key)
    # the sampled payloads reach the MuJoCo model, and the world matters
    assert len(set(np.round(rows["payload"], 6))) == 3
    flat = run(experiments[0], "mujoco").metrics
    assert flat["e_rms"] != rows["e_rms"][0]
    assert summary["engine"] == "mujoco" and summary["plant"] == "mujoco"
    assert summary["chunks"]["runs_per_chunk"] == 1 and summary["chunks"]["total"] == 6
    assert (out / "report.md").exists() and (out / "worst_e.png").exists()


def test_the_study_file_keeps_the_plant_and_the_world_and_a_rerun_keeps_every_chunk(study,
                                                                                   capsys):
    spec, out, _ = study
    assert cli.main(["study", str(out / "study.yaml"), "--json", "--quiet",
                     "--no-plots"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["plant"] == "mujoco"
    assert summary["chunks"]["kept"] == summary["chunks"]["total"] == 6


@pytest.mark.parametrize("doc, message", [
    ({"plant": "gazebo"}, "unknown plant 'gazebo'"),
    ({"plant": "mujoco", "world": {"floor_friction": -1.0}}, "world floor_friction"),
    ({"plant": "mujoco", "world": {"ramp_angle": 30.0}}, "ramp_angle"),
    ({"plant": "mujoco", "world": {"floor_fricton": 1.0}}, "floor_fricton"),
    ({"plant": "emulated", "world": {"floor_friction": 0.5}}, "a world needs plant: mujoco"),
    ({"plant": "mujoco", "engine": "scalar"}, "--engine scalar is the emulated plant's"),
], ids=["plant", "negative-friction", "steep-ramp", "unknown-field", "world-emulated",
        "engine"])
def test_a_bad_plant_or_world_is_one_line(doc, message, tmp_path, capsys):
    with pytest.raises(ConfigError, match=message):
        spec_from_mapping({**STUDY, **doc})
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump({**STUDY, **doc, "out": "out"}))
    assert cli.main(["study", str(path), "--quiet"]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dwmr study: error: ") and message in lines[0]
    assert not (tmp_path / "out").exists()
