# The floor of the MuJoCo study (docs/robustness.md): C2 circles (0, 1.59) at radius 1.59 m,
# so it crosses a 5 degree ramp of 1 m (8.7 cm up) at x = 0.3-1.3 m onto a plateau twice a
# lap, and a wet square of 1 m (tyre friction 0.2 against the floor's 1.0) on its left side.
floor_friction: 1.0
ramp_angle: 5.0
ramp_x: 0.3
ramp_length: 1.0
patch_size: 1.0
patch_x: -1.4
patch_y: 2.2
patch_friction: 0.2
