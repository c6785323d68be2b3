# Reference trajectory: ros2 run dwmr_stsmc reference --ros-args --params-file reference.yaml
# Published as a nav_msgs/Path (transient-local) whose poses carry their due times in
# header.stamp; republished whenever a parameter changes.
reference:
  ros__parameters:
    trajectory: "C1"           # C1, C2, circle, backward_circle, figure8, line, csv
    file: ""                   # t,x,y CSV for trajectory csv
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
