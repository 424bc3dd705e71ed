"""mdann: learn, simulate and control constrained mechanical systems in Cartesian coordinates.

The public API is re-exported here and imported on first use, so that ``import mdann`` (and the
command line's ``--help``) does not load JAX. Importing mdann does not switch JAX to 64-bit mode;
functions that need float64 (simulation, ground truth) check for it and say how to enable it.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from mdann._version import __version__
from mdann.errors import (
    ConfigurationError,
    ConstraintViolationError,
    DatasetError,
    MdannError,
    SimulationError,
    TasksFailedError,
)

_LAZY = {
    "mdann.mechanics": (
        "AbstractKKTSolver",
        "AbstractMechanicalSystem",
        "Baumgarte",
        "DenseKKT",
        "IndependentRows",
        "MechanicalSystem",
        "PseudoInverse",
        "SchurComplement",
        "SquareJacobian",
        "accelerations",
        "accelerations_and_multipliers",
        "choose_kkt_solver",
        "constraint_jacobian",
        "constraint_residuals",
        "project_to_constraints",
        "select_independent_rows",
    ),
    "mdann.simulate": ("Solution", "integrate", "simulate"),
    "mdann.checkpoint": ("export_model", "load_model"),
}
_MODULE_OF = {name: module for module, names in _LAZY.items() for name in names}
_SUBMODULES = ("systems",)

__all__ = sorted(
    [*_MODULE_OF, *_SUBMODULES, "ConfigurationError", "ConstraintViolationError", "DatasetError", "MdannError",
     "SimulationError", "TasksFailedError", "__version__"]
)


def __getattr__(name: str) -> Any:
    """Import the public name's module on first access (PEP 562) and cache the name here."""
    if name in _SUBMODULES:
        value = importlib.import_module(f"mdann.{name}")
    elif name in _MODULE_OF:
        value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    else:
        raise AttributeError(f"module 'mdann' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _PackageFace(types.ModuleType):
    """Keeps a public function that shares its submodule's name (``mdann.simulate``) the function:
    importing the submodule makes Python set the package attribute to the module, after the fact."""

    def __setattr__(self, name: str, value: Any) -> None:
        if isinstance(value, types.ModuleType) and _MODULE_OF.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _PackageFace


if TYPE_CHECKING:  # static checkers and IDEs see the eager imports
    from mdann import systems
    from mdann.mechanics import (
        AbstractKKTSolver,
        AbstractMechanicalSystem,
        Baumgarte,
        DenseKKT,
        IndependentRows,
        MechanicalSystem,
        PseudoInverse,
        SchurComplement,
        SquareJacobian,
        accelerations,
        accelerations_and_multipliers,
        choose_kkt_solver,
        constraint_jacobian,
        constraint_residuals,
        project_to_constraints,
        select_independent_rows,
    )
    from mdann.checkpoint import export_model, load_model
    from mdann.simulate import Solution, integrate, simulate
