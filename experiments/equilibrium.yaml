name: equilibrium
description: |
  Thesis C.1 (fig. C.1): ball and plate at rest at the equilibrium, no noise, no delay.
  The ball must stay at the origin; linearised and nonlinear model agree exactly.
ball: basketball
# LQR weights: DEFAULT_Q with ten times the weight on the plate's x/y rate and acceleration, so
# the controller moves the ball mostly by tilting and little by jerking the plate sideways:
# with the default weights the first second of a 0.1 m displacement needs plate accelerations
# of ~16 m/s^2 and a ball/plate friction coefficient of ~0.8 to keep the ball rolling.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10}
metrics: {band_m: 0.001}
