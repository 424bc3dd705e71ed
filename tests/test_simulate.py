"""Simulation against independent references: joint-angle integrators (scipy DOP853), a moving-pivot
angle equation, a rotated-coordinate formulation with a full mass matrix, finite differences."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mdann
from mdann.systems import DoublePendulum

G = 9.81


def double_pendulum_angles(q, v, l1=1.0, l2=1.0):
    """Absolute link angles (from the downward vertical) and their rates of a Cartesian state."""
    links = np.stack([q[0], q[1] - q[0]])
    rates = np.stack([v[0], v[1] - v[0]])
    angles = np.arctan2(links[:, 0], -links[:, 1])
    lengths_squared = np.array([l1, l2]) ** 2
    return angles, (links[:, 0] * rates[:, 1] - links[:, 1] * rates[:, 0]) / lengths_squared


def double_pendulum_reference(q0, v0, ts, m1, m2, l1=1.0, l2=1.0):
    """Euler–Lagrange equations in joint angles, integrated by scipy's DOP853 at rtol 1e-13."""

    def rhs(_, y):
        a, b, da, db = y
        delta = a - b
        mass = np.array([[(m1 + m2) * l1**2, m2 * l1 * l2 * np.cos(delta)], [m2 * l1 * l2 * np.cos(delta), m2 * l2**2]])
        forcing = np.array([
            -m2 * l1 * l2 * db**2 * np.sin(delta) - (m1 + m2) * G * l1 * np.sin(a),
            m2 * l1 * l2 * da**2 * np.sin(delta) - m2 * G * l2 * np.sin(b),
        ])
        return np.concatenate([[da, db], np.linalg.solve(mass, forcing)])

    angles, rates = double_pendulum_angles(np.asarray(q0), np.asarray(v0), l1, l2)
    sol = solve_ivp(rhs, (ts[0], ts[-1]), np.concatenate([angles, rates]), method="DOP853", t_eval=ts, rtol=1e-13, atol=1e-13)
    a, b = sol.y[0], sol.y[1]
    x1 = np.stack([l1 * np.sin(a), -l1 * np.cos(a)], -1)
    return np.stack([x1, x1 + np.stack([l2 * np.sin(b), -l2 * np.cos(b)], -1)], 1)


@pytest.fixture(scope="module")
def double_pendulum():
    system = DoublePendulum(m1=1.0, m2=100.0)
    q0, v0 = system.sample_initial_states(jax.random.PRNGKey(7), 3)
    return system, q0, v0


def test_double_pendulum_matches_joint_angle_integrator(double_pendulum):
    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 3.0, 301)
    sol = mdann.simulate(system, q0, v0, ts, rtol=1e-12, atol=1e-13)
    for k in range(q0.shape[0]):
        reference = double_pendulum_reference(q0[k], v0[k], ts, 1.0, 100.0)
        assert np.abs(np.asarray(sol.q[k]) - reference).max() <= 1e-8, k


def test_energy_and_rod_lengths_held_over_15_seconds(double_pendulum):
    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 15.0, 1501)
    sol = mdann.simulate(system, q0, v0, ts, rtol=1e-12, atol=1e-13)
    energy = np.asarray(system.energy(sol.q, sol.v))
    kinetic = 0.5 * np.sum(np.asarray(system.mass)[:, None] * np.asarray(sol.v) ** 2, axis=(-2, -1))
    scale = np.maximum(np.abs(energy[:, 0]), kinetic.max(axis=1))
    assert (np.abs(energy - energy[:, :1]).max(axis=1) / scale).max() <= 1e-9
    links = np.asarray(sol.q[:, :, 1] - sol.q[:, :, 0])
    assert np.abs(np.linalg.norm(np.asarray(sol.q[:, :, 0]), axis=-1) - 1.0).max() <= 1e-9
    assert np.abs(np.linalg.norm(links, axis=-1) - 1.0).max() <= 1e-9


