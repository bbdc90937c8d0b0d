"""Stereo vision: geometry, calibration, colour model, ball finding, rendering, sources."""

