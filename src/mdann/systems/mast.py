"""The scissor-type deployable mast of the seed paper (§4.3), as reconstructed on the documentation's Systems page.

``n`` units stacked on ``n + 1`` square levels of 4 corner nodes (``4n + 4`` nodes, ``12n + 12``
Cartesian coordinates). Each side face of a unit carries a scissor pair of rods of length ``L``
joining opposite corners of the face, pinned at their midpoints. The 19n + 10 holonomic constraints
(rod lengths, base plane, base diagonals, actuator synchronization, scissor pivots, level planes) have
rank 12n + 11: one degree of freedom, the rod angle θ. The redundancy is left to the dynamics core
(``kkt="auto"`` picks an independent subset of rows); all rows are evaluated and reported.

Forces (paper Eq. 18): an inward radial pull ``u`` on each base corner and a load ``r`` pushing each
top corner down; no gravity. Masses: half of each rod (``ρ A L``) lumped at its end nodes, or the
consistent mass matrix of a uniform bar.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from mdann.errors import ConfigurationError
from mdann.mechanics import AbstractMechanicalSystem
from mdann.systems.base import finite_scalar

CORNER_SIGNS = np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])  # corners 1..4: (x, y) / a
FACES = ((0, 1), (1, 2), (2, 3), (3, 0))  # corner pairs (i, j) of the side faces
INWARD = -CORNER_SIGNS / math.sqrt(2.0)  # unit inward radial direction of each corner in the xy-plane


@functools.lru_cache(maxsize=None)
def rod_nodes(units: int) -> tuple[np.ndarray, np.ndarray]:
    """Start and end node (0-based) of every rod: per unit, per face ``(i, j)``, rod a (corner i of
    the lower level to corner j of the upper level), then rod b (corner j to corner i)."""
    starts, ends = [], []
    for k in range(1, units + 1):
        lower, upper = 4 * (k - 1), 4 * k
        for i, j in FACES:
            starts += [lower + i, lower + j]
            ends += [upper + j, upper + i]
    return np.array(starts), np.array(ends)


def _validated_units(units: Any) -> int:
    if isinstance(units, bool) or not isinstance(units, (int, np.integer)) or units < 1:
        raise ConfigurationError(f"units must be a positive integer, got {units!r}")
    return int(units)


def _positive(name: str, value: Any) -> np.ndarray:
    scalar = finite_scalar(name, value)
    if not scalar > 0:
        raise ConfigurationError(f"{name} must be positive, got {value!r}")
    return scalar


class ScissorMast(AbstractMechanicalSystem):
    """The scissor mast with ``units`` units (the paper's §4.3; geometry, constraints and masses as on
    the documentation's Systems page).

    Args:
        units: number of scissor units ``n`` (levels ``0..n``).
        rod_length: rod length ``L`` (m).
        density: rod density ``ρ`` (kg/m³).
        area: rod section ``A`` (m²).
        load: the force ``r`` (N) pushing each top corner down.
        theta0_degrees: initial rod angle to the horizontal (10°).
        speed: prescribed ascent of the top level (m/s), for the driving constraint and the target.
        consistent_mass: the consistent mass matrix of uniform bars instead of lumped end masses.
        driven: add the driving constraint ``z_top(t) − z_top(0) − speed·t = 0`` (inverse dynamics).
        control: ``t ↦ u`` (N), the inward pull on each base corner; ``None`` for no pull.
    """

    mass: Array
    rod_length: Array
    density: Array
    area: Array
    load: Array
    theta0: Array
    speed: Array
    units: int = eqx.field(static=True)
    consistent_mass: bool = eqx.field(static=True)
    driven: bool = eqx.field(static=True)
    control: Callable[[Array], Array] | None

    def __init__(
        self,
        units: int = 5,
        *,
        rod_length: float = 1.6,
        density: float = 3000.0,
        area: float = 0.03,
        load: float = 5.0,
        theta0_degrees: float = 10.0,
        speed: float = 0.3,
        consistent_mass: bool = False,
        driven: bool = False,
        control: Callable[[Array], Array] | None = None,
    ):
        self.units = _validated_units(units)
        self.rod_length = _positive("rod_length", rod_length)
        self.density = _positive("density", density)
        self.area = _positive("area", area)
        self.load = finite_scalar("load", load)
        theta0 = float(finite_scalar("theta0_degrees", theta0_degrees))
        if not 0.0 < theta0 < 45.0:
            raise ConfigurationError(f"theta0_degrees must lie in (0, 45) (folded below full extension), got {theta0_degrees!r}")
        self.theta0 = np.asarray(math.radians(theta0))
        self.speed = _positive("speed", speed)
        self.consistent_mass = bool(consistent_mass)
        self.driven = bool(driven)
        if control is not None and not callable(control):
            raise ConfigurationError("control must be a callable t -> u or None")
        self.control = control
        self.mass = self._mass_matrix() if self.consistent_mass else self._lumped_masses()

    # ---------------------------------------------------------------------------------------------
    # Mass

    @property
    def rod_mass(self) -> np.ndarray:
        return self.density * self.area * self.rod_length

    @property
    def nodes(self) -> int:
        return 4 * self.units + 4

    def _lumped_masses(self) -> np.ndarray:
        starts, ends = rod_nodes(self.units)
        masses = np.zeros(self.nodes)
        np.add.at(masses, starts, 0.5 * self.rod_mass)
        np.add.at(masses, ends, 0.5 * self.rod_mass)
        return masses

    def _mass_matrix(self) -> np.ndarray:
        """Consistent mass of uniform bars in endpoint coordinates: ``m [[I/3, I/6], [I/6, I/3]]``."""
        matrix = np.zeros((3 * self.nodes, 3 * self.nodes))
        eye = np.eye(3)
        for s, e in zip(*rod_nodes(self.units)):
            for a, b, share in ((s, s, 1 / 3), (e, e, 1 / 3), (s, e, 1 / 6), (e, s, 1 / 6)):
                matrix[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] += share * self.rod_mass * eye
        return matrix

    # ---------------------------------------------------------------------------------------------
    # Mechanics

    def potential(self, q: Float[Array, "nodes 3"]) -> Array:
        return jnp.zeros((), q.dtype) * jnp.sum(q)  # no gravity: the mast deploys in orbit

    @property
    def constraint_count(self) -> int:
        """Rows of the mechanism (without the driving constraint): ``19n + 10``."""
        return 19 * self.units + 10

    def mechanism_constraints(self, q: Float[Array, "nodes 3"]) -> Float[Array, " rows"]:
        """The 19n + 10 rows: rods (8n), base plane (4), base diagonals (4),
        actuator synchronization (2), then per unit scissor pivots (8) and level plane (3)."""
        starts, ends = rod_nodes(self.units)
        rods = q[ends] - q[starts]
        rod_rows = 0.5 * (jnp.sum(rods**2, axis=-1) - self.rod_length**2)
        base = q[:4]
        base_plane = base[:, 2]
        base_diagonals = base[:, 0] + jnp.asarray([1.0, -1.0, 1.0, -1.0], q.dtype) * base[:, 1]
        sync = jnp.stack([base[0, 0] - base[1, 0], base[1, 1] - base[2, 1]])
        levels = q.reshape(self.units + 1, 4, 3)
        lower, upper = levels[:-1], levels[1:]
        i, j = np.array([f[0] for f in FACES]), np.array([f[1] for f in FACES])
        pivots = (lower[:, i] + upper[:, j] - lower[:, j] - upper[:, i])[..., :2].reshape(self.units, 8)
        planes = upper[:, 1:, 2] - upper[:, :1, 2]
        per_unit = jnp.concatenate([pivots, planes], axis=1).reshape(-1)
        return jnp.concatenate([rod_rows, base_plane, base_diagonals, sync, per_unit])

    def driving_constraint(self, q: Float[Array, "nodes 3"], t: Array) -> Array:
        """``z_top(t) − z_top(0) − speed·t`` on node 4n + 1 (corner 1 of the top level)."""
        return q[4 * self.units, 2] - self.top_height(self.theta0) - self.speed * t

    def constraints(self, q: Float[Array, "nodes 3"], t: Array) -> Float[Array, " rows"]:
        rows = self.mechanism_constraints(q)
        return jnp.concatenate([rows, self.driving_constraint(q, t)[None]]) if self.driven else rows

    def base_force_directions(self, dtype=jnp.float64) -> Float[Array, "nodes 3"]:
        """``B``: the generalized force of a unit pull, inward on each base corner (paper Eq. 18)."""
        directions = np.zeros((self.nodes, 3))
        directions[:4, :2] = INWARD
        return jnp.asarray(directions, dtype)

    def load_force(self, dtype=jnp.float64) -> Float[Array, "nodes 3"]:
        """``F_r``: the load ``r`` pushing each top corner down."""
        force = jnp.zeros((self.nodes, 3), dtype)
        return force.at[4 * self.units :, 2].set(-self.load)

    def force(self, q: Array, v: Array, t: Array) -> Array:
        force = self.load_force(q.dtype)
        if self.control is None:
            return force
        return force + jnp.asarray(self.control(t), q.dtype) * self.base_force_directions(q.dtype)

    # ---------------------------------------------------------------------------------------------
    # Geometry of the deployment (exact, the mechanism has one degree of freedom)

    def configuration(self, theta: float | Array) -> Float[Array, "nodes 3"]:
        """Node positions at rod angle ``theta`` (radians, to the horizontal)."""
        theta = jnp.asarray(theta, jnp.float64)
        half_width = 0.5 * self.rod_length * jnp.cos(theta)
        height = self.rod_length * jnp.sin(theta)
        xy = jnp.tile(jnp.asarray(CORNER_SIGNS) * half_width, (self.units + 1, 1))
        z = jnp.repeat(jnp.arange(self.units + 1) * height, 4)
        return jnp.concatenate([xy, z[:, None]], axis=1)

    def deployment_velocity(self, theta: float | Array, top_speed: float | Array | None = None) -> Float[Array, "nodes 3"]:
        """Node velocities at angle ``theta`` when the top level rises at ``top_speed`` (default ``speed``)."""
        theta = jnp.asarray(theta, jnp.float64)
        top_speed = self.speed if top_speed is None else top_speed
        theta_rate = top_speed / (self.units * self.rod_length * jnp.cos(theta))
        half_width_rate = -0.5 * self.rod_length * jnp.sin(theta) * theta_rate
        xy = jnp.tile(jnp.asarray(CORNER_SIGNS) * half_width_rate, (self.units + 1, 1))
        z = jnp.repeat(jnp.arange(self.units + 1) * top_speed / self.units, 4)
        return jnp.concatenate([xy, z[:, None]], axis=1)

    def initial_state(self) -> tuple[Array, Array]:
        """Folded at ``theta0`` and already rising at ``speed`` (the consistent initial velocity)."""
        return self.configuration(self.theta0), self.deployment_velocity(self.theta0)

    def top_height(self, theta: float | Array) -> Array:
        return self.units * self.rod_length * jnp.sin(jnp.asarray(theta, jnp.float64))

    @property
    def extended_height(self) -> float:
        """Height at full extension (rods at 90° to each other, θ = 45°): ``n L / √2``."""
        return float(self.units * self.rod_length / math.sqrt(2.0))

    @property
    def folded_height(self) -> float:
        return float(self.top_height(self.theta0))

    @property
    def deployment_time(self) -> float:
        """Time to full extension at the prescribed speed."""
        return (self.extended_height - self.folded_height) / float(self.speed)

    def opening(self, q: Float[Array, "nodes 3"]) -> Array:
        """``d_a · d_b`` of the two rods of face (1, 2) of unit 1: negative while folded, zero when
        they are perpendicular (full extension; the deployment event)."""
        rod_a = q[5] - q[0]
        rod_b = q[4] - q[1]
        return rod_a @ rod_b

    def deployment_event(self, q: Float[Array, "nodes 3"], v: Array, t: Array) -> Array:
        """The event function of :func:`mdann.simulate` that ends the deployment: :meth:`opening`."""
        del v, t
        return self.opening(q)

    def angle_at(self, t: Array) -> Array:
        """θ(t) of the prescribed deployment: ``sin θ = sin θ0 + speed t / (n L)``."""
        return jnp.arcsin(jnp.sin(self.theta0) + self.speed * t / (self.units * self.rod_length))

    def closed_form_control(self, t: Array) -> Array:
        """The exact pull of the prescribed deployment with lumped masses (power balance):
        ``u = √2 r n cot θ + √2 ρ A v² / (n cos³ θ)``."""
        theta = self.angle_at(t)
        static = math.sqrt(2.0) * self.load * self.units / jnp.tan(theta)
        inertia = math.sqrt(2.0) * self.density * self.area * self.speed**2 / (self.units * jnp.cos(theta) ** 3)
        return static + inertia

    def parameters(self) -> dict[str, Any]:
        return {
            "units": self.units,
            "rod_length": float(self.rod_length),
            "density": float(self.density),
            "area": float(self.area),
            "load": float(self.load),
            "theta0_degrees": math.degrees(float(self.theta0)),
            "speed": float(self.speed),
            "consistent_mass": self.consistent_mass,
        }
