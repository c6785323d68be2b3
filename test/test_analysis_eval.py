"""`dwmr eval` on bags written by rosbags itself, whose tracking error is known exactly.

``synthesize_run`` puts the robot at a constant offset ``(x_e, y_e, theta_e)`` (robot
frame, (10)) from the reference C1 circle: ``e_rms = hypot(x_e, y_e)`` and
``theta_rms = |theta_e|``; commands ``v = v_r + A sin(2 pi f t)`` reverse their slope
``2 f`` times a second.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dwmr_stsmc.analysis.evaluate import evaluate_bag, load_run
from dwmr_stsmc.bag import BagError
from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.testing.synthetic_bags import T0_NS, synthesize_run
from support.paths import run_dwmr

ERROR = (0.04, -0.03, 0.05)     # x_e, y_e (m), theta_e (rad): e = 0.05 m


def rosaria(path, **kw):
    return synthesize_run(path, storage="ros1", reference=None, odom_topic="/RosAria/pose",
                          cmd_topic="/RosAria/cmd_vel", **kw)


# (id, storage, reference, bag name, eval options, tolerance)
CASES = [
    ("rosbag2-mcap-odometry-ref", "mcap", "odometry", "bag", {}, 1e-9),
    ("rosbag2-sqlite3-odometry-ref", "sqlite3", "odometry", "bag", {}, 1e-9),
    ("rosbag2-mcap-posestamped-ref", "mcap", "pose", "bag", {}, 1e-9),
    ("rosbag2-mcap-path-ref", "mcap", "path", "bag", {}, 1e-3),  # 0.1 s chords of the circle
    ("rosbag2-sqlite3-trajectory", "sqlite3", None, "bag", {"trajectory": "C1"}, 1e-9),
]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    out = {}
    for case_id, storage, ref, name, _, _ in CASES:
        out[case_id] = synthesize_run(tmp / case_id / name, duration=30.0, storage=storage,
                                      reference=ref, error=ERROR)
    out["ros1"] = rosaria(tmp / "ros1" / "rosaria.bag", duration=30.0, error=ERROR)
    out["bare-mcap"] = dict(out["rosbag2-mcap-odometry-ref"])
    out["bare-mcap"]["path"] = str(next(Path(out["bare-mcap"]["path"]).glob("*.mcap")))
    return out


def evaluate_case(written, case_id, options):
    info = written[case_id]
    return info, evaluate_bag(info["path"], start=T0_NS / 1e9, **options)


@pytest.mark.parametrize("case_id,options,tol", [(c[0], c[4], c[5]) for c in CASES],
                         ids=[c[0] for c in CASES])
def test_e_rms_is_the_constructed_offset(written, case_id, options, tol):
    info, res = evaluate_case(written, case_id, options)
    assert res["e_rms"] == pytest.approx(info["e_rms"], abs=tol)


@pytest.mark.parametrize("case_id,options,tol", [(c[0], c[4], c[5]) for c in CASES],
                         ids=[c[0] for c in CASES])
def test_theta_rms_is_the_constructed_offset(written, case_id, options, tol):
    info, res = evaluate_case(written, case_id, options)
    assert res["theta_rms"] == pytest.approx(info["theta_rms"], abs=tol)


def test_ros1_rosaria_bag_evaluates_against_a_named_trajectory(written):
    info = written["ros1"]
    res = evaluate_bag(info["path"], trajectory="C1", start=T0_NS / 1e9)
    assert res["odom_topic"] == "/RosAria/pose" and res["cmd_topic"] == "/RosAria/cmd_vel"
    assert (res["e_rms"], res["theta_rms"]) == (pytest.approx(info["e_rms"], abs=1e-9),
                                                pytest.approx(info["theta_rms"], abs=1e-9))


def test_single_mcap_file_evaluates_like_its_directory(written):
    a = evaluate_bag(written["bare-mcap"]["path"])
    b = evaluate_bag(written["rosbag2-mcap-odometry-ref"]["path"])
    assert a["e_rms"] == b["e_rms"] and a["samples"] == b["samples"]


def test_chattering_index_counts_two_reversals_per_command_period(written):
    info, res = evaluate_case(written, "rosbag2-mcap-odometry-ref", {})
    # 30 s of a 2 Hz sine: 120 slope reversals over 30 s (one may fall on the ends).
    assert res["chatter_v_hz"] == pytest.approx(info["chatter_v_hz"], abs=2 / 30)
    assert res["chatter_w_hz"] < 0.5   # w follows the smooth reference


def test_steady_state_and_max_of_a_constant_error_equal_its_rms(written):
    info, res = evaluate_case(written, "rosbag2-mcap-odometry-ref", {})
    assert res["e_ss"] == pytest.approx(info["e_rms"], abs=1e-9)
    assert res["e_max"] == pytest.approx(info["e_rms"], abs=1e-9)
    assert res["samples"] == info["samples"]


def test_trajectory_start_shifts_the_reference(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=20.0, reference=None, error=(0, 0, 0))
    exact = evaluate_bag(info["path"], trajectory="C1", start=T0_NS / 1e9)
    late = evaluate_bag(info["path"], trajectory="C1", start=T0_NS / 1e9 + 1.0)
    assert exact["e_rms"] < 1e-9 < late["e_rms"]


def test_wrapped_heading_error_near_pi_is_not_two_pi_off(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=10.0, error=(0.0, 0.0, math.pi - 0.01))
    res = evaluate_bag(info["path"])
    assert res["theta_rms"] == pytest.approx(math.pi - 0.01, abs=1e-9)


def test_load_run_gives_the_series_for_plots(written):
    run = load_run(written["rosbag2-mcap-odometry-ref"]["path"])
    assert run.t[0] == 0.0 and run.t.size == run.e.size == run.x_r.size
    assert run.cmd_t.size == run.v_cmd.size > 0


# ---------------------------------------------------------------- CLI: formats and errors

def test_json_output_has_runs_with_bag_and_rms(written, capsys):
    path = written["rosbag2-mcap-odometry-ref"]["path"]
    assert dwmr(["eval", path, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (run,) = doc["runs"]
    assert run["bag"] == path
    assert run["e_rms"] == pytest.approx(0.05, abs=1e-9)
    assert run["theta_rms"] == pytest.approx(0.05, abs=1e-9)


def test_several_bags_side_by_side_in_one_table(written, capsys):
    paths = [written[c]["path"] for c in ("rosbag2-mcap-odometry-ref", "rosbag2-mcap-path-ref")]
    assert dwmr(["eval", *paths]) == 0
    lines = capsys.readouterr().out.splitlines()
    header, e_row = lines[0], next(line for line in lines if line.startswith("e RMS"))
    assert header.split() == ["rosbag2-mcap-odometry-ref_bag", "rosbag2-mcap-path-ref_bag"]
    assert len(e_row.split()) == 3 + 2  # "e RMS (m)" + two columns


def test_plots_are_written_as_png(written, tmp_path, capsys):
    path = written["rosbag2-mcap-odometry-ref"]["path"]
    assert dwmr(["eval", path, written["ros1"]["path"], "--trajectory", "C1",
                 "--start", str(T0_NS / 1e9), "--plots", str(tmp_path / "plots")]) == 0
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == sorted(["bag_errors.png", "bag_path.png", "bag_commands.png",
                           "rosaria_errors.png", "rosaria_path.png", "rosaria_commands.png",
                           "comparison_errors.png"])
    for p in (tmp_path / "plots").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_matplotlib_is_not_imported_by_evaluation():
    code = ("import sys; import dwmr_stsmc.analysis.evaluate, dwmr_stsmc.cli.eval; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bag_without_the_topics_names_the_topics_it_has(tmp_path, capsys):
    info = synthesize_run(tmp_path / "bag", duration=2.0, odom_topic="/wheel_odom",
                          reference=None)
    assert dwmr(["eval", info["path"]]) == 1
    err = capsys.readouterr().err
    assert "no odometry topic 'odom'" in err and "/wheel_odom" in err and "/cmd_vel" in err


def test_other_odometry_topic_by_option(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=2.0, odom_topic="/wheel_odom")
    assert evaluate_bag(info["path"], odom_topic="wheel_odom")["e_rms"] == pytest.approx(
        info["e_rms"], abs=1e-9)


def test_truncated_bag_is_read_as_far_as_it_goes_with_a_warning(tmp_path, capsys):
    info = synthesize_run(tmp_path / "bag", duration=120.0)
    mcap = next(Path(info["path"]).glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 6 // 10])
    assert dwmr(["eval", info["path"], "--json"]) == 0
    captured = capsys.readouterr()
    run = json.loads(captured.out)["runs"][0]
    assert "truncated" in captured.err and "dwmr repair" in captured.err
    assert run["truncated"] and 0 < run["samples"] < info["samples"]
    assert run["e_rms"] == pytest.approx(info["e_rms"], abs=1e-9)


def _corrupt(tmp_path, kind):
    if kind == "empty-file":
        p = tmp_path / "run.mcap"
        p.write_bytes(b"")
    elif kind == "garbage-file":
        p = tmp_path / "run.mcap"
        p.write_bytes(bytes(range(256)) * 10)
    elif kind == "mcap-magic-then-garbage":
        p = tmp_path / "run.mcap"
        p.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    elif kind == "empty-directory":
        p = tmp_path / "bagdir"
        p.mkdir()
    elif kind == "missing":
        p = tmp_path / "nothing_here"
    elif kind == "bad-metadata":
        p = tmp_path / "bagdir"
        p.mkdir()
        (p / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
        (p / "bagdir_0.db3").write_bytes(b"SQLite format 3\x00" + b"\x00" * 100)
    elif kind == "ros1-bag-garbage":
        p = tmp_path / "run.bag"
        p.write_bytes(b"#ROSBAG V2.0\n" + b"\x01" * 64)
    return p


CORRUPT = ["empty-file", "garbage-file", "mcap-magic-then-garbage", "empty-directory",
           "missing", "bad-metadata", "ros1-bag-garbage"]


@pytest.mark.parametrize("kind", CORRUPT, ids=CORRUPT)
def test_malformed_input_is_a_one_line_error_and_exit_1(tmp_path, kind):
    path = _corrupt(tmp_path, kind)
    out = run_dwmr("eval", path, timeout=60)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dwmr eval: error:"), out.stderr
    assert str(path) in lines[0]


@pytest.mark.parametrize("kind", CORRUPT, ids=CORRUPT)
def test_malformed_input_raises_bag_error_from_the_library(tmp_path, kind):
    with pytest.raises(BagError):
        evaluate_bag(_corrupt(tmp_path, kind))


def test_one_bad_bag_among_good_ones_still_prints_the_good_and_exits_1(written, tmp_path,
                                                                       capsys):
    good = written["rosbag2-mcap-odometry-ref"]["path"]
    bad = _corrupt(tmp_path, "garbage-file")
    assert dwmr(["eval", good, str(bad), "--json"]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert [r["bag"] for r in doc["runs"]] == [good]
    assert doc["errors"][0]["bag"] == str(bad)


@pytest.fixture(scope="module", params=[False, True], ids=["stamp", "older-float-t"])
def closed_loop_with_state(tmp_path_factory, request):
    """The core's closed loop recorded with ``controller_state`` (its time exact, or as older
    bags have it, float seconds) and commands whose log times are up to 30 ms off (a
    recorder on sim time takes messages in batches)."""
    from dwmr_stsmc.testing.synthetic_bags import synthesize_closed_loop

    info = synthesize_closed_loop(tmp_path_factory.mktemp("state") / "bag", duration=10.0,
                                  state=True, legacy_state=request.param, cmd_log_jitter=0.03,
                                  seed=3)
    return {**info, "legacy": request.param}


def test_controller_state_times_are_the_ticks_integer_stamps(closed_loop_with_state):
    """Exact ns from stamp_sec/stamp_nsec; an older bag's float t is within 1 us of them."""
    from dwmr_stsmc.bag import decode_controller_state, open_bag

    with open_bag(closed_loop_with_state["path"]) as bag:
        raw = bag.read(["/controller_state", "/reference_sample"])
        state = decode_controller_state(raw["/controller_state"], bag)
        ticks = raw["/reference_sample"].log_ns        # the ticks' stamps, integer ns
    legacy = closed_loop_with_state["legacy"]
    assert state.exact is not legacy and state.t_ns.dtype == np.int64
    if legacy:
        assert np.max(np.abs(state.t_ns - ticks)) <= 1_000
    else:
        assert state.t_ns.tolist() == ticks.tolist()


