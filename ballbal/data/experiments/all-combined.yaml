name: all-combined
description: |
  Thesis C.1 (fig. C.6, fig. 4.2): displaced and rolling ball on a tilted, moving and displaced
  plate, the values of the single cases in SI (see their files): x_B = y_B = 0.1 m,
  dx_B = dy_B = 0.1 m/s, x_P = y_P = 0.05 m, z_P = 0.01 m, alpha_x = pi/80, alpha_y = pi/40 rad,
  and the plate moving at dx_P = dy_P = 0.1 m/s. No noise, no delay.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10}
initial: {x_B: 0.1, y_B: 0.1, dx_B: 0.1, dy_B: 0.1, x_P: 0.05, y_P: 0.05, z_P: 0.01,
          dx_P: 0.1, dy_P: 0.1, alpha_x: 0.039269908, alpha_y: 0.078539816}
metrics: {band_m: 0.002}
