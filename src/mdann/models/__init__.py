"""The four learned models and the registry that builds them by name.

| name | model | learns | knows |
|---|---|---|---|
| ``node`` | :class:`NeuralODE` | the whole vector field | nothing |
| ``mechanics-nn`` | :class:`MechanicsNN` | ``M⁻¹(q)`` and ``ṗ`` | second-order structure |
| ``clnn`` | :class:`ConstrainedLagrangian` + :class:`MLPPotential` | per-body masses, ``V`` | constraints |
| ``mdann`` | :class:`ConstrainedLagrangian` + :class:`MultiscaleModularPotential` | masses, ``U_k``, ``W_k``, ``c`` | constraints |
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import PRNGKeyArray

from mdann import _params
from mdann.catalog import MODEL_NAMES, require_same_names
from mdann.errors import ConfigurationError
from mdann.mechanics import AbstractMechanicalSystem, body_count
from mdann.models.base import AbstractDynamicsModel, Frozen, cast_floating, parameter_count, trainable_mask
from mdann.models.black_box import InAngles, MechanicsNN, NeuralODE
from mdann.models.lagrangian import (
    ConstrainedLagrangian,
    FixedMass,
    FullMass,
    KnownRatioMass,
    MLPPotential,
    MultiscaleGlobalPotential,
    MultiscaleModularPotential,
    PerBodyMass,
    body_masses,
    per_body_masses,
    true_dynamics,
)


def _system_shape(system: AbstractMechanicalSystem, dim: int) -> tuple[int, int]:
    """``(bodies, dim)`` of ``system``, whose mass is per-body ``(bodies,)`` or full ``(bodies·dim)²``."""
    return body_count(system.mass, dim), dim


COORDINATES = {
    "cartesian": "the bodies' Cartesian positions and velocities (the paper's setting)",
    "angular": "the system's angular coordinates and rates, mapped back to Cartesian for scoring (the anchors' setting)",
}


def _baseline(kind: type, system, dim: int, coords: str, *, key, dtype, **sizes) -> AbstractDynamicsModel:
    """NODE or MechanicsNN on the Cartesian state, or on the system's angles (:class:`InAngles`)."""
    bodies, dim = _system_shape(system, dim)
    if coords not in COORDINATES:
        raise ConfigurationError(f"unknown coords {coords!r}; choose from {', '.join(COORDINATES)}")
    if coords == "cartesian":
        return kind(bodies, dim, key=key, dtype=dtype, **sizes)
    if getattr(system, "angles_per_body", None) is None:
        raise ConfigurationError(f"coords=angular needs a system with angular coordinates (the pendulums); "
                                 f"{getattr(system, 'name', type(system).__name__)} has none")
    return InAngles(kind(bodies, system.angles_per_body, key=key, dtype=dtype, **sizes), Frozen(cast_floating(system, dtype)))


def build_node(system, dim, *, key, dtype, normalization=None, width: int = 256, depth: int = 3, coords: str = "cartesian"):
    return _baseline(NeuralODE, system, dim, coords, key=key, dtype=dtype, width=width, depth=depth)


def build_mechanics_nn(system, dim, *, key, dtype, normalization=None, width: int = 256, depth: int = 2, coords: str = "cartesian"):
    return _baseline(MechanicsNN, system, dim, coords, key=key, dtype=dtype, width=width, depth=depth)


MASS_KINDS = {
    "learned": "per-body masses exp(s_i), all trained (the paper protocol)",
    "ratios": "the true mass ratios (from the dataset's system), one trained overall scale",
    "fixed": "the true masses, not trained",
}


def _mass(system: AbstractMechanicalSystem, bodies: int, dim: int, mass: str, full_mass: bool, key, dtype):
    """The mass model chosen by the ``mass`` and ``full_mass`` options."""
    if mass not in MASS_KINDS:
        raise ConfigurationError(f"unknown mass {mass!r}; choose from {', '.join(MASS_KINDS)}")
    if full_mass:
        if mass != "learned":
            raise ConfigurationError(f"full_mass=true learns a full mass matrix; it cannot be combined with mass={mass}")
        return FullMass(bodies * dim, key=key, dtype=dtype)
    if mass == "learned":
        return PerBodyMass(bodies, key=key, dtype=dtype)
    true_mass = np.asarray(system.mass, dtype=np.float64)
    if true_mass.ndim != 1:
        raise ConfigurationError(f"mass={mass} needs a system with per-body masses; this one has a {true_mass.shape} mass matrix")
    return KnownRatioMass(true_mass, dtype=dtype) if mass == "ratios" else FixedMass(jnp.asarray(true_mass, dtype))


def build_clnn(
    system, dim, *, key, dtype, normalization=None, width: int = 256, depth: int = 3, mass: str = "learned", full_mass: bool = False
):
    bodies, dim = _system_shape(system, dim)
    mass_key, potential_key = jax.random.split(key)
    potential = MLPPotential(bodies, dim, width, depth, key=potential_key, dtype=dtype)
    return ConstrainedLagrangian(_mass(system, bodies, dim, mass, full_mass, mass_key, dtype), potential, cast_floating(system, dtype))


