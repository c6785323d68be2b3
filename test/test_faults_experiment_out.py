"""``dwmr experiment --out`` into a folder that holds a previous run.

A real run (``dwmr experiment`` as a subprocess: the simulator, the reference, the
controller and the recorder as node processes over DDS, 2 s of sim time) is made into
``OUT``; a second run of the same name into the same ``OUT`` must be refused in one line
before anything starts (no node started, every file of the previous run unchanged), for a
whole previous run and for one that left only its bag or only its figures; with
``--overwrite`` the run is made again and replaces the previous one. A run of another name
is made beside it (checked without ROS).
"""

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from dwmr_stsmc.analysis.ros_run import RunSpec, check_out
from dwmr_stsmc.core.run_config import RunConfig
from support.paths import timed_dwmr

RUN = ["--trajectory", "C1", "--controller", "stsmc", "--duration", "2", "--no-plots",
       "--no-compare", "--json"]
NAME = "C1_stsmc"


def _experiment(out: Path, *extra) -> tuple[subprocess.CompletedProcess, float]:
    return timed_dwmr("experiment", *RUN, "--out", out, *extra)


def _digest(folder: Path) -> dict:
    """Every file under ``folder`` with its content's hash (the previous run, as left)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment_out")
    proc, took = _experiment(out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, json.loads(proc.stdout), took


# What is left of the previous run in OUT/C1_stsmc/: all of it, only the bag, only figures.
LEFT = {"whole-run": ("bag/, figures.json", ()),
        "bag-only": ("bag/", ("figures.json",)),
        "figures-only": ("figures.json", ("bag",))}


@pytest.mark.parametrize("case", list(LEFT), ids=list(LEFT))
def test_a_second_run_into_the_same_out_is_refused_in_one_line(first, tmp_path, case):
    source, _, first_s = first
    what, remove = LEFT[case]
    out = tmp_path / "out"
    shutil.copytree(source, out)
    for name in remove:
        target = out / NAME / name
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    before = _digest(out)
    proc, took = _experiment(out)
    print(f"{case}: exit {proc.returncode} after {took:.2f} s (the first run took "
          f"{first_s:.1f} s): {proc.stderr.strip()}")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"dwmr experiment: error: {out / NAME} holds a previous run ({what}): pass --overwrite "
        "to replace it, or choose another --out"]
    assert _digest(out) == before           # nothing touched, no node started (no new log)


def test_overwrite_replaces_the_previous_run(first, tmp_path):
    source, figures, _ = first
    out = tmp_path / "out"
    shutil.copytree(source, out)
    stale = out / NAME / "bag" / "stale-file-of-the-previous-run"
    stale.write_text("x")
    old_bag = _digest(out / NAME / "bag")
    proc, took = _experiment(out, "--overwrite")
    assert proc.returncode == 0, proc.stderr[-2000:]
    new = json.loads(proc.stdout)
    saved = json.loads((out / NAME / "figures.json").read_text())
    print(f"--overwrite: exit 0 after {took:.1f} s; wall_s {figures['wall_s']:.3f} -> "
          f"{new['wall_s']:.3f}, samples {figures['samples']} -> {new['samples']}")
    assert saved["wall_s"] == new["wall_s"] != figures["wall_s"]   # this run's figures
    assert not stale.exists() and _digest(out / NAME / "bag") != old_bag
    assert new["samples"] == figures["samples"]


def test_a_run_of_another_name_beside_a_previous_run_is_not_refused(first):
    out, _, _ = first
    check_out(out, [RunSpec(RunConfig.of("C1", "fosmc_bl")), RunSpec(RunConfig.of("C2", "stsmc"))],
              overwrite=False)
    with pytest.raises(Exception, match="holds a previous run"):
        check_out(out, [RunSpec(RunConfig.of("C2", "stsmc")),
                        RunSpec(RunConfig.of("C1", "stsmc"))], overwrite=False)
