"""Evaluation (docs/method.md): roll every test trajectory out from its true initial state and score it.

Primary metrics per trajectory ``j`` over ``t_1..t_K`` (``t = 0`` excluded):
``MSE_q^j = mean_k mean_entries |x̂ − x|²`` and ``MSE_E^j = mean_k (E(x̂, v̂) − E(x, v))²`` with the
*true* energy function on both; tables report mean ± std over trajectories, over the full horizon and
over the first 5 s. Rollouts use dopri5 (rtol 1e-6, atol 1e-9) in float64; one that fails falls back
to RK4 at Δt/4 and is flagged; one that fails both is counted as failed and scores ``inf``.
"""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mdann import _io
from mdann.catalog import EVALUATION_NAMES, evaluation_files, require_same_names
from mdann.data import Dataset, Trajectories
from mdann.mechanics import AbstractMechanicalSystem
from mdann.models import ConstrainedLagrangian, body_masses, cast_floating, per_body_masses, true_dynamics
from mdann.results import Metrics, across_seeds
from mdann.rollout import Dopri5, Integrator, RK4, rollout_batch
from mdann.simulate import require_float64

EVALUATION_INTEGRATOR = Dopri5(rtol=1e-6, atol=1e-9, max_steps=100_000)
# Not in the paper's protocol: on the stiff double pendulum the protocol solver's own energy drift is as large as a good
# model's error (the exact dynamics through it: MSE_E 36 J² at m2 = 100), so the paper preset also
# evaluates with this one (the exact dynamics: 1.3e-5 J²).
TIGHT_EVALUATION_INTEGRATOR = Dopri5(rtol=1e-9, atol=1e-12, max_steps=400_000)
FALLBACK_INTEGRATOR = RK4(4)
SHORT_HORIZON = 5.0
RELATIVE_ERROR_FLOOR = 1e-7


@eqx.filter_jit
def _rollouts(model, q0, v0, ts, integrator: Integrator):
    return rollout_batch(model, q0, v0, ts, integrator, shared_steps=False)


class RolloutStatus(enum.IntEnum):
    """How one evaluation rollout ended (stored as its integer in ``predict``'s status array)."""

    SOLVED = 0  # by the evaluation integrator
    FALLBACK = 1  # the evaluation integrator gave up; RK4 at a quarter of the output step finished it
    FAILED = 2  # both gave up or the state became non-finite; scored as inf

    def describe(self) -> str:
        return {0: "solved", 1: "RK4 fallback (the evaluation integrator gave up)", 2: "failed: the state became non-finite"}[self.value]


def predict(model: Any, q0: np.ndarray, v0: np.ndarray, ts: np.ndarray, *, chunk: int = 25, integrator: Integrator = EVALUATION_INTEGRATOR):
    """Float64 rollouts of ``model`` from each initial state; returns ``(q, v, status)`` where status
    holds a :class:`RolloutStatus` per state (solved by ``integrator``, by default the protocol's dopri5; RK4
    fallback; failed). The
    states are solved ``chunk`` at a time (fewer when there are fewer), the last chunk padded so that
    one compiled program serves all."""
    require_float64("evaluation")
    chunk = max(1, min(chunk, q0.shape[0]))
    model = cast_floating(model, jnp.float64)
    grid = jnp.asarray(ts)
    qs, vs, status = [], [], []
    for start in range(0, q0.shape[0], chunk):
        stop = min(start + chunk, q0.shape[0])
        pad = chunk - (stop - start)
        q_chunk = np.concatenate([q0[start:stop], np.repeat(q0[stop - 1 : stop], pad, axis=0)])
        v_chunk = np.concatenate([v0[start:stop], np.repeat(v0[stop - 1 : stop], pad, axis=0)])
        q, v, ok = _rollouts(model, jnp.asarray(q_chunk), jnp.asarray(v_chunk), grid, integrator)
        q, v, ok = np.array(q), np.array(v), np.array(ok)
        chunk_status = np.where(ok, RolloutStatus.SOLVED, RolloutStatus.FALLBACK)
        for index in np.flatnonzero(~ok):
            q_f, v_f, ok_f = _rollouts(model, jnp.asarray(q_chunk[index : index + 1]), jnp.asarray(v_chunk[index : index + 1]), grid, FALLBACK_INTEGRATOR)
            q[index], v[index] = np.asarray(q_f[0]), np.asarray(v_f[0])
            if not (bool(ok_f[0]) and np.all(np.isfinite(q[index])) and np.all(np.isfinite(v[index]))):
                chunk_status[index] = RolloutStatus.FAILED
        qs.append(q[: stop - start])
        vs.append(v[: stop - start])
        status.append(chunk_status[: stop - start])
    return np.concatenate(qs), np.concatenate(vs), np.concatenate(status)


