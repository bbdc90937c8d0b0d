name: rounded-plate
description: |
  Thesis 4.3 (fig. 4.9): rolling ball (dx_B = dy_B = 0.1 m/s) on a displaced (x_P = y_P =
  0.05 m) convex plate of radius r_P = 0.4 m, with the rig's delays compensated. On the
  rounded plate the ball is unstable by itself; the thesis sees larger oscillations and a
  settling time of ~10 s instead of ~5 s. No noise.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
plate: {shape: rounded, radius: 0.4}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 15}
initial: {dx_B: 0.1, dy_B: 0.1, x_P: 0.05, y_P: 0.05}
metrics: {band_m: 0.002}
# On the convex plate the ball is unstable by itself: from 1 cm off the top it rolls 3 cm away
# within 0.35 s. The rig's supervisor therefore hands over to the controller after 0.1 s of the
# ball seen near the centre, not after the flat plate's 0.5 s (thesis 5.1).
rig: {supervisor: {catch_time: 0.1}}
