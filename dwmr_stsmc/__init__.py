"""dwmr_stsmc: super-twisting sliding-mode trajectory tracking for a Powerbot.

``dwmr_stsmc.core`` holds the paper's math and imports only the standard library and
numpy; ``dwmr_stsmc.ros`` holds the rclpy nodes; ``dwmr_stsmc.tools`` the ``dwmr`` command.
"""

__version__ = "0.1.0"