def _mean_std(values: np.ndarray) -> dict[str, float]:
    finite = np.all(np.isfinite(values))
    return {"mean": float(values.mean()) if finite else float("inf"), "std": float(values.std()) if finite else float("inf")}


def _geometric_mean(ratios: np.ndarray) -> float:
    clipped = np.maximum(np.nan_to_num(ratios, nan=1.0, posinf=1.0), RELATIVE_ERROR_FLOOR)
    return float(np.exp(np.mean(np.log(clipped))))


def score(system: AbstractMechanicalSystem, truth: Trajectories, q_hat: np.ndarray, v_hat: np.ndarray) -> dict[str, Any]:
    """All metrics of predicted trajectories against the truth (arrays ``(n, T, bodies, dim)``)."""
    q, v, t = truth.q, truth.v, truth.t
    with np.errstate(over="ignore", invalid="ignore"):
        energy_hat = np.asarray(system.energy(jnp.asarray(q_hat), jnp.asarray(v_hat)))
        e_q = np.mean((q_hat - q) ** 2, axis=(-2, -1))[:, 1:]
        e_v = np.mean((v_hat - v) ** 2, axis=(-2, -1))[:, 1:]
        e_energy = ((energy_hat - truth.energy) ** 2)[:, 1:]
        state_hat = np.concatenate([q_hat, v_hat], axis=-1).reshape(q.shape[0], q.shape[1], -1)
        state = np.concatenate([q, v], axis=-1).reshape(q.shape[0], q.shape[1], -1)
        difference = np.linalg.norm(state_hat - state, axis=-1)[:, 1:]
        relative = difference / (np.linalg.norm(state_hat, axis=-1) + np.linalg.norm(state, axis=-1))[:, 1:]
        relative_finzi = difference / np.linalg.norm(state_hat + state, axis=-1)[:, 1:]
        relative_energy = (np.abs(energy_hat - truth.energy) / (np.abs(energy_hat) + np.abs(truth.energy)))[:, 1:]
    short = t[1:] <= SHORT_HORIZON + 1e-9
    entries = q.shape[-2] * q.shape[-1]
    phi = np.asarray(jax.vmap(jax.vmap(lambda x: system.constraints(x, jnp.zeros((), x.dtype))))(jnp.asarray(np.nan_to_num(q_hat))))
    result: dict[str, Any] = {
        "n_trajectories": int(q.shape[0]),
        "horizon": float(t[-1]),
        "mse_q": _mean_std(e_q.mean(axis=1)),
        "mse_e": _mean_std(e_energy.mean(axis=1)),
        "mse_v": _mean_std(e_v.mean(axis=1)),
        "mse_state": _mean_std(e_q.mean(axis=1) + e_v.mean(axis=1)),
        "mse_q_body_summed": _mean_std(entries * e_q.mean(axis=1)),
        "short_horizon": float(min(SHORT_HORIZON, t[-1])),
        "mse_q_5s": _mean_std(e_q[:, short].mean(axis=1)),
        "mse_e_5s": _mean_std(e_energy[:, short].mean(axis=1)),
        "per_trajectory": {"mse_q": e_q.mean(axis=1).tolist(), "mse_e": e_energy.mean(axis=1).tolist()},
        # other readings of the paper's Eq. 14: the median over trajectories, and a norm over time
        # divided by the step count, ‖Ê^j − E^j‖₂ / K (the form of Finzi's position metric), mean over j
        "mse_e_readings": {
            "median": float(np.median(e_energy.mean(axis=1))),
            "norm_over_k": float(np.mean(np.sqrt(e_energy.sum(axis=1)) / e_energy.shape[1])),
        },
        "max_constraint_violation": float(np.abs(phi).max(initial=0.0)) if np.all(np.isfinite(q_hat)) else float("inf"),
        "relative_error_geomean": _geometric_mean(relative),
        "relative_error_geomean_100_steps": _geometric_mean(relative[:, :100]),
        "relative_error_geomean_finzi": _geometric_mean(relative_finzi),
        "energy_relative_error_geomean": _geometric_mean(relative_energy),
    }
    curves = {
        "t": t[1:],
        "mse_q": e_q.mean(axis=0),
        "mse_e": e_energy.mean(axis=0),
    }
    curves["accumulated_mse_q"] = np.cumsum(curves["mse_q"]) / np.arange(1, len(curves["mse_q"]) + 1)
    curves["accumulated_mse_e"] = np.cumsum(curves["mse_e"]) / np.arange(1, len(curves["mse_e"]) + 1)
    return {"metrics": result, "curves": curves}


