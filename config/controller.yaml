# Controller node: ros2 run dwmr_stsmc controller --ros-args --params-file controller.yaml
# Every gain, limit and option, with the values of the paper's experiments (Section 4.2).
# Ranges and descriptions: ros2 param describe /controller <name>. A change at run time is
# checked and applied at the next tick, or refused with the reason (old value kept).
controller:
  ros__parameters:
    controller: "stsmc"        # stsmc | fosmc_bl | kanayama; a change resets its state
    period: 0.015              # s, the kinematic controller's period (paper: 15 ms)
    odom_timeout: 0.2          # s: older odometry -> zero command (SIP packets come every 0.1 s)
    dist_stop: 1.0             # m: farther from the reference -> zero command (0: off)
    use_stamped: false         # cmd_vel as TwistStamped (ros2aria wants Twist)
    predict_odometry: true     # predict the pose from the odometry stamp to the tick
    diagnostics_period: 0.0    # s between /diagnostics (0: every tick)
    frame_id: "odom"
    base_frame_id: "base_link"
    realtime_priority: 0       # SCHED_FIFO priority (0: default scheduler)
    # Safety (docs/reliability.md). A far-away stop (dist_stop) and an odometry jump are
    # latched: the robot stays stopped until `ros2 service call /controller/reset
    # std_srvs/srv/Trigger` or a new reference.
    check_frames: true         # refuse odometry not in frame_id -> base_frame_id
    odom_jump_xy: 0.15         # m: a pose this far off the previous one's prediction stops
    odom_jump_theta: 0.3       # rad: likewise for the heading (0: off)
    clock_timeout: 0.5         # s of wall time: /clock missing (use_sim_time) -> zero command
    lockstep: false            # on the package's lockstep simulator: its instants, odom reliable
    goal_xy_tolerance: 0.05    # m: after the reference ends, the goal is reached within this
    goal_theta_tolerance: 0.1  # rad   ... and this (zero command, GOAL_REACHED); 0 xy: off
    goal_settle_time: 1.0      # s: closing on the goal outside the tolerance, at most
    # Speed limit (also nav2's speed_limit topic, nav2_msgs/SpeedLimit, when nav2_msgs is
    # installed): the reference is slowed down to keep |v_r| within it (0: no limit).
    speed_limit: 0.0           # m/s
    speed_limit_accel: 0.5     # m/s^2: how hard the slowed reference may change speed
    # A robot that does not follow the command (a collision monitor's stop) for this long is
    # held: the reference waits for it, the integral terms freeze (0: never held).
    hold_detect_time: 0.3      # s
    # sliding surfaces (12)
    k1: 1.0
    k2: 5.0
    k3: 2.0
    k2_sign_rule: true         # k2 takes the sign of v_r (Theorem 2)
    # STSMC (25)
    a_v: 0.7
    b_v: 0.1
    a_w: 0.5
    b_w: 0.1
    feedforward: "reference"   # none: the printed law; reference: + (v_r cos theta_e, w_r)
    integral_init: "zero"
    # FOSMC-BL (27)
    rho_v: 1.0
    rho_w: 1.0
    eps_v: 0.1                 # 0: pure switching rho sign(sigma)
    eps_w: 0.1
    feedforward_bl: "none"     # none: the printed law (27); reference: + STSMC's feed-forward
    # Kanayama 1990
    kx: 2.0
    ky: 4.0
    ktheta: 4.0
    feedforward_kanayama: "reference"   # reference: the 1990 law; none: its feedback terms alone
    # Powerbot limits (paper Section 4.1) and the command's rate limits (a stop is immediate)
    v_max: 2.1
    w_max: 5.24
    accel_v_max: 8.0           # m/s^2
    accel_w_max: 25.0          # rad/s^2
    use_sim_time: false
