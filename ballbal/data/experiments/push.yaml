name: push
description: |
  The basketball balanced at the centre and pushed: 0.2 m/s in eight directions, one push
  every 3 s, with the thesis' camera noise (1.5 cm) and delays (ball 3 frames, robot 1), the
  estimator started from the cameras as on the rig. Each push's peak excursion and its time
  back within 5 mm are in metrics.json (disturbance_events). The same file runs on the virtual
  rig (`ballbal run experiments/push.yaml`): the rig's loop catches the ball in its first
  second, so the first push comes at 2 s; its cameras are shown the ball displaced by the same
  1.5 cm noise (rig.virtual.ball_noise_std), so that `ballbal analyze` compares like with like.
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
rig:
  virtual: {ball_noise_std: 0.015}
metrics: {band_m: 0.005, event_band_m: 0.005}
