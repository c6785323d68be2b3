"""Bags in and out: the layer beside the core, below the nodes and the tools.

It imports the core, numpy, yaml, mcap and rosbags (the last two inside the functions that
need them), never rclpy or a ROS message package: the recorder node and the tools use it,
and so can anything without ROS.

============================  ==========================================================
:mod:`.errors`                :class:`BagError` (what callers catch), :class:`CdrError`
:mod:`.definitions`           message definitions and RIHS01 hashes for the schemas
:mod:`.metadata`              ``metadata.yaml`` (rosbag2 version 9), the files of a bag
:mod:`.lock`                  the recording lock; whether a bag is being recorded
:mod:`.writer`                :class:`McapBagWriter`, crash-safe rosbag2 MCAP writing
:mod:`.reader`                :func:`open_bag` for every bag kind, salvage of cut MCAP files
:mod:`.cdr`                   :class:`CdrRecords`, the one reader of the CDR wire format
:mod:`.decode`                poses, commands, a timed Path, ``controller_state`` as arrays
:mod:`.state`                 the ``controller_state`` layout: field names, exact time
:mod:`.clock_map`             :class:`SimClockMap`: the sim time a message arrived at
:mod:`.playback`              what ``dwmr play`` publishes, when, with which QoS
:mod:`.synthetic`             recordings with known figures (tests, ``dwmr bench eval``)
============================  ==========================================================

The names below are re-exported here; :mod:`.playback` and :mod:`.synthetic` are not
(import them by name).
"""

from dwmr_stsmc.bag.cdr import CdrRecords
from dwmr_stsmc.bag.clock_map import SimClockMap
from dwmr_stsmc.bag.decode import (
    PATH_TYPE,
    POSE_TYPES,
    TWIST_TYPES,
    CmdSeries,
    PathColumns,
    PoseSeries,
    StateColumns,
    decode_controller_state,
    decode_path,
    decode_poses,
    decode_twists,
    path_columns,
)
from dwmr_stsmc.bag.definitions import MessageDefinition, message_definition
from dwmr_stsmc.bag.errors import BagError, CdrError, one_line
from dwmr_stsmc.bag.lock import (
    RECORDING_LOCK,
    bag_in_use,
    lock_holder,
    open_for_writing,
    recording_lock,
    release_recording_lock,
)
from dwmr_stsmc.bag.metadata import (
    FileStats,
    TopicMeta,
    bag_files,
    bag_metadata,
    qos_dict,
    write_metadata,
)
from dwmr_stsmc.bag.reader import MCAP_MAGIC, Bag, RawTopic, open_bag, scan_mcap
from dwmr_stsmc.bag.state import STATE_FIELDS, STATE_LABEL, STATE_TYPE, state_row, state_time_ns
from dwmr_stsmc.bag.writer import McapBagWriter

__all__ = ["Bag", "BagError", "CdrError", "CdrRecords", "CmdSeries", "FileStats", "MCAP_MAGIC",
           "McapBagWriter", "MessageDefinition", "PATH_TYPE", "POSE_TYPES", "PathColumns",
           "PoseSeries", "RECORDING_LOCK", "RawTopic", "STATE_FIELDS", "STATE_LABEL",
           "STATE_TYPE", "SimClockMap", "StateColumns", "TWIST_TYPES", "TopicMeta", "bag_files",
           "bag_in_use",
           "bag_metadata", "decode_controller_state", "decode_path", "decode_poses",
           "decode_twists", "lock_holder", "message_definition", "one_line", "open_bag",
           "open_for_writing", "path_columns", "qos_dict", "recording_lock",
           "release_recording_lock", "scan_mcap", "state_row", "state_time_ns", "write_metadata"]
