"""The four models: the constrained ones really run on the shared core (true M and V reproduce the
ground truth), MDANN's potential has the symmetry and the scales it claims, parameter counts."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdann
from mdann import models
from mdann.models import FixedMass, make_model, parameter_count, trainable_mask
from mdann.rollout import Dopri5, rollout_batch
from mdann.systems import CoupledPendulum, DoublePendulum

NORMALIZATION = (np.zeros(3), 1.0)


@pytest.mark.parametrize("name", ["clnn", "mdann"])
@pytest.mark.parametrize("system", [DoublePendulum(m1=1.0, m2=100.0), CoupledPendulum()], ids=["double", "coupled"])
def test_true_mass_and_potential_plugged_in_reproduce_ground_truth(name, system):
    dim = 2 if isinstance(system, DoublePendulum) else 3
    model = make_model(name, system, dim, key=jax.random.PRNGKey(0), dtype=jnp.float64, normalization=(np.zeros(dim), 1.0))
    model = eqx.tree_at(lambda m: (m.mass, m.potential), model, (FixedMass(system.mass), system.potential))
    q0, v0 = system.sample_initial_states(jax.random.PRNGKey(4), 3)
    ts = jnp.linspace(0.0, 1.0, 101)
    q, v, ok = rollout_batch(model, q0, v0, ts, Dopri5(rtol=1e-10, atol=1e-12, max_steps=100_000))
    truth = mdann.simulate(system, q0, v0, ts)
    assert bool(jnp.all(ok))
    assert float(jnp.abs(q - truth.q).max()) <= 1e-7 and float(jnp.abs(v - truth.v).max()) <= 1e-6


def test_mdann_potential_is_symmetric_under_swapping_identical_bodies():
    system = CoupledPendulum(masses=(1.0, 1.0, 1.0))
    model = make_model("mdann", system, 3, key=jax.random.PRNGKey(1), dtype=jnp.float64, normalization=NORMALIZATION)
    q = jax.random.normal(jax.random.PRNGKey(2), (3, 3))
    potential = model.potential
    for permutation in ([1, 0, 2], [0, 2, 1], [2, 1, 0]):
        np.testing.assert_allclose(potential(q[jnp.array(permutation)]), potential(q), rtol=1e-12)
    # unequal weights break the symmetry: the check above could fail
    skewed = eqx.tree_at(lambda p: p.body_weights, potential, jnp.array([0.5, 0.7, 0.5]))
    assert abs(float(skewed(q[jnp.array([1, 0, 2])]) - skewed(q))) > 1e-6


def test_gradients_reach_all_five_scales():
    model = make_model("mdann", CoupledPendulum(), 3, key=jax.random.PRNGKey(1), dtype=jnp.float64, normalization=NORMALIZATION)
    q = 0.5 * jax.random.normal(jax.random.PRNGKey(3), (3, 3))
    force = lambda pot: jnp.sum(jax.grad(pot)(q) ** 2)  # noqa: E731  (training differentiates the force)
    grads = eqx.filter_grad(force)(model.potential)
    for nets in (grads.body_nets, grads.pair_nets):
        first_layer = nets.layers[0].weight  # stacked: (scales, width, in)
        assert first_layer.shape[0] == 5
        assert np.all(np.linalg.norm(np.asarray(first_layer).reshape(5, -1), axis=1) > 0)


def test_mdann_options_change_the_network():
    system = CoupledPendulum()
    plain = make_model("mdann", system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION)
    per_body = make_model("mdann", system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION, options={"per_body_nets": "true"})
    assert per_body.potential.body_nets.layers[0].weight.shape[:2] == (3, 5)
    assert per_body.potential.pair_nets.layers[0].weight.shape[:2] == (3, 5)
    scaled = make_model("mdann", system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION, options={"inverse_scale_output": "true"})
    q = jax.random.normal(jax.random.PRNGKey(3), (3, 3)).astype(jnp.float32)
    assert abs(float(scaled.potential(q) - plain.potential(q))) > 1e-6
    full = make_model("mdann", system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION, options={"full_mass": "true"})
    mass = np.asarray(full.mass(), dtype=np.float64)
    assert mass.shape == (9, 9) and np.all(np.linalg.eigvalsh(mass) > 0)
    with pytest.raises(mdann.ConfigurationError, match="unknown parameter 'widht'"):
        make_model("mdann", system, 3, key=jax.random.PRNGKey(0), options={"widht": "3"})
    with pytest.raises(mdann.ConfigurationError, match="unknown model 'hnn'"):
        make_model("hnn", system, 3, key=jax.random.PRNGKey(0))


def test_initial_term_weight_starts_the_potential_and_its_force_proportionally_gentler():
    """``initial_term_weight`` sets where c_i, c_ij start; the networks (same key) are unchanged, so the
    fresh potential and its force are the default's times weight / 0.5 (V is linear in the weights)."""
    system = CoupledPendulum()
    build = lambda **options: make_model("mdann", system, 3, key=jax.random.PRNGKey(0), dtype=jnp.float64,  # noqa: E731
                                         normalization=NORMALIZATION, options=options)
    plain, gentle = build(), build(initial_term_weight="0.05")
    np.testing.assert_array_equal(gentle.potential.body_weights, [0.05] * 3)
    np.testing.assert_array_equal(gentle.potential.pair_weights, [0.05] * 3)
    q = jax.random.normal(jax.random.PRNGKey(3), (3, 3))
    np.testing.assert_allclose(gentle.potential(q), 0.1 * plain.potential(q), rtol=1e-12)
    np.testing.assert_allclose(jax.grad(gentle.potential)(q), 0.1 * jax.grad(plain.potential)(q), rtol=1e-10, atol=1e-14)
    assert bool(jnp.all(trainable_mask(gentle).potential.body_weights))  # still trained from there
    for bad in ("0", "-0.5", "nan"):
        with pytest.raises(mdann.ConfigurationError, match="initial_term_weight must be a positive number"):
            build(initial_term_weight=bad)
    with pytest.raises(mdann.ConfigurationError, match="initial_term_weight needs the modular potential"):
        build(potential="global", initial_term_weight="0.05")


