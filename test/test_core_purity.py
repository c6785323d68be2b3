"""The core, the bag layer and the nodes' pure counterparts run without ROS: importing them
loads neither rclpy nor any message package nor matplotlib."""

import pkgutil
import subprocess
import sys

import pytest

import dwmr_stsmc.bag

BAG_MODULES = sorted(f"dwmr_stsmc.bag.{m.name}"
                     for m in pkgutil.iter_modules(dwmr_stsmc.bag.__path__))
PURE_MODULES = ["dwmr_stsmc.core.closed_loop", "dwmr_stsmc.core.gains", "dwmr_stsmc.core.paper",
                "dwmr_stsmc.core.timed_path", "dwmr_stsmc.cli.table",
                "dwmr_stsmc.cli.bench.core", "dwmr_stsmc.ros.process.rosenv",
                "dwmr_stsmc.ros.nodes.control_loop",
                "dwmr_stsmc.ros.nodes.sim_loop", "dwmr_stsmc.ros.params", "dwmr_stsmc.bag",
                "dwmr_stsmc.core.batch", "dwmr_stsmc.analysis.batch_pool",
                "dwmr_stsmc.cli.bench.study", "dwmr_stsmc.core.timeparam",
                "dwmr_stsmc.ros.nodes.follow_logic"]
CHECK = """
import importlib, sys
for name in sys.argv[1:]:
    importlib.import_module(name)
ROS = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'nav_msgs', 'geometry_msgs', 'std_msgs',
       'std_srvs', 'diagnostic_msgs', 'rosgraph_msgs', 'tf2_msgs', 'matplotlib'}
bad = sorted(m for m in sys.modules if m.split('.')[0] in ROS)
print(','.join(bad))
"""


# What the layer's functions import when they run (rosbags, mcap), too.
USE_THE_BAG_LAYER = """
import sys, tempfile
from pathlib import Path
from dwmr_stsmc.bag import decode_poses, open_bag
from dwmr_stsmc.testing.synthetic_bags import synthesize_closed_loop
with tempfile.TemporaryDirectory() as tmp:
    synthesize_closed_loop(Path(tmp) / "bag", duration=0.5, state=True)
    with open_bag(Path(tmp) / "bag") as b:
        decode_poses(b.read(["/odom"])["/odom"], b)
"""


def _loaded_ros(modules, code: str = "") -> str:
    out = subprocess.run([sys.executable, "-c", code + CHECK, *modules], capture_output=True,
                         text=True, check=True)
    return out.stdout.strip()


def test_core_and_the_pure_node_loops_import_no_ros_and_no_matplotlib():
    assert _loaded_ros(PURE_MODULES) == ""


def test_the_bag_layer_has_the_modules_of_its_map():
    assert {m.rsplit(".", 1)[1] for m in BAG_MODULES} >= {
        "cdr", "decode", "definitions", "errors", "lock", "metadata", "reader", "state",
        "writer"}


@pytest.mark.parametrize("module", BAG_MODULES, ids=lambda m: m.rsplit(".", 1)[1])
def test_every_bag_module_imports_no_ros_and_no_matplotlib(module):
    assert _loaded_ros([module]) == ""


def test_reading_and_writing_bags_loads_no_ros():
    assert _loaded_ros([], USE_THE_BAG_LAYER) == ""
