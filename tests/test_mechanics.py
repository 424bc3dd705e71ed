"""The dynamics core against independent references: analytic curvature terms, multipliers of a
static pendulum, a second KKT formulation, redundant constraint sets, Baumgarte's decay law."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdann
from mdann import mechanics
from mdann.systems import CoupledPendulum, DoublePendulum


@pytest.fixture(scope="module")
def pendulum_states():
    system = DoublePendulum(m1=1.0, m2=100.0)
    q, v = system.sample_initial_states(jax.random.PRNGKey(3), 8)
    return system, q, v


def test_curvature_matches_analytic_link_and_tether_terms(pendulum_states):
    system, q, v = pendulum_states
    gamma = jax.vmap(lambda q_, v_: mechanics.constraint_curvature(system, q_, v_, 0.0))(q, v)
    expected = jnp.stack([2 * jnp.sum(v[:, 0] ** 2, -1), 2 * jnp.sum((v[:, 1] - v[:, 0]) ** 2, -1)], -1)
    np.testing.assert_allclose(gamma, expected, rtol=1e-13, atol=1e-12)


def test_time_dependent_terms_match_moving_pivot_analytics():
    """Φ = |x − p(t)|² − ℓ²: Φ̇ = 2(x−p)·(v−ṗ) and γ = 2|v−ṗ|² − 2(x−p)·p̈ (Φ_t, Φ_qt, Φ_tt by autodiff)."""
    amplitude, omega = 0.3, 2.0
    pivot = lambda t: jnp.array([amplitude * jnp.sin(omega * t), 0.0])  # noqa: E731
    pivot_velocity = lambda t: jnp.array([amplitude * omega * jnp.cos(omega * t), 0.0])  # noqa: E731
    pivot_acceleration = lambda t: jnp.array([-amplitude * omega**2 * jnp.sin(omega * t), 0.0])  # noqa: E731
    system = mdann.MechanicalSystem(
        mass=jnp.array([2.0]),
        potential=lambda q: 9.81 * 2.0 * q[0, 1],
        constraints=lambda q, t: jnp.array([jnp.sum((q[0] - pivot(t)) ** 2) - 1.0]),
    )
    q = jnp.array([[0.4, -0.7]])
    v = jnp.array([[1.3, -0.2]])
    t = 0.37
    offset, relative = q[0] - pivot(t), v[0] - pivot_velocity(t)
    np.testing.assert_allclose(mechanics.velocity_constraint(system, q, v, t), [2 * offset @ relative], rtol=1e-13)
    expected_gamma = 2 * relative @ relative - 2 * offset @ pivot_acceleration(t)
    np.testing.assert_allclose(mechanics.constraint_curvature(system, q, v, t), [expected_gamma], rtol=1e-13)


def test_multiplier_of_hanging_pendulum_is_half_weight_over_length():
    """At rest hanging straight down, −Φ_qᵀλ balances gravity: 2ℓλ = m g, so λ = m g / (2ℓ)."""
    mass, length, g = 3.0, 1.5, 9.81
    system = mdann.MechanicalSystem(
        mass=jnp.array([mass]),
        potential=lambda q: g * mass * q[0, 1],
        constraints=lambda q, t: jnp.array([q[0] @ q[0] - length**2]),
    )
    a, multipliers = mechanics.accelerations_and_multipliers(system, jnp.array([[0.0, -length]]), jnp.zeros((1, 2)))
    np.testing.assert_allclose(a, 0.0, atol=1e-14)
    np.testing.assert_allclose(multipliers, [mass * g / (2 * length)], rtol=1e-14)


@pytest.mark.parametrize("system", [DoublePendulum(m1=1.0, m2=100.0), CoupledPendulum()], ids=["double", "coupled"])
def test_dense_kkt_and_schur_complement_agree(system):
    q, v = system.sample_initial_states(jax.random.PRNGKey(1), 16)
    results = {}
    for kkt in (mdann.SchurComplement(), mdann.DenseKKT(), mdann.PseudoInverse()):
        results[type(kkt).__name__] = jax.vmap(
            lambda q_, v_: mechanics.accelerations_and_multipliers(system, q_, v_, 0.0, kkt=kkt)
        )(q, v)
    reference_a, reference_lambda = results["SchurComplement"]
    scale = jnp.abs(reference_a).max()
    for name in ("DenseKKT", "PseudoInverse"):
        a, multipliers = results[name]
        assert jnp.abs(a - reference_a).max() <= 1e-10 * scale, name
        assert jnp.abs(multipliers - reference_lambda).max() <= 1e-10 * jnp.abs(reference_lambda).max(), name


def test_solution_satisfies_acceleration_constraint(pendulum_states):
    system, q, v = pendulum_states
    residuals = jax.vmap(lambda q_, v_: mechanics.constraint_residuals(system, q_, v_, 0.0))(q, v)
    assert jnp.abs(residuals["acceleration"]).max() < 1e-9
    assert jnp.abs(residuals["position"]).max() < 1e-11


def redundant_double_pendulum(m2: float = 100.0) -> mdann.MechanicalSystem:
    """The double pendulum with two dependent rows added: Φ1 + Φ2 and 2 Φ1 (rank stays 2)."""
    base = DoublePendulum(m1=1.0, m2=m2)

    def constraints(q, t):
        phi = base.constraints(q, t)
        return jnp.concatenate([phi, jnp.array([phi[0] + phi[1], 2.0 * phi[0]])])

    return mdann.MechanicalSystem(mass=base.mass, potential=base.potential, constraints=constraints)


def test_redundant_rows_are_detected_and_solved_by_both_routes(pendulum_states):
    system, q, v = pendulum_states
    redundant = redundant_double_pendulum()
    jacobian = mechanics.constraint_jacobian(redundant, q[0], 0.0)
    assert mechanics.constraint_rank(jacobian) == 2
    rows = mechanics.select_independent_rows(jacobian)
    assert len(rows) == 2 and mechanics.constraint_rank(jacobian[jnp.array(rows)]) == 2
    chosen = mdann.choose_kkt_solver(redundant, q[0])
    assert isinstance(chosen, mdann.IndependentRows) and chosen.rows == rows
    reference = jax.vmap(lambda q_, v_: mechanics.accelerations(system, q_, v_, 0.0))(q, v)
    for kkt in (chosen, mdann.PseudoInverse()):
        a = jax.vmap(lambda q_, v_: mechanics.accelerations(redundant, q_, v_, 0.0, kkt=kkt))(q, v)
        np.testing.assert_allclose(a, reference, rtol=1e-9, atol=1e-9 * jnp.abs(reference).max())


def test_schur_complement_refuses_redundant_rows_loudly(pendulum_states):
    """Cholesky of a singular Schur complement gives NaN; this is why 'auto' switches route."""
    _, q, v = pendulum_states
    a = mechanics.accelerations(redundant_double_pendulum(), q[0], v[0], 0.0, kkt=mdann.SchurComplement())
    assert not bool(jnp.all(jnp.isfinite(a)))


def test_baumgarte_drives_the_violation_along_its_decay_law():
    """With Baumgarte (α = β = 5), Φ obeys Φ̈ + 10 Φ̇ + 25 Φ = 0 exactly: Φ(t) = (Φ0 + (Φ̇0 + 5Φ0) t) e^{−5t}."""
    length = 1.0
    system = mdann.MechanicalSystem(
        mass=jnp.array([1.0]),
        potential=lambda q: 9.81 * q[0, 1],
        constraints=lambda q, t: jnp.array([q[0] @ q[0] - length**2]),
    )
    q0 = jnp.array([[0.6, -0.81]])  # |q|² − 1 = 0.0161
    v0 = jnp.array([[0.5, 0.2]])
    phi0 = float(system.constraints(q0, 0.0)[0])
    phi_dot0 = float(mechanics.velocity_constraint(system, q0, v0, 0.0)[0])
    ts = jnp.linspace(0.0, 2.0, 41)
    sol = mdann.simulate(system, q0, v0, ts, stabilization=mdann.Baumgarte(5.0, 5.0), initial_tolerance=1.0)
    phi = jax.vmap(lambda q_: system.constraints(q_, 0.0)[0])(sol.q)
    expected = (phi0 + (phi_dot0 + 5 * phi0) * ts) * jnp.exp(-5 * ts)
    np.testing.assert_allclose(phi, expected, atol=1e-6 * abs(phi0))


def test_mass_validation_messages():
    with pytest.raises(mdann.ConfigurationError, match="positive"):
        mdann.MechanicalSystem(mass=jnp.array([1.0, -2.0]), potential=lambda q: 0.0)
    with pytest.raises(mdann.ConfigurationError, match="positive definite"):
        mdann.MechanicalSystem(mass=jnp.array([[1.0, 2.0], [2.0, 1.0]]), potential=lambda q: 0.0)
    with pytest.raises(mdann.ConfigurationError, match="symmetric"):
        mdann.MechanicalSystem(mass=jnp.array([[1.0, 0.5], [0.0, 1.0]]), potential=lambda q: 0.0)
    with pytest.raises(mdann.ConfigurationError, match="callable"):
        mdann.MechanicalSystem(mass=jnp.array([1.0]), potential=3.0)


def test_energy_accepts_one_state_or_any_batch(pendulum_states):
    system, q, v = pendulum_states
    by_hand = 0.5 * (1.0 * jnp.sum(v[:, 0] ** 2, -1) + 100.0 * jnp.sum(v[:, 1] ** 2, -1)) + 9.81 * (
        q[:, 0, 1] + 100.0 * q[:, 1, 1]
    )
    np.testing.assert_allclose(system.energy(q, v), by_hand, rtol=1e-14)
    np.testing.assert_allclose(system.energy(q[0], v[0]), by_hand[0], rtol=1e-14)
    assert system.energy(q.reshape(2, 4, 2, 2), v.reshape(2, 4, 2, 2)).shape == (2, 4)


@pytest.mark.parametrize("size", [1, 2, 5, 8])
def test_unrolled_cholesky_matches_lapack(size):
    factor = jax.random.normal(jax.random.PRNGKey(size), (size, size))
    matrix = factor @ factor.T + size * jnp.eye(size)
    rhs = jax.random.normal(jax.random.PRNGKey(100 + size), (size,))
    np.testing.assert_allclose(mechanics.unrolled_cholesky_solve(matrix, rhs), jnp.linalg.solve(matrix, rhs), rtol=1e-12)


def test_schur_complement_paths_agree_above_and_below_the_unroll_limit(pendulum_states):
    system, q, v = pendulum_states
    unrolled = jax.vmap(lambda q_, v_: mechanics.accelerations(system, q_, v_, 0.0))(q, v)
    lapack = jax.vmap(
        lambda q_, v_: mechanics.accelerations(system, q_, v_, 0.0, kkt=mdann.SchurComplement(unroll_limit=0))
    )(q, v)
    np.testing.assert_allclose(unrolled, lapack, rtol=1e-12, atol=1e-12 * jnp.abs(lapack).max())


def test_square_jacobian_solver_equals_the_schur_complement_on_a_driven_mast():
    """Zero degrees of freedom (the driven scissor mast): the LU route of SquareJacobian and the
    Schur complement give the same accelerations and multipliers."""
    from mdann.systems.mast import ScissorMast

    driven = ScissorMast(2, driven=True)
    q, v = driven.initial_state()
    chosen = mdann.choose_kkt_solver(driven, q, 0.0)
    assert isinstance(chosen, mdann.IndependentRows) and isinstance(chosen.inner, mdann.SquareJacobian)
    assert len(chosen.rows) == q.size
    a, multipliers = mechanics.accelerations_and_multipliers(driven, q, v, 0.0, kkt=chosen)
    schur = mdann.IndependentRows(chosen.rows, inner=mdann.SchurComplement())
    reference_a, reference_lambda = mechanics.accelerations_and_multipliers(driven, q, v, 0.0, kkt=schur)
    np.testing.assert_allclose(a, reference_a, rtol=1e-9, atol=1e-9 * jnp.abs(reference_a).max())
    np.testing.assert_allclose(multipliers, reference_lambda, rtol=1e-9, atol=1e-9 * jnp.abs(reference_lambda).max())
    assert jnp.abs(mechanics.constraint_residuals(driven, q, v, 0.0, kkt=chosen)["acceleration"]).max() < 1e-9


def test_user_functions_of_the_wrong_shape_are_named_in_the_error():
    """A MechanicalSystem's potential, constraints and force are checked for their shapes where they
    are called (once, while tracing): the error names the function and both shapes."""
    import jax.numpy as jnp

    from mdann.mechanics import accelerations

    q = jnp.asarray([[0.0, -1.0], [0.0, -2.0]])
    v = jnp.zeros((2, 2))
    good = dict(mass=jnp.array([1.0, 1.0]), potential=lambda q: 9.81 * q[:, 1].sum(), constraints=lambda q, t: jnp.sum(q**2, axis=-1) - 1.0)
    cases = [
        (dict(constraints=lambda q, t: jnp.eye(2)), "constraints returned shape (2, 2) for positions of shape (2, 2)"),
        (dict(potential=lambda q: q[:, 1]), "potential returned shape (2,) for positions of shape (2, 2); it must return a scalar"),
        (dict(force=lambda q, v, t: jnp.zeros(3)), "force returned shape (3,); it must return one force per body, shape (2, 2)"),
    ]
    for change, message in cases:
        system = mdann.MechanicalSystem(**{**good, **change})
        with pytest.raises(mdann.ConfigurationError, match=re.escape(message)):
            jax.jit(lambda q, v, system=system: accelerations(system, q, v, 0.0))(q, v)


def test_projecting_a_non_finite_state_is_refused():
    import jax.numpy as jnp

    system = mdann.MechanicalSystem(mass=jnp.array([1.0]), potential=lambda q: 0.0 * q.sum(), constraints=lambda q, t: jnp.sum(q**2, axis=-1) - 1.0)
    with pytest.raises(mdann.ConfigurationError, match="whose q holds NaN"):
        mdann.project_to_constraints(system, jnp.asarray([[jnp.nan, 1.0]]), jnp.zeros((1, 2)))
