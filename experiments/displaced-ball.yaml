name: displaced-ball
description: |
  Thesis C.1 (fig. C.2): the ball off centre. The thesis writes x_B = y_B = 1 in units it
  does not state; the figures' scale suggests decimetres, so x_B = y_B = 0.1 m here.
  No noise, no delay (thesis 4.1.1).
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
initial: {x_B: 0.1, y_B: 0.1}
metrics: {band_m: 0.002}
