# Background of the one-at-a-time sweeps (docs/robustness.md, where each controller breaks):
# the nominal Powerbot with odometry noise and start offsets sampled, so that p95 is over
# robots that differ only by what a lab cannot fix; the swept quantity on a grid:
#   dwmr study docs/study/lab.yaml --vary command_latency=0,0.025,0.05,... --out DIR
trajectories: [C2]
controllers:
  - stsmc
  - stsmc:ff=none
  - fosmc_bl
  - fosmc_bl:ff=reference
  - kanayama
  - kanayama:ff=none
runs: 50
duration: 60.0
seed: 0
profile: nominal
vary:                           # uniform on [LO, HI) (quoted: YAML reads 0:0.05 as a number)
  odom_noise_xy: "0:0.002"        # m
  odom_noise_theta: "0:0.002"     # rad
  start_offset_x: "-0.1:0.1"      # m
  start_offset_y: "-0.1:0.1"      # m
  start_offset_theta: "-0.1:0.1"  # rad
