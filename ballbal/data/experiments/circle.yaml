name: circle
description: |
  Thesis 4.1.3 / C.2 (figs. 4.6, C.7): the ball follows a circle of 0.1 m radius on the
  plate, one lap in 8 s, growing from the centre over 2 s. No noise, no delay (as thesis 4.1).
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 20}
trajectory:
  ball: [{kind: circle, radius: 0.1, period: 8.0, ramp_time: 2.0}]
metrics: {band_m: 0.01, rms_from: 4.0}
