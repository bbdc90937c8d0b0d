name: basketball
description: |
  The thesis' basketball displaced by 0.1 m in x and y and rolling at
  0.1 m/s, camera noise of 1.5 cm, ball measurements 3 frames and robot poses 1 frame late,
  compensated by the EKF's replay; the linearised model runs beside the nonlinear one.
  Settling is judged against a 1 cm band (the camera noise is 1.5 cm).
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 10, seed: 0}
initial: {x_B: 0.1, y_B: 0.1, dx_B: 0.1}
metrics: {band_m: 0.01}
