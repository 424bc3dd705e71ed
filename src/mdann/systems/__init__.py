"""Benchmark systems with exact ground truth, and the registry that names them for the CLI."""

from __future__ import annotations

import inspect
from typing import Any

from mdann.errors import ConfigurationError
from mdann.systems.base import AbstractBenchmarkSystem
from mdann.systems.pendulums import ChainPendulum, CoupledPendulum, DoublePendulum

SYSTEMS: dict[str, type[AbstractBenchmarkSystem]] = {
    cls.name: cls for cls in (DoublePendulum, CoupledPendulum, ChainPendulum)
}
"""Registry: CLI name -> system class."""


def _defaults(cls: type[AbstractBenchmarkSystem]) -> dict[str, Any]:
    signature = inspect.signature(cls.__init__)
    return {name: p.default for name, p in signature.parameters.items() if name != "self"}


def _parse_value(system: str, name: str, text: str, default: Any) -> Any:
    """Parse ``text`` to the type of the parameter's default (bool, int, float or a list of floats)."""
    try:
        if isinstance(default, bool):
            lowered = text.strip().lower()
            if lowered in ("1", "true", "yes", "on"):
                return True
            if lowered in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(default, int):
            return int(text)
        if isinstance(default, (tuple, list)) or default is None:
            return tuple(float(part) for part in text.split(","))
        return float(text)
    except ValueError:
        kind = "true/false" if isinstance(default, bool) else "comma-separated numbers" if not isinstance(default, (int, float)) else "a number"
        raise ConfigurationError(f"parameter {name}={text!r} of system {system!r} is not {kind}") from None


def parameter_names(name: str) -> dict[str, Any]:
    """The parameters of system ``name`` with their defaults."""
    return _defaults(system_class(name))


def system_class(name: str) -> type[AbstractBenchmarkSystem]:
    """The class registered as ``name``, or a :class:`ConfigurationError` listing the known names."""
    try:
        return SYSTEMS[name]
    except KeyError:
        raise ConfigurationError(f"unknown system {name!r}; known systems: {', '.join(sorted(SYSTEMS))}") from None


def make_system(name: str, parameters: dict[str, Any] | None = None) -> AbstractBenchmarkSystem:
    """Build system ``name``; string parameter values (from ``--param k=v``) are parsed by type."""
    cls = system_class(name)
    defaults = _defaults(cls)
    kwargs: dict[str, Any] = {}
    for key, value in (parameters or {}).items():
        if key not in defaults:
            raise ConfigurationError(
                f"unknown parameter {key!r} for system {name!r}; its parameters are: {', '.join(defaults)}"
            )
        kwargs[key] = _parse_value(name, key, value, defaults[key]) if isinstance(value, str) else value
    return cls(**kwargs)


def parse_assignments(assignments: list[str] | None) -> dict[str, str]:
    """``["m2=200", "k=5"]`` -> ``{"m2": "200", "k": "5"}``, or an error for a malformed item."""
    parsed: dict[str, str] = {}
    for item in assignments or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigurationError(f"malformed parameter {item!r}; write NAME=VALUE, for example m2=200")
        parsed[key.strip()] = value.strip()
    return parsed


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