def test_commands_come_from_controller_state_when_recorded(closed_loop_with_state):
    from dwmr_stsmc.core.metrics import reversals_per_second

    res = evaluate_bag(closed_loop_with_state["path"], odom_topic="ground_truth")
    cmds = closed_loop_with_state["commands"]       # t (s), v, w at each control instant
    assert res["cmd_topic"] == "/controller_state (v_cmd, w_cmd)"
    assert res["chatter_v_hz"] == pytest.approx(reversals_per_second(cmds[:, 0], cmds[:, 1]),
                                                rel=1e-9)
    assert res["chatter_w_hz"] == pytest.approx(reversals_per_second(cmds[:, 0], cmds[:, 2]),
                                                rel=1e-9)


def test_an_on_schedule_run_has_no_delay_and_no_held_tick_and_a_bag_without_state_says_so(
        closed_loop_with_state, written):
    """On schedule (the synthetic closed loop, and bags recorded before the progress fields:
    read as on schedule), delay 0 and no held tick; without controller_state, NaN. A run
    that was held and delayed is measured in test_faults_collision_stop.py."""
    res = evaluate_bag(closed_loop_with_state["path"], odom_topic="ground_truth")
    assert res["delay_s"] == 0.0 and res["held_ticks"] == 0
    bare = evaluate_bag(written["rosbag2-mcap-odometry-ref"]["path"])
    assert math.isnan(bare["delay_s"]) and math.isnan(bare["held_ticks"])


def test_cmd_source_cmd_vel_reads_every_recorded_command(closed_loop_with_state):
    run = load_run(closed_loop_with_state["path"], odom_topic="ground_truth",
                   cmd_source="cmd_vel")
    assert run.cmd_topic == "/cmd_vel"
    # all commands inside the evaluated window are kept, none merged by equal log times
    assert run.v_cmd.size >= len(closed_loop_with_state["commands"]) - 3