def test_moving_pivot_matches_its_angle_equation():
    """Pivot at (A sin ωt, 0): ℓ θ̈ + p̈_x cos θ + g sin θ = 0, with Φ_t, Φ_qt, Φ_tt from autodiff."""
    amplitude, omega, length, mass = 0.2, 3.0, 0.8, 1.5

    def pivot(t):
        return jnp.array([amplitude * jnp.sin(omega * t), 0.0])

    system = mdann.MechanicalSystem(
        mass=jnp.array([mass]),
        potential=lambda q: G * mass * q[0, 1],
        constraints=lambda q, t: jnp.array([jnp.sum((q[0] - pivot(t)) ** 2) - length**2]),
    )
    theta0, rate0 = 0.4, -0.5
    q0 = jnp.array([[length * np.sin(theta0), -length * np.cos(theta0)]])
    v0 = jnp.array([[amplitude * omega + length * rate0 * np.cos(theta0), length * rate0 * np.sin(theta0)]])
    ts = np.linspace(0.0, 3.0, 151)
    sol = mdann.simulate(system, q0, v0, ts, rtol=1e-12, atol=1e-13)

    def rhs(t, y):
        pivot_acceleration = -amplitude * omega**2 * np.sin(omega * t)
        return [y[1], -(G * np.sin(y[0]) + pivot_acceleration * np.cos(y[0])) / length]

    ref = solve_ivp(rhs, (0.0, 3.0), [theta0, rate0], method="DOP853", t_eval=ts, rtol=1e-13, atol=1e-13)
    expected = np.stack([amplitude * np.sin(omega * ts) + length * np.sin(ref.y[0]), -length * np.cos(ref.y[0])], -1)
    assert np.abs(np.asarray(sol.q[:, 0]) - expected).max() <= 1e-8


def test_redundant_constraint_set_gives_the_same_motion(double_pendulum):
    from test_mechanics import redundant_double_pendulum

    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 2.0, 201)
    reference = mdann.simulate(system, q0, v0, ts)
    redundant = redundant_double_pendulum()
    automatic = mdann.simulate(redundant, q0, v0, ts)
    assert isinstance(automatic.kkt, mdann.IndependentRows)
    least_squares = mdann.simulate(redundant, q0, v0, ts, kkt=mdann.PseudoInverse())
    for sol in (automatic, least_squares):
        assert np.abs(np.asarray(sol.q - reference.q)).max() <= 1e-7


def test_full_mass_matrix_in_rotated_coordinates_reproduces_the_motion(double_pendulum):
    """z = R x with a random orthogonal R: mass R M Rᵀ (full SPD), V(Rᵀz), Φ(Rᵀz). Mapped back, the
    motion must equal the per-body-mass simulation: an independent check of the full-mass path."""
    system, q0, v0 = double_pendulum
    rotation, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(4, 4)))
    rotation = jnp.asarray(rotation)
    full_mass = rotation @ jnp.diag(jnp.repeat(system.mass, 2)) @ rotation.T
    to_x = lambda z: (rotation.T @ z.reshape(-1)).reshape(2, 2)  # noqa: E731
    to_z = lambda x: (rotation @ x.reshape(-1)).reshape(2, 2)  # noqa: E731
    rotated = mdann.MechanicalSystem(
        mass=full_mass,
        potential=lambda z: system.potential(to_x(z)),
        constraints=lambda z, t: system.constraints(to_x(z), t),
    )
    ts = np.linspace(0.0, 2.0, 201)
    reference = mdann.simulate(system, q0, v0, ts)
    sol = mdann.simulate(rotated, jax.vmap(to_z)(q0), jax.vmap(to_z)(v0), ts)
    back = jax.vmap(jax.vmap(to_x))(sol.q)
    assert np.abs(np.asarray(back - reference.q)).max() <= 1e-7
    np.testing.assert_allclose(rotated.energy(sol.q, sol.v), system.energy(reference.q, reference.v), rtol=1e-8)


def test_gradient_through_simulation_matches_finite_differences(double_pendulum):
    _, q0, v0 = double_pendulum
    ts = jnp.linspace(0.0, 0.5, 6)

    def final_x(m2):
        system = DoublePendulum(m1=1.0, m2=m2)
        sol = mdann.simulate(system, q0[0], v0[0], ts, kkt=mdann.SchurComplement(), rtol=1e-12, atol=1e-13)
        return sol.q[-1, 1, 0]

    gradient = jax.grad(final_x)(100.0)
    h = 1e-3
    central = (final_x(100.0 + h) - final_x(100.0 - h)) / (2 * h)
    assert abs(gradient - central) <= 1e-6 * max(abs(central), 1e-3)


