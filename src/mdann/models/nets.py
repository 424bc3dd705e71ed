"""Network building blocks: a plain MLP with orthogonal initialization, and MscaleDNN subnetworks."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray


def _orthogonal_linear(key: PRNGKeyArray, fan_in: int, fan_out: int, gain: float, dtype, zero_bias: bool = True):
    layer = eqx.nn.Linear(fan_in, fan_out, key=key, dtype=dtype)
    weight = jax.nn.initializers.orthogonal(scale=gain)(key, (fan_out, fan_in), dtype)
    layer = eqx.tree_at(lambda m: m.weight, layer, weight)
    if zero_bias:
        layer = eqx.tree_at(lambda m: m.bias, layer, jnp.zeros((fan_out,), dtype))
    return layer


class MLP(eqx.Module):
    """``depth`` hidden layers of ``width`` with ``tanh``, a linear output; orthogonal init with ``gain``
    and zero biases (the initialization of the CLNN / MechanicsNN reference code)."""

    layers: tuple[eqx.nn.Linear, ...]

    def __init__(self, in_size: int, out_size: int, width: int, depth: int, *, gain: float = 1.0, key: PRNGKeyArray, dtype=jnp.float32):
        sizes = [in_size] + [width] * depth + [out_size]
        keys = jax.random.split(key, len(sizes) - 1)
        self.layers = tuple(
            _orthogonal_linear(k, a, b, gain, dtype) for k, a, b in zip(keys, sizes[:-1], sizes[1:])
        )

    def __call__(self, x: Float[Array, " in"]) -> Float[Array, " out"]:
        for layer in self.layers[:-1]:
            x = jnp.tanh(layer(x))
        return self.layers[-1](x)


def _xavier_normal_linear(key: PRNGKeyArray, fan_in: int, fan_out: int, dtype) -> eqx.nn.Linear:
    """Weights and biases ~ N(0, 2 / (fan_in + fan_out)), the MscaleDNN codes' initialization."""
    weight_key, bias_key = jax.random.split(key)
    std = jnp.sqrt(2.0 / (fan_in + fan_out)).astype(dtype)
    layer = eqx.nn.Linear(fan_in, fan_out, key=key, dtype=dtype)
    layer = eqx.tree_at(lambda m: m.weight, layer, std * jax.random.normal(weight_key, (fan_out, fan_in), dtype))
    return eqx.tree_at(lambda m: m.bias, layer, std * jax.random.normal(bias_key, (fan_out,), dtype))


def s_relu(x: Array) -> Array:
    """sReLU(x) = ReLU(x)·ReLU(1 − x), an MscaleDNN activation (ablation only: its forces are not smooth)."""
    return jax.nn.relu(x) * jax.nn.relu(1.0 - x)


ACTIVATIONS: dict[str, Callable[[Array], Array]] = {
    "tanh": jnp.tanh,
    "srelu": s_relu,
    "s2relu": lambda x: jnp.sin(2 * jnp.pi * x) * s_relu(x),
}


class ResidualSubnet(eqx.Module):
    """One MscaleDNN subnetwork: ``h₁ = σ(W₁u + b₁)``, ``h_l = h_{l−1} + σ(W_l h_{l−1} + b_l)``, then a
    linear scalar output (paper Eq. 11's parallel subnetworks, residual as the paper states)."""

    layers: tuple[eqx.nn.Linear, ...]
    activation: str = eqx.field(static=True)

    def __init__(self, in_size: int, width: int, depth: int, *, activation: str = "tanh", key: PRNGKeyArray, dtype=jnp.float32):
        sizes = [in_size] + [width] * depth + [1]
        keys = jax.random.split(key, len(sizes) - 1)
        self.layers = tuple(_xavier_normal_linear(k, a, b, dtype) for k, a, b in zip(keys, sizes[:-1], sizes[1:]))
        self.activation = activation

    def __call__(self, u: Float[Array, " in"]) -> Float[Array, ""]:
        act = ACTIVATIONS[self.activation]
        h = act(self.layers[0](u))
        for layer in self.layers[1:-1]:
            h = h + act(layer(h))
        return self.layers[-1](h)[0]