def evaluate(
    model: Any, dataset: Dataset, *, model_name: str = "model", integrator: Integrator = EVALUATION_INTEGRATOR
) -> tuple[Metrics, dict[str, np.ndarray]]:
    """Roll ``model`` out on the test split of ``dataset`` with ``integrator`` and score it; returns
    (metrics, curves)."""
    truth = dataset.test
    q_hat, v_hat, status = predict(model, truth.q[:, 0], truth.v[:, 0], truth.t, integrator=integrator)
    scored = score(dataset.system, truth, q_hat, v_hat)
    scored["curves"]["example_q"] = q_hat[0]
    scored["curves"]["example_v"] = v_hat[0]
    record = {
        "model": model_name,
        "system": dataset.metadata["system"]["name"],
        "system_parameters": dataset.metadata["system"]["parameters"],
        **scored["metrics"],
        "fallback_rollouts": int(np.sum(status == RolloutStatus.FALLBACK)),
        "failed_rollouts": int(np.sum(status == RolloutStatus.FAILED)),
        "flagged_trajectories": np.flatnonzero(status != RolloutStatus.SOLVED).tolist(),
        "integrator": integrator.describe(),
    }
    if isinstance(model, ConstrainedLagrangian):
        dim = truth.q.shape[-1]
        learned, true_mass = body_masses(model, dim), per_body_masses(dataset.system.mass, dim)
        record["mass_ratios"] = {"learned": (learned / learned[0]).tolist(), "true": (true_mass / true_mass[0]).tolist()}
        record["masses"] = {"learned": learned.tolist(), "true": true_mass.tolist()}
        record["mse_e_readings"]["learned_energy"] = _learned_energy_mse(model, truth, q_hat, v_hat)
    return Metrics.from_json(record), scored["curves"]


def _learned_energy_mse(model: ConstrainedLagrangian, truth: Trajectories, q_hat: np.ndarray, v_hat: np.ndarray) -> float:
    """Eq. 14 read with the model's own learned energy on both trajectories, in the model's units
    (the gauge makes its scale arbitrary): mean over trajectories of the time-mean squared error,
    ``inf`` when a prediction is not finite."""
    energy = cast_floating(model, jnp.float64).mechanical_system().energy
    with np.errstate(over="ignore", invalid="ignore"):
        predicted = np.asarray(energy(jnp.asarray(np.nan_to_num(q_hat)), jnp.asarray(np.nan_to_num(v_hat))))
        errors = ((predicted - np.asarray(energy(jnp.asarray(truth.q), jnp.asarray(truth.v)))) ** 2)[:, 1:]
    finite = np.all(np.isfinite(q_hat), axis=(-3, -2, -1)) & np.all(np.isfinite(v_hat), axis=(-3, -2, -1))
    return float(np.mean(np.where(finite, errors.mean(axis=1), np.inf)))


METRICS_FILE, CURVES_FILE = evaluation_files("spec")
TIGHT_METRICS_FILE, TIGHT_CURVES_FILE = evaluation_files("tight")


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """A named way of scoring a model on the test split: the solver of its rollouts, and the files
    it writes into a run directory or the exact dynamics' floor directory (:func:`mdann.catalog.evaluation_files`)."""

    name: str
    integrator: Integrator

    @property
    def metrics_file(self) -> str:
        return evaluation_files(self.name)[0]

    @property
    def curves_file(self) -> str:
        return evaluation_files(self.name)[1]

    def is_current(self, metrics: dict[str, Any] | None, dataset: Dataset, steps: int | None) -> bool:
        """Whether ``metrics`` (read back from this evaluation's file) are this evaluation's of
        ``dataset`` after ``steps`` training steps (:func:`is_current`)."""
        return is_current(metrics, dataset, steps, self.integrator)


EVALUATIONS = {
    evaluation.name: evaluation
    for evaluation in (
        Evaluation("spec", EVALUATION_INTEGRATOR),
        Evaluation("tight", TIGHT_EVALUATION_INTEGRATOR),
    )
}
require_same_names("evaluations", EVALUATIONS, EVALUATION_NAMES)


def evaluation_of(integrator: Integrator) -> Evaluation:
    """The named evaluation that rolls out with ``integrator``."""
    for evaluation in EVALUATIONS.values():
        if evaluation.integrator == integrator:
            return evaluation
    raise ValueError(f"no evaluation rolls out with {integrator.describe()}")