def test_parameter_counts_match_the_spec_and_exclude_frozen_parts():
    system = CoupledPendulum()
    counts = {name: parameter_count(make_model(name, system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION)) for name in models.MODELS}
    assert counts["clnn"] == 9 * 256 + 256 + 2 * (256 * 256 + 256) + 256 + 1 + 3  # SPEC: ≈ 134k
    assert 80_000 < counts["mdann"] < 95_000  # SPEC: ≈ 87k
    mask = trainable_mask(make_model("clnn", system, 3, key=jax.random.PRNGKey(0)))
    assert not any(jax.tree_util.tree_leaves(mask.known))


def test_mechanics_nn_inverse_mass_is_symmetric_positive_definite():
    model = make_model("mechanics-nn", CoupledPendulum(), 3, key=jax.random.PRNGKey(0), dtype=jnp.float64)
    q = jax.random.normal(jax.random.PRNGKey(1), (3, 3))
    inverse_mass = np.asarray(model.inverse_mass(q))
    np.testing.assert_allclose(inverse_mass, inverse_mass.T, atol=1e-14)
    assert np.linalg.eigvalsh(inverse_mass).min() >= 1e-4 * (1 - 1e-9)
    v = jax.random.normal(jax.random.PRNGKey(2), (3, 3))
    _, v_back = model.decode(model.encode(q, v))
    np.testing.assert_allclose(v_back, v, rtol=1e-2, atol=1e-2)  # encode and decode differ by design: 1e-6 vs 1e-4 I


def test_models_map_one_state_to_its_derivative_in_float32():
    system = DoublePendulum()
    q, v = system.sample_initial_states(jax.random.PRNGKey(0), 1)
    for name in models.MODELS:
        model = make_model(name, system, 2, key=jax.random.PRNGKey(0), normalization=(np.zeros(2), 1.0), options={"width": "16"})
        z = model.encode(q[0].astype(jnp.float32), v[0].astype(jnp.float32))
        derivative = eqx.filter_jit(model)(jnp.float32(0.0), z)
        assert [d.shape for d in derivative] == [(2, 2), (2, 2)]
        assert all(d.dtype == jnp.float32 for d in derivative), name


