"""A study through a real Dask cluster (a ``dask scheduler`` and two ``dask worker``
processes on 127.0.0.1) gives the local pool's rows, bit for bit.

CI starts the cluster in ``.ci/run`` and names it in ``DWMR_DASK_SCHEDULER``; without it the
test starts its own (subprocesses, stopped afterwards). Never skipped.
"""

import json

import pytest

from dwmr_stsmc.analysis.dask_local import cluster_from_env_or_local
from dwmr_stsmc.analysis.study import run_study
from dwmr_stsmc.analysis.study.parse import parse_variant, parse_vary
from dwmr_stsmc.analysis.study.spec import StudySpec

SPEC = StudySpec(trajectories=("C1", "C2"),
                 controllers=(parse_variant("stsmc"), parse_variant("fosmc_bl"),
                              parse_variant("kanayama")),
                 runs=20, duration=5.0, seed=11, chunk=15,
                 vary=(parse_vary("payload=0:100"), parse_vary("odom_period=0.005:0.1"),
                       parse_vary("command_latency=0:0.05"), parse_vary("odom_noise_xy=0:0.002"),
                       parse_vary("actuator_lag=0,0.02")))


@pytest.fixture(scope="module")
def scheduler():
    with cluster_from_env_or_local(2) as address:
        yield address


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("pool")
    run_study(SPEC, out, workers=2, plots=False)
    return out


def test_a_dask_cluster_gives_the_local_pools_rows_bit_for_bit(scheduler, local, tmp_path):
    summary = run_study(SPEC, tmp_path, scheduler=scheduler, plots=False)
    assert summary["backend"].startswith(f"dask ({scheduler}")
    assert summary["chunks"]["computed"] == summary["chunks"]["total"] == 16
    assert (tmp_path / "runs.csv").read_bytes() == (local / "runs.csv").read_bytes()


def test_a_study_interrupted_locally_resumes_on_the_cluster(scheduler, local, tmp_path):
    def stop(done):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(SPEC, tmp_path, workers=1, plots=False, on_chunk=stop)
    summary = run_study(SPEC, tmp_path, scheduler=scheduler, plots=False)
    assert summary["chunks"]["kept"] == 5 and summary["chunks"]["computed"] == 11
    assert (tmp_path / "runs.csv").read_bytes() == (local / "runs.csv").read_bytes()


def test_the_cli_runs_a_study_on_the_cluster(scheduler, tmp_path, capsys):
    from dwmr_stsmc.cli import main as cli
    assert cli.main(["study", "--trajectory", "C2", "--runs", "4", "--duration", "2",
                     "--vary", "payload=0:100", "--scheduler", scheduler, "--json", "--quiet",
                     "--no-plots", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["backend"].startswith("dask") and summary["rows"] == 8


def test_tune_on_the_cluster_finds_the_local_trials(scheduler, tmp_path):
    from dwmr_stsmc.analysis.tune import tune

    kwargs = dict(trajectory="C2", kind="stsmc", trials=6, runs_per_trial=3, duration=2.0,
                  vary=(parse_vary("payload=0:100"),), parallel=3, compare_runs=0)
    tune(out=tmp_path / "local", workers=1, **kwargs)
    cluster = tune(out=tmp_path / "cluster", scheduler=scheduler, **kwargs)
    assert cluster["backend"].startswith("dask")
    assert (tmp_path / "cluster" / "trials.csv").read_text() == \
        (tmp_path / "local" / "trials.csv").read_text()
