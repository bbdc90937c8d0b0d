"""The virtual rig: a simulated KRC, the ball's physics and two rendered cameras, as a process
apart from the loop, so that ``ballbal run`` takes the real rig's code path on any machine.

- :mod:`~ballbal.rig.virtual.rig`: the rig (KRC thread, ball, faults, control socket) and its
  settings;
- :mod:`~ballbal.rig.virtual.process`: the rig as a process, served (``ballbal virtual-rig``) or
  started and controlled;
- :mod:`~ballbal.rig.virtual.ball`: the ball integrated under the plate the KRC moves;
- :mod:`~ballbal.rig.virtual.cameras`: the camera side (rate, latency, faults, publishing), and
  :mod:`~ballbal.rig.virtual.camera_process`, the process it runs in;
- :mod:`~ballbal.rig.virtual.render`: the fast renderer of the Bayer frames (the reference is
  :mod:`ballbal.vision.render`);
- :mod:`~ballbal.rig.virtual.camera_link`: the shared-memory link that carries the frames to the
  loop;
- :mod:`~ballbal.rig.virtual.lockstep`: the virtual clock of a lockstep run.

The simulated KRC itself is :mod:`ballbal.robot.krc_sim` (beside the FRI client it talks to,
and used on its own by ``ballbal virtual-krc``), paced by :mod:`ballbal.robot.krc_runner`.
"""
