"""Closed-loop simulation and its metrics."""

