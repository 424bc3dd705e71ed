"""CLNN and MDANN: learned constant mass and potential, known constraints, and the shared dynamics core.

Both are :class:`ConstrainedLagrangian` models; they differ only in the potential network (docs/method.md). Accelerations come from :func:`mdann.mechanics.accelerations`, the same KKT solve that
produces the ground truth.
"""

from __future__ import annotations

import itertools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from mdann.mechanics import AbstractMechanicalSystem, MechanicalSystem, SchurComplement, accelerations
from mdann.models.base import AbstractDynamicsModel, Frozen, State
from mdann.models.nets import ACTIVATIONS, MLP, ResidualSubnet


class PerBodyMass(eqx.Module):
    """Positive per-body masses ``exp(s_i)``, ``s_i ~ 0.1·N(0, 1)`` at init (CLNN)."""

    log_mass: Array

    def __init__(self, bodies: int, *, key: PRNGKeyArray, dtype=jnp.float32):
        self.log_mass = 0.1 * jax.random.normal(key, (bodies,), dtype)

    def __call__(self) -> Array:
        return jnp.exp(self.log_mass)


class FullMass(eqx.Module):
    """A constant full SPD mass matrix ``L Lᵀ`` from a learned lower-triangular factor (an ablation)."""

    factor: Array

    def __init__(self, size: int, *, key: PRNGKeyArray, dtype=jnp.float32):
        self.factor = jnp.diag(0.1 * jax.random.normal(key, (size,), dtype))

    def __call__(self) -> Array:
        lower = jnp.tril(self.factor, -1) + jnp.diag(jnp.exp(jnp.diag(self.factor)))
        return lower @ lower.T


class FixedMass(eqx.Module):
    """The true masses, not trained (used to check a model against the ground truth)."""

    mass: Frozen

    def __init__(self, mass: Any):
        self.mass = Frozen(jnp.asarray(mass))

    def __call__(self) -> Array:
        return self.mass.value


class KnownRatioMass(eqx.Module):
    """The true per-body mass *ratios*, times one learned overall scale ``exp(s)``, ``s = 0`` at init.

    The overall scale of mass and potential is a gauge the data cannot fix (``(M, V)`` and
    ``(cM, cV)`` give the same motion), so this fixes everything about the masses the data could
    identify; the ratios are normalized so that the heaviest body starts at 1.
    """

    log_scale: Array
    ratios: Frozen

    def __init__(self, mass: Any, *, dtype=jnp.float32):
        mass = np.asarray(mass, dtype=np.float64)
        self.log_scale = jnp.zeros((), dtype)
        self.ratios = Frozen(jnp.asarray(mass / mass.max(), dtype))

    def __call__(self) -> Array:
        return jnp.exp(self.log_scale)[..., None] * self.ratios.value


def body_masses(model: "ConstrainedLagrangian", dim: int) -> np.ndarray:
    """The per-body masses of a (single, unstacked) constrained model, ``(bodies,)``."""
    return per_body_masses(model.mass(), dim)


def per_body_masses(mass: Any, dim: int) -> np.ndarray:
    """``(bodies,)`` masses from a per-body vector, or every ``dim``-th diagonal entry of a full mass matrix."""
    mass = np.asarray(mass)
    return mass if mass.ndim == 1 else np.diag(mass)[::dim]


class MLPPotential(eqx.Module):
    """CLNN's potential: an MLP over the flattened positions."""

    net: MLP

    def __init__(self, bodies: int, dim: int, width: int, depth: int, *, key: PRNGKeyArray, dtype=jnp.float32):
        self.net = MLP(bodies * dim, 1, width, depth, gain=1.0, key=key, dtype=dtype)

    def __call__(self, q: Float[Array, "bodies dim"]) -> Float[Array, ""]:
        return self.net(q.reshape(-1))[0]


