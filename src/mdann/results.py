"""Typed results with a JSON round trip: a model's scores on a test split (:class:`Metrics`, what
``metrics.json`` holds) and their mean ± std statistics. Importable without JAX.

``Metrics.from_json(metrics.to_json()) == metrics`` for every record, and ``to_json`` writes the keys
in the order :func:`mdann.metrics.evaluate` has always written them, so a file read and written back
is unchanged byte for byte.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from mdann.errors import MdannError


@dataclasses.dataclass(frozen=True)
class Statistic:
    """Mean and standard deviation over test trajectories (both ``inf`` when any value is not finite)."""

    mean: float
    std: float

    def to_json(self) -> dict[str, float]:
        return {"mean": self.mean, "std": self.std}

    @staticmethod
    def from_json(record: dict[str, Any]) -> Statistic:
        """``{"mean": ..., "std": ...}``; a JSON ``null`` (how a non-finite value is written) reads as ``inf``."""
        return Statistic(*(math.inf if record[key] is None else float(record[key]) for key in ("mean", "std")))


# The order of metrics.json's keys as mdann.metrics.evaluate writes them; keys it does not know
# (from a later version) follow in their own order.
KEY_ORDER = (
    "model", "system", "system_parameters", "n_trajectories", "horizon", "mse_q", "mse_e", "mse_v", "mse_state",
    "mse_q_body_summed", "short_horizon", "mse_q_5s", "mse_e_5s", "per_trajectory", "mse_e_readings",
    "max_constraint_violation", "relative_error_geomean", "relative_error_geomean_100_steps", "relative_error_geomean_finzi",
    "energy_relative_error_geomean", "fallback_rollouts", "failed_rollouts", "flagged_trajectories", "integrator",
    "mass_ratios", "masses", "seeds", "mse_q_across_seeds", "mse_e_across_seeds", "mse_q_5s_across_seeds",
    "mse_e_5s_across_seeds", "per_seed", "mass_ratios_per_seed", "run", "trained_steps", "dataset_fingerprint",
)


@dataclasses.dataclass(frozen=True)
class Metrics:
    """A model's scores on the test split of a dataset (docs/method.md): the table's errors over the full
    horizon and its first 5 s (mean ± std over trajectories), the constraint violation, how many
    rollouts fell back to RK4 or failed, and the evaluation solver; ``details`` holds the rest
    (per-trajectory values, other readings of Eq. 14, learned masses, per-seed entries), keyed as in
    ``metrics.json``. ``run``, ``trained_steps`` and ``dataset_fingerprint`` say what was scored
    (None for a model scored without a run, such as the exact dynamics)."""

    model: str
    system: str
    integrator: str
    n_trajectories: int
    mse_q: Statistic
    mse_e: Statistic
    mse_q_5s: Statistic
    mse_e_5s: Statistic
    max_constraint_violation: float
    fallback_rollouts: int
    failed_rollouts: int
    details: dict[str, Any] = dataclasses.field(default_factory=dict)
    run: str | None = None
    trained_steps: int | None = None
    dataset_fingerprint: str | None = None

    _TYPED = ("model", "system", "integrator", "n_trajectories", "mse_q", "mse_e", "mse_q_5s", "mse_e_5s",
              "max_constraint_violation", "fallback_rollouts", "failed_rollouts")
    _OPTIONAL = ("run", "trained_steps", "dataset_fingerprint")

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.json`` record (JSON types only)."""
        values: dict[str, Any] = dict(self.details)
        for name in self._TYPED:
            value = getattr(self, name)
            values[name] = value.to_json() if isinstance(value, Statistic) else value
        for name in self._OPTIONAL:
            if getattr(self, name) is not None:
                values[name] = getattr(self, name)
        ordered = {key: values.pop(key) for key in KEY_ORDER if key in values}
        return {**ordered, **values}

    @staticmethod
    def from_json(record: dict[str, Any], source: str = "metrics record") -> Metrics:
        """The metrics of a ``metrics.json`` record; ``source`` names it in the error when a key the
        tables need is missing."""
        missing = [name for name in Metrics._TYPED if name not in record]
        if missing:
            raise MdannError(f"{source} lacks {', '.join(missing)}: not the metrics of an mdann evaluation")
        typed = {name: Statistic.from_json(record[name]) if name.startswith("mse_") else record[name] for name in Metrics._TYPED}
        optional = {name: record.get(name) for name in Metrics._OPTIONAL}
        details = {key: value for key, value in record.items() if key not in Metrics._TYPED and key not in Metrics._OPTIONAL}
        return Metrics(**typed, **optional, details=details)

    def statistic(self, name: str) -> Statistic:
        """Any mean ± std entry by its key (``"mse_v"``, ``"mse_e_across_seeds"``, ...)."""
        value = getattr(self, name, None) if name in self._TYPED else self.details.get(name)
        if isinstance(value, Statistic):
            return value
        if not isinstance(value, dict) or "mean" not in value:
            raise KeyError(name)
        return Statistic.from_json(value)


SEED_KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s")  # the errors summarized across seeds


def across_seeds(per_seed: list[Metrics], seeds: list[int]) -> dict[str, Any]:
    """The entries that summarize several seeds of one cell: mean ± std across seeds (population std)
    of each seed's trajectory-mean of :data:`SEED_KEYS`, each seed's own statistics, the pooled
    failure counts, the largest constraint violation and, where every seed learned a mass matrix,
    each seed's learned mass ratios. A non-finite seed mean makes its summary ``inf``."""
    summary: dict[str, Any] = {
        "seeds": list(seeds),
        "failed_rollouts": int(sum(m.failed_rollouts for m in per_seed)),
        "fallback_rollouts": int(sum(m.fallback_rollouts for m in per_seed)),
        "max_constraint_violation": float(max(m.max_constraint_violation for m in per_seed)),
    }
    for key in SEED_KEYS:
        means = [m.statistic(key).mean for m in per_seed]
        if all(math.isfinite(value) for value in means):
            mean = math.fsum(means) / len(means)
            std = math.sqrt(math.fsum((value - mean) ** 2 for value in means) / len(means))
        else:
            mean = std = math.inf
        summary[f"{key}_across_seeds"] = {"mean": mean, "std": std}
    summary["per_seed"] = [{key: m.statistic(key).to_json() for key in SEED_KEYS} for m in per_seed]
    ratios = [m.details.get("mass_ratios", {}).get("learned") for m in per_seed]
    if all(ratio is not None for ratio in ratios):  # models with a learned mass matrix
        summary["mass_ratios_per_seed"] = ratios
    return summary


__all__ = ["KEY_ORDER", "SEED_KEYS", "Metrics", "Statistic", "across_seeds"]
