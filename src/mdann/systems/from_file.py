"""Systems defined in users' own Python files: ``mdann simulate path/to/file.py:factory``.

``factory(**parameters)`` returns a :class:`~mdann.systems.base.CustomSystem` (the parts of a
mechanical system and an initial-state sampler) or any other
:class:`~mdann.systems.base.AbstractBenchmarkSystem`. The loaded system is checked before anything is
simulated (an SPD mass, a scalar potential, a vector of constraints, initial states that project onto
the constraints and give finite accelerations), and it records the file's absolute path and SHA-256
beside the factory's parameters, so that a dataset, a checkpoint or a model file rebuilds exactly the
system it was made with; a file that has changed since is refused rather than silently run.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import re
import sys
import types
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, PRNGKeyArray

from mdann import _params
from mdann.errors import ConfigurationError, MdannError
from mdann.mechanics import accelerations, body_count, choose_kkt_solver, validate_mass
from mdann.systems.base import AbstractBenchmarkSystem

_REFERENCE = re.compile(r"(?P<file>.+\.py):(?P<factory>[A-Za-z_]\w*)")
_MODULES: dict[tuple[str, str], types.ModuleType] = {}  # (absolute path, SHA-256) -> module, executed once
SAMPLED_STATES = 4
"""How many initial states :func:`load_system` draws and checks (projection, finite accelerations)."""


def is_file_reference(name: str) -> bool:
    """Whether a system name is ``FILE.py:FACTORY`` rather than a registered name."""
    return _REFERENCE.fullmatch(name) is not None


class SystemFromFile(AbstractBenchmarkSystem):
    """The system a user's factory built, with the file, factory and parameters that rebuild it.

    It behaves as the factory's system (mechanics, dimension, sampler) and adds :meth:`record`:
    ``{"name": "FILE.py:FACTORY", "parameters": ..., "file": ABSOLUTE_PATH, "sha256": ...}``.
    """

    mass: Array
    system: AbstractBenchmarkSystem
    file: str = eqx.field(static=True)
    factory: str = eqx.field(static=True)
    sha256: str = eqx.field(static=True)
    arguments: str = eqx.field(static=True)  # the factory's parameters as JSON (static fields must hash)

    def __init__(self, system: AbstractBenchmarkSystem, file: str, factory: str, sha256: str, arguments: dict[str, Any]):
        self.mass = system.mass
        self.system = system
        self.file = file
        self.factory = factory
        self.sha256 = sha256
        self.arguments = json.dumps(arguments, sort_keys=True)

    @property
    def name(self) -> str:  # type: ignore[override]
        return f"{Path(self.file).name}:{self.factory}"

    @property
    def dim(self) -> int:
        return self.system.dim

    def parameters(self) -> dict[str, Any]:
        return json.loads(self.arguments)

    def record(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": self.parameters(), "file": self.file, "sha256": self.sha256}

    def potential(self, q):
        return self.system.potential(q)

    def constraints(self, q, t):
        return self.system.constraints(q, t)

    def force(self, q, v, t):
        return self.system.force(q, v, t)

    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        return self.system.raw_initial_state(key)


def load_system(reference: str, parameters: dict[str, Any] | None = None, *, sha256: str | None = None) -> SystemFromFile:
    """The system ``factory(**parameters)`` of ``reference`` = ``"path/to/file.py:factory"``, checked.

    String parameter values (``--param k=v``) are parsed by the type of the factory's defaults; the
    recorded parameters are all of the factory's, defaults included. With ``sha256`` (a record's), the
    file must still have that hash. Every problem is a one-line :class:`ConfigurationError`.
    """
    match = _REFERENCE.fullmatch(reference)
    if match is None:
        raise ConfigurationError(f"{reference!r} does not name a system file: write FILE.py:FACTORY, e.g. examples/slider_crank.py:slider_crank")
    path = Path(match["file"]).expanduser().resolve()
    if not path.is_file():
        raise ConfigurationError(f"no system file at {path}")
    source = path.read_bytes()
    digest = hashlib.sha256(source).hexdigest()
    if sha256 is not None and digest != sha256:
        raise ConfigurationError(
            f"the system file {path} has changed since it was recorded (SHA-256 differs): restore it, or simulate the data again"
        )
    factory = getattr(_module(path, source, digest), match["factory"], None)
    if not callable(factory):
        raise ConfigurationError(f"{path} defines no function {match['factory']!r}")
    label = f"{path.name}:{match['factory']}"
    arguments = _complete_arguments(label, factory, parameters)
    try:
        system = factory(**arguments)
    except MdannError as error:
        raise type(error)(f"{label}: {error}") from None
    except Exception as error:  # the user's code: any failure becomes one line naming it
        raise ConfigurationError(f"{label} raised {type(error).__name__}: {error}") from None
    check_system(label, system)
    return SystemFromFile(system, str(path), match["factory"], digest, arguments)


def _module(path: Path, source: bytes, digest: str) -> types.ModuleType:
    """The module of ``source`` (the bytes whose hash was checked), executed once per path and hash."""
    key = (str(path), digest)
    if key not in _MODULES:
        module = types.ModuleType(f"mdann_system_{path.stem}_{digest[:12]}")
        module.__file__ = str(path)
        sys.modules[module.__name__] = module  # dataclasses (and so Equinox) look their module up here
        try:
            exec(compile(source, str(path), "exec"), module.__dict__)  # noqa: S102 - the user's own system file
        except Exception as error:
            del sys.modules[module.__name__]
            where = f" (line {error.lineno})" if isinstance(error, SyntaxError) else ""
            raise ConfigurationError(f"{path} cannot be imported: {type(error).__name__}: {error}{where}") from None
        _MODULES[key] = module
    return _MODULES[key]


def _complete_arguments(label: str, factory: Any, given: dict[str, Any] | None) -> dict[str, Any]:
    """All of ``factory``'s keyword parameters (defaults filled in), as JSON values."""
    arguments = _params.typed_arguments(f"system {label}", factory, given)
    for name, default in _params.defaults(factory).items():
        if name not in arguments:
            if default is inspect.Parameter.empty:
                raise ConfigurationError(f"system {label} needs its parameter {name}: pass --param {name}=VALUE")
            arguments[name] = default
    try:
        return json.loads(json.dumps(arguments))
    except (TypeError, ValueError):
        raise ConfigurationError(
            f"the parameters of {label} must be numbers, strings, booleans or lists of them (a dataset records them), got {arguments!r}"
        ) from None


