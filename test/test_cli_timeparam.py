"""`dwmr timeparam` as a user runs it: timed waypoints from an untimed CSV, every limit held at
every printed sample, rest at the end, one-line errors with exit code 1."""

import json

import numpy as np
import pytest

from support.paths import TEST_PATH, run_dwmr

LIMITS = ("--v-max", "0.8", "--a-max", "0.5", "--w-max", "1.0", "--a-lat-max", "0.5")


def dwmr(*args):
    return run_dwmr(*args, timeout=60)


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
], ids=["missing", "timed", "no-rows", "one-point", "duplicates-only", "nan", "text",
        "v-max-zero", "w-max-nan", "sample-period"])
def test_bad_input_is_one_line_and_exit_1(tmp_path, content, args, message):
    f = tmp_path / "p.csv"
    if content is not None:
        f.write_text(content)
    out = dwmr("timeparam", str(f), *args)
    print(out.stderr.strip())
    assert out.returncode == 1 and out.stdout == ""
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert out.stderr.startswith("dwmr timeparam: error: ") and "Traceback" not in out.stderr
