name: mismatch
description: |
  The push scenario (experiments/push.yaml: 0.2 m/s in eight directions, one push every 3 s)
  on a plant that is not the model: the true ball 30 % heavier with 30 % more inertia, the
  robot's inner loop 30 % slower, and the vision one frame later (4 frames) than the 3 the
  estimator compensates. The design and the estimator keep the nominal basketball.
ball: basketball
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 26, seed: 0}
disturbances:
  pushes:
    - {time: 2.0, dv: [0.2, 0.0]}
    - {time: 5.0, dv: [0.1414, 0.1414]}
    - {time: 8.0, dv: [0.0, 0.2]}
    - {time: 11.0, dv: [-0.1414, 0.1414]}
    - {time: 14.0, dv: [-0.2, 0.0]}
    - {time: 17.0, dv: [-0.1414, -0.1414]}
    - {time: 20.0, dv: [0.0, -0.2]}
    - {time: 23.0, dv: [0.1414, -0.1414]}
  mismatch: {mass_factor: 1.3, inertia_factor: 1.3, robot_pole_factor: 0.7, ball_delay_frames: 1}
metrics: {band_m: 0.005, event_band_m: 0.005}
