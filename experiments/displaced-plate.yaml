name: displaced-plate
description: |
  Thesis C.1 (fig. C.3): the plate off its home pose. The thesis writes x_T = y_T = 5, z_T = 1
  in unstated units; read as centimetres: x_P = y_P = 0.05 m, z_P = 0.01 m.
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
initial: {x_P: 0.05, y_P: 0.05, z_P: 0.01}
metrics: {band_m: 0.002}
