"""What the tests and the benchmarks share: the bare-rclpy ping-pong anchor, the recorder's
load publisher, and synthetic recordings with known figures. Not imported by the nodes."""
