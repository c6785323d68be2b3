"""`dwmr bench eval` figures on a tiny scale: the keys are there and mean what they say.

No speed is asserted here (speed targets live in the benchmark command only).
"""

import argparse

import pytest

from dwmr_stsmc.cli.bench.eval import add_arguments, run_bench


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--hours", "0.005", "--cache", str(tmp_path_factory.mktemp("c")),
                              "--recorder-seconds", "1.5", "--rate", "400"])
    return run_bench(args)


def test_bench_reports_the_issue_keys(figures):
    for key in ("eval_1h_s", "eval_vs_rosbags_read", "recorder_dropped", "recorder_cpu_pct"):
        assert key in figures, key


def test_bench_evaluation_finds_the_synthesized_error(figures):
    assert figures["eval_e_rms_error"] < 1e-9 and figures["eval_theta_rms_error"] < 1e-9


def test_bench_rosbags_read_covers_the_same_messages(figures):
    assert figures["messages"] == 2 * (round(0.005 * 3600 / 0.015) + 1)


def test_bench_recorder_recorded_what_was_published(figures):
    assert figures["recorder_published"] > 0
    assert figures["recorder_dropped"] == 0 and figures["recorder_exit_code"] == 0
    assert 0.0 < figures["recorder_cpu_pct"] < 100.0
