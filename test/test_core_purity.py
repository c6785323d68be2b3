"""The core runs without ROS: importing it loads neither rclpy nor any message package."""

import subprocess
import sys

CHECK = """
import sys
import dwmr_stsmc.core.closed_loop, dwmr_stsmc.core.gains, dwmr_stsmc.core.paper
import dwmr_stsmc.tools.table, dwmr_stsmc.tools.bench_core, dwmr_stsmc.rosenv
import dwmr_stsmc.core.batch, dwmr_stsmc.tools.batch_pool, dwmr_stsmc.tools.bench_study
bad = sorted(m for m in sys.modules
             if m.split('.')[0] in {'rclpy', 'nav_msgs', 'geometry_msgs', 'std_msgs', 'matplotlib'})
print(','.join(bad))
"""


def test_core_imports_no_ros_and_no_matplotlib():
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
