"""The paper's experiments as data: budgets (presets), settings (a system with fixed parameters)
and experiments (which settings a table or figure trains every method on).

This floor imports nothing of JAX and nothing of the runner or the report, which both build on it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from mdann.catalog import MODEL_NAMES
from mdann.errors import ConfigurationError

MODEL_ORDER = MODEL_NAMES  # the order of the tables' rows
STIFFNESS_MASSES = (100.0, 200.0, 300.0, 400.0)


@dataclasses.dataclass(frozen=True)
class Preset:
    """A budget: the data protocol's sizes and the optimizer steps of every training."""

    name: str
    description: str
    n_train: int
    n_test: int
    steps: int
    batch: int = 200
    t_test: float = 15.0
    mast_units: tuple[int, ...] = (5, 10, 15)  # Table 3, exact inverse dynamics
    learned_mast_units: tuple[int, ...] = (5,)  # Table 3, learned control
    control_steps: tuple[int, int] = (300, 2000)  # Adam, then L-BFGS steps of the learned control
    tight_evaluation: bool = False  # also evaluate with metrics.TIGHT_EVALUATION_INTEGRATOR (not in SPEC)


PRESETS = {
    "smoke": Preset(
        "smoke", "pipeline check: 10 training / 5 test trajectories, 20 steps of 50 windows", 10, 5, 20, batch=50,
        mast_units=(1, 2), learned_mast_units=(), control_steps=(10, 10),  # learned control: tests/test_mast.py
    ),
    "quick": Preset("quick", "the paper's data, 400 optimizer steps (minutes per experiment)", 100, 100, 400, control_steps=(300, 800)),
    "paper": Preset(
        "paper", "the full SPEC protocol: 100 / 100 trajectories, 8000 steps of 200 windows", 100, 100, 8000, tight_evaluation=True,
    ),
}


@dataclasses.dataclass(frozen=True)
class Setting:
    """One benchmark system with fixed parameters: one dataset, one training per method."""

    system: str
    parameters: tuple[tuple[str, float], ...] = ()

    @property
    def key(self) -> str:
        return "-".join([self.system] + [f"{name}={value:g}" for name, value in self.parameters])


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    settings: tuple[Setting, ...]


EXPERIMENTS = {
    "table1": Experiment("table1", "Table 1: coupled pendulum (m1 = 100, m2 = m3 = 1, k = 10)", (Setting("coupled-pendulum"),)),
    "table2": Experiment("table2", "Table 2: double pendulum (m1 = 1, m2 = 100)", (Setting("double-pendulum", (("m2", 100.0),)),)),
    "stiffness": Experiment(
        "stiffness",
        "Figure 7: stiffness sweep, double pendulum m2 = 100, 200, 300, 400",
        tuple(Setting("double-pendulum", (("m2", mass),)) for mass in STIFFNESS_MASSES),
    ),
}
EXPERIMENTS["table3"] = Experiment("table3", "Table 3: scissor mast deployment at 0.3 m/s", ())
ALL = ("table1", "table2", "stiffness", "table3")


def resolve_experiments(names: Sequence[str]) -> list[str]:
    """Experiment names with ``all`` expanded, in a fixed order, without repeats."""
    chosen: list[str] = []
    for name in names:
        expanded = ALL if name == "all" else (name,)
        for item in expanded:
            if item not in EXPERIMENTS:
                raise ConfigurationError(f"unknown experiment {item!r}; choose from {', '.join((*EXPERIMENTS, 'all'))}")
            if item not in chosen:
                chosen.append(item)
    return chosen


def preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigurationError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}") from None
