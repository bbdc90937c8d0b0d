name: rolling-in
description: |
  The basketball put down 10 cm off the centre rolling towards it at 0.2 m/s, with the
  thesis' camera noise (1.5 cm) and delays; the estimator starts from the cameras, which first
  see the ball at rest (as on the rig), and must learn its speed from the frames that follow.
  Caught and settled within 5 mm (metrics.json: disturbance_events).
ball: basketball
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 6, seed: 0}
disturbances:
  placements: [{time: 0.0, position: [0.1, 0.0], velocity: [-0.2, 0.0]}]
metrics: {band_m: 0.005, event_band_m: 0.005}
# On the rig the loop waits for the ball to be seen near the centre before it balances
# (thesis 5.1: 3 cm for 0.5 s); a rolling ball never stays there, so here the supervisor
# hands over as soon as the ball is seen on the plate for 0.1 s.
rig: {supervisor: {catch_radius: 0.2, catch_time: 0.1}}