@pytest.mark.parametrize("per_body", [False, True])
def test_batched_potential_equals_a_literal_sum_over_subnetworks(per_body):
    """The batched-matmul evaluation against Eq. 11 written out with each subnetwork called one by one."""
    system = CoupledPendulum()
    model = make_model("mdann", system, 3, key=jax.random.PRNGKey(5), dtype=jnp.float64, normalization=(np.array([1.0, 0.0, -1.0]), 0.8),
                       options={"per_body_nets": per_body, "inverse_scale_output": True})
    potential = eqx.tree_at(lambda p: (p.body_weights, p.pair_weights), model.potential,
                            (jnp.array([0.3, 0.5, 0.9]), jnp.array([0.2, -0.4, 0.7])))
    q = jax.random.normal(jax.random.PRNGKey(6), (3, 3))
    x = (q - jnp.array([1.0, 0.0, -1.0])) / 0.8
    net = lambda stack, index: jax.tree_util.tree_map(lambda leaf: leaf[index], stack)  # noqa: E731
    expected = 0.0
    for k, alpha in enumerate(potential.scales):
        for i in range(3):
            u = net(potential.body_nets, (i, k) if per_body else k)
            expected += potential.body_weights[i] * u(alpha * x[i]) / alpha
        for p, (i, j) in enumerate(potential.pairs):
            w = net(potential.pair_nets, (p, k) if per_body else k)
            pair = 0.5 * (w(alpha * jnp.concatenate([x[i], x[j]])) + w(alpha * jnp.concatenate([x[j], x[i]])))
            expected += potential.pair_weights[p] * pair / alpha
    np.testing.assert_allclose(potential(q), expected, rtol=1e-12)


@pytest.mark.parametrize("model_name", ["clnn", "mdann"])
def test_known_mass_options_take_the_true_masses_from_the_system(model_name):
    """``mass=fixed`` is the system's masses and trains none of them; ``mass=ratios`` is their ratios
    times one trained scale, and that scale is a gauge: scaling mass and potential together leaves the
    accelerations unchanged."""
    system = CoupledPendulum(masses=(100.0, 1.0, 2.0))
    build = lambda mass: make_model(model_name, system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION, options={"mass": mass})  # noqa: E731
    fixed = build("fixed")
    np.testing.assert_allclose(np.asarray(fixed.mass()), [100.0, 1.0, 2.0])
    assert not any(jax.tree_util.tree_leaves(trainable_mask(fixed).mass))
    ratios = build("ratios")
    np.testing.assert_allclose(np.asarray(ratios.mass()), [1.0, 0.01, 0.02], rtol=1e-6)
    assert parameter_count(ratios) == parameter_count(build("learned")) - 3 + 1
    q, v = system.sample_initial_states(jax.random.PRNGKey(1), 1)
    q, v = q[0].astype(jnp.float32), v[0].astype(jnp.float32)
    scaled = eqx.tree_at(lambda m: m.mass.log_scale, ratios, jnp.log(jnp.asarray(3.0, jnp.float32)))
    scaled = eqx.tree_at(lambda m: m.potential, scaled, lambda x, p=ratios.potential: 3.0 * p(x))
    np.testing.assert_allclose(np.asarray(scaled.vector_field(0.0, (q, v))[1]), np.asarray(ratios.vector_field(0.0, (q, v))[1]), rtol=2e-3, atol=1e-5)
    with pytest.raises(mdann.ConfigurationError, match="unknown mass 'true'"):
        build("true")
    with pytest.raises(mdann.ConfigurationError, match="cannot be combined with mass=ratios"):
        make_model(model_name, system, 3, key=jax.random.PRNGKey(0), normalization=NORMALIZATION, options={"mass": "ratios", "full_mass": "true"})
