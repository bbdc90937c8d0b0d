name: basketball
description: |
  The thesis' basketball displaced by 0.1 m in x and y and rolling at
  0.1 m/s, camera noise of 1.5 cm, ball measurements 3 frames and robot poses 1 frame late,
  compensated by the EKF's replay; the linearised model runs beside the nonlinear one.
  Settling is judged against a 1 cm band (the camera noise is 1.5 cm).
ball: basketball
# LQR weights: DEFAULT_Q with ten times the weight on the plate's x/y rate and acceleration, so
# the controller moves the ball mostly by tilting and little by jerking the plate sideways:
# with the default weights the first second of a 0.1 m displacement needs plate accelerations
# of ~16 m/s^2 and a ball/plate friction coefficient of ~0.8 to keep the ball rolling.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 10, seed: 0}
initial: {x_B: 0.1, y_B: 0.1, dx_B: 0.1}
metrics: {band_m: 0.01}