class MultiscaleModularPotential(eqx.Module):
    """MDANN's potential (paper Eq. 10–11; docs/method.md)::

        V(x) = Σ_i c_i Σ_k U_k(α_k x̃_i) + Σ_{i<j} c_ij Σ_k ½ [W_k(α_k x̃_i, α_k x̃_j) + W_k(α_k x̃_j, α_k x̃_i)]

    with ``x̃ = (x − μ)/σ`` a fixed normalization from the training positions. The K subnetworks of
    each kind are stacked and evaluated by one ``vmap`` (a few batched matrix products). With
    ``per_body_nets`` each body (each pair) has its own stack; otherwise one stack is shared. The
    term weights ``c_i``, ``c_ij`` are trained and start at ``initial_term_weight`` (0.5, the paper's
    protocol; a smaller value starts the potential, and its force, proportionally gentler).
    """

    body_nets: ResidualSubnet
    pair_nets: ResidualSubnet | None
    body_weights: Array
    pair_weights: Array
    center: Frozen
    spread: Frozen
    scales: tuple[float, ...] = eqx.field(static=True)
    pairs: tuple[tuple[int, int], ...] = eqx.field(static=True)
    per_body_nets: bool = eqx.field(static=True)
    inverse_scale_output: bool = eqx.field(static=True)

    def __init__(
        self,
        bodies: int,
        dim: int,
        *,
        width: int,
        depth: int,
        scales: tuple[float, ...],
        per_body_nets: bool,
        inverse_scale_output: bool,
        activation: str,
        center: Any,
        spread: Any,
        key: PRNGKeyArray,
        dtype=jnp.float32,
        initial_term_weight: float = 0.5,
    ):
        body_key, pair_key = jax.random.split(key)
        self.scales = tuple(float(a) for a in scales)
        self.pairs = tuple(itertools.combinations(range(bodies), 2))
        self.per_body_nets = per_body_nets
        self.inverse_scale_output = inverse_scale_output
        k = len(self.scales)

        def stack(count: int, in_size: int, stack_key):
            make = lambda one: ResidualSubnet(in_size, width, depth, activation=activation, key=one, dtype=dtype)  # noqa: E731
            keys = jax.random.split(stack_key, count * k).reshape(count, k, -1) if per_body_nets else jax.random.split(stack_key, k)
            return eqx.filter_vmap(eqx.filter_vmap(make))(keys) if per_body_nets else eqx.filter_vmap(make)(keys)

        self.body_nets = stack(bodies, dim, body_key)
        self.pair_nets = stack(len(self.pairs), 2 * dim, pair_key) if self.pairs else None
        self.body_weights = jnp.full((bodies,), initial_term_weight, dtype)
        self.pair_weights = jnp.full((len(self.pairs),), initial_term_weight, dtype)
        self.center = Frozen(jnp.asarray(center, dtype))
        self.spread = Frozen(jnp.asarray(spread, dtype))

    def _scale_outputs(self, nets: ResidualSubnet, inputs: Array) -> Array:
        """Outputs of every subnetwork at every input, ``(groups, K, P)``, for ``inputs`` of shape
        ``(groups, P, in)``: group ``g`` of stack ``g`` (per-body nets) or of the one shared stack."""
        alphas = jnp.asarray(self.scales, inputs.dtype)
        groups, k = inputs.shape[0], alphas.shape[0]
        scaled = alphas[None, :, None, None] * inputs[:, None]  # (groups, K, P, in)
        weights = [layer.weight for layer in nets.layers]
        biases = [layer.bias for layer in nets.layers]
        if not self.per_body_nets:  # one stack for all groups: fold the groups into P
            scaled = jnp.swapaxes(scaled, 0, 1).reshape(k, -1, inputs.shape[-1])[None]
            weights, biases = [w[None] for w in weights], [c[None] for c in biases]
        stacks = scaled.shape[0] * k
        flat = lambda array: array.reshape((stacks,) + array.shape[2:])  # noqa: E731
        outputs = stacked_subnet_outputs([flat(w) for w in weights], [flat(c) for c in biases], flat(scaled), nets.activation)
        if not self.per_body_nets:
            return jnp.swapaxes(outputs.reshape(k, groups, -1), 0, 1)
        return outputs.reshape(groups, k, -1)

    def _scale_sum(self, nets: ResidualSubnet, inputs: Array) -> Array:
        """``Σ_k out_k(α_k u)`` for each group and input: ``(groups, P)``."""
        outputs = self._scale_outputs(nets, inputs)
        if self.inverse_scale_output:
            outputs = outputs / jnp.asarray(self.scales, outputs.dtype)[None, :, None]
        return jnp.sum(outputs, axis=1)

    def __call__(self, q: Float[Array, "bodies dim"]) -> Float[Array, ""]:
        x = (q - self.center.value) / self.spread.value
        body_terms = self._scale_sum(self.body_nets, x[:, None, :])[:, 0]
        energy = jnp.sum(self.body_weights * body_terms)
        if not self.pairs:
            return energy
        first = jnp.asarray([i for i, _ in self.pairs])
        second = jnp.asarray([j for _, j in self.pairs])
        both_orders = jnp.stack(
            [jnp.concatenate([x[first], x[second]], axis=-1), jnp.concatenate([x[second], x[first]], axis=-1)], axis=1
        )  # (pairs, 2, 2·dim)
        pair_terms = 0.5 * jnp.sum(self._scale_sum(self.pair_nets, both_orders), axis=-1)
        return energy + jnp.sum(self.pair_weights * pair_terms)