def test_batch_equals_single_trajectories(double_pendulum):
    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 1.0, 11)
    batch = mdann.simulate(system, q0, v0, ts)
    assert batch.q.shape == (3, 11, 2, 2) and batch.num_steps.shape == (3,)
    single = mdann.simulate(system, q0[1], v0[1], ts)
    assert single.q.shape == (11, 2, 2)
    np.testing.assert_allclose(single.q, batch.q[1], rtol=0, atol=1e-12)


def test_step_budget_exhaustion_names_trajectory_and_time(double_pendulum):
    system, q0, v0 = double_pendulum
    with pytest.raises(mdann.SimulationError, match=r"trajectory 0 .*after t = .*maximum number of solver steps.*max_steps"):
        mdann.simulate(system, q0, v0, np.linspace(0.0, 5.0, 11), max_steps=20)


def test_non_finite_state_is_reported_with_its_time():
    system = mdann.MechanicalSystem(
        mass=jnp.array([1.0]),
        potential=lambda q: 0.0 * q[0, 0],
        force=lambda q, v, t: jnp.where(t > 0.5, jnp.nan, 1.0) * jnp.ones_like(q),
    )
    with pytest.raises(mdann.SimulationError, match=r"trajectory 0 .*after t = 0\.5"):
        mdann.simulate(system, jnp.zeros((1, 2)), jnp.zeros((1, 2)), np.linspace(0.0, 1.0, 11))


def test_bad_inputs_get_clear_errors(double_pendulum):
    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 1.0, 11)
    with pytest.raises(mdann.ConfigurationError, match="strictly increasing"):
        mdann.simulate(system, q0, v0, np.array([0.0, 0.2, 0.1]))
    with pytest.raises(mdann.ConfigurationError, match="at least 2 points"):
        mdann.simulate(system, q0, v0, np.array([0.0]))
    with pytest.raises(mdann.ConfigurationError, match="same shape"):
        mdann.simulate(system, q0, v0[:2], ts)
    with pytest.raises(mdann.ConfigurationError, match="do not match"):
        mdann.simulate(system, jnp.zeros((3, 2)), jnp.zeros((3, 2)), ts)
    with pytest.raises(mdann.ConfigurationError, match="NaN"):
        mdann.simulate(system, q0.at[0, 0, 0].set(jnp.nan), v0, ts)
    with pytest.raises(mdann.ConfigurationError, match="unknown solver"):
        mdann.simulate(system, q0, v0, ts, solver="euler-ish")
    with pytest.raises(mdann.ConfigurationError, match="tolerances"):
        mdann.simulate(system, q0, v0, ts, rtol=-1.0)


def test_constraint_violating_initial_state_is_refused_not_projected(double_pendulum):
    system, q0, v0 = double_pendulum
    ts = np.linspace(0.0, 1.0, 11)
    with pytest.raises(mdann.ConstraintViolationError, match="state 1 violates the position constraints"):
        mdann.simulate(system, q0.at[1, 1, 0].add(0.01), v0, ts)
    with pytest.raises(mdann.ConstraintViolationError, match="velocity constraints.*project_to_constraints"):
        mdann.simulate(system, q0, v0.at[0, 0, 0].add(0.1), ts)
    q, v, converged = mdann.project_to_constraints(system, q0[1].at[1, 0].add(0.01), v0[1].at[0, 0].add(0.1))
    assert bool(converged)
    mdann.simulate(system, q, v, ts)


def test_integrate_solves_a_generic_vector_field():
    """Harmonic oscillator y'' = −y through the generic entry point: y(t) = cos t."""
    ts = np.linspace(0.0, 6.0, 61)
    ys, _ = mdann.integrate(lambda t, y, args: (y[1], -y[0]), (jnp.array(1.0), jnp.array(0.0)), ts)
    np.testing.assert_allclose(ys[0], np.cos(ts), atol=1e-9)


def test_simulate_requires_float64_and_says_how():
    code = (
        "import jax.numpy as jnp, mdann\n"
        "s = mdann.systems.DoublePendulum()\n"
        "try:\n"
        "    mdann.simulate(s, jnp.zeros((2, 2)), jnp.zeros((2, 2)), jnp.linspace(0, 1, 3))\n"
        "except mdann.ConfigurationError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "jax_enable_x64" in out
