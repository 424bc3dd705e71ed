"""Benchmark systems with exact ground truth, and the registry that names them for the CLI."""

from __future__ import annotations

from typing import Any

from mdann import _params
from mdann.catalog import SYSTEM_NAMES, require_same_names
from mdann.errors import ConfigurationError
from mdann.systems.base import AbstractBenchmarkSystem, CustomSystem
from mdann.systems.from_file import SystemFromFile, is_file_reference, load_system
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
        raise ConfigurationError(
            f"unknown system {name!r}; known systems: {', '.join(sorted(SYSTEMS))}, or your own as FILE.py:FACTORY"
        ) from None


def make_system(name: str, parameters: dict[str, Any] | None = None) -> AbstractBenchmarkSystem:
    """Build system ``name`` (a registered name or ``FILE.py:FACTORY``); string parameter values (from
    ``--param k=v``) are parsed by type."""
    if is_file_reference(name):
        return load_system(name, parameters)
    cls = system_class(name)
    return cls(**_params.typed_arguments(f"system {name!r}", cls, parameters))


def system_from_record(record: dict[str, Any]) -> AbstractBenchmarkSystem:
    """The system a sidecar's or checkpoint's ``system`` record describes (:meth:`AbstractBenchmarkSystem.record`):
    a registered system from its name and parameters, a user's from its file, whose hash must match."""
    if "file" in record:
        return load_system(f"{record['file']}:{record['name'].rpartition(':')[2]}", record["parameters"], sha256=record["sha256"])
    return make_system(record["name"], record["parameters"])


parse_assignments = _params.parse_assignments


__all__ = [
    "SYSTEMS",
    "AbstractBenchmarkSystem",
    "ChainPendulum",
    "CoupledPendulum",
    "CustomSystem",
    "DoublePendulum",
    "SystemFromFile",
    "load_system",
    "make_system",
    "parameter_names",
    "parse_assignments",
    "system_class",
    "system_from_record",
]
