"""Keyword arguments from ``NAME=VALUE`` strings, typed by the defaults of the constructor they feed.

Shared by the system registry (``--param``) and the model registry (``--option``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from mdann.errors import ConfigurationError


def parse_assignments(assignments: list[str] | None, flag: str = "--param") -> dict[str, str]:
    """``["m2=200", "k=5"]`` -> ``{"m2": "200", "k": "5"}``, or an error for a malformed item."""
    parsed: dict[str, str] = {}
    for item in assignments or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigurationError(f"malformed {flag} {item!r}; write NAME=VALUE, for example m2=200")
        parsed[key.strip()] = value.strip()
    return parsed


def defaults(constructor: Callable[..., Any]) -> dict[str, Any]:
    """Keyword parameters of ``constructor`` (a class or function) with their defaults."""
    target = constructor.__init__ if inspect.isclass(constructor) else constructor
    skip = {"self", "key", "system", "dim", "normalization", "dtype"}
    return {
        name: p.default
        for name, p in inspect.signature(target).parameters.items()
        if name not in skip and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }


def parse_value(owner: str, name: str, text: str, default: Any) -> Any:
    """Parse ``text`` to the type of ``default`` (bool, int, float, or a tuple of floats)."""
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
        if isinstance(default, str):
            return text
        if isinstance(default, (tuple, list)) or default is None:
            return tuple(float(part) for part in text.split(","))
        return float(text)
    except ValueError:
        if isinstance(default, bool):
            kind = "true/false"
        elif isinstance(default, int):
            kind = "an integer"
        elif isinstance(default, float):
            kind = "a number"
        else:
            kind = "comma-separated numbers"
        raise ConfigurationError(f"parameter {name}={text!r} of {owner} is not {kind}") from None


def typed_arguments(owner: str, constructor: Callable[..., Any], given: dict[str, Any] | None) -> dict[str, Any]:
    """Check names against ``constructor``'s parameters and parse string values by type."""
    known = defaults(constructor)
    arguments: dict[str, Any] = {}
    for key, value in (given or {}).items():
        if key not in known:
            raise ConfigurationError(f"unknown parameter {key!r} for {owner}; its parameters are: {', '.join(known)}")
        arguments[key] = parse_value(owner, key, value, known[key]) if isinstance(value, str) else value
    return arguments
