"""Malformed inputs to every user command: one line on stderr, a non-zero exit, no traceback.

Each case runs the installed ``dwmr`` console script as a user would, on inputs built here:
missing files, directories that are not bags, MCAP files cut short or damaged, files of
other formats, a bag whose topics have the wrong types, CSV trajectories with bad rows, and
values no run can be made of. A truncated bag that still holds data is not an error: it is
read as far as it goes, with a one-line warning.
"""

import random
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message

from dwmr_stsmc.ros.wire import adapters
from dwmr_stsmc.testing.synthetic_bags import synthesize_closed_loop, synthesize_run
from support.bags import write_odometry
from support.paths import run_dwmr

CSV = {"csv-not-a-number": ("t,x,y\n0,0,0\n1,1,abc\n", ":3: not a number"),
       "csv-short-row": ("t,x,y\n0,0,0\n1,1\n", ":3: need t,x,y"),
       "csv-nan": ("t,x,y\n0,0,0\n1,nan,0\n", ":3: non-finite value"),
       "csv-inf": ("t,x,y\n0,0,0\n1,0,-inf\n", ":3: non-finite value"),
       "csv-time-backwards": ("t,x,y\n0,0,0\n2,1,0\n1,2,0\n", ":4: time 1.0 does not increase"),
       "csv-empty": ("", "need at least two waypoints, found 0"),
       "csv-one-row": ("t,x,y\n0,0,0\n", "need at least two waypoints, found 1"),
       "csv-binary": (bytes(range(256)) * 4, "cannot read trajectory file")}


