# The robustness study of docs/robustness.md:
#   dwmr study docs/study/harsh.yaml --out out/study-harsh
# The harsh class of `dwmr bench study` without the odometry's drifts (wheel slip, a
# mis-calibrated wheel radius or track): no controller that sees only odometry can correct
# them, and over 60 s they move every controller alike (38 % of C2 runs past 1 m).
trajectories: [C1, C2, figure8]
controllers:
  - stsmc                       # the package's STSMC: (25) + velocity feed-forward
  - stsmc:ff=none               # (25) as printed
  - fosmc_bl                    # (27) as printed
  - fosmc_bl:ff=reference       # (27) + the same feed-forward
  - kanayama                    # the 1990 law (its reference terms are a feed-forward)
  - kanayama:ff=none            # its feedback terms alone
runs: 1000
duration: 60.0
seed: 0
profile: nominal
vary:                           # uniform on [LO, HI) (quoted: YAML reads 0:0.05 as a number)
  payload: "0:100"                # kg, the Powerbot's maximum payload
  odom_period: "0.005:0.1"        # s, every velocity loop to the SIP default
  command_latency: "0:0.05"       # s
  actuator_lag: "0:0.03"          # s
  disturbance_force: "0:30"       # N
  disturbance_moment: "0:5"       # N m
  disturbance_freq: "0:0.5"       # Hz (0: constant)
  odom_noise_xy: "0:0.002"        # m
  odom_noise_theta: "0:0.002"     # rad
  friction_coulomb: "0:40"        # N, rolling resistance with payload
  friction_viscous: "0:20"        # N s/m
  start_offset_x: "-0.1:0.1"      # m
  start_offset_y: "-0.1:0.1"      # m
  start_offset_theta: "-0.1:0.1"  # rad
  torque_reduction: "0:0.3"       # battery sag
