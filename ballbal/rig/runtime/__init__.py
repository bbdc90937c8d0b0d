"""The run-time rig: what ``ballbal run`` runs, on the real rig and on the virtual one alike.

- :mod:`~ballbal.rig.runtime.run`: ``ballbal run`` from start to report;
- :mod:`~ballbal.rig.runtime.loop`: one step per stereo frame, frames -> EKF -> controller ->
  supervisor -> limits -> FRI, with :mod:`~ballbal.rig.runtime.vision_stage` (the ball in both
  images, triangulated) and :mod:`~ballbal.rig.runtime.pose_history` (the plate's pose at a
  frame's capture time);
- :mod:`~ballbal.rig.runtime.supervisor`: the safety state machine, its moves blended by
  :mod:`~ballbal.rig.runtime.quintic`;
- :mod:`~ballbal.rig.runtime.fri_process`: the FRI client in a process of its own, and
  :mod:`~ballbal.rig.runtime.fri_tap`, its record of every answer;
- :mod:`~ballbal.rig.runtime.journal`: the crash-safe run directory, step journal and event log;
- :mod:`~ballbal.rig.runtime.settings`: the experiment's ``rig:`` section;
- :mod:`~ballbal.rig.runtime.camera_pairs`: the real rig's two cameras as the loop's frame reader
  (the virtual rig's arrive over :mod:`ballbal.rig.virtual.camera_link`);
- :mod:`~ballbal.rig.runtime.priority`: the threads' real-time priorities;
- :mod:`~ballbal.rig.runtime.status`: the live status line.
"""
