"""Shared by the robot tests: a client's frozen start-up heap is handed back to the collector."""

from __future__ import annotations

import gc

import pytest


@pytest.fixture(autouse=True)
def _unfreeze_gc():
    """``FriClient.start`` freezes the heap (see ``ballbal.robot.realtime.freeze_gc``); undo it
    after each test so that the rest of the session collects as usual."""
    yield
    gc.unfreeze()
