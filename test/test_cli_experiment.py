"""``dwmr experiment``: the closed loop through ROS (three node processes, sim time, lockstep)
gives the offline core's figures, and the command behaves."""

import json
import struct
from pathlib import Path

import pytest

from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
from dwmr_stsmc.cli import main as cli
from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.run_config import RunConfig, parse_settings

DURATION = 20.0  # s of sim time per run: short for CI, long enough for the steady state
# Relative difference from the offline core: the same loop in lockstep, so only the bag's
# rounding stays (headings as quaternions: some 3e-7 on C1's e_max; a tick off is 1e-3).
TOLERANCE = 1e-6
CLOCK_STEP = CONTROL_PERIOD  # s: the lockstep's /clock step

pytestmark = pytest.mark.usefixtures("isolated_process")


@pytest.fixture(scope="module")
def zygote():
    """The node processes forked from one zygote, as ``dwmr experiment`` starts them."""
    from dwmr_stsmc.ros.process.procs import Zygote

    with Zygote() as z:
        yield z


@pytest.mark.parametrize("controller", ["stsmc", "fosmc_bl"])
@pytest.mark.parametrize("trajectory", ["C1", "C2"])
def test_ros_run_matches_the_offline_core(tmp_path, trajectory, controller, zygote):
    spec = RunSpec(RunConfig.of(trajectory, controller, duration=DURATION))
    ros = run_experiment(spec, tmp_path, zygote=zygote)
    core = spec.offline().run().metrics
    for key in ("e_rms", "theta_rms", "e_ss", "theta_ss", "e_max"):
        rel = abs(ros[key] - core[key]) / core[key]
        print(f"{trajectory} {controller} {key}: ROS {ros[key]:.6g}, core {core[key]:.6g}, "
              f"relative difference {rel:.1e}")
        assert rel < TOLERANCE, (key, ros[key], core[key])
    assert ros["samples"] == core["samples"] == spec.steps + 1
    assert ros["lockstep_timeouts"] == 0
    assert ros["held_ticks"] == 0       # the robot followed every command: never held
    check_log_times(ros["bag"], DURATION)
    assert ros["exit_codes"] == {"controller": 0, "reference": 0, "simulator": 0,
                                 "recorder": 0}
    print(f"real-time factor {ros['rtf']:.1f}")


def check_log_times(bag, duration):
    """Each odometry sample is logged at the sim time of its arrival: the simulator sends
    it just before the /clock step to its stamp, so its log time is its stamp or one step
    before, however late the recorder took it. (A recorder that logged by its own clock
    when it took a batch spread a 3 s run over 1.7 s of log time.)"""
    from mcap.reader import make_reader

    lags, logs = [], []
    for path in sorted(Path(bag).glob("*.mcap")):
        with open(path, "rb") as f:
            for _, _, message in make_reader(f).iter_messages(topics=["/odom"]):
                sec, nsec = struct.unpack_from("<iI", message.data, 4)   # header.stamp
                lags.append((sec * 10 ** 9 + nsec - message.log_time) * 1e-9)
                logs.append(message.log_time * 1e-9)
    print(f"/odom stamp - log time: {min(lags) * 1e3:.1f} to {max(lags) * 1e3:.1f} ms; "
          f"log times span {max(logs) - min(logs):.3f} s")
    assert 0.0 <= min(lags) and max(lags) <= CLOCK_STEP + 1e-9
    assert max(logs) - min(logs) == pytest.approx(duration, abs=2 * CLOCK_STEP)


# Issue 8: a non-default run configuration reaches the nodes (plant, uncertainties,
# trajectory options), and the ROS run gives what the core gives with it.
SETTINGS = ["payload=80", "odom_period=0.05", "command_latency=0.02", "v=0.7"]


def test_settings_reach_the_nodes_and_match_the_core(tmp_path):
    exp = RunConfig.of("C1", "stsmc", duration=DURATION, settings=parse_settings(SETTINGS))
    spec = RunSpec(exp)
    ros = run_experiment(spec, tmp_path)
    core = spec.offline().run().metrics
    default = RunConfig.of("C1", "stsmc", duration=DURATION).run().metrics
    for key in ("e_rms", "theta_rms", "e_ss", "theta_ss", "e_max"):
        rel = abs(ros[key] - core[key]) / core[key]
        print(f"C1 stsmc {' '.join(SETTINGS)} {key}: ROS {ros[key]:.6g}, core {core[key]:.6g} "
              f"(defaults: {default[key]:.6g}), relative difference {rel:.1e}")
        assert rel < TOLERANCE, (key, ros[key], core[key])
    assert abs(core["e_rms"] / default["e_rms"] - 1.0) > 0.5     # the settings matter
    assert ros["settings"] == exp.settings() and len(ros["settings"]) == 4


