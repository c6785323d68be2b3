"""The recorder's bag writer (``McapBagWriter``) without ROS: splits, flush, definitions."""

import json
import sys
from pathlib import Path

import pytest
import yaml

from dwmr_stsmc.bag import BagError, McapBagWriter, message_definition, open_bag, qos_dict
from support.bags import STEP_NS, anyreader_values, odom_bytes, write_odometry


def write(path: Path, n: int, **options) -> McapBagWriter:
    return write_odometry(path, n, **options)[0]


@pytest.mark.parametrize("options,files", [({"max_duration_ns": 100 * STEP_NS}, 5),
                                           ({"max_size_bytes": 60_000}, None)],
                         ids=["by-duration", "by-size"])
def test_split_bag_reads_back_whole(tmp_path, options, files):
    w = write(tmp_path / "bag", 500, chunk_size=16_384, **options)
    names = sorted(p.name for p in (tmp_path / "bag").glob("*.mcap"))
    assert len(names) == (files or len(names)) and len(names) > 1
    assert names == sorted(f.name for f in w.files)
    assert anyreader_values(tmp_path / "bag") == [float(k) for k in range(500)]


def test_split_files_are_listed_in_metadata_with_their_counts(tmp_path):
    write(tmp_path / "bag", 500, max_duration_ns=100 * STEP_NS)
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]
    assert [f["path"] for f in info["files"]] == info["relative_file_paths"]
    assert [f["message_count"] for f in info["files"]] == [100] * 5
    assert info["message_count"] == 500


def test_what_was_flushed_survives_a_crash_copy(tmp_path):
    """A copy of the file taken right after flush() (what a SIGKILL leaves) holds
    every message written before it."""
    w = McapBagWriter(tmp_path / "bag")
    w.add_topic("/odom", "nav_msgs/msg/Odometry", qos=[qos_dict()])
    for k in range(300):
        w.write("/odom", k * STEP_NS, odom_bytes(k))
    w.flush()
    for k in range(300, 340):
        w.write("/odom", k * STEP_NS, odom_bytes(k))   # not flushed: may be lost
    crash = tmp_path / "crash"
    crash.mkdir()
    (crash / "metadata.yaml").write_bytes((tmp_path / "bag" / "metadata.yaml").read_bytes())
    (crash / "bag_0.mcap").write_bytes((tmp_path / "bag" / "bag_0.mcap").read_bytes())
    w.close()
    with open_bag(crash) as bag:
        assert bag.truncated
        assert bag.counts["/odom"] == 300


@pytest.mark.parametrize("fsync", [True, False, "background"], ids=["sync", "none", "thread"])
def test_every_fsync_mode_writes_the_same_messages(tmp_path, fsync):
    write(tmp_path / "bag", 50, fsync=fsync)
    assert anyreader_values(tmp_path / "bag") == [float(k) for k in range(50)]


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_compressed_chunks_read_with_rosbags_and_mcap(tmp_path, compression):
    from mcap.reader import make_reader

    write(tmp_path / "bag", 50, compression=compression)
    assert anyreader_values(tmp_path / "bag") == [float(k) for k in range(50)]
    with open(next((tmp_path / "bag").glob("*.mcap")), "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 50


def test_existing_directory_is_not_overwritten(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(BagError, match="exists already"):
        McapBagWriter(tmp_path / "bag")


def test_file_carries_the_rosbag2_metadata_record_like_ros2_bag(tmp_path):
    from mcap.reader import make_reader

    write(tmp_path / "bag", 10)
    with open(next((tmp_path / "bag").glob("*.mcap")), "rb") as f:
        records = list(make_reader(f).iter_metadata())
    (record,) = [r for r in records if r.name == "rosbag2"]
    info = yaml.safe_load(record.metadata["serialized_metadata"])
    assert info["message_count"] == 10


def test_definition_missing_from_rosbags_comes_from_the_installed_msg_files():
    """nav_msgs/Goals is not in rosbags' Jazzy store (0.11); its hash must equal the one
    rosidl generated into the installed type description."""
    d = message_definition("nav_msgs/msg/Goals")
    described = Path(sys.prefix) / "share" / "nav_msgs" / "msg" / "Goals.json"
    if not described.exists():
        pytest.skip("no installed nav_msgs/msg/Goals.json to compare with")
    doc = json.loads(described.read_text())
    hashes = [h["hash_string"] for h in doc["type_hashes"]
              if h["type_name"] == "nav_msgs/msg/Goals"]
    assert d.rihs01 == hashes[0]
    assert d.text.startswith("std_msgs/Header header")


def test_unknown_type_is_a_bag_error():
    with pytest.raises(BagError, match="no_such_pkg"):
        message_definition("no_such_pkg/msg/Nothing")
