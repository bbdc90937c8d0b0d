name: displaced-ball
description: |
  Thesis C.1 (fig. C.2): the ball off centre. The thesis writes x_B = y_B = 1 in units it
  does not state; the figures' scale suggests decimetres, so x_B = y_B = 0.1 m here.
  No noise, no delay (thesis 4.1.1).
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10}
initial: {x_B: 0.1, y_B: 0.1}
metrics: {band_m: 0.002}
