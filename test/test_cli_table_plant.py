"""`dwmr table --plant mujoco`: Table 1 on the MuJoCo plant beside the emulation's, as a user
runs it, and its errors, each one line."""

import json
import subprocess
import sys

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.core import paper
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.plants import run
from support.paths import run_dwmr


def test_table_on_mujoco_is_the_offline_mujoco_run_beside_the_emulated_one():
    out = run_dwmr("table", "--plant", "mujoco", "--profile", "nominal", "--duration", "3",
                   "--json")
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    assert table["plant"] == "mujoco"
    for traj in paper.TRAJECTORIES:
        for kind in paper.CONTROLLERS:
            config = RunConfig.of(traj, kind, "nominal", 3.0)
            mujoco, emulated = run(config, "mujoco").metrics, config.run().metrics
            assert table["profiles"]["nominal"][traj][kind] == json.loads(dumps(mujoco))
            assert table["emulated"]["nominal"][traj][kind] == json.loads(dumps(emulated))
            assert mujoco["e_rms"] != emulated["e_rms"]


def test_table_on_mujoco_prints_both_plants_and_the_drift():
    out = run_dwmr("table", "--plant", "mujoco", "--profile", "nominal", "--duration", "2")
    assert out.returncode == 0, out.stderr
    head = out.stdout.splitlines()[1].split()
    assert head[2:6] == ["paper", "BL", "emu", "BL"] and "muj/emu" in head
    assert "odometry's drift from the truth" in out.stdout


def _one_line_error(out, *words):
    assert out.returncode == 1, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for word in words:
        assert word in lines[0], lines[0]


def test_an_unknown_plant_is_a_one_line_error():
    _one_line_error(run_dwmr("table", "--plant", "gazebo"), "plant 'gazebo'", "mujoco")


def test_a_bad_world_file_is_a_one_line_error_naming_the_field(tmp_path):
    wet = tmp_path / "wet.yaml"
    wet.write_text("floor_friction: -0.3\n")
    _one_line_error(run_dwmr("table", "--plant", "mujoco", "--world", wet), "floor_friction")
    steep = tmp_path / "steep.yaml"
    steep.write_text("ramp_angle: 25\n")
    _one_line_error(run_dwmr("table", "--plant", "mujoco", "--world", steep), "ramp_angle")
    _one_line_error(run_dwmr("table", "--world", wet), "--plant mujoco")


WITHOUT_MUJOCO = """
import sys
sys.modules['mujoco'] = None   # as on a machine without the extra: `import mujoco` fails
from dwmr_stsmc.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def test_without_mujoco_the_table_names_the_extra_and_the_emulated_table_runs():
    def dwmr(*args):
        return subprocess.run([sys.executable, "-c", WITHOUT_MUJOCO, *args],
                              capture_output=True, text=True, timeout=120)

    _one_line_error(dwmr("table", "--plant", "mujoco", "--duration", "1"), "'mujoco'",
                    ".[mujoco]")
    emulated = dwmr("table", "--profile", "nominal", "--duration", "1")
    assert emulated.returncode == 0, emulated.stderr
    assert "Table 1, simulated Powerbot" in emulated.stdout
