"""Whether a run's rolling contact could hold: the model assumes it, the check tests it.

The ball models roll without slipping and never lift off. ``contact_check`` takes a simulated
run's sampled states and asks whether the contact force that rolling needs could exist: a
positive normal force and a friction force within ``FRICTION_COEFFICIENT`` times it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ballbal.model.ball import centre_and_normal, rotation

#: Static friction coefficient ball/plate assumed by the rolling-contact check (rubber or
#: leather on a coated plate: 0.5-0.8; the lower end, so the check warns early).
FRICTION_COEFFICIENT = 0.6


@dataclass(frozen=True)
class ContactCheck:
    """Whether the model's rolling contact could hold along a run (it is assumed, not enforced).

    From the ball centre's acceleration in W (second differences of the sampled positions),
    the contact force per unit mass is ``f = a + g e_z``; its component along the plate normal
    ``N`` must stay > 0 (else the ball lifts off), and the tangential part must stay within
    ``FRICTION_COEFFICIENT * N`` (else it slips).

    Attributes
    ----------
    min_normal : smallest normal force per unit mass, m/s^2.
    max_friction_ratio : largest |f_t| / N (the friction coefficient the rolling needs).
    holds : N > 0 and the ratio <= FRICTION_COEFFICIENT throughout.
    first_violation : time (s) of the first sample breaking either, or None.
    """

    min_normal: float
    max_friction_ratio: float
    holds: bool
    first_violation: float | None


def contact_check(t: np.ndarray, states: np.ndarray, params: Any,
                  impulses: Any = ()) -> ContactCheck:
    """Rolling-contact check for sampled states (S, n) at times t (S,) (see ``ContactCheck``).

    ``impulses``: sample indices at which the state jumps (a push, a ball put down: the
    finger's force, not the plate's); the accelerations across them are not judged."""
    if len(t) < 3:
        return ContactCheck(float(params.gravity), 0.0, True, None)
    centre, n_plate = centre_and_normal(states[:, 15], states[:, 16], params)
    rot = rotation(states[:, 3], states[:, 4])
    pos = states[:, :3] + np.einsum("sij,sj->si", rot, centre)
    normal = np.einsum("sij,sj->si", rot, n_plate)
    dt = np.diff(t)
    acc = 2 * ((pos[2:] - pos[1:-1]) / dt[1:, None] - (pos[1:-1] - pos[:-2]) / dt[:-1, None]) / (
        dt[1:, None] + dt[:-1, None])
    force = acc + np.array([0.0, 0.0, params.gravity])
    n = np.sum(force * normal[1:-1], axis=1)
    tangential = np.linalg.norm(force - n[:, None] * normal[1:-1], axis=1)
    ratio = tangential / np.maximum(n, 1e-12)
    judged = np.ones(len(n), dtype=bool)
    for i in impulses:  # acc[j] spans samples j .. j + 2
        judged[max(0, i - 2):max(0, i)] = False
    n = np.where(judged, n, np.inf)
    ratio = np.where(judged, ratio, 0.0)
    bad = (n <= 0) | (ratio > FRICTION_COEFFICIENT)
    first = float(t[1:-1][bad][0]) if bad.any() else None
    return ContactCheck(float(n.min()), float(ratio.max()), not bad.any(), first)
