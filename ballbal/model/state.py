"""The state, input and output vectors: ordering, names and units, defined once.

Everything else indexes vectors through the slices and names here, never through bare numbers.

State ``x`` (``n_states(spin)`` = 19, or 20 with the spin; SI units):

====== ============ ======= =============================================================
index  name         unit    meaning
====== ============ ======= =============================================================
0-4    x_P .. alpha_y m, rad plate pose q in W: x_P, y_P, z_P, alpha_x, alpha_y (alpha_z = 0)
5-9    dx_P ..      m/s,    its rate dq
                    rad/s
10-14  ddx_P ..     m/s^2,  its acceleration ddq (states of the robot inner loop)
                    rad/s^2
15-16  x_B, y_B     m       ball centre in the plate frame P (x, y coordinates)
17-18  dx_B, dy_B   m/s     their rates (relative to the plate, in P)
19     sigma        rad/s   the ball's angular velocity about the contact normal, in W
                            (``physical`` model only; absent from the ``thesis`` model)
====== ============ ======= =============================================================

Rotation plate -> world: ``R = R_y(alpha_y) @ R_x(alpha_x)``. alpha_y > 0 lowers the plate's +x
edge (the ball rolls to +x); alpha_x > 0 raises the +y edge (the ball rolls to -y).

Input ``u`` (5): the commanded plate pose r = [r_x_P, r_y_P, r_z_P, r_alpha_x, r_alpha_y].

Output ``y = h(x)`` (7): the measured plate pose q (5, from the robot) and the ball position
[x_B, y_B] in P (2, from the cameras).
"""

from __future__ import annotations

POSE_NAMES = ("x_P", "y_P", "z_P", "alpha_x", "alpha_y")
RATE_NAMES = tuple("d" + name for name in POSE_NAMES)
ACCEL_NAMES = tuple("dd" + name for name in POSE_NAMES)
BALL_NAMES = ("x_B", "y_B", "dx_B", "dy_B")
SPIN_NAME = "sigma"
INPUT_NAMES = tuple("r_" + name for name in POSE_NAMES)
OUTPUT_NAMES = POSE_NAMES + ("x_B", "y_B")

N_AXES = 5
N_ROBOT = 3 * N_AXES
N_INPUTS = N_AXES
N_OUTPUTS = len(OUTPUT_NAMES)

POSE = slice(0, 5)
RATE = slice(5, 10)
ACCEL = slice(10, 15)
ROBOT = slice(0, 15)
BALL = slice(15, 19)
BALL_POS = slice(15, 17)
BALL_VEL = slice(17, 19)
SPIN = 19

#: Output slices: the plate pose and the ball position.
OUT_POSE = slice(0, 5)
OUT_BALL = slice(5, 7)

_UNITS = {
    "x_P": "m", "y_P": "m", "z_P": "m", "alpha_x": "rad", "alpha_y": "rad",
    "x_B": "m", "y_B": "m", "dx_B": "m/s", "dy_B": "m/s", "sigma": "rad/s",
}


def n_states(spin: bool) -> int:
    """Number of states: 19, or 20 when the ball's spin is a state (``physical`` model)."""
    return N_ROBOT + len(BALL_NAMES) + (1 if spin else 0)


def state_names(spin: bool) -> tuple[str, ...]:
    """State names in vector order (CSV headers and plot labels use these)."""
    names = POSE_NAMES + RATE_NAMES + ACCEL_NAMES + BALL_NAMES
    return names + ((SPIN_NAME,) if spin else ())


def state_index(name: str, spin: bool = True) -> int:
    """Index of a named state; ``KeyError`` names the allowed ones."""
    names = state_names(spin)
    if name not in names:
        raise KeyError(f"unknown state {name!r}; allowed: {', '.join(names)}")
    return names.index(name)


def unit(name: str) -> str:
    """SI unit of a state, input or output name (``r_``/``d``/``dd`` prefixes handled)."""
    base = name[2:] if name.startswith("r_") else name
    if base in _UNITS:
        return _UNITS[base]
    for prefix, suffix in (("dd", "/s^2"), ("d", "/s")):
        if base.startswith(prefix) and base[len(prefix):] in _UNITS:
            return _UNITS[base[len(prefix):]] + suffix
    raise KeyError(f"no unit known for {name!r}")
