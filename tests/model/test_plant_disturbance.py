"""The plant-only disturbance terms (constant force, viscous damping, rolling resistance) against
physics: closed forms of a ball rolling without slip, the Newton-Euler and Lagrange force
response, the energy balance, finite-difference Jacobians, and the undisturbed model untouched."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ballbal.model import ball, plant
from ballbal.model.ball import ROLLING_SPEED_SCALE, ball_derivative, ball_energy, centre_and_normal
from ballbal.model.params import BallParams, ModelParams, PlantDisturbance, PlateParams
from ballbal.model.state import BALL_POS, BALL_VEL, SPIN, state_index
from ballbal.rig.virtual.ball import VirtualBall

BASKETBALL = BallParams("basketball", 0.122, 0.94, 0.0093)
GYMNASTIC = BallParams("gymnastic", 0.085, 0.417, 0.0012)
BALLS = pytest.mark.parametrize("the_ball", [BASKETBALL, GYMNASTIC], ids=["basketball", "gymnastic"])
VARIANTS = pytest.mark.parametrize("variant", ["physical", "thesis"])
ROUNDED = PlateParams("rounded", 0.4)
ALL_TERMS = PlantDisturbance(force=(0.12, -0.07), viscous_damping=0.4, rolling_resistance=0.03)
G = 9.81
DT, SUBSTEPS = 0.01, 4  # plant.step: 2.5 ms RK4 steps


def model(variant="physical", the_ball=BASKETBALL, plate=None, disturbance=None):
    extra = {} if disturbance is None else {"disturbance": disturbance}
    return ModelParams(ball=the_ball, plate=plate or PlateParams(), variant=variant, **extra)


def effective_mass(the_ball):
    """m + I / r^2: the inertia a rolling ball opposes to a force on its centre (kg)."""
    return the_ball.mass + the_ball.inertia / the_ball.radius**2


def rolling_state(params, position=(0.0, 0.0), velocity=(0.0, 0.0), spin=0.0, plate=None):
    """Full state (n,): the robot at ``plate`` (15,) or at rest at zero, the ball as given."""
    x = np.zeros(params.n_states)
    if plate is not None:
        x[:15] = plate
    x[BALL_POS], x[BALL_VEL] = position, velocity
    if params.has_spin:
        x[SPIN] = spin
    return x


def trajectory(params, x0, duration):
    """States (k + 1, n) every DT s for ``duration`` s of plant.step with the input u = 0."""
    model_ = plant.compiled(params)
    states = [np.asarray(x0, dtype=float)]
    for _ in range(round(duration / DT)):
        states.append(plant.step(states[-1], np.zeros(5), DT, model_, substeps=SUBSTEPS))
    return np.array(states)


# --- the constant force -------------------------------------------------------------------------

@VARIANTS
@BALLS
def test_a_constant_force_accelerates_a_resting_ball_by_f_over_m_plus_i_over_r2(variant, the_ball):
    force = np.array([0.05, -0.03])
    params = model(variant, the_ball, disturbance=PlantDisturbance(force=tuple(force)))
    accel = force / (the_ball.mass + the_ball.inertia / the_ball.radius**2)
    x0 = rolling_state(params, position=(0.01, 0.02))
    dx = plant.f(x0, np.zeros(5), params)
    assert dx[BALL_VEL] == pytest.approx(accel, rel=1e-14)
    assert dx[BALL_VEL] == pytest.approx(the_ball.zeta * force / the_ball.mass, rel=1e-12)
    states = trajectory(params, x0, 2.0)
    t = DT * np.arange(len(states))
    assert states[-1, BALL_POS] - x0[BALL_POS] == pytest.approx(0.5 * accel * 2.0**2, abs=1e-9)
    assert np.allclose(states[:, BALL_POS], x0[BALL_POS] + 0.5 * np.outer(t**2, accel), atol=1e-9)
    assert np.allclose(states[:, BALL_VEL], np.outer(t, accel), atol=1e-10)
    assert np.all(states[:, :15] == 0.0)  # the plate stayed still and level


def test_a_mounting_tilt_is_the_force_m_g_sin_delta():
    """A plate mounted tilted by delta is, to the ball, a level plate plus m g sin(delta)."""
    delta = 0.03
    tilted = np.zeros(15)
    tilted[4] = delta
    for variant in ("physical", "thesis"):
        params = model(variant, disturbance=PlantDisturbance(
            force=(BASKETBALL.mass * G * np.sin(delta), 0.0)))
        level = plant.f(rolling_state(params), np.zeros(5), params)[BALL_VEL]
        plain = model(variant)
        mounted = ball_derivative(rolling_state(plain)[15:], tilted, plain)[2:4]
        assert level == pytest.approx(mounted, rel=1e-13, abs=1e-16)


@VARIANTS
@pytest.mark.parametrize("shape", ["flat", "rounded"])
def test_the_force_response_is_newton_euler_and_lagrange_on_the_flat_plate(variant, shape):
    """Independently of the implementation: a force F through the centre adds -r_B n x F to the
    physical (Newton-Euler) residual and the generalised force F to the thesis' Lagrange one,
    so M da = r_B n x F resp. M da = F with the generated M. Exact on a moving flat plate; on the
    rounded plate the (x, y) term is the small-angle approximation, off by O(theta^2) where the
    normal is tilted by theta."""
    plate = ROUNDED if shape == "rounded" else PlateParams()
    params = model(variant, plate=plate, disturbance=ALL_TERMS)
    rng = np.random.default_rng(7)
    for radius in (0.0, 0.03, 0.06):
        x = rng.normal(scale=0.2, size=params.n_states)
        x[BALL_POS] = radius * np.array([0.8, -0.6])
        b = np.zeros(5)
        b[: params.n_states - 15] = x[15:]
        system = np.zeros(12)
        ball._system(ball.ensure_variant(params), b, x[:15], params.vector, system, system)
        v = x[BALL_VEL]
        k = ALL_TERMS.rolling_resistance * BASKETBALL.mass * G
        force = (np.array(ALL_TERMS.force) - ALL_TERMS.viscous_damping * v
                 - k * v / np.hypot(np.linalg.norm(v), ROLLING_SPEED_SCALE))
        force3 = np.append(force, 0.0)
        _, normal = centre_and_normal(x[15], x[16], params)
        generalised = (BASKETBALL.radius * np.cross(normal, force3) if variant == "physical"
                       else force3)
        expected = np.linalg.solve(system[:9].reshape(3, 3), generalised)
        added = plant.f(x, np.zeros(5), params) - plant.f(x, np.zeros(5), model(variant, plate=plate))
        assert np.all(added[:17] == 0.0)
        assert abs(expected[2]) < 1e-12 and np.all(added[19:] == 0.0)  # the spin is untouched
        assert np.linalg.norm(force) > 0.05
        theta2 = radius**2 / (BASKETBALL.radius + plate.radius) ** 2 if shape == "rounded" else 0.0
        error = np.linalg.norm(added[BALL_VEL] - expected[:2]) / np.linalg.norm(expected[:2])
        assert error <= 2 * theta2 + 1e-12
        if theta2 > 0:
            assert error > 0.1 * theta2  # really approximate: the bound is not vacuous


# --- viscous damping ----------------------------------------------------------------------------

@VARIANTS
@BALLS
def test_viscous_damping_decays_the_velocity_exponentially(variant, the_ball):
    c = 0.5
    params = model(variant, the_ball, disturbance=PlantDisturbance(viscous_damping=c))
    v0 = np.array([0.3, -0.2])
    x0 = rolling_state(params, position=(-0.05, 0.04), velocity=v0)
    states = trajectory(params, x0, 2.0)
    t = DT * np.arange(len(states))
    rate = c / effective_mass(the_ball)
    decay = np.exp(-rate * t)
    assert decay[-1] < 0.6  # a real decay
    assert np.allclose(states[:, BALL_VEL], np.outer(decay, v0), rtol=1e-9, atol=0)
    assert np.allclose(states[:, BALL_POS], x0[BALL_POS] + np.outer((1 - decay) / rate, v0),
                       rtol=1e-9, atol=1e-12)


# --- rolling resistance -------------------------------------------------------------------------

def rolling_time(v0, v, a0):
    """Time (s) for dv/dt = -a0 v / sqrt(v^2 + v_s^2) to go from v0 to v (m/s, both > 0): the
    integral of sqrt(u^2 + v_s^2) / (a0 u) du."""
    def primitive(u):
        root = np.hypot(u, ROLLING_SPEED_SCALE)
        return root - ROLLING_SPEED_SCALE * np.log((ROLLING_SPEED_SCALE + root) / u)
    return (primitive(v0) - primitive(v)) / a0


@VARIANTS
@BALLS
def test_rolling_resistance_decelerates_at_zeta_c_rr_g_and_the_ball_stops(variant, the_ball):
    c_rr = 0.02
    params = model(variant, the_ball, disturbance=PlantDisturbance(rolling_resistance=c_rr))
    direction = np.array([0.6, 0.8])
    speed0 = 0.3
    x0 = rolling_state(params, velocity=speed0 * direction)
    deceleration = the_ball.zeta * c_rr * G
    dx = plant.f(x0, np.zeros(5), params)
    assert dx[BALL_VEL] == pytest.approx(-deceleration * direction, rel=1e-5)  # |v| >> v_s
    t_stop = speed0 / deceleration
    states = trajectory(params, x0, t_stop + 1.0)
    t = DT * np.arange(len(states))
    along = states[:, BALL_VEL] @ direction
    across = states[:, BALL_VEL] @ np.array([-0.8, 0.6])
    v_s = ROLLING_SPEED_SCALE
    fast = along > 100 * v_s  # a(v) = a0 (1 - v_s^2 / 2 v^2 + ...): within 5e-6 m/s of constant
    assert np.allclose(along[fast], speed0 - deceleration * t[fast], rtol=0, atol=1e-5)
    slow = along > 10 * v_s  # the exact solution down to 10 v_s
    assert slow.sum() > 0.9 * t_stop / DT
    assert np.allclose(rolling_time(speed0, along[slow], deceleration), t[slow], rtol=0, atol=1e-9)
    assert np.all(np.abs(across) < 1e-15)
    assert np.all(along >= 0.0)  # it never rolls back
    assert np.all(np.diff(along) <= 0.0)
    assert abs(along[-1]) < 1e-12  # at rest
    # the stopping distance: integral of v dv / a(v), a(v) = a0 v / sqrt(v^2 + v_s^2)
    distance = 0.5 * (speed0 * np.hypot(speed0, v_s) + v_s**2 * np.arcsinh(speed0 / v_s)) / deceleration
    assert np.linalg.norm(states[-1, BALL_POS]) == pytest.approx(distance, rel=1e-7)


def test_the_rolling_resistance_is_smooth_through_rest():
    params = model(disturbance=PlantDisturbance(rolling_resistance=0.05))
    speeds = np.linspace(-5, 5, 101) * ROLLING_SPEED_SCALE
    accel = np.array([plant.f(rolling_state(params, velocity=(v, 0.0)), np.zeros(5), params)[17]
                      for v in speeds])
    full = BASKETBALL.zeta * 0.05 * G
    assert accel[50] == 0.0  # no force at rest
    assert np.all(np.diff(accel) < 0)  # opposing, monotonic, no jump at v = 0
    slope = full / ROLLING_SPEED_SCALE
    assert (accel[51] - accel[49]) / (speeds[51] - speeds[49]) == pytest.approx(-slope, rel=1e-2)
    assert accel[-1] == pytest.approx(-full * 5 / np.sqrt(26), rel=1e-12)


# --- the spin, the Jacobian, the undisturbed model ----------------------------------------------

def test_the_spin_is_unchanged_by_the_terms_on_a_still_plate():
    params = model("physical", disturbance=ALL_TERMS)
    plate = np.zeros(15)
    plate[3], plate[4] = 0.04, -0.06  # still, tilted
    x0 = rolling_state(params, position=(0.02, -0.01), velocity=(0.2, 0.1), spin=3.0, plate=plate)
    assert plant.f(x0, plate[:5], params)[SPIN] == 0.0
    model_ = plant.compiled(params)
    x = x0
    for _ in range(100):
        x = plant.step(x, plate[:5], DT, model_, substeps=SUBSTEPS)
        assert x[SPIN] == pytest.approx(3.0, abs=1e-12)
    assert np.linalg.norm(x[BALL_POS] - x0[BALL_POS]) > 0.02  # the ball rolled
    assert np.all(x[:15] == plate)


@pytest.mark.parametrize("variant,shape", [(v, s) for v in ("physical", "thesis")
                                           for s in ("flat", "rounded")])
def test_analytic_jacobians_match_finite_differences_with_all_terms(variant, shape):
    params = model(variant, plate=ROUNDED if shape == "rounded" else None, disturbance=ALL_TERMS)
    rng = np.random.default_rng(3)
    for speed in (0.05, 0.3):
        x = rng.normal(scale=0.1, size=params.n_states)
        x[BALL_POS] = rng.uniform(-0.1, 0.1, size=2)
        x[BALL_VEL] = speed * np.array([0.6, -0.8])
        u = rng.normal(scale=0.1, size=5)
        a, _ = plant.jacobians(x, u, params)
        a_plain, _ = plant.jacobians(x, u, model(variant, plate=params.plate))
        eps = 1e-6
        a_fd = np.column_stack([(plant.f(x + eps * e, u, params) - plant.f(x - eps * e, u, params))
                                / (2 * eps) for e in np.eye(params.n_states)])
        rows = slice(15, params.n_states)
        assert np.allclose(a[rows], a_fd[rows], rtol=1e-6, atol=1e-7)
        velocity_columns = [state_index("dx_B"), state_index("dy_B")]
        changed = np.abs(a - a_plain) > 1e-9
        assert changed[17:19][:, velocity_columns].all()  # the terms' derivatives are there
        changed[17:19, velocity_columns] = False
        assert not changed.any()  # and nowhere else (the constant force has none)


@pytest.mark.parametrize("variant,shape", [(v, s) for v in ("physical", "thesis")
                                           for s in ("flat", "rounded")])
def test_no_disturbance_is_bit_for_bit_the_generated_model(variant, shape):
    plate = ROUNDED if shape == "rounded" else PlateParams()
    plain = ModelParams(ball=BASKETBALL, plate=plate, variant=variant)
    explicit = model(variant, plate=plate, disturbance=PlantDisturbance(
        force=(0.0, -0.0), viscous_damping=0.0, rolling_resistance=0.0))
    assert plain.disturbance.is_zero and explicit.disturbance.is_zero
    rng = np.random.default_rng(11)
    xs = rng.normal(scale=0.1, size=(20, plain.n_states))
    xs[:, BALL_POS] = rng.uniform(-0.2, 0.2, size=(20, 2))
    us = rng.normal(scale=0.1, size=(20, 5))
    for x, u in zip(xs, us):
        dx = plant.f(x, u, explicit)
        assert np.array_equal(dx, plant.f(x, u, plain))
        # the generated model alone, as the kernels evaluated it before the terms existed
        b = np.zeros(5)
        b[: plain.n_states - 15] = x[15:]
        system = np.empty(12)
        ball._system(ball.ensure_variant(plain), b, x[:15], plain.vector, system, system)
        reference = ball._solve3(system, -system[9], -system[10], -system[11])
        assert np.array_equal(dx[17:], np.array(reference)[: plain.n_states - 17])
        for mine, theirs in zip(plant.jacobians(x, u, explicit), plant.jacobians(x, u, plain)):
            assert np.array_equal(mine, theirs)
    assert np.array_equal(plant.f(xs, us, explicit), plant.f(xs, us, plain))


# --- energy ---------------------------------------------------------------------------------------

@VARIANTS
@pytest.mark.parametrize("terms", [PlantDisturbance(viscous_damping=0.3),
                                   PlantDisturbance(viscous_damping=0.2, rolling_resistance=0.01)],
                         ids=["damping", "damping+rolling"])
def test_the_energy_falls_by_the_work_of_the_resisting_forces(variant, terms):
    """On a still, tilted flat plate the ball's energy decreases monotonically, and what it loses
    is the work of the forces: dE/dt = F . v = -c |v|^2 - c_rr m g |v|^2 / sqrt(|v|^2 + v_s^2)."""
    params = model(variant, disturbance=terms)
    plate = np.zeros(15)
    plate[2], plate[3], plate[4] = 0.5, 0.05, -0.08
    n_ball = params.n_states - 15
    k = terms.rolling_resistance * BASKETBALL.mass * G

    def rhs(t, z):
        v = z[2:4]
        power = terms.viscous_damping * v @ v + k * (v @ v) / np.hypot(np.linalg.norm(v),
                                                                       ROLLING_SPEED_SCALE)
        return np.append(ball_derivative(z[:n_ball], plate, params), power)

    b0 = np.array([0.05, -0.02, 0.4, 0.3, 2.0])[:n_ball]
    solution = solve_ivp(rhs, (0, 1.5), np.append(b0, 0.0), method="DOP853", rtol=1e-11,
                         atol=1e-13, t_eval=np.linspace(0, 1.5, 301))
    energies = np.array([ball_energy(z[:n_ball], plate, params) for z in solution.y.T])
    assert np.ptp(solution.y[0]) > 0.05  # the ball really moved
    assert np.all(np.diff(energies) < 0)
    rolling_energy = 0.5 * effective_mass(BASKETBALL) * b0[2:4] @ b0[2:4]
    assert energies[0] - energies[-1] > 0.1 * rolling_energy  # a real loss
    assert np.allclose(energies + solution.y[-1], energies[0], rtol=0, atol=1e-9 * abs(energies[0]))


# --- the virtual rig's ball -----------------------------------------------------------------------

def test_the_virtual_rigs_ball_feels_the_terms():
    terms = PlantDisturbance(force=(0.04, 0.0), viscous_damping=0.0)
    virtual = VirtualBall(model("thesis", disturbance=terms), substeps=10)
    assert virtual.params.variant == "physical" and virtual.params.disturbance == terms
    still = np.zeros(15)
    virtual.place(0.0, 0.0, still)
    virtual.step(still, still, 0.5)
    accel = 0.04 / effective_mass(BASKETBALL)
    assert virtual.state[:4] == pytest.approx([0.5 * accel * 0.25, 0.0, accel * 0.5, 0.0],
                                              rel=1e-12, abs=1e-15)


# --- the parameters -----------------------------------------------------------------------------

def test_the_packed_vector_carries_the_terms_after_the_physical_parameters():
    params = model(plate=PlateParams(pivot_depth=0.02), disturbance=ALL_TERMS)
    assert np.array_equal(params.vector, [0.122, 0.94, 0.0093, 9.81, 0.02, np.inf,
                                          0.12, -0.07, 0.4, 0.03])
    assert np.array_equal(model().vector[6:], np.zeros(4))
    assert not ALL_TERMS.is_zero and PlantDisturbance().is_zero
    assert not PlantDisturbance(rolling_resistance=0.1).is_zero
    listed = PlantDisturbance(force=[1, 2])  # a YAML list: kept as a hashable tuple of floats
    assert listed.force == (1.0, 2.0) and hash(listed) == hash(PlantDisturbance(force=(1.0, 2.0)))
    assert dataclasses.replace(params, disturbance=PlantDisturbance()).vector[6:].tolist() == [0] * 4


@pytest.mark.parametrize("kwargs,field", [
    ({"viscous_damping": -0.1}, "viscous_damping"),
    ({"viscous_damping": np.inf}, "viscous_damping"),
    ({"rolling_resistance": 1.5}, "rolling_resistance"),
    ({"rolling_resistance": -0.01}, "rolling_resistance"),
    ({"rolling_resistance": np.nan}, "rolling_resistance"),
    ({"force": (np.nan, 0.0)}, "force"),
    ({"force": (0.0, np.inf)}, "force"),
    ({"force": (1.0, 2.0, 3.0)}, "force"),
    ({"force": 1.0}, "force"),
])
def test_invalid_terms_are_rejected_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}: "):
        PlantDisturbance(**kwargs)


def test_model_params_rejects_a_disturbance_of_the_wrong_type():
    with pytest.raises(ValueError, match="^disturbance: "):
        ModelParams(ball=BASKETBALL, disturbance=(0.1, 0.0))
