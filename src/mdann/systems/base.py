"""What every benchmark system has beyond its mechanics: a registry name, its parameters (to rebuild
it from a sidecar) and an initial-condition sampler whose states satisfy the constraints."""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from mdann.errors import ConfigurationError
from mdann.mechanics import AbstractMechanicalSystem, MechanicalSystem, is_concrete, project_to_constraints


def positive_vector(name: str, values: Any, size: int | None = None) -> Array | np.ndarray:
    """Positive finite parameter values as a vector, or a :class:`ConfigurationError` quoting them.

    Concrete values are validated and kept as float64 NumPy arrays (exact whatever JAX's precision
    mode was at construction); traced values (a system built inside ``jax.grad``) pass through.
    """
    if not is_concrete(values):
        return jnp.atleast_1d(jnp.stack([jnp.asarray(x) for x in values]) if isinstance(values, (tuple, list)) else values)
    try:
        array = np.atleast_1d(np.asarray(values, dtype=np.float64))
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be numbers, got {values!r}") from None
    if array.ndim != 1 or (size is not None and array.size != size):
        raise ConfigurationError(f"{name} must be {size or 'a list of'} value(s), got {values!r}")
    if not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise ConfigurationError(f"{name} must be positive and finite, got {array.tolist()}")
    return array


def finite_scalar(name: str, value: Any) -> Array | np.ndarray:
    """A finite scalar parameter (float64 when concrete), or a :class:`ConfigurationError`."""
    if not is_concrete(value):
        return jnp.asarray(value)
    try:
        scalar = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from None
    if scalar.shape != () or not np.isfinite(scalar):
        raise ConfigurationError(f"{name} must be a finite number, got {value!r}")
    return scalar


class AbstractBenchmarkSystem(AbstractMechanicalSystem):
    """A mechanical system with a registry name, rebuildable parameters and an initial-state sampler."""

    name: ClassVar[str]

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Spatial dimension of each body (the last axis of ``q``)."""

    @abc.abstractmethod
    def parameters(self) -> dict[str, Any]:
        """The constructor arguments that rebuild this system (recorded in dataset sidecars)."""

    def record(self) -> dict[str, Any]:
        """What a dataset's sidecar records to rebuild this system (:func:`mdann.systems.system_from_record`)."""
        return {"name": self.name, "parameters": self.parameters()}

    @property
    def angles_per_body(self) -> int | None:
        """Generalized coordinates per body of :meth:`to_angles` (None: the system has no angular chart)."""
        return None

    def to_angles(self, q: Array, v: Array) -> tuple[Array, Array]:
        """Generalized (angular) coordinates and their rates, ``(bodies, angles_per_body)`` each, of a
        Cartesian state on the constraint manifold: the chart of the anchors' angular baselines."""
        raise ConfigurationError(f"the {self.name} system has no angular coordinates; use the Cartesian ones")

    def from_angles(self, angles: Array, rates: Array) -> tuple[Array, Array]:
        """The Cartesian state of :meth:`to_angles`' coordinates: on the constraint manifold by construction."""
        raise ConfigurationError(f"the {self.name} system has no angular coordinates; use the Cartesian ones")

    @abc.abstractmethod
    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        """One sampled state ``(q, v)`` before projection onto the constraint manifold."""

    def sample_initial_states(
        self, key: PRNGKeyArray, count: int, *, tol: float = 1e-12, max_resamples: int = 20
    ) -> tuple[Float[Array, "count bodies dim"], Float[Array, "count bodies dim"]]:
        """``count`` initial states from the system's distribution, projected onto ``Φ = Φ̇ = 0``.

        A draw whose projection does not converge is replaced by a fresh draw, deterministically
        (keys split off ``key``).
        """
        if count <= 0:
            raise ConfigurationError(f"the number of initial states must be positive, got {count}")
        key, draw_key = jax.random.split(key)
        q, v, ok = _sample_and_project(self, jax.random.split(draw_key, count), tol)
        for _ in range(max_resamples):
            if bool(jnp.all(ok)):
                return q, v
            key, draw_key = jax.random.split(key)
            q_new, v_new, ok_new = _sample_and_project(self, jax.random.split(draw_key, count), tol)
            replace = ~ok
            q = jnp.where(replace[:, None, None], q_new, q)
            v = jnp.where(replace[:, None, None], v_new, v)
            ok = ok | ok_new
        raise ConfigurationError(f"could not project {int(jnp.sum(~ok))} sampled states onto the constraints")


@eqx.filter_jit
def _sample_and_project(system: AbstractBenchmarkSystem, keys: PRNGKeyArray, tol: float):
    def one(key):
        q, v = system.raw_initial_state(key)
        return project_to_constraints(system, q, v, 0.0, tol=tol)

    return jax.vmap(one)(keys)


class CustomSystem(MechanicalSystem, AbstractBenchmarkSystem):
    """A system given by its parts and an initial-state sampler, for systems defined in users' files.

    ``mass``, ``potential``, ``constraints`` and ``force`` are those of
    :class:`~mdann.mechanics.MechanicalSystem` (whose checks they get); ``dim`` is each body's spatial
    dimension and ``initial_state(key) -> (q, v)`` draws one state, each of shape ``(bodies, dim)``,
    which :meth:`sample_initial_states` projects onto ``Φ = Φ̇ = 0``. Such a system is rebuilt from
    the file that defines it (:func:`mdann.systems.load_system`), which is what a dataset records.
    """

    initial_state_fn: Callable[[PRNGKeyArray], tuple[Array, Array]]
    spatial_dim: int = eqx.field(static=True)
    name: ClassVar[str] = "custom"

    def __init__(
        self,
        mass: Any,
        dim: int,
        potential: Callable[[Array], Array],
        initial_state: Callable[[PRNGKeyArray], tuple[Array, Array]],
        constraints: Callable[[Array, Array], Array] | None = None,
        force: Callable[[Array, Array, Array], Array] | None = None,
    ):
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ConfigurationError(f"dim must be a positive integer, got {dim!r}")
        if not callable(initial_state):
            raise ConfigurationError("initial_state must be a callable key -> (q, v)")
        MechanicalSystem.__init__(self, mass, potential, constraints, force)
        self.initial_state_fn = initial_state
        self.spatial_dim = int(dim)

    @property
    def dim(self) -> int:
        return self.spatial_dim

    def parameters(self) -> dict[str, Any]:
        raise ConfigurationError(
            "a CustomSystem cannot be rebuilt from a name: define it in a file and load it with "
            "mdann.systems.load_system('FILE.py:FACTORY'), whose record names the file"
        )

    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        return self.initial_state_fn(key)
