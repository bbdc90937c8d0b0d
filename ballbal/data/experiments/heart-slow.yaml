name: heart-slow
description: |
  Thesis 4.1.3 / C.2 (figs. 4.7, C.9): the ball follows a heart 0.3 m wide on the plate, one
  lap in 20 s, while the plate follows a circle of 0.05 m radius (10 s per lap). No noise,
  no delay. Stable, and the rolling contact needs little friction.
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
  ball: [{kind: heart, size: 0.3, period: 20.0, ramp_time: 1.0}]
  plate: [{kind: circle, radius: 0.05, period: 10.0, ramp_time: 2.0, coordinates: [x_P, y_P]}]
metrics: {band_m: 0.01, rms_from: 2.0}
