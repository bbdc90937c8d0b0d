name: ball-and-plate-circles
description: |
  Thesis C.2 (fig. C.8): the ball follows a circle of 0.1 m radius on the plate (8 s per
  lap) while the plate's centre follows a circle of 0.1 m radius in the world's x-y plane
  (10 s per lap), both growing over 2 s. No noise, no delay.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 20}
trajectory:
  ball: [{kind: circle, radius: 0.1, period: 8.0, ramp_time: 2.0}]
  plate: [{kind: circle, radius: 0.1, period: 10.0, ramp_time: 2.0, coordinates: [x_P, y_P]}]
metrics: {band_m: 0.01, rms_from: 4.0}
