"""`dwmr timeparam` as a user runs it: timed waypoints from an untimed CSV, every limit held at
every printed sample, rest at the end, one-line errors with exit code 1."""

import json
import resource
import tracemalloc

import numpy as np
import pytest

from dwmr_stsmc.cli.timeparam import timed_samples
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.timed_path import MAX_POSES
from dwmr_stsmc.core.timeparam import Limits, time_parameterise
from support.paths import TEST_PATH, run_dwmr

LIMITS = ("--v-max", "0.8", "--a-max", "0.5", "--w-max", "1.0", "--a-lat-max", "0.5")
MEMORY_CAP = 2 << 30     # bytes of address space: dwmr timeparam needs a few hundred MB


def dwmr(*args):
    return run_dwmr(*args, timeout=60)


def _capped():
    """In the child: an allocation the size of a hostile input fails at once (MemoryError)
    instead of filling the machine's memory."""
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def _rows(text: str) -> np.ndarray:
    lines = text.strip().splitlines()
    assert lines[0] == "t,x,y,theta,v,w"
    return np.array([[float(c) for c in line.split(",")] for line in lines[1:]])


def test_prints_timed_waypoints_within_every_limit():
    out = dwmr("timeparam", str(TEST_PATH), *LIMITS)
    assert out.returncode == 0, out.stderr
    rows = _rows(out.stdout)
    t, v, w = rows[:, 0], rows[:, 4], rows[:, 5]
    dt = np.diff(t)
    accel = np.diff(np.abs(v)) / dt
    print(f"{len(rows)} samples over {t[-1]:.2f} s; max gap {dt.max() * 1e3:.1f} ms; |v| "
          f"{np.abs(v).max():.4f}, |w| {np.abs(w).max():.4f}, |v w| {np.abs(v * w).max():.4f}, "
          f"d|v|/dt {accel.min():.4f} .. {accel.max():.4f}")
    assert t[0] == 0.0 and np.all(dt > 0) and dt.max() <= 0.02 + 1e-9
    assert np.abs(v).max() <= 0.8 + 1e-6 and np.abs(w).max() <= 1.0 + 1e-6
    assert np.abs(v * w).max() <= 0.5 + 1e-6                  # v^2 kappa
    assert accel.max() <= 0.5 + 1e-3 and accel.min() >= -0.5 - 1e-3
    assert (v < 0).any() and (v > 0).any()                    # the cusp: both directions
    assert rows[-1, 1:3] == pytest.approx((2.5, 1.5), abs=1e-9) and rows[-1, 4:].tolist() == [0, 0]


