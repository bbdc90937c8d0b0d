name: rectangle
description: |
  Thesis 4.1.3 / C.2 (fig. C.11): the ball follows a sharp-cornered 0.3 m x 0.2 m rectangle
  at 0.1 m/s (10 s per lap). No noise, no delay.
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
  ball: [{kind: rectangle, width: 0.3, height: 0.2, speed: 0.1}]
metrics: {band_m: 0.01}
