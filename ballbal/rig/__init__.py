"""The rig: the loop that runs it, the virtual rig it can run on, and the analysis of a run.

- :mod:`ballbal.rig.runtime`: ``ballbal run``'s loop, supervisor, FRI process and journal, the
  same on the real rig and the virtual one;
- :mod:`ballbal.rig.virtual`: the virtual rig (simulated KRC, ball physics, rendered cameras),
  a process apart from the loop, in real time or in lockstep;
- :mod:`ballbal.rig.analysis`: what a run's journals say afterwards (``ballbal analyze``,
  ``ballbal identify``).

Imports go to the modules themselves (``from ballbal.rig.runtime.loop import RigLoop``); the
packages re-export nothing.
"""
