name: heart-fast
description: |
  Thesis C.2 (fig. C.10): the heart of heart-slow ten times as fast (2 s per lap). The thesis
  reports the nonlinear system unstable, the ball unable to follow. In ballbal's (corrected)
  model with an ideal robot (simulation.command_limits: false) the loop keeps the ball on the
  plate, but only with tilts of ~0.56 rad and plate accelerations that the rolling contact
  cannot transmit: it needs a ball/plate friction coefficient of ~0.7, above the 0.6 assumed
  (metrics.json: rolling_contact_holds false, stable false), so the ball would slip and the
  model's no-slip premise fails; the tracking error is ~8 cm RMS against ~7 mm for heart-slow.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.0, robot_std: 0.0}
delay: {ball_frames: 0, robot_frames: 0}
simulation: {duration: 10, command_limits: false}
trajectory:
  ball: [{kind: heart, size: 0.3, period: 20.0, time_scale: 10.0, ramp_time: 1.0}]
  plate: [{kind: circle, radius: 0.05, period: 10.0, ramp_time: 2.0, coordinates: [x_P, y_P]}]
metrics: {band_m: 0.01, rms_from: 2.0}
