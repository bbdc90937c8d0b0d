"""Named sets of estimator settings (``estimator: {preset: NAME, ...}``; keys given beside the
preset override its values).

- ``thesis``: the thesis' numbers (sect. 2.6) read as standard deviations -- ball process
  noise 0.02 m/s^2, camera noise 0.05 m, robot 0.001, the jump test's d_max 4 cm (thesis
  5.3.1) -- and no maneuver detection: a filter
  that trusts its model far more than the cameras (its steady-state position gain at 50 Hz is
  0.018 per frame: a 0.2 m/s push leaves it 12 cm behind after 1 s). Kept to reproduce the
  thesis and to compare against.
"""

from __future__ import annotations

from typing import Any

#: What an experiment's estimator has beyond ``EstimatorSettings``' own defaults (which keep
#: the maneuver detection off, for filter models other than the plant's): maneuver detection
#: with re-fusion, chosen by measurement on experiments/push.yaml (eight 0.2 m/s pushes),
#: measurement-noise.yaml (standstill) and rolling-in.yaml -- a window of 10 ball NIS values
#: at a 1e-5 false-alarm probability (a false alarm costs a standstill seconds of averaging),
#: the window re-fused 25 frames back with the velocity step spread over +-4 frames around the
#: onset the innovations suggest.
EXPERIMENT_DEFAULTS: dict[str, Any] = {
    "maneuver_window": 10, "maneuver_probability": 0.99999, "maneuver_velocity_std": 0.3,
    "maneuver_refusion_frames": 25, "maneuver_onset_frames": 4,
}

ESTIMATOR_PRESETS: dict[str, dict[str, Any]] = {
    "thesis": {"process_noise_ball": 0.02, "process_noise_robot": 0.001,
               "measurement_noise_ball": 0.05, "measurement_noise_robot": 0.001,
               "d_max": 0.04, "maneuver_window": 0, "maneuver_refusion_frames": 0,
               "maneuver_onset_frames": None},
}
