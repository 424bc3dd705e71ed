"""Benchmark systems with exact ground truth, and the registry that names them for the CLI."""

from __future__ import annotations

from typing import Any

from mdann import _params
from mdann.catalog import SYSTEM_NAMES, require_same_names
from mdann.errors import ConfigurationError
from mdann.systems.base import AbstractBenchmarkSystem
from mdann.systems.pendulums import ChainPendulum, CoupledPendulum, DoublePendulum

SYSTEMS: dict[str, type[AbstractBenchmarkSystem]] = {
    cls.name: cls for cls in (DoublePendulum, CoupledPendulum, ChainPendulum)
}
"""Registry: CLI name -> system class."""
require_same_names("systems", SYSTEMS, SYSTEM_NAMES)


def parameter_names(name: str) -> dict[str, Any]:
    """The parameters of system ``name`` with their defaults."""
    return _params.defaults(system_class(name))


def system_class(name: str) -> type[AbstractBenchmarkSystem]:
    """The class registered as ``name``, or a :class:`ConfigurationError` listing the known names."""
    try:
        return SYSTEMS[name]
    except KeyError:
        raise ConfigurationError(f"unknown system {name!r}; known systems: {', '.join(sorted(SYSTEMS))}") from None


def make_system(name: str, parameters: dict[str, Any] | None = None) -> AbstractBenchmarkSystem:
    """Build system ``name``; string parameter values (from ``--param k=v``) are parsed by type."""
    cls = system_class(name)
    return cls(**_params.typed_arguments(f"system {name!r}", cls, parameters))


parse_assignments = _params.parse_assignments


__all__ = [
    "SYSTEMS",
    "AbstractBenchmarkSystem",
    "ChainPendulum",
    "CoupledPendulum",
    "DoublePendulum",
    "make_system",
    "parameter_names",
    "parse_assignments",
    "system_class",
]
