name: equilibrium
description: |
  Thesis C.1 (fig. C.1): ball and plate at rest at the equilibrium, no noise, no delay.
  The ball must stay at the origin; linearised and nonlinear model agree exactly.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10}
metrics: {band_m: 0.001}
