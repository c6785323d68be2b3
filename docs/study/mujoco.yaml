# The MuJoCo study of docs/robustness.md, on the floor of mujoco_world.yaml:
#   dwmr study docs/study/mujoco.yaml --world docs/study/mujoco_world.yaml --out out/study-mujoco
# and the same robots on the emulated plant (the batch engine), for the comparison:
#   dwmr study docs/study/mujoco.yaml --plant emulated --out out/study-mujoco-emulated
# The harsh class of harsh.yaml on C2, the three laws with and without the feed-forward;
# 50 robots (each MuJoCo run is a task of its own: about 2 s of CPU for 60 s).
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
plant: mujoco
vary:
  payload: "0:100"
  odom_period: "0.005:0.1"
  command_latency: "0:0.05"
  actuator_lag: "0:0.03"
  disturbance_force: "0:30"
  disturbance_moment: "0:5"
  disturbance_freq: "0:0.5"
  odom_noise_xy: "0:0.002"
  odom_noise_theta: "0:0.002"
  friction_coulomb: "0:40"
  friction_viscous: "0:20"
  start_offset_x: "-0.1:0.1"
  start_offset_y: "-0.1:0.1"
  start_offset_theta: "-0.1:0.1"
  torque_reduction: "0:0.3"