def _mcap_file(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def make_inputs(root: Path) -> None:
    """Every malformed input of the cases, under ``root``."""
    synthesize_run(root / "good", duration=5.0)
    synthesize_closed_loop(root / "good_run", duration=3.0)
    (root / "notabag").mkdir()
    (root / "notabag" / "notes.txt").write_text("not a bag\n")
    (root / "emptydir").mkdir()
    data = _mcap_file(root / "good").read_bytes()
    for name, keep in (("cut_in_chunk", data[: len(data) // 2]), ("cut_in_header", data[:30])):
        shutil.copytree(root / "good", root / name)
        _mcap_file(root / name).write_bytes(keep)
    shutil.copytree(root / "good", root / "damaged_chunk")
    damaged = bytearray(data)
    rng = random.Random(0)
    for i in range(len(damaged) // 3, len(damaged) // 3 + 2000):
        damaged[i] = rng.randrange(256)
    _mcap_file(root / "damaged_chunk").write_bytes(bytes(damaged))
    shutil.copytree(root / "good", root / "bad_metadata")
    shutil.copytree(root / "good", root / "metadata_only")
    _mcap_file(root / "metadata_only").unlink()
    (root / "bad_metadata" / "metadata.yaml").write_text("{{{ not: yaml\n  - [\n")
    (root / "random.mcap").write_bytes(random.Random(1).randbytes(5000))
    (root / "magic_only.mcap").write_bytes(b"\x89MCAP0\r\n")
    (root / "empty.mcap").write_bytes(b"")
    (root / "random.bag").write_bytes(b"#ROSBAG V2.0\n" + random.Random(2).randbytes(3000))
    (root / "random.db3").write_bytes(b"SQLite format 3\x00" + random.Random(3).randbytes(3000))
    (root / "json.mcap").write_text('{"not": "a bag"}\n')
    _wrong_types(root / "wrong_types")
    _killed_recording(root / "killed")
    for name, (text, _) in CSV.items():
        path = root / f"{name}.csv"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
    (root / "dir.csv").mkdir()


def _wrong_types(path: Path) -> None:
    """odom as geometry_msgs/Twist, reference_sample as Twist, cmd_vel as nav_msgs/Path."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    vector = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=vector(x=1.0, y=0.0, z=0.0),
                                         angular=vector(x=0.0, y=0.0, z=0.0))
    raw = bytes(store.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        odom = writer.add_connection("/odom", "geometry_msgs/msg/Twist", typestore=store)
        ref = writer.add_connection("/reference_sample", "geometry_msgs/msg/Twist", typestore=store)
        writer.add_connection("/cmd_vel", "nav_msgs/msg/Path", typestore=store)
        for k in range(10):
            writer.write(odom, 1_000_000_000 + k * 10_000_000, raw)
            writer.write(ref, 1_000_000_000 + k * 10_000_000, raw)


def _killed_recording(path: Path) -> None:
    """Odometry recorded like the recorder (flushed every 50 messages), killed."""
    def odometry(k):
        t_ns = 1_000_000_000 + k * 15_000_000
        return t_ns, serialize_message(adapters.odometry_msg(t_ns, 0.5 * k * 0.015, 0.0, 0.0,
                                                             0.5, 0.0))
    write_odometry(path, 300, flush_every=50, killed=True, message=odometry)


# (id, argv, what the one line must say); "{x}" is the input directory.
ERRORS = [
    ("eval-missing", ["eval", "{x}/missing"], "no such file or directory"),
    ("eval-not-a-bag", ["eval", "{x}/notabag"], "not a bag"),
    ("eval-empty-dir", ["eval", "{x}/emptydir"], "not a bag"),
    ("eval-cut-in-chunk", ["eval", "{x}/cut_in_chunk"], "cut short before its first complete"),
    ("eval-cut-in-header", ["eval", "{x}/cut_in_header"], "not a readable MCAP file"),
    ("eval-damaged-chunk", ["eval", "{x}/damaged_chunk"], "damaged_chunk"),
    ("eval-random-mcap", ["eval", "{x}/random.mcap"], "not a bag"),
    ("eval-json-as-mcap", ["eval", "{x}/json.mcap"], "not a bag"),
    ("eval-magic-only", ["eval", "{x}/magic_only.mcap"], "not a readable MCAP file"),
    ("eval-empty-file", ["eval", "{x}/empty.mcap"], "empty file"),
    ("eval-random-ros1", ["eval", "{x}/random.bag"], "cannot open bag"),
    ("eval-random-sqlite3", ["eval", "{x}/random.db3"], "cannot open bag"),
    ("eval-wrong-types", ["eval", "{x}/wrong_types"], "/odom [Twist, 10]"),
    ("replay-missing", ["replay", "{x}/missing", "--controller", "stsmc"], "no such file"),
    ("replay-not-a-bag", ["replay", "{x}/notabag", "--controller", "stsmc"], "not a bag"),
    ("replay-cut-in-chunk", ["replay", "{x}/cut_in_chunk", "--controller", "stsmc"],
     "cut short before its first complete"),
    ("replay-damaged-chunk", ["replay", "{x}/damaged_chunk", "--controller", "stsmc"],
     "damaged_chunk"),
    ("replay-random-mcap", ["replay", "{x}/random.mcap", "--controller", "stsmc"], "not a bag"),
    ("replay-empty-file", ["replay", "{x}/empty.mcap", "--controller", "stsmc"], "empty file"),
    ("replay-wrong-types", ["replay", "{x}/wrong_types", "--controller", "stsmc"],
     "/odom [Twist, 10]"),
    ("replay-missing-no-controller", ["replay", "{x}/missing"], "no such file or directory"),
    ("replay-not-a-bag-no-controller", ["replay", "{x}/notabag"], "not a bag"),
    ("replay-empty-file-no-controller", ["replay", "{x}/empty.mcap"], "empty file"),
    ("replay-tolerance-negative", ["replay", "{x}/good_run", "--controller", "stsmc",
                                   "--tolerance", "-1"], "--tolerance must be >= 0"),
    ("eval-metadata-only", ["eval", "{x}/metadata_only"], "no storage file"),
    ("play-metadata-only", ["play", "{x}/metadata_only"], "no storage file"),
    ("play-cut-in-chunk", ["play", "{x}/cut_in_chunk"], "cut short before its first complete"),
    ("replay-csv-not-a-number", ["replay", "{x}/good_run", "--controller", "stsmc",
                                 "--trajectory", "{x}/csv-not-a-number.csv"], ":3: not a number"),
    ("repair-missing", ["repair", "{x}/missing"], "no such file or directory"),
    ("repair-not-a-bag", ["repair", "{x}/notabag"], "no MCAP file to repair"),
    ("repair-empty-dir", ["repair", "{x}/emptydir"], "no MCAP file to repair"),
    ("repair-sqlite3", ["repair", "{x}/random.db3"], "only MCAP bags can be repaired"),
    ("repair-cut-in-header", ["repair", "{x}/cut_in_header"], "not a readable MCAP file"),
    ("repair-random-mcap", ["repair", "{x}/random.mcap"], "not a readable MCAP file"),
    ("repair-magic-only", ["repair", "{x}/magic_only.mcap"], "not a readable MCAP file"),
    ("repair-empty-file", ["repair", "{x}/empty.mcap"], "empty file"),
    ("repair-cut-in-chunk", ["repair", "{x}/repair_cut"], "nothing recovered"),
    ("repair-damaged-chunk", ["repair", "{x}/repair_damaged"], "nothing recovered"),
    ("gains-from-nan", ["gains", "--from", "nan"], "--from and --to"),
    ("gains-to-inf", ["gains", "--to", "inf"], "--from and --to"),
    ("gains-window-reversed", ["gains", "--from", "10", "--to", "5"], "--from and --to"),
    ("gains-k1-negative", ["gains", "--k1", "-1"], "k1 = -1.0 is outside"),
    ("gains-envelope-nan", ["gains", "--x-e", "nan"], "--x-e must be finite"),
    ("gains-csv-missing", ["gains", "--trajectory", "{x}/missing.csv"], "cannot read trajectory"),
    ("gains-csv-directory", ["gains", "--trajectory", "{x}/dir.csv"], "cannot read trajectory"),
    ("experiment-csv-short-row", ["experiment", "--trajectory", "{x}/csv-short-row.csv"],
     ":3: need t,x,y"),
    ("experiment-csv-missing", ["experiment", "--trajectory", "{x}/missing.csv"],
     "cannot read trajectory"),
    ("experiment-duration-negative", ["experiment", "--duration", "-1"], "--duration must be"),
    ("experiment-param-not-a-number", ["experiment", "--param", "k1=abc"], "needs a number"),
    ("experiment-param-out-of-range", ["experiment", "--param", "k1=-1"], "k1 = -1.0 is outside"),
    ("experiment-k2-wrong-sign", ["experiment", "--trajectory", "C1", "--param", "k2=-5",
                                  "--param", "k2_sign_rule=false"], "wrong sign"),
    ("table-duration-negative", ["table", "--duration", "-1"], "duration must be finite and > 0"),
    ("table-duration-nan", ["table", "--duration", "nan"], "duration must be finite and > 0"),
    ("table-duration-inf", ["table", "--duration", "inf"], "duration must be finite and > 0"),
    ("bench-core-steps-zero", ["bench", "core", "--steps", "0"], "--steps must be"),
    ("bench-core-mujoco-runs-zero", ["bench", "core", "--mujoco-runs", "0"],
     "--mujoco-runs must be"),
    ("table-plant-unknown", ["table", "--plant", "gazebo"], "unknown plant 'gazebo'"),
    ("bench-eval-hours-nan", ["bench", "eval", "--hours", "nan"], "--hours must be"),
    ("bench-ros-duration-negative", ["bench", "ros", "--duration", "-1"], "--duration must be"),
    # (a small study, so that a check that is gone fails fast instead of running one)
    ("bench-study-runs-zero", ["bench", "study", "--runs", "0", "--no-dask"],
     "--runs must be finite and > 0, got 0"),
    ("bench-study-duration-nan", ["bench", "study", "--runs", "2", "--duration", "nan",
                                  "--no-dask"], "--duration must be finite and > 0, got nan"),
    ("bench-study-scalar-sample-negative", ["bench", "study", "--runs", "2", "--duration", "1",
                                            "--scalar-sample", "-1", "--no-dask"],
     "--scalar-sample must be finite and > 0"),
    ("bench-study-repeat-zero", ["bench", "study", "--runs", "2", "--duration", "1",
                                 "--repeat", "0", "--no-dask"], "--repeat must be finite and > 0"),
    ("bench-study-workers-zero", ["bench", "study", "--runs", "2", "--duration", "1",
                                  "--workers", "0", "--no-dask"],
     "--workers must be finite and > 0"),
    ("bench-study-chunk-negative", ["bench", "study", "--runs", "2", "--duration", "1",
                                    "--chunk", "-3", "--no-dask"],
     "--chunk must be finite and > 0"),
] + [(f"gains-{name}", ["gains", "--trajectory", f"{{x}}/{name}.csv"], fragment)
     for name, (_, fragment) in CSV.items()] + [
    (f"eval-{name}", ["eval", "{x}/good", "--trajectory", f"{{x}}/{name}.csv"], CSV[name][1])
    for name in ("csv-not-a-number", "csv-time-backwards", "csv-binary")]

# Read as far as they go: exit 0, one warning line.
WARNINGS = [
    ("eval-truncated-recording", ["eval", "{x}/killed", "--trajectory", "line"], "is truncated"),
    ("eval-unreadable-metadata", ["eval", "{x}/bad_metadata"], "read without index"),
]


def _run(argv: list[str], x: Path):
    args = [a.replace("{x}", str(x)) for a in argv]
    return run_dwmr(*args, cwd=x)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    x = tmp_path_factory.mktemp("malformed")
    make_inputs(x)
    for src, dst in (("cut_in_chunk", "repair_cut"), ("damaged_chunk", "repair_damaged")):
        shutil.copytree(x / src, x / dst)     # repair keeps an original: its own copies
    cases = ERRORS + WARNINGS
    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = list(pool.map(lambda case: _run(case[1], x), cases))
    return x, {case[0]: proc for case, proc in zip(cases, procs, strict=True)}


@pytest.mark.parametrize("case, argv, fragment", ERRORS, ids=[c[0] for c in ERRORS])
def test_malformed_input_is_a_one_line_error(results, case, argv, fragment):
    _, res = results
    proc = res[case]
    lines = proc.stderr.splitlines()
    command = argv[0]
    print(f"dwmr {' '.join(argv)} -> exit {proc.returncode}: {proc.stderr.strip()}")
    assert "Traceback" not in proc.stderr
    assert proc.returncode != 0
    assert len(lines) == 1 and lines[0].startswith(f"dwmr {command}: error: "), proc.stderr
    assert fragment in lines[0]


@pytest.mark.parametrize("argv, fragment", [
    (["fields", "--section", "gains"], "argument --section: invalid choice: 'gains'"),
    (["fields", "--section"], "argument --section: expected one argument"),
    (["fields", "--json", "controller"], "unrecognized arguments: controller"),
], ids=["section-unknown", "section-missing", "extra-argument"])
def test_fields_refuses_bad_options_with_the_usage_and_lists_nothing(tmp_path, argv, fragment):
    """``dwmr fields`` has options only, which argparse checks: its usage, one error line,
    exit 2, and no field listed."""
    proc = run_dwmr(*argv, cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    print(f"dwmr {' '.join(argv)} -> exit {proc.returncode}: {lines[-1] if lines else ''}")
    assert proc.returncode == 2 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert lines[0].startswith("usage: dwmr") and fragment in lines[-1]
    assert lines[-1].startswith("dwmr: error: " if "unrecognized" in fragment
                                else "dwmr fields: error: ")


def test_a_bad_tolerance_is_refused_before_the_replay_runs(results):
    """``--tolerance -1`` on a good run: refused with nothing replayed (no result printed)."""
    _, res = results
    proc = res["replay-tolerance-negative"]
    print(f"dwmr replay ... --tolerance -1 -> exit {proc.returncode}, stdout {proc.stdout!r}")
    assert proc.returncode == 1 and proc.stdout == ""


@pytest.mark.parametrize("case, argv, fragment", WARNINGS, ids=[c[0] for c in WARNINGS])
def test_readable_damage_is_read_with_a_one_line_warning(results, case, argv, fragment):
    _, res = results
    proc = res[case]
    warnings = [ln for ln in proc.stderr.splitlines() if fragment in ln]
    print(f"dwmr {' '.join(argv)} -> exit {proc.returncode}: {proc.stderr.strip()}")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert len(warnings) == 1 and warnings[0].startswith(f"dwmr {argv[0]}: warning: ")
    assert all(ln.startswith(f"dwmr {argv[0]}: warning: ") for ln in proc.stderr.splitlines())


@pytest.mark.parametrize("case", ["repair-cut-in-chunk", "repair-damaged-chunk"])
def test_repair_that_recovers_nothing_keeps_the_original(results, case):
    x, res = results
    bag = x / {"repair-cut-in-chunk": "repair_cut", "repair-damaged-chunk": "repair_damaged"}[case]
    source = x / {"repair-cut-in-chunk": "cut_in_chunk",
                  "repair-damaged-chunk": "damaged_chunk"}[case]
    original = _mcap_file(source)
    kept = bag / (original.name + ".orig")
    assert kept.read_bytes() == original.read_bytes()
    assert (bag / "metadata.yaml.orig").read_text() == (source / "metadata.yaml").read_text()
