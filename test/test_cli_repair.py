"""`dwmr repair`: MCAP bags cut off anywhere become readable by rosbags again."""

import json
import shutil
from pathlib import Path

import pytest
import yaml

from dwmr_stsmc.bag import BagError, open_bag
from dwmr_stsmc.cli.main import main as dwmr
from dwmr_stsmc.cli.repair import repair_bag
from dwmr_stsmc.testing.synthetic_bags import synthesize_run
from support.bags import anyreader_values, write_odometry


def killed_writer_bag(path: Path, *, total: int, flush_every: int) -> int:
    """Write like the recorder, flushing every ``flush_every`` messages, and 'die' without
    closing; return how many messages were flushed."""
    return write_odometry(path, total, flush_every=flush_every, killed=True)[1]


def test_unclosed_recorder_bag_is_refused_by_rosbags_before_repair(tmp_path):
    killed_writer_bag(tmp_path / "bag", total=250, flush_every=100)
    with pytest.raises(Exception, match="magic"):
        anyreader_values(tmp_path / "bag")


def test_repair_recovers_every_flushed_message(tmp_path):
    flushed = killed_writer_bag(tmp_path / "bag", total=250, flush_every=100)
    report = repair_bag(tmp_path / "bag")
    assert [(r.was_complete, r.rewritten, r.messages) for r in report] == [(False, True, flushed)]
    assert anyreader_values(tmp_path / "bag") == [float(k) for k in range(flushed)]


def test_repaired_metadata_yaml_matches_the_messages(tmp_path):
    flushed = killed_writer_bag(tmp_path / "bag", total=250, flush_every=100)
    repair_bag(tmp_path / "bag")
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]
    assert info["message_count"] == flushed
    assert info["duration"]["nanoseconds"] == (flushed - 1) * 10_000_000
    assert info["topics_with_message_count"][0]["topic_metadata"]["type"] == "nav_msgs/msg/Odometry"


def closed_writer_bag(path: Path, *, total: int, flush_every: int) -> Path:
    write_odometry(path, total, flush_every=flush_every)
    return next(path.glob("*.mcap"))


def cut(file: Path, fraction: float) -> None:
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * fraction)])


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.55, 0.8, 0.999],
                         ids=["5pct", "30pct", "55pct", "80pct", "last-byte-missing"])
def test_recorder_bag_cut_anywhere_repairs_to_a_prefix_of_its_messages(tmp_path, fraction):
    cut(closed_writer_bag(tmp_path / "bag", total=2000, flush_every=100), fraction)
    repair_bag(tmp_path / "bag")
    xs = anyreader_values(tmp_path / "bag")
    assert xs == [float(k) for k in range(len(xs))]
    assert len(xs) >= int(2000 * fraction) - 200   # at most the cut chunk and the summary


def test_rosbags_bag_cut_late_repairs_to_a_prefix_of_its_messages(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=60.0, reference=None, cmd_topic=None)
    cut(next((tmp_path / "bag").glob("*.mcap")), 0.8)
    repair_bag(tmp_path / "bag")
    with open_bag(tmp_path / "bag") as bag:
        assert not bag.truncated
        raw = bag.read(["/odom"])["/odom"]
    assert 0 < len(raw.data) < info["samples"]
    assert raw.log_ns.tolist() == info["t_ns"][: len(raw.data)].tolist()


def test_complete_files_are_left_untouched(tmp_path):
    synthesize_run(tmp_path / "bag", duration=5.0)
    mcap = next((tmp_path / "bag").glob("*.mcap"))
    before = mcap.read_bytes()
    (report,) = repair_bag(tmp_path / "bag")
    assert report.was_complete and not report.rewritten
    assert mcap.read_bytes() == before


def test_backup_keeps_the_original_file(tmp_path):
    killed_writer_bag(tmp_path / "bag", total=150, flush_every=50)
    mcap = next((tmp_path / "bag").glob("*.mcap"))
    original = mcap.read_bytes()
    repair_bag(tmp_path / "bag", backup=True)
    assert mcap.with_name(mcap.name + ".orig").read_bytes() == original


def test_a_single_mcap_file_is_repaired_in_place(tmp_path):
    flushed = killed_writer_bag(tmp_path / "bag", total=120, flush_every=40)
    single = tmp_path / "run.mcap"
    shutil.copy(next((tmp_path / "bag").glob("*.mcap")), single)
    repair_bag(single)
    assert anyreader_values(single) == [float(k) for k in range(flushed)]


def test_sqlite3_bag_is_not_repairable(tmp_path):
    info = synthesize_run(tmp_path / "bag", duration=1.0, storage="sqlite3")
    with pytest.raises(BagError, match="only MCAP"):
        repair_bag(info["path"])


def test_cli_prints_what_was_done_as_json(tmp_path, capsys):
    flushed = killed_writer_bag(tmp_path / "bag", total=90, flush_every=30)
    assert dwmr(["repair", str(tmp_path / "bag"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["files"][0]["messages"] == flushed and doc["files"][0]["rewritten"]


def test_cli_on_a_missing_bag_is_a_one_line_error(tmp_path, capsys):
    assert dwmr(["repair", str(tmp_path / "none")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file" in err[0]
