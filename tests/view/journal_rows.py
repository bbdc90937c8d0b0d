"""A made-up rig journal for the view's tests: WAIT, BALANCE, FAULT; the ball unseen in rows
3-4 (both cameras) and 10 (the right camera only); no ground truth (a real rig)."""

from __future__ import annotations

import math

import numpy as np

from ballbal.model.state import POSE_NAMES
from ballbal.rig.runtime.loop import journal_columns

N_STEPS = 40
HOME = np.array([0.5, 0.1, 0.8, 0.0, 0.0])
COLUMNS = journal_columns(spin=False)


def journal_rows(n: int = N_STEPS) -> list[list]:
    """n rows in the order of :data:`COLUMNS`."""
    out = []
    for i in range(n):
        row = dict.fromkeys(COLUMNS, 0.0)
        row.update(ball_status="fused", quality="ok", t=100.0 + 0.02 * i,
                   state="WAIT" if i < 10 else "BALANCE" if i < 35 else "FAULT",
                   true_x_B=math.nan, true_y_B=math.nan)
        row.update({f"msr_{n}": HOME[k] for k, n in enumerate(POSE_NAMES)})
        row.update({f"cmd_{n}": HOME[k] for k, n in enumerate(POSE_NAMES)})
        row.update(u_left_px=300.0 + i, v_left_px=200.0, u_right_px=320.0, v_right_px=210.0,
                   r_left_px=40.0, r_right_px=41.0,
                   p_world_x=0.5 + 0.001 * i, p_world_y=0.1, p_world_z=0.922)
        if i in (3, 4):
            row.update(u_left_px=math.nan, v_left_px=math.nan, r_left_px=math.nan,
                       p_world_x=math.nan,
                       p_world_y=math.nan, p_world_z=math.nan, meas_x_B=math.nan,
                       meas_y_B=math.nan)
        if i in (3, 4, 10):
            row.update(u_right_px=math.nan, v_right_px=math.nan, r_right_px=math.nan)
        out.append([row[c] for c in COLUMNS])
    return out
