name: gymnastic-ball
description: |
  Thesis 5.2.3: the gymnastic ball (r 0.085 m, m 0.417 kg, I 0.0012 kg m^2) instead of the
  basketball, displaced by 0.1 m in x and y, with camera noise of 1.5 cm and the rig's delays
  compensated. Compare basketball.yaml (the same case with the basketball).
ball: gymnastic
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 10}
initial: {x_B: 0.1, y_B: 0.1}
metrics: {band_m: 0.01}
