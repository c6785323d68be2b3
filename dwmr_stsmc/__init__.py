"""dwmr_stsmc: super-twisting sliding-mode trajectory tracking for a Powerbot.

The layers, each importing only those before it:

- ``core``: the paper's math and the emulated Powerbot (standard library and numpy only);
- ``bag``: recordings in and out (rosbag2 MCAP, ROS 1, sqlite3), without rclpy;
- ``ros``: the four nodes, their wire I/O, parameters and process machinery;
- ``analysis``: evaluation of bags, replay, Monte Carlo studies and tuning;
- ``testing``: what the tests and the benchmarks share (ping-pong, load, synthetic bags);
- ``cli``: the ``dwmr`` command, one module per subcommand.
"""

__version__ = "0.1.0"
