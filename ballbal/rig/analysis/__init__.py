"""After a run: what its journals say (``ballbal analyze``, ``ballbal identify``, the report at
the end of ``ballbal run``).

- :mod:`~ballbal.rig.analysis.analyze`: the run's metrics, figures and simulation overlay;
- :mod:`~ballbal.rig.analysis.latency`: its latencies and the host's stalls;
- :mod:`~ballbal.rig.analysis.delay_measurement`: the vision delay measured from the journal
  (the estimator's compensation of it is :mod:`ballbal.estimation.delay`);
- :mod:`~ballbal.rig.analysis.disturbance_report`: each disturbance event beside the same one
  simulated;
- :mod:`~ballbal.rig.analysis.identify`: the robot's inner loop identified (poles and delay).
"""