def check_system(label: str, system: Any) -> None:
    """Refuse a factory's result that mdann cannot simulate, with a one-line reason naming ``label``."""
    if not isinstance(system, AbstractBenchmarkSystem):
        raise ConfigurationError(
            f"{label} returned {type(system).__name__}; it must return an mdann.systems.CustomSystem "
            "(or another mdann.systems.AbstractBenchmarkSystem)"
        )
    dim = system.dim
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise ConfigurationError(f"{label}: dim must be a positive integer, got {dim!r}")
    try:
        validate_mass(system.mass)
    except ConfigurationError as error:
        raise ConfigurationError(f"{label}: {error}") from None
    mass_shape = np.shape(system.mass)
    if len(mass_shape) == 2 and mass_shape[0] % dim:
        raise ConfigurationError(f"{label}: a full mass matrix of size {mass_shape[0]} is not bodies × dim = {mass_shape[0]} / {dim}")
    bodies = body_count(system.mass, dim)
    q = jax.ShapeDtypeStruct((bodies, dim), jnp.result_type(float))
    t = jax.ShapeDtypeStruct((), jnp.result_type(float))
    energy = _traced(label, "potential", system.potential, q)
    if energy.size != 1:
        raise ConfigurationError(f"{label}: the potential returned shape {energy.shape} for positions {q.shape}; it must return a scalar")
    phi = _traced(label, "constraints", system.constraints, q, t)
    if len(phi.shape) != 1:
        raise ConfigurationError(f"{label}: the constraints returned shape {phi.shape} for positions {q.shape}; they must return a vector")
    force = _traced(label, "force", system.force, q, q, t)
    if force is not None and force.shape != q.shape:
        raise ConfigurationError(f"{label}: the force returned shape {force.shape}; it must have the positions' shape {q.shape}")
    raw = _traced(label, "initial-state sampler", system.raw_initial_state, jax.random.PRNGKey(0))
    if not (isinstance(raw, tuple) and len(raw) == 2 and all(part.shape == q.shape for part in raw)):
        raise ConfigurationError(f"{label}: the initial-state sampler must return (q, v), each of shape {q.shape}")
    try:
        states = system.sample_initial_states(jax.random.PRNGKey(0), SAMPLED_STATES)
    except ConfigurationError as error:
        raise ConfigurationError(f"{label}: {error}; are the sampler's states near the constraints?") from None
    kkt = choose_kkt_solver(system, states[0][0])
    found = jax.vmap(lambda q_, v_: accelerations(system, q_, v_, 0.0, kkt=kkt))(*states)
    if not bool(jnp.all(jnp.isfinite(found))):
        raise ConfigurationError(f"{label}: the accelerations at sampled initial states are not finite (singular constraint Jacobian?)")


def _traced(label: str, part: str, function: Any, *arguments: Any) -> Any:
    """``jax.eval_shape`` of one of the system's functions, its failure one line naming the part."""
    try:
        return jax.eval_shape(function, *arguments)
    except MdannError as error:
        raise type(error)(f"{label}: {error}") from None
    except Exception as error:
        raise ConfigurationError(f"{label}: its {part} fails on arguments of shapes "
                                 f"{[getattr(a, 'shape', a) for a in arguments]}: {type(error).__name__}: {error}") from None
