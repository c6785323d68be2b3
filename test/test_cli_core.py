"""`dwmr table` and `dwmr bench core` as a user runs them: the installed console script."""

import json
import re
import subprocess
import sys

import pytest

from dwmr_stsmc.cli.main import SUBCOMMANDS
from dwmr_stsmc.core import paper
from support.paths import ROOT, run_dwmr


@pytest.fixture(scope="module")
def table_json():
    out = run_dwmr("table", "--json")
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_table_json_has_the_issue_layout(table_json):
    for traj in ("C1", "C2"):
        for kind in ("fosmc_bl", "stsmc"):
            cell = table_json[traj][kind]
            assert cell["e_rms"] > 0 and cell["theta_rms"] > 0
    assert set(table_json["profiles"]) == {"nominal", "harsh"}


def test_table_json_reproduces_the_papers_claims(table_json):
    for traj in paper.TRAJECTORIES:
        for key in ("e_rms", "theta_rms"):
            bl, st = table_json[traj]["fosmc_bl"][key], table_json[traj]["stsmc"][key]
            assert abs(bl / paper.TABLE1[traj]["fosmc_bl"][key] - 1) <= 0.15
            assert st <= paper.TABLE1[traj]["stsmc"][key]
            assert bl >= 10 * st


def _readme_table() -> str:
    """The two tables README.md shows as measured with ``dwmr table``."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"Measured with `dwmr table`:\n\n```\n(.*?)```", text, re.S)
    assert block, "README.md has no block of `dwmr table` output"
    return block.group(1).strip()


def test_table_prints_the_figures_the_readme_shows():
    """Table 1's printed digits, both profiles, pinned: the paper's columns, the simulated
    ones, the ratios, BL/ST and the textbook column, as README.md shows them. A change to
    the core that moves any printed digit fails here (``scripts/table1-bits`` tells the
    last bit)."""
    out = run_dwmr("table")
    assert out.returncode == 0, out.stderr
    printed = out.stdout.split("\n\nSTSMC options")[0].strip()
    print(printed)
    assert printed == _readme_table()


def test_bench_core_prints_the_keys():
    out = run_dwmr("bench", "core", "--json", "--steps", "500", "--runs", "1",
                   "--mujoco-runs", "1")
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert figures["controller_step_us"] > 0 and figures["closed_loop_60s_s"] > 0
    assert figures["mujoco_60s_s"] > 0


def test_unknown_profile_is_a_one_line_error():
    out = run_dwmr("table", "--profile", "gentle")
    assert out.returncode != 0
    assert "Traceback" not in out.stderr


def test_gains_reports_26_and_exit_code():
    steady = run_dwmr("gains", "--trajectory", "C2", "--no-ramp-in", "--x-e", "0.005",
                      "--y-e", "0.005", "--theta-e", "0.01", "--wc-dot", "0.02", "--json")
    assert steady.returncode == 0, steady.stderr
    assert json.loads(steady.stdout)["v"]["ok"] is True
    ramp = run_dwmr("gains", "--trajectory", "C2")
    assert ramp.returncode == 3
    assert "does NOT satisfy (26)" in ramp.stdout


def test_help_imports_no_command_module():
    """``dwmr --help`` lists every command without importing one: the registry names the
    modules, and only the command that runs is imported (numpy, rclpy and the rest with it)."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "dwmr_stsmc.cli.main",
                           "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name, _, _ in SUBCOMMANDS:
        assert name in proc.stdout
    imported = {line.rpartition("|")[2].strip() for line in proc.stderr.splitlines()
                if line.startswith("import time:")}
    ours = sorted(m for m in imported if m.startswith("dwmr_stsmc"))
    print(f"dwmr --help imports {len(imported)} modules, of the package: {ours}")
    commands = {module for _, module, _ in SUBCOMMANDS}
    assert not [m for m in ours if m in commands or m.startswith(("dwmr_stsmc.analysis",
                                                                   "dwmr_stsmc.cli.bench"))]
    assert ours and set(ours) <= {"dwmr_stsmc", "dwmr_stsmc.cli", "dwmr_stsmc.core",
                                  "dwmr_stsmc.core.errors"}
    assert "numpy" not in imported
