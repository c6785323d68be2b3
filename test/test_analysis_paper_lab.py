"""The ``paper_lab`` profile: the simulated STSMC and FOSMC-BL within 15 % of the paper's
real-robot Table 1 in all eight cells (60 s runs through the batch engine)."""

import pytest

from dwmr_stsmc.core import paper
from dwmr_stsmc.core.batch import run_batch
from dwmr_stsmc.core.run_config import RunConfig

CELLS = [(t, k, key) for t in paper.TRAJECTORIES for k in paper.CONTROLLERS
         for key in ("e_rms", "theta_rms")]


@pytest.fixture(scope="module")
def table():
    exps = {(t, k): RunConfig.of(t, k, "paper_lab", 60.0)
            for t in paper.TRAJECTORIES for k in paper.CONTROLLERS}
    return dict(zip(exps, run_batch(list(exps.values())).metrics, strict=True))


@pytest.mark.parametrize("traj, kind, key", CELLS, ids=["/".join(c) for c in CELLS])
def test_paper_lab_is_within_15_percent_of_the_papers_table_1(table, traj, kind, key):
    # Table 1 of the paper (real Powerbot), dwmr_stsmc.core.paper.TABLE1.
    published = paper.TABLE1[traj][kind][key]
    simulated = table[(traj, kind)][key]
    assert abs(simulated / published - 1.0) <= 0.15, \
        f"{traj} {kind} {key}: {simulated:.4g} against the paper's {published:.4g}"


def test_paper_lab_diverges_nowhere(table):
    assert not any(m["diverged"] for m in table.values())
