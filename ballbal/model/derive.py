"""Symbolic derivation of the ball dynamics (sympy), written out as plain Python for numba.

Run ``python -m ballbal.model.derive`` to regenerate ``ballbal/model/_generated.py``; nothing
imports sympy at run time. A test checks that the committed file is what this script writes.

Two models, each for a flat and a rounded (convex, radius r_P) plate, both with a pivot offset d
(the robot turns the plate about a point d below the centre of its top surface):

``physical``
    Newton-Euler for a rigid ball with point contact, rolling without slip (a nonholonomic
    constraint on velocities) and without rolling or spin friction. Written in the plate frame P
    (angular velocity w, angular acceleration a of the plate in P coordinates)::

        s      ball centre relative to the pivot, in P: [x, y, z_c(x, y) + d]
        n      contact normal in P (e_z flat; (s_surface - o)/(r_B + r_P) rounded)
        acc    ball acceleration in P coords: R^T p'' + a x s + w x (w x s) + 2 w x s' + s''
        Omega  ball angular velocity relative to the plate: (1/r_B) n x s' + (sigma - w.n) n
        w_B    ball angular velocity in P coords: w + Omega;   sigma = w_B . n (a state)
        I (d/dt w_B + w x w_B) = (-r_B n) x F,   F = m (acc + g R^T e_z)

    The three rotational equations are linear in (x'', y'', sigma').

``thesis``
    The Lagrangian of thesis section 2.4.1 as printed: the ball's rotational energy counts only its
    rotation relative to the plate, w_B = (1/r_B) n x s', and the plate's angular velocity is taken
    as the Euler rates [alpha_x', alpha_y', 0]. It is kept to reproduce the thesis' figures; the
    rounded plate uses the corrected (convex) geometry in both models.

Each model is written out as its residual e(z, a) = M(z) a + c(z) in the unknown accelerations
a = [x'', y'', sigma'] (z: ball and plate state): the code evaluates M and c, solves the 3 x 3
system, and gets the Jacobian by implicit differentiation, da/dz = -M^-1 de/dz at the solution.
This keeps the generated code small where the explicit solution of the rounded plate is not.
"""

from __future__ import annotations

import sys
from pathlib import Path

import sympy as sp

GENERATED = Path(__file__).with_name("_generated.py")

t = sp.Symbol("t")
# Plate motion as functions of time.
_ax, _ay = sp.Function("ax")(t), sp.Function("ay")(t)
_xp, _yp, _zp = (sp.Function(n)(t) for n in ("xp", "yp", "zp"))
# Ball coordinates in P as functions of time.
_x, _y = sp.Function("x")(t), sp.Function("y")(t)
_sg = sp.Function("sg")(t)

# Plain symbols that replace the functions and their derivatives in the result.
BALL_SYMBOLS = sp.symbols("x y dx dy sg")
PLATE_SYMBOLS = sp.symbols("ax ay dax day ddax dday dxp dyp dzp ddxp ddyp ddzp")
PARAM_SYMBOLS = sp.symbols("r m I g d rp", positive=True)


def _to_symbols(expr: sp.Expr) -> sp.Expr:
    """Replace time functions and their derivatives by plain symbols (highest order first)."""
    x, y, dx, dy, sg = BALL_SYMBOLS
    ax, ay, dax, day, ddax, dday, dxp, dyp, dzp, ddxp, ddyp, ddzp = PLATE_SYMBOLS
    ddx, ddy, dsg = sp.symbols("ddx ddy dsg")
    d = sp.Derivative
    table = [
        (d(_x, (t, 2)), ddx), (d(_y, (t, 2)), ddy), (d(_sg, t), dsg),
        (d(_ax, (t, 2)), ddax), (d(_ay, (t, 2)), dday),
        (d(_xp, (t, 2)), ddxp), (d(_yp, (t, 2)), ddyp), (d(_zp, (t, 2)), ddzp),
        (d(_x, t), dx), (d(_y, t), dy), (d(_ax, t), dax), (d(_ay, t), day),
        (d(_xp, t), dxp), (d(_yp, t), dyp), (d(_zp, t), dzp),
        (_x, x), (_y, y), (_sg, sg), (_ax, ax), (_ay, ay),
    ]
    for old, new in table:
        expr = expr.subs(old, new)
    return expr


