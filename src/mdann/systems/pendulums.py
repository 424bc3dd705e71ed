"""Pendulum benchmarks with exact ground truth (docs/systems.md): chain, double and coupled pendulums.

All are point masses in Cartesian coordinates with squared-distance constraints; the vertical axis is
the last coordinate and gravity points down it. Each system carries its initial-condition sampler
(the samplers of Finzi et al., re-implemented), whose states are projected onto ``Φ = 0`` and
``Φ̇ = 0`` by the core's :func:`~mdann.mechanics.project_to_constraints`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from mdann.errors import ConfigurationError
from mdann.systems.base import AbstractBenchmarkSystem, finite_scalar, positive_vector

GRAVITY = 9.81


class ChainPendulum(AbstractBenchmarkSystem):
    """A planar chain of ``links`` bobs: bob 1 on a rod to the origin, bob ``i`` on a rod to bob ``i − 1``.

    Masses and lengths (default 1 each) are listed from the pivot outwards. Potential ``g Σ m_i y_i``; constraints
    ``|x_1|² − ℓ_1²`` and ``|x_i − x_{i−1}|² − ℓ_i²``.
    """

    mass: Array
    lengths: Array
    g: Array
    name: ClassVar[str] = "chain-pendulum"

    def __init__(
        self,
        links: int = 3,
        masses: Sequence[float] | None = None,
        lengths: Sequence[float] | None = None,
        g: float = GRAVITY,
    ):
        if isinstance(links, bool) or not isinstance(links, (int, np.integer)) or links < 1:
            raise ConfigurationError(f"links must be a positive integer, got {links!r}")
        self.mass = np.ones(links) if masses is None else positive_vector("masses", masses, int(links))
        self.lengths = np.ones(links) if lengths is None else positive_vector("lengths", lengths, int(links))
        self.g = finite_scalar("g", g)

    @property
    def dim(self) -> int:
        return 2

    def parameters(self) -> dict[str, Any]:
        return {
            "links": int(self.mass.shape[0]),
            "masses": np.asarray(self.mass).tolist(),
            "lengths": np.asarray(self.lengths).tolist(),
            "g": float(self.g),
        }

    def potential(self, q: Float[Array, "bodies 2"]) -> Float[Array, ""]:
        return self.g * jnp.sum(self.mass * q[:, -1])

    def constraints(self, q: Float[Array, "bodies 2"], t) -> Float[Array, " bodies"]:
        links = jnp.diff(q, axis=0, prepend=jnp.zeros_like(q[:1]))
        return jnp.sum(links**2, axis=-1) - self.lengths**2

    @property
    def angles_per_body(self) -> int:
        return 1

    def to_angles(self, q: Array, v: Array) -> tuple[Array, Array]:
        """Each link's absolute angle from the downward vertical, ``link = ℓ (sin θ, −cos θ)``, and its rate."""
        link = jnp.diff(q, axis=0, prepend=jnp.zeros_like(q[:1]))
        link_rate = jnp.diff(v, axis=0, prepend=jnp.zeros_like(v[:1]))
        angles = jnp.arctan2(link[:, 0], -link[:, 1])
        rates = (link[:, 0] * link_rate[:, 1] - link[:, 1] * link_rate[:, 0]) / jnp.sum(link**2, axis=-1)
        return angles[:, None], rates[:, None]

    def from_angles(self, angles: Array, rates: Array) -> tuple[Array, Array]:
        theta, omega = angles[:, 0], rates[:, 0]
        links = self.lengths[:, None] * jnp.stack([jnp.sin(theta), -jnp.cos(theta)], axis=-1)
        link_rates = (self.lengths * omega)[:, None] * jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)
        return jnp.cumsum(links, axis=0), jnp.cumsum(link_rates, axis=0)

    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        """Finzi's chain sampler: N(0,1) absolute angles and rates, 0.2 position jitter, velocity remix."""
        angle_key, rate_key, jitter_key, noise_key = jax.random.split(key, 4)
        links = self.lengths.shape[0]
        dtype = self.lengths.dtype
        angles = jax.random.normal(angle_key, (links,), dtype)
        rates = jax.random.normal(rate_key, (links,), dtype)
        link_vectors = self.lengths[:, None] * jnp.stack([jnp.sin(angles), -jnp.cos(angles)], axis=-1)
        link_velocities = (self.lengths * rates)[:, None] * jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)
        q = jnp.cumsum(link_vectors, axis=0) + 0.2 * jax.random.normal(jitter_key, (links, 2), dtype)
        v = 1.5 * jnp.cumsum(link_velocities, axis=0) + 1.2 * jax.random.normal(noise_key, (links, 2), dtype)
        return q, v


