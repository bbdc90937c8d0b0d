name: delay-compensated
description: |
  Thesis 4.2 (fig. 4.8): rolling ball (dx_B = dy_B = 0.1 m/s) on a displaced plate
  (x_P = y_P = 0.05 m) with the rig's delays -- ball measurements 3 frames (60 ms) late,
  robot poses 1 frame -- and camera noise of 1.5 cm; the EKF compensates by buffering and
  replaying the model to the present (thesis 2.6.1). Compare delay-uncompensated.yaml.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
estimator: {delay_compensation: replay}
simulation: {duration: 10}
initial: {dx_B: 0.1, dy_B: 0.1, x_P: 0.05, y_P: 0.05}
metrics: {band_m: 0.01}
