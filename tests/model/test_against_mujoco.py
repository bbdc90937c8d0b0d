"""ballbal's ball model against an independent physics engine (MuJoCo, ``mujoco_reference.py``).

The plate moves on all five axes at once (smooth sums of sines, a few centimetres and degrees);
ballbal's ``physical`` model, driven by the same plate motion and integrated by scipy, must follow
MuJoCo's ball to half a millimetre, and the ``thesis`` model (which leaves the plate's own
rotation out of the ball's rotational energy) must be measurably worse. Both balls on the flat
plate, the pivot 2 cm below the surface as on the rig, and a rounded (convex) plate.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ballbal.model.ball import ball_derivative
from ballbal.model.params import BallParams, ModelParams, PlateParams
from mujoco_reference import (
    PlateGeometry,
    SineMotion,
    plate_angular_velocity_world,
    simulate_mujoco,
    world_from_plate_rotation,
)

DURATION = 3.0  # s
TOLERANCE = 0.5e-3  # m, max over the trajectory
ACHIEVED = 1e-5  # m: what ``physical`` does (about 1e-7 m); a bound that catches subtler errors
BALLS = {  # radius (m), mass (kg), inertia (kg m^2), thesis 5.1
    "basketball": (0.122, 0.94, 0.0093),
    "gymnastic": (0.085, 0.417, 0.0012),
}
CASES = {  # ball, ballbal's plate, the same plate in MuJoCo
    "basketball-flat": ("basketball", PlateParams(), PlateGeometry()),
    "gymnastic-flat": ("gymnastic", PlateParams(), PlateGeometry()),
    "basketball-pivot-2cm": ("basketball", PlateParams(pivot_depth=0.02),
                             PlateGeometry(pivot_depth=0.02)),
    "basketball-rounded-5m": ("basketball", PlateParams(shape="rounded", radius=5.0),
                              PlateGeometry(radius=5.0)),
}


def combined_motion(seed: int) -> SineMotion:
    """Three sines per axis: up to ~3 cm on x_P, y_P, z_P and ~4 degrees on alpha_x, alpha_y."""
    rng = np.random.default_rng(seed)
    n_terms = 3
    amplitude = np.array([0.03, 0.03, 0.03, np.deg2rad(4.0), np.deg2rad(4.0)])
    return SineMotion(offset=np.zeros(5),
                      amplitude=amplitude[:, None] * rng.uniform(0.5, 1.0, (5, n_terms)) / 2,
                      omega=2 * np.pi * rng.uniform(0.3, 1.2, (5, n_terms)),
                      phase=rng.uniform(0, 2 * np.pi, (5, n_terms)))


def simulate_ballbal(motion: SineMotion, params: ModelParams, ball0: np.ndarray,
                     t: np.ndarray) -> np.ndarray:
    """ballbal's ball on the prescribed plate motion: x_B, y_B at times ``t`` (n,), shape (n, 2)."""
    q, dq, _ = motion(0.0)
    state0 = np.asarray(ball0, float)
    if params.has_spin:  # zero spin relative to the plate, as the MuJoCo ball starts
        normal = world_from_plate_rotation(q)[:, 2]
        state0 = np.append(state0, normal @ plate_angular_velocity_world(q, dq))

    def rhs(time: float, ball_state: np.ndarray) -> np.ndarray:
        return ball_derivative(ball_state, np.concatenate(motion(time)), params)

    solution = solve_ivp(rhs, (t[0], t[-1]), state0, method="DOP853", t_eval=t,
                         rtol=1e-9, atol=1e-12)
    assert solution.success, solution.message
    return solution.y[:2].T


BALL0 = np.array([0.02, -0.01, 0.03, 0.02])  # [x_B, y_B, dx_B, dy_B] at t = 0


def deviations(motion: SineMotion, ball_name: str, plate_params: PlateParams = PlateParams(),
               plate_geometry: PlateGeometry = PlateGeometry()) -> tuple[dict[str, float], np.ndarray]:
    """Max deviation (m) of each ballbal variant from MuJoCo, and MuJoCo's ball travel (2,) (m)."""
    radius, mass, inertia = BALLS[ball_name]
    t, mujoco_xy = simulate_mujoco(motion, radius, mass, inertia, BALL0, DURATION,
                                   plate=plate_geometry)
    ball = BallParams(name=ball_name, radius=radius, mass=mass, inertia=inertia)
    errors = {}
    for variant in ("physical", "thesis"):
        params = ModelParams(ball=ball, plate=plate_params, variant=variant)
        errors[variant] = np.abs(simulate_ballbal(motion, params, BALL0, t) - mujoco_xy).max()
    return errors, np.ptp(mujoco_xy, axis=0)


@pytest.fixture(scope="module", params=list(CASES))
def comparison(request):
    """Both ballbal variants against MuJoCo on the combined plate motion."""
    ball_name, plate_params, plate_geometry = CASES[request.param]
    return deviations(combined_motion(seed=2), ball_name, plate_params, plate_geometry)


def test_physical_model_follows_mujoco(comparison):
    """``physical`` stays within 0.5 mm of MuJoCo's ball over the whole trajectory."""
    errors, travel = comparison
    assert travel.min() > 0.02  # the ball did go places
    assert errors["physical"] <= TOLERANCE
    assert errors["physical"] <= ACHIEVED


def test_thesis_model_is_measurably_worse(comparison):
    """``thesis`` misses MuJoCo by more than the tolerance and more than twice ``physical``."""
    errors, _ = comparison
    assert errors["thesis"] > TOLERANCE
    assert errors["thesis"] > 2 * errors["physical"]


@pytest.mark.parametrize(("axes", "thesis_agrees"), [((0, 1, 2), True), ((3, 4), False)],
                         ids=["translation", "rotation"])
def test_thesis_error_comes_from_the_plate_rotation(axes, thesis_agrees):
    """Translating the plate only, the thesis model is right; tilting it, only ``physical`` is."""
    full = combined_motion(seed=2)
    amplitude = np.zeros_like(full.amplitude)
    amplitude[list(axes)] = full.amplitude[list(axes)]
    errors, _ = deviations(SineMotion(full.offset, amplitude, full.omega, full.phase), "basketball")
    assert errors["physical"] <= TOLERANCE
    assert (errors["thesis"] <= TOLERANCE) == thesis_agrees
