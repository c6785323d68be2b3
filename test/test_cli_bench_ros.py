"""The anchor of ``dwmr bench ros`` (two bare rclpy processes answering each other) runs and
measures: the figure the nodes' lockstep speed is held against (issue 10)."""

from dwmr_stsmc.cli.bench.ros import pingpong_rtf
from dwmr_stsmc.ros.process.rosenv import isolate_this_process


def test_pingpong_anchor_measures_round_trips(tmp_path):
    isolate_this_process()
    rtf = pingpong_rtf(str(tmp_path), seconds=1.0)
    print(f"bare rclpy pingpong: lockstep factor {rtf:.1f} (round trips a second x 15 ms)")
    assert rtf > 1.0        # 20-46 on an idle 2-core machine; far below 1 means no exchange
