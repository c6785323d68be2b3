"""The numpy CDR reader of the bag layer gives what rosbags' deserializer gives, field by field.

Messages are serialized by rosbags (ROS 2 Jazzy types) with random values and frame ids
of varying length (so string padding and 8-byte alignment move from message to message).
"""

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from dwmr_stsmc.bag import (
    Bag,
    CdrError,
    CdrRecords,
    RawTopic,
    decode_path,
    decode_poses,
    path_columns,
)
from dwmr_stsmc.bag.decode import _fast_poses, _fast_twists, _slow_poses, _slow_twists
from dwmr_stsmc.testing.synthetic_bags import message_builders

STORE = get_typestore(Stores.ROS2_JAZZY)
B = message_builders(STORE)


def bag_for_deserializing():
    return Bag(path="mem", kind="mcap", topics={}, counts={}, _typestore=STORE, _salvaged={})


def random_messages(kind: str, n: int, seed: int, little_endian: bool = True,
                    uniform: bool = False):
    """Random messages; ``uniform``: one frame id for all (one length, the sliced path)."""
    rng = np.random.default_rng(seed)
    frames = ["odom"] if uniform else ["", "o", "od", "odo", "odom", "map_frame_long_name"]
    out = []
    for k in range(n):
        t_ns = int(rng.integers(0, 2 ** 31 * 10 ** 9))  # sec fits int32
        x, y, th, v, w = rng.normal(size=5) * [10, 10, 3, 1, 1]
        frame = frames[k % len(frames)]
        if kind == "nav_msgs/msg/Odometry":
            msg = B["odometry"](t_ns, x, y, th, v, w, frame=frame,
                                child=frames[(k * 7) % len(frames)])
        elif kind == "geometry_msgs/msg/PoseStamped":
            msg = B["pose_stamped"](t_ns, x, y, th, frame=frame)
        elif kind == "geometry_msgs/msg/PoseWithCovarianceStamped":
            T = STORE.types
            ps = B["pose_stamped"](t_ns, x, y, th, frame=frame)
            msg = T[kind](header=ps.header, pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=ps.pose, covariance=rng.normal(size=36)))
        elif kind == "geometry_msgs/msg/Twist":
            msg = B["twist"](v, w)
        else:  # TwistStamped
            ps = B["pose_stamped"](t_ns, 0, 0, 0, frame=frame)
            msg = STORE.types[kind](header=ps.header, twist=B["twist"](v, w))
        out.append(bytes(STORE.serialize_cdr(msg, kind, little_endian=little_endian)))
    return out


def raw_topic(kind, data):
    log = np.arange(len(data), dtype=np.int64) * 15_000_000 + 1
    return RawTopic("/t", kind, log, data, True)


POSE_KINDS = ["nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
              "geometry_msgs/msg/PoseWithCovarianceStamped"]
TWIST_KINDS = ["geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"]


LAYOUTS = [False, True]
LAYOUT_IDS = ["varying-frame-ids", "one-frame-id"]