class DoublePendulum(ChainPendulum):
    """The paper's double pendulum (§4.2): inner bob ``m1`` at the pivot side, outer bob ``m2``.

    With ``m2 ≫ m1`` the light inner bob carries a fast mode (ω ≈ 44–89 rad/s for m2 = 100–400),
    which makes the system stiff.
    """

    name: ClassVar[str] = "double-pendulum"

    def __init__(self, m1: float = 1.0, m2: float = 100.0, l1: float = 1.0, l2: float = 1.0, g: float = GRAVITY):
        super().__init__(links=2, masses=(m1, m2), lengths=(l1, l2), g=g)

    def parameters(self) -> dict[str, Any]:
        m1, m2 = np.asarray(self.mass).tolist()
        l1, l2 = np.asarray(self.lengths).tolist()
        return {"m1": m1, "m2": m2, "l1": l1, "l2": l2, "g": float(self.g)}


class CoupledPendulum(AbstractBenchmarkSystem):
    """Pendulums on pivots spaced along x, neighbouring bobs joined by springs (paper §4.1).

    3D spherical pendulums by default (pivots ``(i·spacing, 0, 0)``, gravity along −z); ``planar=True``
    gives the 2D variant (gravity along −y). Potential
    ``g Σ m_i x_i^(vert) + Σ ½ k (|x_{i+1} − x_i| − rest_length)²``; constraints ``|x_i − p_i|² − ℓ²``.
    """

    mass: Array
    length: Array
    stiffness: Array
    rest_length: Array
    spacing: Array
    g: Array
    planar: bool = eqx.field(static=True)
    name: ClassVar[str] = "coupled-pendulum"

    def __init__(
        self,
        masses: Sequence[float] = (100.0, 1.0, 1.0),
        k: float = 10.0,
        rest_length: float = 1.0,
        length: float = 1.0,
        spacing: float = 1.0,
        planar: bool = False,
        g: float = GRAVITY,
    ):
        masses_array = positive_vector("masses", masses)
        if masses_array.size < 2:
            raise ConfigurationError(f"a coupled pendulum needs at least 2 bobs, got masses {masses_array.tolist()}")
        self.mass = masses_array
        self.stiffness = positive_vector("k", k, 1)[0]
        self.rest_length = positive_vector("rest_length", rest_length, 1)[0]
        self.length = positive_vector("length", length, 1)[0]
        self.spacing = positive_vector("spacing", spacing, 1)[0]
        self.g = finite_scalar("g", g)
        self.planar = bool(planar)

    def parameters(self) -> dict[str, Any]:
        return {
            "masses": np.asarray(self.mass).tolist(),
            "k": float(self.stiffness),
            "rest_length": float(self.rest_length),
            "length": float(self.length),
            "spacing": float(self.spacing),
            "planar": self.planar,
            "g": float(self.g),
        }

    @property
    def dim(self) -> int:
        return 2 if self.planar else 3

    @property
    def angles_per_body(self) -> int:
        return 1 if self.planar else 2

    def _direction(self, angles: Array) -> Array:
        """The unit vector from pivot to bob: planar ``(sin θ, −cos θ)``; spherical (Finzi's chart, singular
        only along ±x, far from hanging) ``(−cos θ, sin φ sin θ, cos φ sin θ)`` for angles ``(φ, θ)``."""
        if self.planar:
            return jnp.concatenate([jnp.sin(angles), -jnp.cos(angles)], axis=-1)
        phi, theta = angles[:, :1], angles[:, 1:]
        return jnp.concatenate([-jnp.cos(theta), jnp.sin(phi) * jnp.sin(theta), jnp.cos(phi) * jnp.sin(theta)], -1)

    def to_angles(self, q: Array, v: Array) -> tuple[Array, Array]:
        """Each bob's angles in the chart of :meth:`_direction` and their rates."""
        unit, unit_rate = (q - self.pivots()) / self.length, v / self.length
        if self.planar:
            angles = jnp.arctan2(unit[:, 0], -unit[:, 1])
            return angles[:, None], (unit[:, 0] * unit_rate[:, 1] - unit[:, 1] * unit_rate[:, 0])[:, None]
        theta = jnp.arccos(jnp.clip(-unit[:, 0], -1.0, 1.0))
        phi = jnp.pi + jnp.arctan2(-unit[:, 1], -unit[:, 2])  # in (0, 2π): hanging (φ = π) far from the branch cut
        d_phi = jnp.stack([jnp.zeros_like(phi), jnp.cos(phi) * jnp.sin(theta), -jnp.sin(phi) * jnp.sin(theta)], -1)
        d_theta = jnp.stack([jnp.sin(theta), jnp.sin(phi) * jnp.cos(theta), jnp.cos(phi) * jnp.cos(theta)], -1)
        # the chart's tangent vectors are orthogonal, of lengths sin θ and 1
        phi_rate = jnp.sum(d_phi * unit_rate, -1) / jnp.sin(theta) ** 2
        theta_rate = jnp.sum(d_theta * unit_rate, -1)
        return jnp.stack([phi, theta], -1), jnp.stack([phi_rate, theta_rate], -1)

    def from_angles(self, angles: Array, rates: Array) -> tuple[Array, Array]:
        unit, unit_rate = jax.jvp(self._direction, (angles,), (rates,))
        return self.pivots() + self.length * unit, self.length * unit_rate

    def pivots(self) -> Float[Array, "bodies dim"]:
        """Pivot points, ``spacing`` apart along x."""
        bodies = self.mass.shape[0]
        offsets = self.spacing * jnp.arange(bodies, dtype=self.spacing.dtype)
        return jnp.zeros((bodies, self.dim), self.spacing.dtype).at[:, 0].set(offsets)

    def potential(self, q: Float[Array, "bodies dim"]) -> Float[Array, ""]:
        gravity = self.g * jnp.sum(self.mass * q[:, -1])
        separation = jnp.sqrt(jnp.sum(jnp.diff(q, axis=0) ** 2, axis=-1))
        springs = 0.5 * self.stiffness * jnp.sum((separation - self.rest_length) ** 2)
        return gravity + springs

    def constraints(self, q: Float[Array, "bodies dim"], t) -> Float[Array, " bodies"]:
        return jnp.sum((q - self.pivots()) ** 2, axis=-1) - self.length**2

    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        """Finzi's coupled-pendulum sampler: spherical angles ``φ = π + 0.3ξ``, ``θ = π/2 + 0.3ξ``
        (planar: ``θ = 0.3ξ``), rates ``0.3ξ``; velocities by the chain rule, so exactly consistent."""
        angle_key, rate_key = jax.random.split(key)
        bodies = self.mass.shape[0]
        dtype = self.length.dtype
        if self.planar:
            angles = 0.3 * jax.random.normal(angle_key, (bodies, 1), dtype)
        else:
            angles = jnp.array([jnp.pi, jnp.pi / 2], dtype) + 0.3 * jax.random.normal(angle_key, (bodies, 2), dtype)
        rates = 0.3 * jax.random.normal(rate_key, angles.shape, dtype)
        return self.from_angles(angles, rates)