class MultiscaleGlobalPotential(eqx.Module):
    """The ablation's non-modular potential: ``V(x) = Σ_k U_k(α_k x̃)``, the same K parallel residual
    subnetworks on radially scaled inputs as :class:`MultiscaleModularPotential`, but each on all the
    bodies' normalized positions at once (one global term) instead of per-body and pairwise terms."""

    nets: ResidualSubnet
    center: Frozen
    spread: Frozen
    scales: tuple[float, ...] = eqx.field(static=True)
    inverse_scale_output: bool = eqx.field(static=True)

    def __init__(self, bodies: int, dim: int, *, width: int, depth: int, scales: tuple[float, ...], inverse_scale_output: bool,
                 activation: str, center: Any, spread: Any, key: PRNGKeyArray, dtype=jnp.float32):
        self.scales = tuple(float(a) for a in scales)
        self.inverse_scale_output = inverse_scale_output
        make = lambda one: ResidualSubnet(bodies * dim, width, depth, activation=activation, key=one, dtype=dtype)  # noqa: E731
        self.nets = eqx.filter_vmap(make)(jax.random.split(key, len(self.scales)))
        self.center = Frozen(jnp.asarray(center, dtype))
        self.spread = Frozen(jnp.asarray(spread, dtype))

    def __call__(self, q: Float[Array, "bodies dim"]) -> Float[Array, ""]:
        x = ((q - self.center.value) / self.spread.value).reshape(-1)
        alphas = jnp.asarray(self.scales, x.dtype)
        scaled = alphas[:, None, None] * x[None, None, :]  # (K, 1, bodies·dim)
        outputs = stacked_subnet_outputs([layer.weight for layer in self.nets.layers], [layer.bias for layer in self.nets.layers],
                                         scaled, self.nets.activation)[:, 0]
        if self.inverse_scale_output:
            outputs = outputs / alphas
        return jnp.sum(outputs)


def stacked_subnet_outputs(weights: list[Array], biases: list[Array], inputs: Array, activation: str) -> Array:
    """Evaluate S residual subnetworks at once as batched matrix products.

    ``weights[l]`` is ``(S, out, in)`` and ``biases[l]`` is ``(S, out)`` (layer ``l`` of each
    :class:`ResidualSubnet`), ``inputs`` is ``(S, P, in)``; returns ``(S, P)``. Equal to calling each
    subnetwork on each of its P inputs, 2.7× faster for MDANN's force and its double backward pass
    than nested ``vmap`` (benchmarks/RESULTS.md).
    """
    act = ACTIVATIONS[activation]
    h = act(jnp.einsum("soi,spi->spo", weights[0], inputs) + biases[0][:, None, :])
    for weight, bias in zip(weights[1:-1], biases[1:-1]):
        h = h + act(jnp.einsum("soi,spi->spo", weight, h) + bias[:, None, :])
    return jnp.einsum("si,spi->sp", weights[-1][:, 0, :], h) + biases[-1][:, :1]


class ConstrainedLagrangian(AbstractDynamicsModel):
    """``M q̈ + Φ_qᵀ λ = F − ∇V``, ``Φ = 0``: learned ``M`` and ``V``; constraints and external forces
    from the ``known`` system. Accelerations from the shared KKT core (Schur complement)."""

    mass: eqx.Module
    potential: eqx.Module
    known: Frozen

    def __init__(self, mass: eqx.Module, potential: Any, known: AbstractMechanicalSystem):
        self.mass = mass
        self.potential = potential
        self.known = known if isinstance(known, Frozen) else Frozen(known)

    def mechanical_system(self) -> MechanicalSystem:
        """The learned system as a :class:`~mdann.mechanics.MechanicalSystem` (for simulation, energy)."""
        known = self.known.value
        return MechanicalSystem(mass=self.mass(), potential=self.potential, constraints=known.constraints, force=known.force)

    def vector_field(self, t: Array, z: State) -> State:
        q, v = z
        return v, accelerations(self.mechanical_system(), q, v, t, kkt=SchurComplement())


def true_dynamics(system: AbstractMechanicalSystem) -> ConstrainedLagrangian:
    """The exact dynamics of ``system`` as a model (true mass and potential, nothing trained)."""
    return ConstrainedLagrangian(FixedMass(np.asarray(system.mass)), system.potential, system)
