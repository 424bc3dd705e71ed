"""The public call shape of the README, exactly as users write it."""

import jax
import jax.numpy as jnp
import numpy as np

import mdann


def test_user_defined_system_equals_the_builtin_double_pendulum():
    system = mdann.MechanicalSystem(
        mass=jnp.array([1.0, 100.0]),
        potential=lambda q: 9.81 * (1.0 * q[0, 1] + 100.0 * q[1, 1]),
        constraints=lambda q, t: jnp.array([q[0] @ q[0] - 1.0, (q[1] - q[0]) @ (q[1] - q[0]) - 1.0]),
        force=None,
    )
    builtin = mdann.systems.DoublePendulum(m1=1.0, m2=100.0, l1=1.0, l2=1.0)
    q0, v0 = builtin.sample_initial_states(jax.random.PRNGKey(0), 1)
    q0, v0 = q0[0], v0[0]
    ts = jnp.linspace(0.0, 2.0, 201)

    sol = mdann.simulate(system, q0, v0, ts, rtol=1e-10, atol=1e-12)
    reference = mdann.simulate(builtin, q0, v0, ts, rtol=1e-10, atol=1e-12)

    assert sol.q.shape == sol.v.shape == (201, 2, 2)
    np.testing.assert_allclose(sol.q, reference.q, rtol=0, atol=1e-12)
    energy = system.energy(sol.q, sol.v)
    assert energy.shape == (201,)
    np.testing.assert_allclose(energy, builtin.energy(reference.q, reference.v), rtol=1e-12)
    assert abs(float(system.energy(q0, v0)) - float(energy[0])) < 1e-9


def test_public_names_are_exported():
    for name in mdann.__all__:
        assert hasattr(mdann, name), name
