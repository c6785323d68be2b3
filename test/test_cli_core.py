"""`dwmr table` and `dwmr bench core` as a user runs them: the installed console script."""

import json

import pytest

from dwmr_stsmc.core import paper
from support.paths import run_dwmr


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


def test_table_text_prints_paper_and_ratio_columns():
    out = run_dwmr("table", "--profile", "nominal", "--duration", "20")
    assert out.returncode == 0, out.stderr
    assert "paper BL" in out.stdout and "ratio" in out.stdout and "textbook" in out.stdout
    assert "0.6785" in out.stdout


def test_bench_core_prints_the_keys():
    out = run_dwmr("bench", "core", "--json", "--steps", "500", "--runs", "1")
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert figures["controller_step_us"] > 0 and figures["closed_loop_60s_s"] > 0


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
