"""`dwmr replay`: the core's controllers fed with a recorded closed loop, offline.

The recordings are the core's own closed loop written as the ROS nodes publish it
(``synthesize_closed_loop``), so replaying the controller that produced them must give
the recorded commands to rounding, and any other controller or gain must not.
"""

import json

import pytest

from dwmr_stsmc.analysis.replay import replay_bag
from dwmr_stsmc.bag import BagError
from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.testing.synthetic_bags import T0_NS, synthesize_closed_loop, synthesize_run

KINDS = ["stsmc", "fosmc_bl", "kanayama"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    return {kind: synthesize_closed_loop(tmp / kind, trajectory="C2", controller=kind,
                                         duration=15.0) for kind in KINDS}


@pytest.mark.parametrize("kind", KINDS, ids=KINDS)
def test_replaying_the_recorded_controller_reproduces_its_commands(recorded, kind):
    res = replay_bag(recorded[kind]["path"], controller=kind)
    assert res["ticks"] == len(recorded[kind]["commands"]) and res["skipped"] == 0
    assert res["v_max_diff"] < 1e-9 and res["w_max_diff"] < 1e-9


@pytest.mark.parametrize("recorded_kind,replayed", [("stsmc", "fosmc_bl"), ("fosmc_bl", "stsmc"),
                                                    ("stsmc", "kanayama")],
                         ids=["stsmc-as-fosmc", "fosmc-as-stsmc", "stsmc-as-kanayama"])
def test_another_controller_gives_other_commands(recorded, recorded_kind, replayed):
    res = replay_bag(recorded[recorded_kind]["path"], controller=replayed)
    assert max(res["v_max_diff"], res["w_max_diff"]) > 0.01


def test_a_changed_v_gain_changes_only_v(recorded):
    res = replay_bag(recorded["stsmc"]["path"], controller="stsmc", params={"a_v": 0.8})
    assert res["v_max_diff"] > 1e-4
    assert res["w_max_diff"] < 1e-9


def test_the_largest_difference_and_its_time_are_found(tmp_path):
    info = synthesize_closed_loop(tmp_path / "bag", duration=6.0, recorded_v_offset=(200, 0.25))
    res = replay_bag(info["path"], controller="stsmc")
    assert res["v_max_diff"] == pytest.approx(0.25, abs=1e-9)
    assert res["v_max_diff_t"] == pytest.approx(200 * 0.015, abs=1e-9)
    assert res["v_rms_diff"] == pytest.approx(0.25 / res["ticks"] ** 0.5, rel=1e-6)


def test_reference_from_a_named_trajectory_when_the_bag_has_none(tmp_path):
    info = synthesize_closed_loop(tmp_path / "bag", duration=6.0, reference=False, cmd_delay=0.0)
    res = replay_bag(info["path"], controller="stsmc", trajectory="C1", start=T0_NS / 1e9)
    assert res["ticks_from"] == "commands"
    assert res["v_max_diff"] < 1e-9 and res["w_max_diff"] < 1e-9


def test_bag_without_commands_names_its_topics(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=1.0, cmd_topic=None)
    with pytest.raises(BagError, match="without commands.*/odom"):
        replay_bag(info["path"], controller="stsmc")


def test_cli_json_and_tolerance_exit_code(recorded, capsys):
    path = recorded["stsmc"]["path"]
    assert dwmr(["replay", path, "--controller", "stsmc", "--json", "--tolerance", "1e-9"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["controller"] == "stsmc" and doc["v_max_diff"] < 1e-9
    assert dwmr(["replay", path, "--controller", "fosmc_bl", "--tolerance", "0.01"]) == 2


def test_cli_rejects_an_out_of_range_gain_in_one_line(recorded, capsys):
    assert dwmr(["replay", recorded["stsmc"]["path"], "--controller", "stsmc",
                 "--param", "k1=-1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "k1" in err[0]


@pytest.fixture(scope="module", params=[False, True], ids=["stamp", "older-float-t"])
def jittered(tmp_path_factory, request):
    """Commands logged up to 50 ms off their tick (a recorder on sim time), with the
    controller's ``controller_state`` recorded beside them (its time exact, or as older
    bags have it, float seconds)."""
    return synthesize_closed_loop(tmp_path_factory.mktemp("jitter") / "bag", duration=8.0,
                                  state=True, legacy_state=request.param,
                                  cmd_log_jitter=0.05, seed=7)


def test_controller_state_gives_exact_ticks_whatever_the_log_times(jittered):
    res = replay_bag(jittered["path"], controller="stsmc")
    assert res["ticks_from"] == "controller_state" and res["skipped"] == 0
    assert res["v_max_diff"] < 1e-9 and res["w_max_diff"] < 1e-9


def test_pairing_cmd_vel_by_log_time_cannot_undo_such_jitter(jittered):
    res = replay_bag(jittered["path"], controller="stsmc", cmd_source="cmd_vel")
    assert res["skipped"] > 0 or res["v_max_diff"] > 1e-6


def test_asking_for_controller_state_in_a_bag_without_it_names_the_topics(recorded):
    with pytest.raises(BagError, match="controller_state.*/cmd_vel"):
        replay_bag(recorded["stsmc"]["path"], controller="stsmc", cmd_source="controller_state")
