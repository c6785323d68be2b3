"""The package's defaults under the short names the tests use: imported, never restated.

Each is read from its one home in the package (the controller's parameter table, the
node's, the Powerbot's), so a test follows a changed default.
"""

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.plant import PowerbotParams, Uncertainty
from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS

PERIOD = CONTROLLER_NODE_PARAMETERS["period"].default                # the control period, s
ODOM_TIMEOUT = CONTROLLER_NODE_PARAMETERS["odom_timeout"].default    # s
CLOCK_TIMEOUT = CONTROLLER_NODE_PARAMETERS["clock_timeout"].default  # s
DIST_STOP = CONTROLLER_NODE_PARAMETERS["dist_stop"].default          # m
V_MAX, W_MAX = PARAMETERS["v_max"].default, PARAMETERS["w_max"].default  # the Powerbot's
ACCEL_V, ACCEL_W = PARAMETERS["accel_v_max"].default, PARAMETERS["accel_w_max"].default
WATCHDOG_S = PowerbotParams().command_timeout    # the Powerbot firmware's, s
ODOM_PERIOD = Uncertainty().odom_period          # the simulator's odometry (nominal), s
