# Powerbot simulator: ros2 run dwmr_stsmc simulator --ros-args --params-file simulator.yaml
# The physical parameters default to the core's PowerbotParams, the uncertainties to the
# profile's fields; set any of them here (read-only once the node runs), e.g. payload: 50.0.
simulator:
  ros__parameters:
    profile: "sip100"          # nominal | sip100 (odometry every 0.1 s) | harsh
    plant: "emulated"          # emulated | mujoco (the extra mujoco)
    world: ""                  # plant mujoco: a YAML file of World fields; "": flat floor
    x0: 0.0                    # start pose (C1 and C2 start at the origin, heading +x)
    y0: 0.0
    theta0: 0.0
    use_stamped: false         # cmd_vel is TwistStamped
    publish_tf: true           # odom -> base_link on /tf (when tf2_msgs is installed)
    publish_clock: true        # own the time; run the other nodes with use_sim_time
    lockstep: false            # true: wait for each control instant's command
    control_period: 0.015      # s, the lockstep's control instants
    clock_period: 0.005        # s of sim time per /clock step (not in lockstep)
    real_time_factor: 1.0      # 0: as fast as possible
    lockstep_timeout: 0.5      # s of wall time the lockstep waits for a command
    clock_start: 1.0           # s, sim time at start
    start_time: 0.0            # s, robot held at rest until then (0: from the first step)
    stop_time: 0.0             # s, stop advancing at this sim time (0: never)
    paused: false
    diagnostics_period: 1.0    # s of wall time