def test_command_prints_json_figures(tmp_path, capsys):
    code = cli.main(["experiment", "--trajectory", "C2", "--controller", "kanayama",
                     "--duration", "3", "--out", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["trajectory"] == "C2" and out["controller"] == "kanayama"
    assert out["e_rms"] > 0 and out["theta_rms"] > 0 and out["core"]["e_rms"] > 0
    assert (tmp_path / "C2_kanayama" / "figures.json").is_file()
    assert (tmp_path / "C2_kanayama" / "bag" / "metadata.yaml").is_file()
    assert (tmp_path / "plots" / "C2_kanayama_errors.png").is_file()
    assert (tmp_path / "C2_kanayama" / "logs" / "controller.log").is_file()


def test_runs_in_parallel_give_the_core_figures_and_whole_bags(tmp_path, capsys):
    """--jobs 2: two runs at once (each in a domain of its own) are each the offline core's,
    in the order asked for, and their recorders missed nothing."""
    code = cli.main(["experiment", "--trajectory", "C1", "--controller", "stsmc",
                     "--controller", "fosmc_bl", "--duration", "5", "--jobs", "2",
                     "--no-plots", "--out", str(tmp_path), "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [r["controller"] for r in rows] == ["stsmc", "fosmc_bl"]
    for row in rows:
        print(f"{row['controller']}: e_rms ROS {row['e_rms']:.9g}, core "
              f"{row['core']['e_rms']:.9g}; recorder missed {row['recorder_dropped']}")
        # (the bag holds headings as quaternions: equal to rounding, a tick off is 1e-3)
        assert row["e_rms"] == pytest.approx(row["core"]["e_rms"], rel=1e-6)
        assert row["recorder_dropped"] == 0 and row["lockstep_timeouts"] == 0


def _log_span(log: Path) -> tuple[float, float]:
    """The first and last ROS log times (s) of a node's log."""
    import re

    times = [float(t) for t in re.findall(r"^\[\w+\] \[(\d+\.\d+)\]", log.read_text(), re.M)]
    return times[0], times[-1]


def test_no_more_runs_than_jobs_have_nodes_at_once(tmp_path, capsys):
    """Four runs, --jobs 2: a run's place is given back when its nodes stop (the next one
    starts while its bag is evaluated), and never do three runs' nodes run together."""
    code = cli.main(["experiment", "--trajectory", "C1", "--trajectory", "C2",
                     "--controller", "stsmc", "--controller", "fosmc_bl", "--duration", "3",
                     "--jobs", "2", "--no-plots", "--no-compare", "--out", str(tmp_path),
                     "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0 and len(rows) == 4
    spans = {r["controller"] + "_" + r["trajectory"]: [
        _log_span(tmp_path / f"{r['trajectory']}_{r['controller']}" / "logs" / f"{n}.log")
        for n in ("recorder", "simulator", "reference", "controller")] for r in rows}
    spans = {k: (min(s[0] for s in v), max(s[1] for s in v)) for k, v in spans.items()}
    edges = sorted([(a, 1) for a, _ in spans.values()] + [(b, -1) for _, b in spans.values()])
    running, most = 0, 0
    for _, step in edges:
        running += step
        most = max(most, running)
    print(f"nodes of each run (s): {spans}; at most {most} runs at once")
    assert most == 2


@pytest.mark.parametrize("argv, message", [
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--controller", "pid"], "unknown controller 'pid'"),
    (["--trajectory", "spiral"], "unknown trajectory 'spiral'"),
    (["--duration", "0"], "--duration must be > 0"),
    (["--param", "k9=1"], "unknown field 'controller.k9'"),
    (["--set", "payload=120"], "uncertainty.payload = 120.0 is outside [0, 100]"),
    (["--set", "odom_perod=0.1"], "did you mean odom_period?"),
    (["--set", "v_max=1"], "v_max is a field of several sections"),
    (["--set", "mass=heavy"], "plant.mass needs a number in [1, 1000]"),
], ids=["jobs", "controller", "trajectory", "duration", "param", "set-range", "set-unknown",
        "set-ambiguous", "set-not-a-number"])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, argv, message):
    code = cli.main(["experiment", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 1
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
