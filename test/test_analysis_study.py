"""``dwmr study``: parsing and its one-line errors, sampling and common random numbers, the
outputs (runs.csv/parquet, summary.json, plots, report.md), resume after an interrupt, the
scalar engine's rows, ``--params-file``."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd  # a test requirement (setup.py), so never a skip
import pytest

import dwmr_stsmc.core
from dwmr_stsmc.analysis.study import StudyInterrupted, run_study
from dwmr_stsmc.analysis.study.parse import parse_variant, parse_vary, spec_from_mapping
from dwmr_stsmc.analysis.study.results import SUMMARY_METRICS
from dwmr_stsmc.analysis.study.spec import StudySpec
from dwmr_stsmc.cli import main as cli
from dwmr_stsmc.cli.bench.study import HARSH_CLASS, harsh_class_experiments
from dwmr_stsmc.core.errors import ConfigError
from support.paths import DWMR

# A small study: 2 controllers, 6 robots in each of 2 grid cells, 4 s runs.
SMALL = ["--trajectory", "C1", "--controller", "stsmc", "--controller", "fosmc_bl",
         "--runs", "6", "--duration", "4", "--vary", "payload=0:100",
         "--vary", "odom_period=0.005,0.1", "--seed", "3", "--workers", "1"]


def study(*args: str) -> int:
    return cli.main(["study", *args])


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    assert study(*SMALL, "--out", str(out), "--quiet") == 0
    return out


# --- parsing and one-line errors -----------------------------------------------------

BAD = [
    (["--vary", "paylod=0:10"], "unknown field 'paylod' (did you mean payload?)"),
    (["--vary", "payload=5:5"], "the range is empty"),
    (["--vary", "payload="], "the range is empty"),
    (["--vary", "payload=60:10"], "the range is inverted"),
    (["--vary", "payload=0:150"], "uncertainty.payload = 150.0 is outside [0, 100]"),
    (["--vary", "odom_period=0.05:x"], "needs a number"),
    (["--vary", "payload=0:1", "--vary", "payload=1:2"], None),   # the second wins: fine
    (["--vary", "ramp_in=0:1"], "not a real number; give a grid"),
    (["--vary", "payload=1:2", "--set", "payload=3"], "both set (--set) and varied"),
    (["--set", "mass=-1"], "plant.mass = -1.0 is outside"),
    (["--set", "odom_period=fast"], "needs a number"),
    (["--controller", "stsmc:a_v=0"], "controller.a_v = 0.0 is outside"),
    (["--controller", "stsmc:zz=1"], "unknown field 'zz'"),
    (["--controller", "lqr"], "unknown controller 'lqr'"),
    (["--controller", "stsmc", "--controller", "stsmc"], "given twice"),
    (["--runs", "0"], "--runs must be an integer >= 1"),
    (["--duration", "-3"], "--duration must be finite and > 0"),
    (["--trajectory", "C9"], "C9"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[
    "unknown-field", "empty-range", "no-range", "inverted-range", "outside-field-range",
    "not-a-number", "varied-twice-last-wins", "uniform-bool", "set-and-varied", "set-out-of-range",
    "set-not-a-number", "variant-out-of-range", "variant-unknown-field", "unknown-controller",
    "controller-twice", "no-runs", "negative-duration", "unknown-trajectory"])
def test_bad_input_is_one_line_before_anything_runs(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    argv = ["--runs", "2", "--duration", "1", "--workers", "1", "--no-plots", "--quiet",
            *args, "--out", str(out)]
    code = study(*argv)
    err = capsys.readouterr().err
    if message is None:
        assert code == 0
        return
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dwmr study: error: "), err
    assert message in lines[0]
    assert not out.exists(), "nothing may be written for a bad study"


def test_a_study_needs_an_out_folder(capsys):
    assert study("--runs", "1") == 1
    assert "--out DIR is needed" in capsys.readouterr().err


@pytest.mark.parametrize("text, label, settings", [
    ("stsmc", "stsmc", {}),
    ("fosmc-bl", "fosmc_bl", {}),
    ("stsmc:ff=none", "stsmc:ff=none", {"controller.feedforward": "none"}),
    ("fosmc_bl:ff=reference", "fosmc_bl:ff=reference", {"controller.feedforward_bl": "reference"}),
    ("kanayama:ff=none", "kanayama:ff=none", {"controller.feedforward_kanayama": "none"}),
    ("pure=fosmc_bl:eps_v=0:eps_w=0", "pure", {"controller.eps_v": 0.0, "controller.eps_w": 0.0}),
], ids=["kind", "kind-spelt-with-dash", "stsmc-ff", "fosmc-ff", "kanayama-ff", "labelled"])
def test_controller_variants_parse(text, label, settings):
    v = parse_variant(text)
    assert (v.label, v.settings_dict) == (label, settings)


def test_a_study_file_round_trips():
    spec = StudySpec(trajectories=("C2", "figure8"),
                     controllers=(parse_variant("stsmc"), parse_variant("t=stsmc:a_v=1.5"),
                                  parse_variant("fosmc_bl:ff=reference")),
                     runs=7, duration=12.5, seed=9, profile="harsh",
                     vary=(parse_vary("payload=0:100"), parse_vary("command_latency=0,0.02")),
                     settings=(("uncertainty.actuator_lag", 0.01),))
    assert spec_from_mapping(spec.to_mapping()) == spec


@pytest.mark.parametrize("doc, message", [
    ({"runz": 3}, "unknown key 'runz' (did you mean runs?)"),
    ({"vary": {"payload": "1:0"}}, "inverted"),
    ({"vary": {"payload": {"uniform": [0]}}}, "uniform needs [LO, HI]"),
    ({"runs": "many"}, "runs must be int"),
    ({"controllers": [{"kind": "stsmc", "set": {"a_v": "big"}}]}, "needs a number"),
], ids=["unknown-key", "inverted", "uniform-one-bound", "runs-text", "variant-bad-value"])
def test_a_bad_study_file_is_one_line(doc, message):
    with pytest.raises(ConfigError, match=None) as err:
        spec_from_mapping(doc)
    assert message in str(err.value) and "\n" not in str(err.value)


# --- sampling ------------------------------------------------------------------------

def test_uniform_samples_lie_in_their_range_and_grids_multiply():
    spec = StudySpec(runs=50, vary=(parse_vary("payload=10:20"),
                                    parse_vary("odom_period=0.01,0.05,0.1"),
                                    parse_vary("command_latency=0,0.03")))
    robots = spec.sample()
    assert spec.robots == len(robots) == 50 * 3 * 2
    payload = np.array([r.values["uncertainty.payload"] for r in robots])
    assert payload.min() >= 10.0 and payload.max() < 20.0 and payload.std() > 2.0
    cells = {(r.values["uncertainty.odom_period"], r.values["uncertainty.command_latency"])
             for r in robots}
    assert cells == {(p, c) for p in (0.01, 0.05, 0.1) for c in (0.0, 0.03)}
    assert [r.run for r in robots] == list(range(len(robots)))


def test_every_grid_cell_holds_the_same_sampled_robots():
    spec = StudySpec(runs=5, vary=(parse_vary("payload=0:100"), parse_vary("odom_period=0.01,0.1")))
    robots = spec.sample()
    first, second = robots[:5], robots[5:]
    assert [r.values["uncertainty.payload"] for r in first] == \
        [r.values["uncertainty.payload"] for r in second]
    assert [r.seed for r in first] == [r.seed for r in second]


def test_the_harsh_class_study_samples_the_benchmarks_robots():
    vary = tuple(parse_vary(f"{name}={lo!r}:{hi!r}") for name, lo, hi in HARSH_CLASS)
    spec = StudySpec(trajectories=("C2",), controllers=(parse_variant("stsmc"),), runs=20,
                     duration=60.0, seed=4, vary=vary)
    assert [exp for *_, exp in spec.rows()] == harsh_class_experiments(20, seed=4)


def test_a_fixed_seed_gives_the_same_robots_and_another_seed_others():
    def payloads(seed):
        return [r.values["uncertainty.payload"] for r in
                StudySpec(runs=4, seed=seed, vary=(parse_vary("payload=0:100"),)).sample()]
    assert payloads(1) == payloads(1) and payloads(1) != payloads(2)


# --- common random numbers and the outputs -----------------------------------------

def test_every_controller_sees_the_same_sampled_robots(small):
    runs = pd.read_csv(small / "runs.csv")
    by = {c: g.set_index("run")[["trajectory", "seed", "payload", "odom_period"]]
          for c, g in runs.groupby("controller")}
    assert set(by) == {"stsmc", "fosmc_bl"}
    assert by["stsmc"].equals(by["fosmc_bl"])
    assert runs["seed"].nunique() == 6   # one noise seed per sampled robot, in both cells


def test_runs_csv_has_the_documented_columns_for_pandas(small):
    runs = pd.read_csv(small / "runs.csv")
    assert list(runs.columns[:6]) == ["run", "controller", "trajectory", "seed", "payload",
                                      "odom_period"]
    for metric in ("e_rms", "theta_rms", "e_ss", "e_max", "settling_s", "tv_v", "tv_w",
                   "chatter_power_w", "effort_w_rms", "torque_saturated_s", "diverged"):
        assert metric in runs.columns, metric
    assert len(runs) == 2 * 12
    assert runs["diverged"].dtype == bool and runs["e_rms"].dtype == float


def test_runs_parquet_holds_the_same_rows(small):
    pytest.importorskip("pyarrow")     # optional: runs.parquet is written only with it
    csv, parquet = pd.read_csv(small / "runs.csv"), pd.read_parquet(small / "runs.parquet")
    assert list(parquet.columns) == list(csv.columns)
    assert np.array_equal(parquet["e_rms"].to_numpy(), csv["e_rms"].to_numpy())


def test_summary_json_has_the_issue_keys(small):
    summary = json.loads((small / "summary.json").read_text())
    assert summary["runs"] == 12 and summary["backend"] == "inline" and summary["wall_s"] > 0
    for label in ("stsmc", "fosmc_bl"):
        entry = summary["controllers"][label]
        for metric in ("e_rms", "theta_rms", "tv_w"):
            assert set(entry[metric]) >= {"median", "p95", "max"}
            assert entry[metric]["median"] <= entry[metric]["p95"] <= entry[metric]["max"]
        assert isinstance(entry["diverged"], int)
        assert set(SUMMARY_METRICS) <= set(entry)
    assert summary["grid"]["odom_period"]["C1"]["fosmc_bl"]["breaks_at"] == 0.005


def test_json_on_stdout_is_the_summary(tmp_path, capsys):
    out = tmp_path / "s"
    assert study(*SMALL, "--out", str(out), "--json", "--quiet", "--no-plots") == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out / "summary.json").read_text())


def test_the_plots_and_the_report_exist(small):
    for name in ("dist_e_rms.png", "dist_tv_w.png", "dist_chatter_power_w.png",
                 "vs_payload_C1.png", "vs_odom_period_C1.png", "worst_e.png"):
        data = (small / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000, name
    report = (small / "report.md").read_text()
    assert "dwmr study study.yaml" in report and "![worst_e.png](worst_e.png)" in report
    assert "| C1 | stsmc |" in report


def test_the_worst_run_is_the_one_with_the_largest_e_rms(small):
    runs = pd.read_csv(small / "runs.csv")
    summary = json.loads((small / "summary.json").read_text())
    for label, group in runs.groupby("controller"):
        worst = summary["worst"]["C1"][label]
        assert worst["run"] == int(group.loc[group["e_rms"].idxmax(), "run"])


def test_study_yaml_reproduces_the_study(small, tmp_path, capsys):
    again = tmp_path / "again"
    assert study(str(small / "study.yaml"), "--out", str(again), "--quiet", "--no-plots",
                 "--workers", "1") == 0
    assert (again / "runs.csv").read_bytes() == (small / "runs.csv").read_bytes()


# --- resume --------------------------------------------------------------------------

def resume_spec(**changes) -> StudySpec:
    base = dict(trajectories=("C1",), controllers=(parse_variant("stsmc"),), runs=10,
                duration=2.0, vary=(parse_vary("payload=0:100"),), chunk=2)
    return StudySpec(**{**base, **changes})


def test_an_interrupted_study_keeps_its_chunks_and_a_rerun_computes_only_the_rest(tmp_path):
    out = tmp_path / "r"

    def stop_after_three(done):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(StudyInterrupted, match="3 of 5 chunks are stored"):
        run_study(resume_spec(), out, workers=1, on_chunk=stop_after_three, plots=False)
    assert len(list((out / "chunks").glob("*.json"))) == 3
    resumed = run_study(resume_spec(), out, workers=1, plots=False)
    assert resumed["chunks"] == {"total": 5, "computed": 2, "kept": 3, "runs_per_chunk": 2}
    fresh = tmp_path / "fresh"
    run_study(resume_spec(), fresh, workers=1, plots=False)
    assert (out / "runs.csv").read_bytes() == (fresh / "runs.csv").read_bytes()


def test_a_changed_configuration_reuses_no_chunk(tmp_path):
    out = tmp_path / "c"
    run_study(resume_spec(), out, workers=1, plots=False)
    changed = run_study(resume_spec(duration=2.5), out, workers=1, plots=False, overwrite=True)
    assert changed["chunks"]["kept"] == 0
    reseeded = run_study(resume_spec(seed=1), out, workers=1, plots=False, overwrite=True)
    assert reseeded["chunks"]["kept"] == 0


def test_a_truncated_chunk_file_is_computed_again(tmp_path):
    out = tmp_path / "t"
    run_study(resume_spec(), out, workers=1, plots=False)
    victim = sorted((out / "chunks").glob("*.json"))[0]
    victim.write_text(victim.read_text()[:40])
    again = run_study(resume_spec(), out, workers=1, plots=False)
    assert again["chunks"]["computed"] == 1


def test_ctrl_c_stops_a_running_study_which_resumes(tmp_path):
    """A real SIGINT to `dwmr study` on a 2-process pool: exit 130 with what was kept;
    the rerun computes the rest and gives the rows of an uninterrupted study."""
    out = tmp_path / "ctrl-c"
    # 60 one-run chunks of 10 s: seconds of work, so the signal finds the study running
    # even on a loaded machine.
    args = [DWMR, "study", "--trajectory", "C1", "--controller", "stsmc", "--runs", "60",
            "--duration", "10", "--chunk", "1", "--vary", "payload=0:100", "--workers", "2",
            "--no-plots", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(out.glob("chunks/*.json"))) < 3:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    kept = len(list(out.glob("chunks/*.json")))
    assert proc.returncode == 130, err
    assert "chunks are stored" in err and "Traceback" not in err, err
    assert 3 <= kept < 60
    done = subprocess.run(args + ["--json", "--quiet"], capture_output=True, text=True,
                          check=True)
    summary = json.loads(done.stdout)
    assert summary["chunks"]["kept"] == kept and summary["chunks"]["computed"] == 60 - kept
    fresh = tmp_path / "fresh"    # in one chunk: any split gives the same bits
    run_study(StudySpec(trajectories=("C1",), controllers=(parse_variant("stsmc"),), runs=60,
                        duration=10.0, vary=(parse_vary("payload=0:100"),), chunk=60),
              fresh, workers=1, plots=False)
    assert (out / "runs.csv").read_bytes() == (fresh / "runs.csv").read_bytes()


def test_progress_reports_runs_rate_and_time_left(tmp_path):
    import io

    stream = io.StringIO()
    run_study(resume_spec(), tmp_path / "p", workers=1, plots=False, progress=stream)
    last = stream.getvalue().strip().splitlines()[-1]
    assert last.startswith("study: 10/10 runs, ") and "runs/s" in last and "s left" in last


# --- engines -------------------------------------------------------------------------

def test_the_scalar_engine_gives_the_batch_engines_rows(tmp_path):
    spec = dict(trajectories=("C2",), runs=3, duration=3.0,
                controllers=(parse_variant("stsmc"), parse_variant("fosmc_bl:eps_w=0"),
                             parse_variant("kanayama:ff=none")),
                vary=(parse_vary("payload=0:100"), parse_vary("command_latency=0:0.05"),
                      parse_vary("odom_noise_xy=0:0.002")))
    run_study(StudySpec(**spec), tmp_path / "batch", workers=1, plots=False)
    run_study(StudySpec(**spec, engine="scalar"), tmp_path / "scalar", workers=1, plots=False)
    assert (tmp_path / "batch" / "runs.csv").read_bytes() == \
        (tmp_path / "scalar" / "runs.csv").read_bytes()


def test_the_pool_gives_the_inline_rows(tmp_path):
    spec = resume_spec(runs=8)
    run_study(spec, tmp_path / "inline", workers=1, plots=False)
    summary = run_study(spec, tmp_path / "pool", workers=2, plots=False)
    assert summary["backend"] == "pool (2 processes)"
    assert (tmp_path / "inline" / "runs.csv").read_bytes() == \
        (tmp_path / "pool" / "runs.csv").read_bytes()


def test_a_worker_with_other_core_code_is_refused():
    from dwmr_stsmc.analysis.batch_pool import BackendError, _checked

    with pytest.raises(BackendError, match="other dwmr_stsmc core code"):
        _checked({"code": "0" * 16, "metrics": ()})


def test_the_code_tag_covers_every_module_of_the_core_and_its_subpackages():
    """A result depends on every module of the core: one left out of the tag (a module
    moved into a subpackage) would let a study reuse chunks computed by other code."""
    from dwmr_stsmc.analysis.batch_pool import code_files

    core = Path(dwmr_stsmc.core.__file__).parent
    covered = set(code_files())
    missing = sorted(str(p.relative_to(core)) for p in core.rglob("*.py") if p not in covered)
    assert not missing, f"modules of the core outside the code tag: {missing}"
    assert any(p.parent.name == "batch" for p in covered)
    assert any(p.parent.name == "timeparam" for p in covered)


def test_no_scheduler_at_the_address_is_one_line(tmp_path, capsys):
    code = study("--runs", "1", "--duration", "1", "--scheduler", "tcp://127.0.0.1:9",
                 "--out", str(tmp_path / "x"), "--quiet")
    err = capsys.readouterr().err.strip()
    assert code == 1 and err.startswith("dwmr study: error: no Dask scheduler at "
                                        "tcp://127.0.0.1:9") and "\n" not in err


# --- params files ----------------------------------------------------------------------

def test_a_params_file_sets_the_controllers_gains(tmp_path):
    from argparse import Namespace

    from dwmr_stsmc.cli.options import settings_from_args

    path = tmp_path / "gains.yaml"
    path.write_text("controller:\n  ros__parameters:\n    controller: stsmc\n    a_v: 1.5\n"
                    "    b_w: 0.2\n    period: 0.02\n    odom_timeout: 0.3\n"
                    "/**:\n  ros__parameters:\n    k2: 4\n")
    got = settings_from_args(Namespace(params_file=str(path), param=["k3=3"],
                                       settings=["a_v=1.6"]))
    assert got == {"controller.a_v": 1.6, "controller.b_w": 0.2, "run.control_period": 0.02,
                   "controller.k2": 4.0, "controller.k3": 3.0}


@pytest.mark.parametrize("text, message", [
    ("controller:\n  ros__parameters:\n    a_vv: 1.0\n",
     "unknown controller parameter 'a_vv' (did you mean a_v?)"),
    ("controller:\n  ros__parameters:\n    a_v: -1.0\n", "a_v = -1.0 is outside"),
    ("controller:\n  ros__parameters:\n    feedforward: both\n", "feedforward must be one of"),
    ("controller:\n  ros__parameters:\n    odom_timeout: soon\n", "odom_timeout must be a number"),
    ("simulator:\n  ros__parameters:\n    mass: 100.0\n", "no section for the controller node"),
    ("controller: [1, 2\n", "invalid YAML"),
], ids=["unknown-name", "out-of-range", "bad-choice", "bad-node-parameter", "no-controller-section",
        "broken-yaml"])
def test_a_bad_params_file_is_one_line(tmp_path, capsys, text, message):
    path = tmp_path / "gains.yaml"
    path.write_text(text)
    code = study("--params-file", str(path), "--runs", "1", "--out", str(tmp_path / "o"))
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err and message in err, err
    assert not (tmp_path / "o").exists()


def test_table_reads_a_params_file(tmp_path, capsys):
    path = tmp_path / "gains.yaml"
    path.write_text("controller:\n  ros__parameters:\n    a_v: 0.9\n")
    assert cli.main(["table", "--json", "--profile", "nominal", "--duration", "3",
                     "--params-file", str(path)]) == 0
    with_file = json.loads(capsys.readouterr().out)
    assert cli.main(["table", "--json", "--profile", "nominal", "--duration", "3",
                     "--set", "a_v=0.9"]) == 0
    assert json.loads(capsys.readouterr().out)["C1"] == with_file["C1"]


def test_the_dwmr_command_loads_no_cluster_optimiser_or_plotting_library():
    """Building any subcommand's parser (its ``--help``) loads none of the heavy libraries
    of the study and the tuner: they load only when they run."""
    code = ("import sys, dwmr_stsmc.cli.main; cli = dwmr_stsmc.cli.main; "
            "[cli.build_parser([name]) for name, _, _ in cli.SUBCOMMANDS]; "
            "print(','.join(sorted(m for m in ('distributed', 'dask', 'optuna', 'matplotlib', "
            "'pyarrow', 'pandas', 'rclpy') if m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


def test_experiment_reads_a_params_file_before_anything_starts(tmp_path):
    from dwmr_stsmc.cli.experiment import specs_from_args

    path = tmp_path / "gains.yaml"
    path.write_text("controller:\n  ros__parameters:\n    a_w: 0.8\n    k2: 4.0\n")
    parser = __import__("argparse").ArgumentParser()
    from dwmr_stsmc.cli import experiment
    experiment.add_arguments(parser)
    specs = specs_from_args(parser.parse_args(["--trajectory", "C1", "--controller", "stsmc",
                                               "--params-file", str(path)]))
    assert (specs[0].experiment.gains.a_w, specs[0].experiment.gains.k2) == (0.8, 4.0)
