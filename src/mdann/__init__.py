"""mdann: learn, simulate and control constrained mechanical systems in Cartesian coordinates.

The public API is re-exported here. Importing mdann does not switch JAX to 64-bit mode; functions
that need float64 (simulation, ground truth) check for it and say how to enable it.
"""

from mdann import systems
from mdann.errors import (
    ConfigurationError,
    ConstraintViolationError,
    DatasetError,
    MdannError,
    SimulationError,
)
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
from mdann.simulate import Solution, integrate, simulate

__version__ = "0.1.0"

__all__ = [
    "AbstractKKTSolver",
    "AbstractMechanicalSystem",
    "Baumgarte",
    "ConfigurationError",
    "ConstraintViolationError",
    "DatasetError",
    "DenseKKT",
    "IndependentRows",
    "MdannError",
    "MechanicalSystem",
    "PseudoInverse",
    "SchurComplement",
    "SquareJacobian",
    "SimulationError",
    "Solution",
    "accelerations",
    "accelerations_and_multipliers",
    "choose_kkt_solver",
    "constraint_jacobian",
    "constraint_residuals",
    "integrate",
    "project_to_constraints",
    "select_independent_rows",
    "simulate",
    "systems",
    "__version__",
]
