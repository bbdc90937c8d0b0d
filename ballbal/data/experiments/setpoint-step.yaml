name: setpoint-step
description: |
  Thesis 5.4 (fig. 5.8): at t = 2 s the plate's set-point y_P steps from 0 to 0.2 m, all
  other references unchanged; camera noise 1.5 cm, the rig's delays compensated. The thesis
  sees overshoot and oscillation of plate and ball and ~10 s settling.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 15}
trajectory:
  plate: [{kind: step, coordinate: y_P, steps: [[2.0, 0.2]]}]
metrics: {step_time: 2.0, band_m: 0.01, band_fraction: 0.05}