def _rotation() -> sp.Matrix:
    """Plate -> world rotation R = R_y(alpha_y) R_x(alpha_x)."""
    cx, sx, cy, sy = sp.cos(_ax), sp.sin(_ax), sp.cos(_ay), sp.sin(_ay)
    r_x = sp.Matrix([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = sp.Matrix([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return r_y * r_x


def _geometry(rounded: bool) -> tuple[sp.Matrix, sp.Matrix]:
    """Ball centre relative to the pivot (in P) and the contact normal (in P)."""
    r, _m, _i, _g, d, rp = PARAM_SYMBOLS
    if rounded:
        rho = r + rp
        z_surface = sp.sqrt(rho**2 - _x**2 - _y**2) - rp
        normal = sp.Matrix([_x, _y, z_surface + rp]) / rho
    else:
        z_surface = r
        normal = sp.Matrix([0, 0, 1])
    return sp.Matrix([_x, _y, z_surface + d]), normal


def _plate_rates() -> tuple[sp.Matrix, sp.Matrix]:
    """Plate angular velocity and its derivative, both in P coordinates."""
    w = sp.Matrix([_ax.diff(t), _ay.diff(t) * sp.cos(_ax), -_ay.diff(t) * sp.sin(_ax)])
    return w, w.diff(t)


def physical(rounded: bool) -> sp.Matrix:
    """Residual (3,) of the physical model, linear in the unknowns [x'', y'', sigma']."""
    r, m, inertia, g, _d, _rp = PARAM_SYMBOLS
    s, n = _geometry(rounded)
    w, a = _plate_rates()
    rot = _rotation()
    p_ddot = sp.Matrix([_xp, _yp, _zp]).diff(t, 2)
    s_dot = s.diff(t)
    acc = rot.T * p_ddot + a.cross(s) + w.cross(w.cross(s)) + 2 * w.cross(s_dot) + s.diff(t, 2)
    gravity_p = rot.T * sp.Matrix([0, 0, g])
    omega_rel = n.cross(s_dot) / r + (_sg - w.dot(n)) * n
    w_ball = w + omega_rel
    force = m * (acc + gravity_p)
    residual = inertia * (w_ball.diff(t) + w.cross(w_ball)) + r * n.cross(force)
    return _to_symbols(residual)


def thesis(rounded: bool) -> sp.Matrix:
    """Residual (3,) of the thesis' Lagrangian (relative rotation only, Euler rates as w_P)."""
    r, m, inertia, g, _d, _rp = PARAM_SYMBOLS
    s, n = _geometry(rounded)
    rot = _rotation()
    w_plate = sp.Matrix([_ax.diff(t), _ay.diff(t), 0])
    p_plate = sp.Matrix([_xp, _yp, _zp])
    s_dot = s.diff(t)
    v_ball = p_plate.diff(t) + rot * s_dot + w_plate.cross(rot * s)
    w_ball = n.cross(s_dot) / r
    height = (p_plate + rot * s)[2]
    lagrangian = (m * v_ball.dot(v_ball) + inertia * w_ball.dot(w_ball)) / 2 - m * g * height
    equations = []
    for q in (_x, _y):
        dq = q.diff(t)
        equations.append(sp.diff(lagrangian, dq).diff(t) - sp.diff(lagrangian, q))
    # Third row: the thesis model has no spin; dsg = 0 keeps the system square (3 x 3).
    return _to_symbols(sp.Matrix(equations + [sp.Symbol("dsg")]))


#: Order of the arguments the Jacobians are taken with respect to (ball state, then plate).
JACOBIAN_WRT = BALL_SYMBOLS + PLATE_SYMBOLS


UNKNOWNS = sp.symbols("ddx ddy dsg")


def _emit(name: str, outputs: list[sp.Expr], doc: str) -> str:
    """Python source of ``name(b, pl, prm, a, out)`` computing ``outputs`` into ``out``."""
    replacements, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("c"), optimizations="basic")
    lines = [f"def {name}(b, pl, prm, a, out):", f'    """{doc}"""']
    lines.append("    x, y, dx, dy, sg = b[0], b[1], b[2], b[3], b[4]")
    lines.append("    ax, ay, dax, day, ddax, dday = pl[3], pl[4], pl[8], pl[9], pl[13], pl[14]")
    lines.append("    dxp, dyp, dzp, ddxp, ddyp, ddzp = pl[5], pl[6], pl[7], pl[10], pl[11], pl[12]")
    lines.append("    r, m, I, g, d, rp = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]")
    lines.append("    ddx, ddy, dsg = a[0], a[1], a[2]")
    printer = sp.printing.pycode
    for sym, expr in replacements:
        lines.append(f"    {sym} = {printer(expr)}")
    for i, expr in enumerate(reduced):
        lines.append(f"    out[{i}] = {printer(expr)}")
    return "\n".join(lines) + "\n"


def generate() -> str:
    """The whole generated module as text."""
    parts = [
        '"""Generated by ``python -m ballbal.model.derive``; do not edit.\n\n'
        "For each model and plate: ``<name>_system`` writes M (3 x 3, row-major) into out[0:9] and\n"
        "c (3,) into out[9:12] of the residual e = M a + c in a = [ddx_B, ddy_B, dsigma];\n"
        "``<name>_jac`` writes de/dz (3 x 17, row-major) at the accelerations ``a`` for\n"
        f"z = {', '.join(map(str, JACOBIAN_WRT))}.\n"
        "Arguments: ``b`` ball state [x_B, y_B, dx_B, dy_B, sigma] (sigma unused by ``thesis``),\n"
        "``pl`` plate state [q (5), dq (5), ddq (5)], ``prm`` [r_B, m_B, I_B, g, pivot depth, r_P].\n"
        '"""\n',
        "import math  # noqa: F401\n",
    ]
    for variant, builder in (("physical", physical), ("thesis", thesis)):
        for shape in ("flat", "rounded"):
            residual = builder(shape == "rounded")
            mass_matrix = residual.jacobian(sp.Matrix(UNKNOWNS))
            rest = residual.subs({u: 0 for u in UNKNOWNS})
            name = f"{variant}_{shape}"
            parts.append(_emit(name + "_system", list(mass_matrix) + list(rest),
                               f"M and c of the {variant} model, {shape} plate."))
            jac = residual.jacobian(sp.Matrix(JACOBIAN_WRT))
            parts.append(_emit(name + "_jac", list(jac), f"de/dz of the {variant} model, {shape} plate."))
    return "\n\n".join(parts)


if __name__ == "__main__":
    GENERATED.write_text(generate())
    sys.stdout.write(f"wrote {GENERATED}\n")
