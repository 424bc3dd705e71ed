"""What every benchmark system has beyond its mechanics: a registry name, its parameters (to rebuild
it from a sidecar) and an initial-condition sampler whose states satisfy the constraints."""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from mdann.errors import ConfigurationError
from mdann.mechanics import AbstractMechanicalSystem, is_concrete, project_to_constraints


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
