name: mpc-tilt-bound
description: |
  Beyond the thesis (its future work, 3.3): the ball displaced by 0.15 m in x and 0.1 m in y,
  caught by the constrained model predictive controller with the LQR's weights, a 0.5 s
  horizon and each tilt angle bounded to 0.05 rad (2.9 deg) -- the LQR of the same weights
  commands up to 0.08 rad here -- and each component of the plate's acceleration to 5 m/s^2
  over the predicted states (the actual plant reaches 5.4 m/s^2 in x at the first move).
  The thesis' camera noise and delays, compensated by replay.
ball: basketball
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
  kind: mpc
  mpc: {horizon: 25, max_tilt: 0.05, max_acceleration: 5.0}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 10}
initial: {x_B: 0.15, y_B: 0.1}
metrics: {band_m: 0.01}
