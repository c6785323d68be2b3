"""``dwmr tune``: a few trials write a gains.yaml the controller node takes, a trial that
violates condition (26) is pruned before it runs, the journal continues a study."""

import csv
import json

import pytest
import yaml

from dwmr_stsmc.analysis.study.parse import parse_vary
from dwmr_stsmc.analysis.tune import ENVELOPE, tune
from dwmr_stsmc.cli import main as cli
from dwmr_stsmc.core.controllers import PARAMETERS, gains_for
from dwmr_stsmc.core.gains import check_gains, estimate_bounds
from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS, controller_config

# b_w far below C_w on C2's envelope: (26) fails on the w channel.
VIOLATING = {"k1": 1.0, "k2": 5.0, "k3": 2.0, "a_v": 0.7, "b_v": 0.1, "a_w": 0.5, "b_w": 0.011}


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    summary = tune(trajectory="C2", kind="stsmc", trials=6, runs_per_trial=3, out=out,
                   vary=(parse_vary("payload=0:100"), parse_vary("odom_period=0.005:0.1")),
                   duration=3.0, parallel=3, workers=1, compare_runs=4, enqueue=[VIOLATING])
    return out, summary


def trials(out):
    with open(out / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_the_gains_file_is_what_the_controller_node_takes(tuned):
    out, summary = tuned
    values = yaml.safe_load((out / "gains.yaml").read_text())["controller"]["ros__parameters"]
    assert set(values) <= set(CONTROLLER_NODE_PARAMETERS) | set(PARAMETERS)
    assert values["controller"] == "stsmc"
    record = gains_for("stsmc", {})
    assert set(values) - {"controller"} == set(vars(record)), "every gain of the kind"
    config = controller_config(values)          # the node's own check of a parameter set
    for name, value in summary["best"]["params"].items():
        assert config.gain_dict[name] == value == values[name]


def test_a_trial_that_violates_condition_26_is_pruned_before_it_runs(tuned):
    out, _ = tuned
    rows = trials(out)
    given = [r for r in rows if r["origin"] == "given"]
    assert len(given) == 1 and given[0]["state"] == "PRUNED"
    assert given[0]["pruned"].startswith("condition (26): w: b >= ")
    assert given[0]["e_rms_p95"] == "", "a pruned trial runs nothing"
    vb, wb = estimate_bounds(make_trajectory("C2", ramp_in=False), k1=1.0, k2=5.0, k3=2.0,
                             envelope=ENVELOPE, times=[0.0])
    assert not check_gains(0.7, 0.1, 0.5, 0.011, vb, wb)["w"].ok


def test_the_papers_gains_are_the_first_trial_and_satisfy_26(tuned):
    out, summary = tuned
    first = trials(out)[0]
    assert first["origin"] == "paper" and first["state"] == "COMPLETE"
    assert summary["paper"]["number"] == 0 and summary["best"]["value"] <= summary["paper"]["value"]


def test_the_tuned_gains_are_compared_with_the_papers_on_fresh_robots(tuned):
    out, summary = tuned
    compare = json.loads((out / "compare" / "summary.json").read_text())
    assert set(compare["controllers"]) == {"paper", "tuned"} and compare["runs"] == 4
    assert compare["config"]["seed"] == 1, "other robots than the validation set (seed 0)"
    assert summary["compare"]["paper"]["e_rms"] == compare["controllers"]["paper"]["e_rms"]


def test_a_rerun_continues_the_journals_study(tuned, tmp_path):
    out, summary = tuned
    again = tune(trajectory="C2", kind="stsmc", trials=6, runs_per_trial=3, out=out,
                 vary=(parse_vary("payload=0:100"), parse_vary("odom_period=0.005:0.1")),
                 duration=3.0, parallel=3, workers=1, compare_runs=0)
    assert again["study"] == summary["study"] and again["trials"] == summary["trials"]
    assert again["best"] == summary["best"]


def test_dwmr_study_reads_the_gains_file(tuned, tmp_path, capsys):
    out, summary = tuned
    assert cli.main(["study", "--trajectory", "C2", "--controller", "stsmc", "--runs", "2",
                     "--duration", "2", "--params-file", str(out / "gains.yaml"),
                     "--workers", "1", "--no-plots", "--quiet", "--out", str(tmp_path)]) == 0
    written = yaml.safe_load((tmp_path / "study.yaml").read_text())
    for name, value in summary["best"]["params"].items():
        assert written["set"][name] == value


@pytest.mark.parametrize("args, message", [
    (["--trials", "0"], "--trials must be an integer >= 1"),
    (["--controller", "pid"], "unknown controller 'pid'"),
    (["--vary", "payload=9:1"], "inverted"),
    (["--weight", "-1"], "--weight must be finite and >= 0"),
    (["--set", "a_v=1", "--set", "b_v=1", "--set", "a_w=1", "--set", "b_w=1", "--set", "k1=1",
      "--set", "k2=1", "--set", "k3=1"], "nothing to tune"),
], ids=["no-trials", "unknown-controller", "inverted-range", "negative-weight", "all-fixed"])
def test_bad_tune_input_is_one_line(tmp_path, capsys, args, message):
    code = cli.main(["tune", "--out", str(tmp_path / "t"), "--runs-per-trial", "1",
                     "--duration", "1", *args])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err and message in err, err
    assert not (tmp_path / "t").exists()


def test_gains_violating_26_raise_trial_pruned():
    import optuna

    from dwmr_stsmc.analysis.tune import _Samples, prune_unless_26
    from dwmr_stsmc.core.run_config import RunConfig

    samples = _Samples(make_trajectory("C2", ramp_in=False), [0.0, 10.0])
    bad = RunConfig.of("C2", "stsmc",
                        settings={f"controller.{k}": v for k, v in VIOLATING.items()})
    with pytest.raises(optuna.TrialPruned, match=r"condition \(26\): w: b >= 0\.01"):
        prune_unless_26(bad, samples)
    prune_unless_26(RunConfig.of("C2", "stsmc"), samples)     # the paper's gains pass
    prune_unless_26(RunConfig.of("C2", "fosmc_bl"), samples)  # no condition for the baselines
