"""The real-time rig: virtual rig, control loop, safety supervisor, run journal."""

