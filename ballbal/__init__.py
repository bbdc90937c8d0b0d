"""ballbal: balancing a ball on a plate held by a robot arm, watched by two cameras.

Model, LQR design, EKF, stereo vision, a KUKA FRI 1.x client and a virtual rig, driven by YAML
experiments through the ``ballbal`` command line. Importing the package imports nothing heavy:
each command imports what it uses, the compiled kernels' cache is set up where they are
imported.
"""

__version__ = "0.1.0"
