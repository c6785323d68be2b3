"""Every ``--json`` of ``dwmr`` and every ``.json`` file it writes is strict JSON: a figure
that is not a finite number is ``null``, never ``NaN`` or ``Infinity`` (which Python's
``json`` writes and other readers refuse).

Each command with ``--json`` runs once, on small inputs (synthetic bags, a 1.5 s run through
ROS, studies of a few one-second runs), and its output and files are read back by a parser
that refuses ``NaN`` and ``Infinity``. Some of the figures are not finite on purpose: a bag
without commands has no chattering index, a run that does not diverge has no divergence
time, the default gains on C1's ramp-in need an infinite ``a``.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.testing.synthetic_bags import synthesize_closed_loop, synthesize_run
from support.bags import write_odometry
from support.paths import TEST_PATH

pytestmark = pytest.mark.usefixtures("isolated_process")    # dwmr experiment's nodes


def refuse(constant: str):
    raise ValueError(f"{constant} is not JSON")


def strict(text: str):
    """``text`` parsed as JSON, refusing ``NaN``, ``Infinity`` and ``-Infinity``."""
    return json.loads(text, parse_constant=refuse)


def test_the_strict_parser_refuses_what_python_writes_for_nan():
    assert strict('{"a": null}') == {"a": None}
    for text in ('{"a": NaN}', '[Infinity]', '[-Infinity]'):
        with pytest.raises(ValueError, match="is not JSON"):
            strict(text)


STUDY = ["--trajectory", "C1", "--controller", "stsmc", "--duration", "1",
         "--vary", "payload=0:50", "--workers", "1", "--quiet"]
# (command, argv with {x} for the inputs' folder, exit code)
CASES = {
    "table": (["table", "--json", "--duration", "2", "--profile", "nominal"], 0),
    "fields": (["fields", "--json"], 0),
    "gains": (["gains", "--json"], 3),             # C1's ramp-in: (26) does not hold
    "timeparam": (["timeparam", str(TEST_PATH), "--v-max", "0.8", "--a-max", "0.5",
                   "--w-max", "1.0", "--a-lat-max", "0.5", "--json"], 0),
    "experiment": (["experiment", "--trajectory", "C1", "--controller", "stsmc",
                    "--duration", "1.5", "--no-plots", "--out", "{x}/experiment", "--json"], 0),
    "eval": (["eval", "{x}/run", "{x}/no_commands", "--json"], 0),
    "replay": (["replay", "{x}/closed_loop", "--controller", "stsmc", "--json"], 0),
    "repair": (["repair", "{x}/killed", "--json"], 0),
    "bench-core": (["bench", "core", "--json", "--steps", "100", "--runs", "1",
                    "--mujoco-runs", "1"], 0),
    "bench-study": (["bench", "study", "--json", "--runs", "4", "--duration", "1",
                     "--scalar-sample", "1", "--repeat", "1", "--workers", "1", "--no-dask"], 0),
    "bench-eval": (["bench", "eval", "--json", "--hours", "0.002", "--recorder-seconds", "0",
                    "--cache", "{x}/bench_cache"], 0),
    "study": (["study", *STUDY, "--runs", "4", "--no-plots", "--out", "{x}/study", "--json"], 0),
    "tune": (["tune", *STUDY[:6], "--trials", "2", "--runs-per-trial", "2", "--parallel", "2",
              "--compare-runs", "2", "--workers", "1", "--quiet", "--out", "{x}/tune",
              "--json"], 0),
}


def _run(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = dwmr(argv)
    return code, out.getvalue()


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """``{case: (exit code, stdout)}`` of every case, and the inputs' folder."""
    x = tmp_path_factory.mktemp("json")
    synthesize_run(x / "run", duration=3.0)
    synthesize_run(x / "no_commands", duration=3.0, cmd_topic=None)
    synthesize_closed_loop(x / "closed_loop", duration=3.0)
    write_odometry(x / "killed", 250, flush_every=100, killed=True)
    results = {}
    for case, (argv, _) in CASES.items():
        results[case] = _run([a.replace("{x}", str(x)) for a in argv])
    return x, results


@pytest.mark.parametrize("case", list(CASES))
def test_json_output_is_strict(outputs, case):
    _, results = outputs
    code, out = results[case]
    print(f"dwmr {case} --json -> exit {code}, {len(out)} characters")
    assert code == CASES[case][1]
    doc = strict(out)
    assert doc, "an empty document"


def test_a_figure_that_is_not_finite_is_null(outputs):
    _, results = outputs
    runs = strict(results["eval"][1])["runs"]
    with_commands, without = runs
    assert isinstance(with_commands["tv_v"], float) and with_commands["tv_v"] > 0
    assert without["tv_v"] is None and without["chatter_w_hz"] is None
    assert without["e_rms"] == pytest.approx(with_commands["e_rms"])
    gains = strict(results["gains"][1])
    assert gains["v"]["ok"] is False and gains["v"]["a_min"] is None     # a would be infinite
    table = strict(results["table"][1])
    assert table["C1"]["stsmc"]["diverged"] is False
    assert table["C1"]["stsmc"]["diverged_at_s"] is None
    experiment = strict(results["experiment"][1])
    assert experiment["e_rms"] > 0 and experiment["diverged_at_s"] is None


def test_json_files_written_are_strict(outputs):
    x, _ = outputs
    files = [x / "experiment" / "C1_stsmc" / "figures.json", x / "study" / "summary.json",
             x / "tune" / "tune.json", x / "tune" / "compare" / "summary.json",
             *sorted((x / "study" / "chunks").glob("*.json")),
             *sorted((x / "bench_cache").glob("*.json"))]
    for path in files:
        print(path.relative_to(x))
        strict(path.read_text())
    figures = strict(files[0].read_text())
    assert figures["diverged_at_s"] is None and figures["e_rms"] > 0
    chunks = [strict(p.read_text()) for p in (x / "study" / "chunks").glob("*.json")]
    assert sum(len(c["metrics"]) for c in chunks) == 4
    assert all(m["diverged_at_s"] is None for c in chunks for m in c["metrics"])


def test_a_study_reads_its_null_figures_back_as_nan(outputs):
    """Rerun, the study takes every chunk from its files, nulls read back as NaN: the same
    rows (``nan`` in runs.csv) and the same summary."""
    x, results = outputs
    first = strict(results["study"][1])
    rows = (x / "study" / "runs.csv").read_text()
    code, out = _run(["study", *STUDY, "--runs", "4", "--no-plots", "--out",
                      str(x / "study"), "--json"])
    again = strict(out)
    assert code == 0 and again["chunks"]["kept"] == again["chunks"]["total"] == 2
    assert (x / "study" / "runs.csv").read_text() == rows
    assert ",nan," in rows
    for key in ("controllers", "rows", "runs"):
        assert again[key] == first[key]
