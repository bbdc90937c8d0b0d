name: measurement-noise
description: |
  Thesis 4.1.2 (fig. 4.3): standstill at the equilibrium with camera noise of 1.5 cm (the
  thesis: 1-2 cm), robot pose noise 0.1 mm and the rig's delays (ball 3 frames, robot 1),
  compensated by replay. The thesis reports a ball deviation below 1 mm.
  Estimator settings for a simulation without model error: the ball's random acceleration is
  set to 1e-4 m/s^2 (the default 0.02 stands for the real balls' imperfections, which this
  simulation does not have); the filter starts as on the rig, from the first camera
  measurement (1.5 cm off) with the default initial uncertainty. The thesis' d_max jump test (4 cm)
  is off: against the last accepted measurement it rejects 1 good frame in 10 at this noise
  and correlates the accepted noise; the innovation gate stays on. With 1.5 cm noise at
  50 Hz the estimate needs ~20 s of data to get below 1 mm, hence the long run and the RMS
  from 30 s.
ball: basketball
# LQR weights: the defaults (ballbal/experiment_sections.py, DEFAULT_Q) weigh the plate's x/y
# rate and acceleration enough that the controller moves the ball mostly by tilting, not by
# jerking the plate sideways; they are restated here so the file says what it designs.
controller:
  q: {dx_P: 1.0, dy_P: 1.0, ddx_P: 0.01, ddy_P: 0.01}
noise: {ball_std: 0.015, robot_std: 0.0001}
estimator:
  process_noise_ball: 0.0001
  d_max: null
simulation: {duration: 60}
metrics: {band_m: 0.005, rms_from: 30.0}
