name: tilted-plate
description: |
  Thesis C.1 (fig. C.5): the plate tilted. The thesis writes alpha_x = pi/8, alpha_y = pi/4;
  taken literally (22.5 and 45 degrees) the ball would leave the plate at once, and the other
  C.1 cases are in units ten times the SI value, so the same scale is used here:
  alpha_x = pi/80 = 0.0393 rad, alpha_y = pi/40 = 0.0785 rad. No noise, no delay.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10}
initial: {alpha_x: 0.039269908, alpha_y: 0.078539816}
metrics: {band_m: 0.002}
