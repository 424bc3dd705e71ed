"""The names the command line offers, importable without JAX, so that ``mdann --help`` is instant.

Each registry that maps these names to code (``systems.SYSTEMS``, ``models.MODELS``,
``simulate.SOLVERS``, ``metrics.EVALUATIONS``) checks at import that its names are exactly these, in this order.
"""

from __future__ import annotations

from collections.abc import Iterable

SYSTEM_NAMES = ("double-pendulum", "coupled-pendulum", "chain-pendulum")
MODEL_NAMES = ("node", "mechanics-nn", "clnn", "mdann")
SOLVER_NAMES = ("dopri8", "dopri5", "tsit5", "bosh3", "kvaerno5")
# How a trained model can be scored (mdann.metrics.EVALUATIONS gives each its solver and files):
# first the protocol's solver, whose results are the tables' own; every other one is reported beside it
# under its name (results.json's entries, report.md's extra tables, the console's extra column).
EVALUATION_NAMES = ("spec", "tight")
PRIMARY_EVALUATION = EVALUATION_NAMES[0]
EXTRA_EVALUATIONS = EVALUATION_NAMES[1:]
LABELS = {  # how tables and figures name the methods, the ground truth and the exact dynamics' row
    "node": "NODE", "mechanics-nn": "MechanicsNN", "clnn": "CLNN", "mdann": "MDANN", "truth": "ground truth",
    "exact": "exact dynamics, same solver",
}


def require_same_names(registry: str, names: Iterable[str], catalog: tuple[str, ...]) -> None:
    """Raise if a registry's names drifted from the catalog's (a programming error, caught at import)."""
    found = tuple(names)
    if found != catalog:
        raise RuntimeError(f"mdann.catalog lists {registry} {catalog}, but the registry has {found}")


def evaluation_files(name: str) -> tuple[str, str]:
    """The metrics and curves files the evaluation ``name`` writes: ``metrics.json`` and
    ``curves.npz`` for the primary one, ``metrics_NAME.json`` and ``curves_NAME.npz`` for the others."""
    suffix = "" if name == PRIMARY_EVALUATION else f"_{name}"
    return f"metrics{suffix}.json", f"curves{suffix}.npz"