@pytest.mark.parametrize("uniform", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("kind", POSE_KINDS, ids=lambda k: k.split("/")[-1])
def test_numpy_pose_decoding_equals_rosbags_deserializer(kind, uniform):
    raw = raw_topic(kind, random_messages(kind, 200, seed=1, uniform=uniform))
    fast, slow = _fast_poses(raw), _slow_poses(raw, bag_for_deserializing())
    for name, a, b in zip(("t_ns", "pose", "v", "w"), fast, slow, strict=True):
        if a is None or b is None:
            assert a is b, name
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("uniform", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("kind", TWIST_KINDS, ids=lambda k: k.split("/")[-1])
def test_numpy_twist_decoding_equals_rosbags_deserializer(kind, uniform):
    raw = raw_topic(kind, random_messages(kind, 200, seed=2, uniform=uniform))
    fast, slow = _fast_twists(raw), _slow_twists(raw, bag_for_deserializing())
    for name, a, b in zip(("t_ns", "v", "w"), fast, slow, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("uniform", LAYOUTS, ids=LAYOUT_IDS)
def test_one_length_for_all_messages_selects_the_slicing_reader(uniform):
    kind = "nav_msgs/msg/Odometry"
    records = CdrRecords.of_messages(random_messages(kind, 20, seed=4, uniform=uniform))
    assert records.per_record is not uniform


def test_decoded_values_are_the_serialized_ones():
    data = [bytes(STORE.serialize_cdr(B["odometry"](123_456_789_012, 1.5, -2.5, 0.75, 0.3, -0.2),
                                      "nav_msgs/msg/Odometry"))]
    s = decode_poses(raw_topic("nav_msgs/msg/Odometry", data), bag_for_deserializing())
    got = (int(s.t_ns[0]), s.x[0], s.y[0], s.v[0], s.w[0])
    assert got == (123_456_789_012, 1.5, -2.5, 0.3, -0.2)
    assert s.theta[0] == pytest.approx(0.75, abs=1e-12)


def test_big_endian_cdr_falls_back_to_rosbags():
    kind = "nav_msgs/msg/Odometry"
    little = decode_poses(raw_topic(kind, random_messages(kind, 20, seed=3)),
                          bag_for_deserializing())
    big = decode_poses(raw_topic(kind, random_messages(kind, 20, seed=3, little_endian=False)),
                       bag_for_deserializing())
    np.testing.assert_array_equal(little.x, big.x)
    np.testing.assert_array_equal(little.t_ns, big.t_ns)


def test_unstamped_messages_use_log_times():
    kind = "nav_msgs/msg/Odometry"
    data = [bytes(STORE.serialize_cdr(B["odometry"](0, k, 0, 0, 0, 0), kind)) for k in range(5)]
    raw = raw_topic(kind, data)
    s = decode_poses(raw, bag_for_deserializing())
    assert not s.stamped
    np.testing.assert_array_equal(s.t_ns, raw.log_ns)


def random_path(n: int, seed: int, *, frames) -> bytes:
    rng = np.random.default_rng(seed)
    poses = [B["pose_stamped"](k * 20_000_000, *(rng.normal(size=3) * [10, 10, 3]),
                               frame=frames[k % len(frames)]) for k in range(n)]
    return bytes(STORE.serialize_cdr(B["path"](0, poses, frame="map_long"), "nav_msgs/msg/Path"))


def path_raw(data):
    return RawTopic("/reference", "nav_msgs/msg/Path", np.array([5_000], dtype=np.int64),
                    [data], True)


@pytest.mark.parametrize("n", [1, 2, 3, 200], ids=lambda n: f"{n}-poses")
@pytest.mark.parametrize("frames", [["odom"], ["o"], ["", "odom_x"]],
                         ids=["odom", "one-letter", "different-lengths"])
def test_path_read_in_place_equals_rosbags_deserializer(n, frames):
    data = random_path(n, seed=n, frames=frames)
    msg = STORE.deserialize_cdr(data, "nav_msgs/msg/Path")
    try:
        cols = path_columns(data)
    except CdrError:
        assert len({len(f) for f in frames}) > 1 and n > 2   # only when the layouts differ
        return
    assert cols.frame_id == "map_long"
    assert cols.stamps_ns.tolist() == [p.header.stamp.sec * 10 ** 9 + p.header.stamp.nanosec
                                       for p in msg.poses]
    assert cols.x.tolist() == [p.pose.position.x for p in msg.poses]
    assert cols.qz.tolist() == [p.pose.orientation.z for p in msg.poses]
    assert cols.qw.tolist() == [p.pose.orientation.w for p in msg.poses]


@pytest.mark.parametrize("frames", [["odom"], ["", "odom_x"]], ids=["one-layout", "fallback"])
def test_decoded_path_is_the_same_either_way(frames):
    data = random_path(50, seed=9, frames=frames)
    series = decode_path(path_raw(data), bag_for_deserializing())
    msg = STORE.deserialize_cdr(data, "nav_msgs/msg/Path")
    assert series.t_ns.tolist() == [5_000 + k * 20_000_000 for k in range(50)]  # relative
    assert series.x.tolist() == [p.pose.position.x for p in msg.poses]
