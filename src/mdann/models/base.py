"""What every learned model is: an Equinox module mapping one state to its time derivative."""

from __future__ import annotations

import abc
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

State = tuple[Float[Array, "bodies dim"], Float[Array, "bodies dim"]]


class Frozen(eqx.Module):
    """Marks a value that belongs to a model but is not trained (known constraints, fixed input
    normalization, a fixed mass): :func:`trainable_mask` excludes it from the optimizer."""

    value: Any


class AbstractDynamicsModel(eqx.Module):
    """A learned vector field over a two-part state ``z`` (each part ``(bodies, dim)``).

    ``encode`` maps Cartesian ``(q, v)`` to the model's state (the identity, except MechanicsNN whose
    second part is a momentum), ``vector_field(t, z)`` gives ``dz/dt`` for one state, and ``decode``
    maps back to ``(q, v)``. Batch with ``jax.vmap``.
    """

    def encode(self, q: Array, v: Array) -> State:
        return q, v

    def decode(self, z: State) -> State:
        return z

    @abc.abstractmethod
    def vector_field(self, t: Array, z: State) -> State:
        """``dz/dt`` at one state."""

    def __call__(self, t: Array, z: State, args: Any = None) -> State:
        """Diffrax-style signature ``f(t, y, args)``."""
        return self.vector_field(t, z)


def trainable_mask(model: eqx.Module) -> Any:
    """``True`` for the floating-point leaves the optimizer updates, ``False`` elsewhere."""
    def mark(node):
        if isinstance(node, Frozen):
            return jax.tree_util.tree_map(lambda _: False, node)
        return eqx.is_inexact_array(node)

    return jax.tree_util.tree_map(mark, model, is_leaf=lambda node: isinstance(node, Frozen))


def cast_floating(tree: Any, dtype) -> Any:
    """Every floating-point array leaf of ``tree`` cast to ``dtype`` (NumPy leaves become JAX arrays)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype) if eqx.is_inexact_array(x) else x, tree)


def parameter_count(model: eqx.Module) -> int:
    """Number of trained scalars."""
    params, _ = eqx.partition(model, trainable_mask(model))
    return sum(x.size for x in jax.tree_util.tree_leaves(params))
