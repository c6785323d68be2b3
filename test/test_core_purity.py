"""The core and the nodes' pure counterparts run without ROS: importing them loads neither
rclpy nor any message package."""

import subprocess
import sys

CHECK = """
import sys
import dwmr_stsmc.core.closed_loop, dwmr_stsmc.core.gains, dwmr_stsmc.core.paper
import dwmr_stsmc.tools.table, dwmr_stsmc.tools.bench_core, dwmr_stsmc.rosenv
import dwmr_stsmc.ros.control_loop, dwmr_stsmc.ros.sim_loop, dwmr_stsmc.core.timed_path
import dwmr_stsmc.ros.params, dwmr_stsmc.core.timeparam, dwmr_stsmc.ros.follow_logic
ROS = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'nav_msgs', 'geometry_msgs', 'std_msgs',
       'std_srvs', 'diagnostic_msgs', 'rosgraph_msgs', 'tf2_msgs', 'matplotlib'}
bad = sorted(m for m in sys.modules if m.split('.')[0] in ROS)
print(','.join(bad))
"""


def test_core_and_the_pure_node_loops_import_no_ros_and_no_matplotlib():
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
