"""The names the command line offers, importable without JAX, so that ``mdann --help`` is instant.

Each registry that maps these names to code (``systems.SYSTEMS``, ``models.MODELS``,
``simulate.SOLVERS``, ``metrics.EVALUATIONS``) checks at import that its names are exactly these, in this order.
"""

from __future__ import annotations

from collections.abc import Iterable

SYSTEM_NAMES = ("double-pendulum", "coupled-pendulum", "chain-pendulum")
MODEL_NAMES = ("node", "mechanics-nn", "clnn", "mdann")
# Methods beside the four that a reproduction trains like them, each in a run directory of its own: name ->
# (model, options). The ablation's arms: MDANN's potential is {modular, global} x {scales 1…16, one scale}; the global arm's
# width 90 gives it about MDANN's 86 415 parameters (84 741 on the double pendulum) with half the subnetworks.
SINGLE_SCALE = "1,1,1,1,1"
VARIANTS = {
    "mdann-single-scale": ("mdann", (("scales", SINGLE_SCALE),)),
    "mdann-global": ("mdann", (("potential", "global"), ("width", "90"))),
    "mdann-global-single-scale": ("mdann", (("potential", "global"), ("width", "90"), ("scales", SINGLE_SCALE))),
}
# The unconstrained baselines on the systems' angular coordinates, as the anchors trained them.
VARIANTS.update({
    "node-angular": ("node", (("coords", "angular"),)),
    "mechanics-nn-angular": ("mechanics-nn", (("coords", "angular"),)),
})
METHOD_NAMES = MODEL_NAMES + tuple(VARIANTS)  # what a reproduction can train


def method_model(method: str) -> tuple[str, dict[str, str]]:
    """The model and options of a reproduction's method: one of the four with no options, or an ablation arm."""
    if method in VARIANTS:
        model, options = VARIANTS[method]
        return model, dict(options)
    return method, {}
SOLVER_NAMES = ("dopri8", "dopri5", "tsit5", "bosh3", "kvaerno5")
# How a trained model can be scored (mdann.metrics.EVALUATIONS gives each its solver and files):
# first the protocol's solver, whose results are the tables' own; every other one is reported beside it
# under its name (results.json's entries, report.md's extra tables, the console's extra column).
EVALUATION_NAMES = ("spec", "tight")
PRIMARY_EVALUATION = EVALUATION_NAMES[0]
EXTRA_EVALUATIONS = EVALUATION_NAMES[1:]
LABELS = {  # how tables and figures name the methods, the ground truth and the exact dynamics' row
    "node": "NODE", "mechanics-nn": "MechanicsNN", "clnn": "CLNN", "mdann": "MDANN", "truth": "ground truth",
    "mdann-single-scale": "modular, one scale", "mdann-global": "global, scales 1…16",
    "mdann-global-single-scale": "global, one scale",
    "node-angular": "NODE, angular", "mechanics-nn-angular": "MechanicsNN, angular",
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


CHECKPOINT = "checkpoint.eqx"
"""A run's resumable training state (:mod:`mdann.checkpoint`), named here so that the report can tell
without JAX whether an unfinished run can resume."""
