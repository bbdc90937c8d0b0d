"""Controller design (LQR) and reference trajectories."""

