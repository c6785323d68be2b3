# Reference trajectory: ros2 run dwmr_stsmc reference --ros-args --params-file reference.yaml
# Published as a nav_msgs/Path (transient-local) whose poses carry their due times in
# header.stamp; republished whenever a parameter changes.
reference:
  ros__parameters:
    trajectory: "C1"           # C1, C2, circle, backward_circle, figure8, line, csv, a .csv
                               # file, or none (publish nothing: wait for plan / follow_path)
    file: ""                   # t,x,y (timed) or x,y (untimed) CSV for trajectory csv
    v: 0.0                     # m/s (0: the shape's default; C1 0.5, C2 1.0)
    w: 0.0                     # rad/s (0: the shape's default; C1 pi/10, C2 pi/5)
    ramp_in: true              # start at rest, acceleration at most accel_limit
    accel_limit: 0.5           # m/s^2
    start_time: 0.0            # s on the node clock (0: stamps from zero = on reception)
    start_delay: 2.0           # s after publication (with start_time 0)
    duration: 0.0              # s (0: as the shape; endless ones up to horizon)
    horizon: 300.0             # s
    sample_period: 0.02        # s between poses
    ramp_sample_period: 0.001  # s between poses during the ramp-in
    frame_id: "odom"
    follow_plans: true         # plan, odom and follow_path (false: only this trajectory,
                               # parameters served within 50 ms; start-up only)
    # Untimed paths (an x,y CSV above, the plan topic, follow_path goals) are
    # time-parameterised within these limits (dwmr_stsmc.core.timeparam):
    v_max: 0.5                 # m/s
    a_max: 0.5                 # m/s^2
    decel_max: 0.0             # m/s^2 (0: a_max)
    w_max: 1.0                 # rad/s, |v kappa| and turns in place
    a_lat_max: 0.5             # m/s^2, v^2 |kappa|
    alpha_max: 1.0             # rad/s^2, turns in place
    corner_tolerance: 0.1      # m: corners rounded, straight runs simplified within it
    plan_start_tolerance: 0.5  # m: a plan may start this far from the robot
    plan_lead: 0.1             # s: a plan's reference is due this long after it arrives
    use_goal_orientation: true # turn in place to the plan's last orientation
    use_path_orientations: false  # reverse legs from orientations (else: cusps > 90 deg)
    goal_xy_tolerance: 0.05    # m   FollowPath succeeds within these of the plan's end
    goal_theta_tolerance: 0.1  # rad
    progress_time: 5.0         # s   FAILED_TO_MAKE_PROGRESS after this long without moving
    progress_distance: 0.05    # m
    progress_angle: 0.1        # rad
    feedback_period: 0.1       # s
    # Plans in another frame than frame_id (nav2's in map), carried into it through /tf:
    tf_timeout: 0.3            # s   TF_ERROR when no transform comes within this
    retransform_distance: 0.02 # m   the remaining plan carried again past this move ...
    retransform_angle: 0.02    # rad ... or this turn of a newer transform
