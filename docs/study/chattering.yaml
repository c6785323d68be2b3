# Chattering (docs/robustness.md): the commands' total variation and averaged power of
# STSMC, FOSMC-BL and the first-order law without its boundary layer (eps = 0, pure
# switching), each with and without the feed-forward, across the actuator lag and the
# odometry period, on the nominal robot otherwise (deterministic: one robot per cell):
#   dwmr study docs/study/chattering.yaml --out DIR
#   dwmr study docs/study/chattering.yaml --set odom_quant_xy=0 --set odom_quant_theta=0 --out DIR2
trajectories: [C1, C2]
controllers:
  - stsmc
  - stsmc:ff=none
  - fosmc_bl
  - fosmc_bl:ff=reference
  - switching=fosmc_bl:eps_v=0:eps_w=0
  - switching+ff=fosmc_bl:eps_v=0:eps_w=0:ff=reference
runs: 1
duration: 60.0
seed: 0
profile: nominal
vary:
  actuator_lag: [0.0, 0.01, 0.02, 0.03, 0.05]
  odom_period: [0.005, 0.02, 0.05, 0.1]
