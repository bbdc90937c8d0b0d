name: rectangle
description: |
  Thesis 4.1.3 / C.2 (fig. C.11): the ball follows a sharp-cornered 0.3 m x 0.2 m rectangle
  at 0.1 m/s (10 s per lap). No noise, no delay.
ball: basketball
# LQR weights: DEFAULT_Q with ten times the weight on the plate's x/y rate and acceleration, so
# the controller moves the ball mostly by tilting and little by jerking the plate sideways:
# with the default weights the first second of a 0.1 m displacement needs plate accelerations
# of ~16 m/s^2 and a ball/plate friction coefficient of ~0.8 to keep the ball rolling.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 20}
trajectory:
  ball: [{kind: rectangle, width: 0.3, height: 0.2, speed: 0.1}]
metrics: {band_m: 0.01}