def test_a_straight_line_takes_the_trapezoid_time(tmp_path):
    f = tmp_path / "line.csv"
    f.write_text("x,y\n0,0\n5,0\n")
    out = dwmr("timeparam", str(f), *LIMITS, "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    # 5 m at 0.8 m/s, 0.5 m/s^2 up and down: 5 / 0.8 + 0.8 / 0.5 = 7.85 s
    assert doc["duration"] == pytest.approx(5 / 0.8 + 0.8 / 0.5, abs=1e-9)
    samples = np.array(doc["samples"])
    assert samples.shape[1] == 6 and samples[-1, 0] == pytest.approx(doc["duration"])
    assert samples[-1, 1] == pytest.approx(5.0) and samples[-1, 4] == 0.0


def test_out_writes_the_csv_and_says_so(tmp_path):
    target = tmp_path / "timed.csv"
    out = dwmr("timeparam", str(TEST_PATH), *LIMITS, "--out", str(target))
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and "written to" in out.stderr
    assert _rows(target.read_text()).shape[1] == 6


def test_duplicates_are_dropped_with_a_note(tmp_path):
    f = tmp_path / "dup.csv"
    f.write_text("0,0\n1,0\n1,0\n2,0\n")
    out = dwmr("timeparam", str(f))
    assert out.returncode == 0, out.stderr
    assert "note: point 2 dropped: a duplicate of point 1" in out.stderr


def test_the_timed_csv_is_itself_a_trajectory_file(tmp_path):
    """The output's t,x,y columns are a timed CSV the core reads back (as waypoints)."""
    from dwmr_stsmc.core.trajectories import make_trajectory

    target = tmp_path / "timed.csv"
    assert dwmr("timeparam", str(TEST_PATH), "--out", str(target)).returncode == 0
    traj = make_trajectory(str(target))
    assert type(traj).__name__ == "Waypoints"


@pytest.mark.parametrize("content, args, message", [
    (None, (), "cannot read trajectory file"),
    ("t,x,y\n0,0,0\n1,1,0\n", (), "not an untimed path"),
    ("x,y\n", (), "no points"),
    ("x,y\n1,2\n", (), "at least two distinct points, got 1"),
    ("x,y\n1,2\n1,2\n", (), "at least two distinct points, got 1 (1 duplicate dropped)"),
    ("x,y\n0,0\nnan,1\n", (), ":3: non-finite value"),
    ("x,y\n0,0\nabc,1\n", (), ":3: not a number"),
    ("x,y\n0,0\n1,1\n", ("--v-max", "0"), "--v-max = 0.0 is outside"),
    ("x,y\n0,0\n1,1\n", ("--w-max", "nan"), "--w-max = nan is outside"),
    ("x,y\n0,0\n1,1\n", ("--sample-period", "0.05"), "--sample-period must be in (0, 0.02]"),
    ("x,y\n0,0\n1e300,0\n0,1\n", (), "point 1 of the path is more than 1e+09 m from the origin"),
    ("x,y\n0,0\n5,0\n", ("--sample-period", "1e-9"),
     "11 s at one sample every 1e-09 s is 1.1e+10 samples, more than 200000"),
    ("x,y\n0,0\n10000000,0\n", (), "the path takes 2e+07 s, more than 8388608 s"),
], ids=["missing", "timed", "no-rows", "one-point", "duplicates-only", "nan", "text",
        "v-max-zero", "w-max-nan", "sample-period", "coordinate-1e300", "sample-period-1e-9",
        "far"])
def test_bad_input_is_one_line_and_exit_1(tmp_path, content, args, message):
    f = tmp_path / "p.csv"
    if content is not None:
        f.write_text(content)
    out = run_dwmr("timeparam", str(f), *args, timeout=60, preexec_fn=_capped)
    print(out.stderr.strip())
    assert out.returncode == 1 and out.stdout == ""
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert out.stderr.startswith("dwmr timeparam: error: ") and "Traceback" not in out.stderr


def test_out_refuses_an_existing_file_without_overwrite(tmp_path):
    target = tmp_path / "timed.csv"
    target.write_text("kept\n")
    out = dwmr("timeparam", str(TEST_PATH), "--out", str(target))
    print(out.stderr.strip())
    assert out.returncode == 1 and out.stdout == "" and target.read_text() == "kept\n"
    assert out.stderr == (f"dwmr timeparam: error: {target} exists: pass --overwrite to "
                          "replace it, or choose another --out\n")
    out = dwmr("timeparam", str(TEST_PATH), "--out", str(target), "--overwrite")
    assert out.returncode == 0, out.stderr
    assert _rows(target.read_text()).shape[1] == 6


def test_the_csv_reads_back_as_the_samples_and_within_the_limits(tmp_path):
    """Past 100 s samples can be microseconds apart: the CSV must carry every digit, or the
    accelerations recomputed from it break a_max."""
    zigzag = tmp_path / "zigzag.csv"
    zigzag.write_text("x,y\n" + "".join(f"{2.0 * k},{1.5 * (k % 2)}\n" for k in range(40))
                      + "76,3\n")                        # a cusp at an angle: a turn in place
    limits = ("--v-max", "0.8", "--a-max", "0.8", "--w-max", "1.0", "--a-lat-max", "0.5",
              "--alpha-max", "1.0")
    target = tmp_path / "timed.csv"
    out = dwmr("timeparam", str(zigzag), *limits, "--out", str(target))
    assert out.returncode == 0, out.stderr
    rows = _rows(target.read_text())
    doc = json.loads(dwmr("timeparam", str(zigzag), *limits, "--json").stdout)
    t, v, w = rows[:, 0], rows[:, 4], rows[:, 5]
    dt = np.diff(t)
    accel = np.diff(np.abs(v)) / dt
    turning = (v[:-1] == 0.0) & (v[1:] == 0.0)         # in place: alpha_max holds
    alpha = np.abs(np.diff(w)[turning] / dt[turning])
    worst = {"a": max(accel.max(), -accel.min()) / 0.8, "v": np.abs(v).max() / 0.8,
             "w": np.abs(w).max() / 1.0, "v w": np.abs(v * w).max() / 0.5,
             "alpha": alpha.max() / 1.0}
    print(f"{len(rows)} samples over {t[-1]:.1f} s, {dt.min() * 1e6:.1f} us apart at least; "
          "worst over its limit: " + ", ".join(f"{k} {x:.12f}" for k, x in worst.items()))
    assert t[-1] > 100.0 and dt.min() < 1e-4 and turning.any()
    assert rows.tolist() == doc["samples"]               # every digit of every number
    assert all(x <= 1.0 + 1e-6 for x in worst.values()), worst


def test_too_many_samples_are_refused_before_they_are_allocated():
    """A 5 m line sampled every nanosecond would be 7.85e9 samples (63 GB of times alone)."""
    traj = time_parameterise([[0, 0], [5, 0]], Limits(v_max=0.8, a_max=0.5))
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match=r"7.85 s at one sample every 1e-09 s is "
                                              rf"7.85e\+09 samples, more than {MAX_POSES}"):
            timed_samples(traj, 1e-9)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    rows = timed_samples(traj, traj.duration / MAX_POSES * 1.001)   # just within: sampled
    print(f"1e-9 s: refused, peak {peak / 1e3:.1f} kB allocated; {len(rows)} samples at "
          f"{traj.duration / MAX_POSES * 1.001:.4g} s")
    assert peak < 1e6 and MAX_POSES * 0.99 < len(rows) <= MAX_POSES
