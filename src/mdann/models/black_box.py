"""The unconstrained baselines: Neural ODE and MechanicsNN (docs/method.md), on the Cartesian state or,
wrapped in :class:`InAngles`, on a system's angular coordinates (the anchors' setting)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from mdann.models.base import AbstractDynamicsModel, Frozen, State
from mdann.models.nets import MLP


class NeuralODE(AbstractDynamicsModel):
    """A black-box first-order field ``(q, v) ↦ (q̇, v̇)``: MLP 2N → 3 × 256 tanh → 2N, orthogonal init."""

    net: MLP

    def __init__(self, bodies: int, dim: int, *, width: int = 256, depth: int = 3, key: PRNGKeyArray, dtype=jnp.float32):
        size = 2 * bodies * dim
        self.net = MLP(size, size, width, depth, gain=1.0, key=key, dtype=dtype)

    def vector_field(self, t: Array, z: State) -> State:
        q, v = z
        out = self.net(jnp.concatenate([q.reshape(-1), v.reshape(-1)]))
        half = q.size
        return out[:half].reshape(q.shape), out[half:].reshape(v.shape)


class MechanicsNN(AbstractDynamicsModel):
    """Gruver et al.'s "NODE + second-order bias": ``q̇ = M⁻¹(q) p``, ``ṗ = MLP_F(q, p)``.

    ``M⁻¹(q) = L Lᵀ + 10⁻⁴ I`` with ``L`` the strict lower triangle of ``MLP_M(q)`` plus a softplus
    diagonal; ``p₀ = (L Lᵀ + 10⁻⁶ I)⁻¹ v₀``; both MLPs 2 × 256 tanh, orthogonal init with gain 0.5.
    """

    mass_net: MLP
    force_net: MLP

    def __init__(self, bodies: int, dim: int, *, width: int = 256, depth: int = 2, key: PRNGKeyArray, dtype=jnp.float32):
        size = bodies * dim
        mass_key, force_key = jax.random.split(key)
        self.mass_net = MLP(size, size * size, width, depth, gain=0.5, key=mass_key, dtype=dtype)
        self.force_net = MLP(2 * size, size, width, depth, gain=0.5, key=force_key, dtype=dtype)

    def _factor(self, q: Float[Array, "bodies dim"]) -> Array:
        size = q.size
        raw = self.mass_net(q.reshape(-1)).reshape(size, size)
        return jnp.tril(raw, -1) + jnp.diag(jax.nn.softplus(jnp.diag(raw)))

    def inverse_mass(self, q: Float[Array, "bodies dim"]) -> Array:
        factor = self._factor(q)
        return factor @ factor.T + 1e-4 * jnp.eye(q.size, dtype=q.dtype)

    def encode(self, q: Array, v: Array) -> State:
        factor = self._factor(q)
        momentum = jnp.linalg.solve(factor @ factor.T + 1e-6 * jnp.eye(q.size, dtype=q.dtype), v.reshape(-1))
        return q, momentum.reshape(v.shape)

    def decode(self, z: State) -> State:
        q, p = z
        return q, (self.inverse_mass(q) @ p.reshape(-1)).reshape(p.shape)

    def vector_field(self, t: Array, z: State) -> State:
        q, p = z
        q_dot = (self.inverse_mass(q) @ p.reshape(-1)).reshape(q.shape)
        p_dot = self.force_net(jnp.concatenate([q.reshape(-1), p.reshape(-1)])).reshape(p.shape)
        return q_dot, p_dot


class InAngles(AbstractDynamicsModel):
    """A baseline learned on the system's angular coordinates (``coords=angular``): the Cartesian
    initial state is mapped to angles and rates by the system's chart
    (:meth:`~mdann.systems.base.AbstractBenchmarkSystem.to_angles`), ``inner`` (a NeuralODE or a
    MechanicsNN sized for the angles) integrates them, and the result is mapped back to Cartesian
    positions and velocities, which satisfy the constraints by construction and are scored like any
    other model's."""

    inner: AbstractDynamicsModel
    chart: Frozen

    def encode(self, q: Array, v: Array) -> State:
        return self.inner.encode(*self.chart.value.to_angles(q, v))

    def decode(self, z: State) -> State:
        return self.chart.value.from_angles(*self.inner.decode(z))

    def vector_field(self, t: Array, z: State) -> State:
        return self.inner.vector_field(t, z)