def build_mdann(
    system,
    dim,
    *,
    key,
    dtype,
    normalization=None,
    width: int = 64,
    depth: int = 3,
    scales: tuple = (1.0, 2.0, 4.0, 8.0, 16.0),
    per_body_nets: bool = False,
    inverse_scale_output: bool = False,
    mass: str = "learned",
    full_mass: bool = False,
    input_norm: bool = True,
    activation: str = "tanh",
    potential: str = "modular",
    initial_term_weight: float = 0.5,
):
    bodies, dim = _system_shape(system, dim)
    if activation not in ("tanh", "srelu", "s2relu"):
        raise ConfigurationError(f"unknown activation {activation!r}; choose tanh, srelu or s2relu")
    if not scales or any(a <= 0 for a in scales):
        raise ConfigurationError(f"scales must be positive numbers, got {scales!r}")
    if potential not in POTENTIAL_KINDS:
        raise ConfigurationError(f"unknown potential {potential!r}; choose from {', '.join(POTENTIAL_KINDS)}")
    if not (np.isfinite(initial_term_weight) and initial_term_weight > 0):
        raise ConfigurationError(f"initial_term_weight must be a positive number, got {initial_term_weight!r}")
    center, spread = (np.zeros(dim), 1.0) if (normalization is None or not input_norm) else normalization
    mass_key, potential_key = jax.random.split(key)
    common = dict(width=width, depth=depth, scales=tuple(scales), inverse_scale_output=inverse_scale_output, activation=activation,
                  center=center, spread=spread, key=potential_key, dtype=dtype)
    if potential == "global":
        if per_body_nets:
            raise ConfigurationError("per_body_nets=true needs the modular potential; potential=global has one term")
        if initial_term_weight != 0.5:
            raise ConfigurationError("initial_term_weight needs the modular potential; potential=global has no term weights")
        network = MultiscaleGlobalPotential(bodies, dim, **common)
    else:
        network = MultiscaleModularPotential(bodies, dim, per_body_nets=per_body_nets, initial_term_weight=initial_term_weight, **common)
    return ConstrainedLagrangian(_mass(system, bodies, dim, mass, full_mass, mass_key, dtype), network, cast_floating(system, dtype))


POTENTIAL_KINDS = {
    "modular": "per-body and pairwise terms (paper Eq. 10)",
    "global": "one term of all the bodies' positions, the same multiscale subnetworks (the ablation's non-modular arm)",
}

SIZE_OPTIONS = {"width": (1, 16_384), "depth": (1, 64)}
"""The allowed range of each network-size option (hidden units per layer, hidden layers)."""

MODELS: dict[str, Callable[..., AbstractDynamicsModel]] = {
    "node": build_node,
    "mechanics-nn": build_mechanics_nn,
    "clnn": build_clnn,
    "mdann": build_mdann,
}
"""Registry: CLI name -> builder ``(system, dim, *, key, dtype, normalization, **options)``."""
require_same_names("models", MODELS, MODEL_NAMES)


def model_options(name: str) -> dict[str, Any]:
    """The options of model ``name`` with their defaults."""
    return _params.defaults(_builder(name))


def _builder(name: str) -> Callable[..., AbstractDynamicsModel]:
    try:
        return MODELS[name]
    except KeyError:
        raise ConfigurationError(f"unknown model {name!r}; known models: {', '.join(MODELS)}") from None


def make_model(
    name: str,
    system: AbstractMechanicalSystem,
    dim: int,
    *,
    key: PRNGKeyArray,
    dtype=jnp.float32,
    normalization: tuple[Any, Any] | None = None,
    options: dict[str, Any] | None = None,
) -> AbstractDynamicsModel:
    """Build model ``name`` for ``system`` (whose constraints the constrained models use); string
    option values (``--option width=128``) are parsed by type. ``normalization`` is MDANN's fixed
    ``(center, spread)`` of the training positions."""
    builder = _builder(name)
    arguments = _params.typed_arguments(f"model {name!r}", builder, options)
    for option, (low, high) in SIZE_OPTIONS.items():
        value = arguments.get(option)
        if value is not None and not low <= value <= high:
            raise ConfigurationError(f"model {name!r}: {option}={value} is out of range; choose {low} to {high}")
    return builder(system, dim, key=key, dtype=dtype, normalization=normalization, **arguments)


__all__ = [
    "MODELS",
    "AbstractDynamicsModel",
    "ConstrainedLagrangian",
    "FixedMass",
    "Frozen",
    "COORDINATES",
    "FullMass",
    "InAngles",
    "KnownRatioMass",
    "MASS_KINDS",
    "MLPPotential",
    "MechanicsNN",
    "MultiscaleGlobalPotential",
    "MultiscaleModularPotential",
    "NeuralODE",
    "POTENTIAL_KINDS",
    "PerBodyMass",
    "body_masses",
    "cast_floating",
    "per_body_masses",
    "make_model",
    "model_options",
    "parameter_count",
    "trainable_mask",
    "true_dynamics",
]
