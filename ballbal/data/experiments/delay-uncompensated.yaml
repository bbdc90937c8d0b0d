name: delay-uncompensated
description: |
  As delay-compensated.yaml, but the EKF fuses each late measurement as if it were current
  (estimator.delay_compensation: none): the estimate lags the ball by 60 ms.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
estimator: {delay_compensation: none}
simulation: {duration: 10}
initial: {dx_B: 0.1, dy_B: 0.1, x_P: 0.05, y_P: 0.05}
metrics: {band_m: 0.01}