def output_files(integrator: Integrator) -> tuple[str, str]:
    """The metrics and curves files of the evaluation with ``integrator``."""
    evaluation = evaluation_of(integrator)
    return evaluation.metrics_file, evaluation.curves_file


def evaluate_model(
    source: str | Path, dataset: Dataset, *, integrator: Integrator = EVALUATION_INTEGRATOR
) -> tuple[Metrics, dict[str, np.ndarray]]:
    """The metrics of the trained model in ``source`` (a run directory's last checkpoint or a model
    file from ``mdann export``; every seed of a ``--seeds`` run) on ``dataset``, with ``integrator``,
    and the curves of its first seed. Nothing is written."""
    from mdann.checkpoint import load_model, require_same_system, unstack_models

    model, header = load_model(source)
    require_same_system(header, dataset, f"the model in {source}")
    config = header["config"]
    seeds = config.get("seeds", 1)
    per_seed = [evaluate(one, dataset, model_name=config["model"], integrator=integrator) for one in unstack_models(model, seeds)]
    metrics, curves = per_seed[0]
    if seeds > 1:
        seed_numbers = [config["seed"] + i for i in range(seeds)]
        metrics = Metrics.from_json({**metrics.to_json(), **across_seeds([m for m, _ in per_seed], seed_numbers)})
    trained_steps = header.get("step", header.get("trained_steps"))
    return dataclasses.replace(metrics, run=str(source), trained_steps=trained_steps, dataset_fingerprint=dataset.fingerprint), curves


def evaluate_run(
    run: str | Path, dataset: Dataset, *, integrator: Integrator = EVALUATION_INTEGRATOR, recorded_as: str | None = None,
    source: str | Path | None = None,
) -> Metrics:
    """Evaluate the last checkpoint of run directory ``run`` (or the model file ``source``, such as
    the run's exported model once its checkpoint is gone) on ``dataset`` (:func:`evaluate_model`)
    and write its metrics and curves (of the first seed) into it: ``metrics.json`` and
    ``curves.npz`` for the protocol's solver, ``metrics_tight.json`` and ``curves_tight.npz`` for
    :data:`TIGHT_EVALUATION_INTEGRATOR`. The metrics name the run ``recorded_as`` when given (where
    the run lives for whoever asked, when it is evaluated elsewhere: a Ray task's scratch copy)."""
    run = Path(run)
    metrics_file, curves_file = output_files(integrator)
    metrics, curves = evaluate_model(run if source is None else source, dataset, integrator=integrator)
    metrics = dataclasses.replace(metrics, run=str(run) if recorded_as is None else recorded_as)
    _io.atomic_write_bytes(run / curves_file, _io.npz_bytes(curves))
    _io.atomic_write_json(run / metrics_file, metrics.to_json())
    return metrics


def is_current(metrics: dict[str, Any] | None, dataset: Dataset, steps: int | None, integrator: Integrator) -> bool:
    """Whether the ``metrics.json`` record ``metrics`` (read back from disk) scores this dataset, after ``steps`` training steps
    (None: an untrained model such as the exact dynamics), with ``integrator``."""
    return (
        metrics is not None
        and metrics.get("dataset_fingerprint") == dataset.fingerprint
        and metrics.get("integrator") == integrator.describe()
        and (steps is None or metrics.get("trained_steps") == steps)
    )


FLOOR_DIRECTORY = "evaluation_floor"


def evaluation_floor(dataset: Dataset, directory: str | Path, *, integrator: Integrator = EVALUATION_INTEGRATOR) -> Metrics:
    """The metrics of the *exact* dynamics (true mass matrix and potential through the KKT core)
    rolled out on the test split exactly as a trained model is, with ``integrator``: what that
    solver's own error contributes to every table entry. Writes the metrics and curves files of
    ``integrator`` (:func:`output_files`) into ``directory``; reused while the dataset is unchanged."""
    directory = Path(directory)
    metrics_file, curves_file = output_files(integrator)
    existing = _io.read_json_or_none(directory / metrics_file)
    if is_current(existing, dataset, None, integrator) and (directory / curves_file).exists():
        return Metrics.from_json(existing, str(directory / metrics_file))
    metrics, curves = evaluate(true_dynamics(dataset.system), dataset, model_name="exact dynamics", integrator=integrator)
    metrics = dataclasses.replace(metrics, dataset_fingerprint=dataset.fingerprint)
    directory.mkdir(parents=True, exist_ok=True)
    _io.atomic_write_bytes(directory / curves_file, _io.npz_bytes(curves))
    _io.atomic_write_json(directory / metrics_file, metrics.to_json())
    return metrics
