"""Benchmark systems: samplers land on the constraint manifold, and the small-oscillation frequencies
of the constrained linearization match values computed independently (SPEC §2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdann
from mdann import mechanics
from mdann.systems import ChainPendulum, CoupledPendulum, DoublePendulum, make_system, parse_assignments


def linearized_frequencies(system, q_equilibrium):
    """ω of small oscillations about an equilibrium: reduced K and M on the tangent space of Φ."""
    jacobian = np.asarray(mechanics.constraint_jacobian(system, q_equilibrium, 0.0))
    _, singular_values, vt = np.linalg.svd(jacobian)
    tangent = vt[np.sum(singular_values > 1e-10) :].T
    flat = lambda x: system.potential(x.reshape(q_equilibrium.shape))  # noqa: E731
    hessian = np.asarray(jax.hessian(flat)(q_equilibrium.reshape(-1)))
    multipliers = mechanics.accelerations_and_multipliers(system, q_equilibrium, jnp.zeros_like(q_equilibrium))[1]
    constraint_hessians = jax.hessian(lambda x: system.constraints(x.reshape(q_equilibrium.shape), 0.0))(
        q_equilibrium.reshape(-1)
    )
    stiffness = hessian + np.einsum("c,cij->ij", np.asarray(multipliers), np.asarray(constraint_hessians))
    mass = np.diag(np.repeat(np.asarray(system.mass), q_equilibrium.shape[-1]))
    reduced_k, reduced_m = tangent.T @ stiffness @ tangent, tangent.T @ mass @ tangent
    return np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(reduced_m, reduced_k)).real))


@pytest.mark.parametrize("m2, fast", [(100.0, 44.5), (200.0, 62.8), (300.0, 76.8), (400.0, 88.7)])
def test_double_pendulum_frequencies_match_spec(m2, fast):
    system = DoublePendulum(m1=1.0, m2=m2)
    slow, fast_measured = linearized_frequencies(system, jnp.array([[0.0, -1.0], [0.0, -2.0]]))
    assert abs(slow - 2.22) < 0.01 and abs(fast_measured - fast) < 0.1


def test_coupled_pendulum_frequencies_match_spec():
    """In-line modes {3.13, 3.70, 6.00} rad/s; the transverse modes are plain pendulums, √(g/ℓ) = 3.13."""
    system = CoupledPendulum()
    hanging = jnp.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [2.0, 0.0, -1.0]])
    omega = linearized_frequencies(system, hanging)
    np.testing.assert_allclose(omega, [3.13, 3.13, 3.13, 3.13, 3.70, 6.00], atol=0.01)


@pytest.mark.parametrize(
    "system",
    [DoublePendulum(m1=1.0, m2=400.0), CoupledPendulum(), CoupledPendulum(planar=True), ChainPendulum(3, masses=(1.0, 2.0, 0.5))],
    ids=["double", "coupled-3d", "coupled-planar", "chain-3"],
)
def test_samplers_give_consistent_distinct_deterministic_states(system):
    q, v = system.sample_initial_states(jax.random.PRNGKey(0), 32)
    phi = jax.vmap(lambda q_: system.constraints(q_, 0.0))(q)
    phi_dot = jax.vmap(lambda q_, v_: mechanics.velocity_constraint(system, q_, v_, 0.0))(q, v)
    assert jnp.abs(phi).max() <= 1e-12 and jnp.abs(phi_dot).max() <= 1e-10
    assert len(np.unique(np.round(np.asarray(q[:, 0, 0]), 12))) == 32
    q_again, _ = system.sample_initial_states(jax.random.PRNGKey(0), 32)
    np.testing.assert_array_equal(q, q_again)


def test_coupled_pendulum_sampler_hangs_near_the_bottom():
    """φ = π, θ = π/2 is straight down; the 0.3 spread keeps bobs well below their pivots."""
    system = CoupledPendulum()
    q, _ = system.sample_initial_states(jax.random.PRNGKey(1), 200)
    below = q[..., 2]
    assert float(jnp.max(below)) < 0.0 and float(jnp.mean(below)) < -0.85
    np.testing.assert_allclose(jnp.mean(q[..., 0] - system.pivots()[:, 0], axis=0), 0.0, atol=0.05)


def test_registry_builds_parses_and_rejects():
    system = make_system("double-pendulum", {"m2": "200"})
    assert isinstance(system, DoublePendulum) and system.parameters()["m2"] == 200.0
    coupled = make_system("coupled-pendulum", {"masses": "1,1,1", "planar": "true", "k": "5"})
    assert coupled.planar and coupled.parameters()["masses"] == [1.0, 1.0, 1.0]
    assert make_system("coupled-pendulum", coupled.parameters()).parameters() == coupled.parameters()
    chain = make_system("chain-pendulum", {"links": "4", "lengths": "1,0.5,0.5,1"})
    assert chain.mass.shape == (4,) and chain.parameters()["lengths"] == [1.0, 0.5, 0.5, 1.0]
    with pytest.raises(mdann.ConfigurationError, match="lengths must be 4"):
        make_system("chain-pendulum", {"links": "4", "lengths": "1,1"})
    with pytest.raises(mdann.ConfigurationError, match="unknown system 'triple'.*double-pendulum"):
        make_system("triple")
    with pytest.raises(mdann.ConfigurationError, match="unknown parameter 'mass'"):
        make_system("double-pendulum", {"mass": "2"})
    with pytest.raises(mdann.ConfigurationError, match="not a number"):
        make_system("double-pendulum", {"l1": "long"})
    with pytest.raises(mdann.ConfigurationError, match="positive"):
        make_system("double-pendulum", {"l2": "0"})
    with pytest.raises(mdann.ConfigurationError, match="positive"):
        make_system("coupled-pendulum", {"k": "-10"})
    with pytest.raises(mdann.ConfigurationError, match="finite"):
        make_system("double-pendulum", {"m1": "nan"})
    with pytest.raises(mdann.ConfigurationError, match="true/false"):
        make_system("coupled-pendulum", {"planar": "maybe"})
    with pytest.raises(mdann.ConfigurationError, match="malformed --param 'm2'"):
        parse_assignments(["m2"])
    assert parse_assignments(["m2=200", " k = 5 "]) == {"m2": "200", "k": "5"}
