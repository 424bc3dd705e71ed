"""What a reproduction's directory holds, read back: its layout (every path), the results entry of
each run and of the exact dynamics, the status of a cell that has no result yet, training times from
histories, the mast's deployments, and results carried over from elsewhere (``carried.json``).

Nothing here computes a metric, and nothing imports JAX at import time (the evaluation file names
are read from :mod:`mdann.metrics` when a path needs them): the experiments and the report build on
these readings.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from mdann import _io
from mdann.catalog import CHECKPOINT, EXTRA_EVALUATIONS, PRIMARY_EVALUATION, evaluation_files
from mdann.errors import MdannError


STATE_FILE = "reproduce.json"
INTEGRATOR_FILE = "training_integrator.json"
MODEL_FILE = "model.eqx"  # a finished run's trained model, weights only (mdann export), kept under git
NOTES_FILE = "notes.md"


@dataclasses.dataclass(frozen=True)
class Setting:
    """One benchmark system with fixed parameters, and the noise on its training data
    (:attr:`mdann.data.DatasetConfig.noise`): one dataset, one training per method. Its ``key`` names
    its directories."""

    system: str
    parameters: tuple[tuple[str, float], ...] = ()
    noise: float = 0.0

    @property
    def key(self) -> str:
        noise = [f"noise={self.noise:g}"] if self.noise else []
        return "-".join([self.system] + [f"{name}={value:g}" for name, value in self.parameters] + noise)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Every path of a reproduction directory ``root``::

        root/data/<setting>/              dataset, training_integrator.json, evaluation_floor/
        root/runs/<setting>/<model>/      checkpoint, history, run.json, model.eqx, metrics, curves (seed 0)
        root/runs/<setting>/<model>-seed<k>/   the same for seed k ≥ 1 of a reproduction with --seeds
        root/mast/n=<units>/<control>.json
        root/figures/, report.md, results.json, reproduce.json, notes.md, carried.json
    """

    root: Path

    def data(self, setting: Setting) -> Path:
        return self.root / "data" / setting.key

    def integrator_record(self, setting: Setting) -> Path:
        return self.data(setting) / INTEGRATOR_FILE

    def floor(self, setting: Setting) -> Path:
        """The exact dynamics scored like a model on the setting's dataset."""
        from mdann.metrics import FLOOR_DIRECTORY

        return self.data(setting) / FLOOR_DIRECTORY

    def run(self, setting: Setting, model: str, seed: int = 0) -> Path:
        """The run directory of ``model``'s training with ``seed`` on ``setting``."""
        return self.root / "runs" / setting.key / (model if seed == 0 else f"{model}{SEED_SUFFIX}{seed}")

    def seed_runs(self, setting: Setting, model: str) -> list[tuple[int, Path]]:
        """``(seed, run directory)`` of every seed of ``model`` on ``setting`` that has a directory, by seed."""
        directory = self.root / "runs" / setting.key
        found = [(0, self.run(setting, model))] if self.run(setting, model).is_dir() else []
        prefix = f"{model}{SEED_SUFFIX}"
        if directory.is_dir():
            for path in directory.iterdir():
                suffix = path.name[len(prefix):] if path.name.startswith(prefix) else ""
                if path.is_dir() and suffix.isdigit() and int(suffix) > 0 and path.name == f"{prefix}{int(suffix)}":
                    found.append((int(suffix), path))
        return sorted(found)

    @property
    def mast_directory(self) -> Path:
        return self.root / "mast"

    def mast(self, units: int, control: str) -> Path:
        return self.mast_directory / f"n={units}" / f"{control}.json"

    @property
    def figures(self) -> Path:
        return self.root / "figures"

    @property
    def report(self) -> Path:
        return self.root / "report.md"

    @property
    def results(self) -> Path:
        return self.root / "results.json"

    @property
    def state(self) -> Path:
        return self.root / STATE_FILE

    @property
    def notes(self) -> Path:
        return self.root / NOTES_FILE

    @property
    def carried(self) -> Path:
        return self.root / CARRIED_FILE


SEED_SUFFIX = "-seed"  # runs/<setting>/<model>-seed<k>: seed k ≥ 1 of a cell


TABLE_KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s", "mse_v", "mse_state", "mse_q_body_summed")


SCALAR_KEYS = (
    "failed_rollouts", "fallback_rollouts", "max_constraint_violation", "relative_error_geomean",
    "relative_error_geomean_100_steps", "energy_relative_error_geomean", "trained_steps", "n_trajectories",
)


CARRIED_FILE = "carried.json"


FLOOR = "exact"  # the exact dynamics' entry among the methods of a figure


CARRIED_MARK = " †"


def read_carried(layout: Layout) -> dict[str, Any]:
    """``root/carried.json``: ``{"source": "<where the entries come from>", "cells": {"<setting key>":
    {"<model>": entry}}}``, the results entries of finished runs whose directories were lost (a
    machine that went away) kept as their summaries, so that a reproduction neither retrains nor
    drops them. Empty cells without the file; a file that is not such a record is an error."""
    path = layout.carried
    if not path.exists():
        return {"source": None, "cells": {}}
    record = _io.read_json_or_none(path)
    cells = record.get("cells") if isinstance(record, dict) else None
    valid = isinstance(cells, dict) and all(
        isinstance(models, dict) and all(isinstance(entry, dict) and isinstance(entry.get("mse_q"), dict) for entry in models.values())
        for models in cells.values()
    )
    if not valid or not isinstance(record.get("source"), str):
        raise MdannError(
            f"{path} is not a record of carried results ({{\"source\": \"...\", \"cells\": {{setting: {{model: entry}}}}}}); "
            "fix or remove it (its cells are then trained again)"
        )
    return record


def carried_entry(carried: dict[str, Any] | None, setting: Setting, model: str) -> dict[str, Any] | None:
    """The carried entry of one cell, marked ``"carried": True`` (None when it has none or there is
    no record)."""
    entry = None if carried is None else carried["cells"].get(setting.key, {}).get(model)
    return None if entry is None else {**entry, "carried": True}


def carried_mark(entry: dict[str, Any]) -> str:
    """The mark of a carried entry in a table (empty for any other)."""
    return CARRIED_MARK if entry.get("carried") else ""


def has_metrics(layout: Layout, setting: Setting, model: str) -> bool:
    """Whether some seed's run of ``model`` on ``setting`` has been evaluated (its ``metrics.json`` is readable)."""
    return bool(_evaluated_seeds(layout, setting, model))


def _evaluated_seeds(layout: Layout, setting: Setting, model: str) -> list[tuple[int, Path, dict[str, Any]]]:
    """``(seed, run directory, metrics record)`` of every evaluated seed of a cell, by seed."""
    found = []
    for seed, run in layout.seed_runs(setting, model):
        metrics = _io.read_json_or_none(run / evaluation_files(PRIMARY_EVALUATION)[0])
        if metrics is not None:
            found.append((seed, run, metrics))
    return found


def run_entry(layout: Layout, setting: Setting, model: str, carried: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The results entry of one cell: from its runs' metrics, else carried (None when it has neither).

    With one evaluated seed, that run's entry. With several (a reproduction with ``--seeds``), the
    entry of the lowest seed, whose per-trajectory statistics, curves and training times the tables
    and figures show, plus the across-seed summaries of every evaluated seed
    (:func:`mdann.results.across_seeds`): ``seeds``, ``<error>_across_seeds``, ``per_seed``, and
    the failures and largest constraint violation pooled over seeds."""
    evaluated = _evaluated_seeds(layout, setting, model)
    if not evaluated:
        return None if carried is None else carried_entry(carried, setting, model)
    _, run, metrics = evaluated[0]
    entry = _single_run_entry(run, metrics)
    if len(evaluated) > 1:
        from mdann.results import Metrics, across_seeds

        per_seed = [Metrics.from_json(record, str(path)) for _, path, record in evaluated]
        entry.update(across_seeds(per_seed, [seed for seed, _, _ in evaluated]))
        for name, summary in _extra_evaluations_across_seeds(evaluated).items():
            if name in entry:
                entry[name].update(summary)
    elif evaluated[0][0] != 0:
        entry["seeds"] = [evaluated[0][0]]
        for name in EXTRA_EVALUATIONS:
            if name in entry:
                entry[name]["seeds"] = [evaluated[0][0]]
    return entry


def _extra_evaluations_across_seeds(evaluated: list[tuple[int, Path, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """For each evaluation beside the protocol's that two or more of the ``evaluated`` seeds hold, the
    across-seed summaries of those seeds (``seeds``, ``<error>_across_seeds``, ``per_seed``), so that
    the tight solver's errors, too, are read over every seed and not only the lowest."""
    from mdann.results import SEED_KEYS, Metrics, across_seeds

    summaries = {}
    for name in EXTRA_EVALUATIONS:
        file = evaluation_files(name)[0]
        found = [(seed, run / file, record) for seed, run, _ in evaluated if (record := _io.read_json_or_none(run / file)) is not None]
        if len(found) > 1:
            summary = across_seeds([Metrics.from_json(record, str(path)) for _, path, record in found], [seed for seed, _, _ in found])
            summaries[name] = {key: summary[key] for key in ("seeds", *(f"{k}_across_seeds" for k in SEED_KEYS), "per_seed")}
    return summaries


def _single_run_entry(run: Path, metrics: dict[str, Any]) -> dict[str, Any]:
    """The results entry of one run directory from its ``metrics`` record, its other evaluations and its training summary."""
    entry: dict[str, Any] = {key: metrics[key] for key in TABLE_KEYS + SCALAR_KEYS if key in metrics}
    for key in ("seeds", "mse_q_across_seeds", "mse_e_across_seeds", "mse_q_5s_across_seeds", "mse_e_5s_across_seeds", "per_seed",
                "mass_ratios_per_seed"):
        if key in metrics:  # a run of several seeds trained at once (mdann train --seeds)
            entry[key] = metrics[key]
    if "mass_ratios" in metrics:
        entry["mass_ratios"] = metrics["mass_ratios"]
    entry.update(extra_evaluation_entries(run))
    summary = _io.read_json_or_none(run / "run.json") or {}
    for key in ("final_loss", "seconds", "seconds_per_step", "integrator", "parameters"):
        if key in summary:
            entry[f"train_{key}" if key in ("seconds", "seconds_per_step") else key] = summary[key]
    wall = training_wall_time(run / "history.jsonl")
    if wall is not None and summary.get("completed_steps"):
        entry["train_seconds"], entry["train_sittings"] = wall
        entry["train_seconds_per_step"] = wall[0] / summary["completed_steps"]
        entry["train_median_seconds_per_step"] = median_step_seconds(run / "history.jsonl")
    return entry


EXTRA_EVALUATION_KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s", "fallback_rollouts", "failed_rollouts", "integrator")


def extra_evaluation_entries(directory: Path) -> dict[str, dict[str, Any]]:
    """The main errors of each evaluation beside the protocol's (:data:`mdann.catalog.EXTRA_EVALUATIONS`)
    that ``directory`` holds, keyed by its name (``{"tight": {...}}``)."""
    entries = {}
    for name in EXTRA_EVALUATIONS:
        metrics = _io.read_json_or_none(directory / evaluation_files(name)[0])
        if metrics is not None:
            entries[name] = {key: metrics[key] for key in EXTRA_EVALUATION_KEYS if key in metrics}
    return entries


def floor_entry(layout: Layout, setting: Setting) -> dict[str, Any] | None:
    """The results entry of the exact dynamics scored like a model (None before it was computed)."""
    metrics = _io.read_json_or_none(layout.floor(setting) / evaluation_files(PRIMARY_EVALUATION)[0])
    if metrics is None:
        return None
    entry = {key: metrics[key] for key in TABLE_KEYS + SCALAR_KEYS if key in metrics}
    entry.update(extra_evaluation_entries(layout.floor(setting)))
    return entry


def readable_history(history: Path) -> list[dict[str, Any]] | None:
    """The records of ``history.jsonl`` that have a step and seconds (None without a file)."""
    try:
        lines = history.read_text().splitlines()
    except OSError:
        return None
    records = []
    for line in lines:
        try:
            record = json.loads(line)
            int(record["step"]), float(record["seconds"])
        except (ValueError, KeyError, TypeError):
            continue
        records.append(record)
    return records


def sitting_timing(records: list[dict[str, Any]]) -> list[tuple[int, float, bool]]:
    """``(step, seconds, starts a sitting)`` of each of :func:`readable_history`'s ``records``. A
    sitting starts at a record marked ``sitting_start`` or, in a history written before records were
    marked, where ``seconds`` decrease (each sitting counts from its own start)."""
    timing: list[tuple[int, float, bool]] = []
    for record in records:
        step, seconds = int(record["step"]), float(record["seconds"])
        starts = not timing or bool(record.get("sitting_start")) or seconds < timing[-1][1]
        timing.append((step, seconds, starts))
    return timing


def history_records(history: Path) -> list[tuple[int, float, bool]] | None:
    """:func:`sitting_timing` of the readable records of ``history.jsonl`` (None without a file)."""
    records = readable_history(history)
    return None if records is None else sitting_timing(records)


def training_losses(history: Path) -> tuple[list[int], list[float]] | None:
    """``(steps, losses)`` of the logged steps of ``history.jsonl`` (a lost loss, written as null,
    is NaN), or None without a readable record."""
    try:
        lines = history.read_text().splitlines()
    except OSError:
        return None
    steps, losses = [], []
    for line in lines:
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and "loss" in record and "step" in record:
            steps.append(int(record["step"]))
            losses.append(float("nan") if record["loss"] is None else float(record["loss"]))
    return (steps, losses) if steps else None


def training_wall_time(history: Path) -> tuple[float, int] | None:
    """Wall seconds of a training over all its sittings, and their number, from ``history.jsonl``
    (``run.json`` describes only the last sitting). None when there is no readable history."""
    records = history_records(history)
    if not records:
        return None
    total, sittings = 0.0, 0
    for index, (_, seconds, starts) in enumerate(records):
        if starts:
            sittings += 1
        if index + 1 == len(records) or records[index + 1][2]:
            total += seconds  # the last record of a sitting
    return total, sittings


def median_step_seconds(history: Path) -> float | None:
    """Median wall seconds per step over the logged intervals of ``history.jsonl`` (consecutive
    records of one sitting): unlike the mean it ignores compilation at each sitting's start and the
    time a paused or crowded run stood still. None with fewer than two records in a sitting."""
    records = history_records(history) or []
    rates = [
        (seconds - previous_seconds) / (step - previous_step)
        for (previous_step, previous_seconds, _), (step, seconds, starts) in zip(records, records[1:])
        if not starts and step > previous_step
    ]
    if not rates:
        return None
    import numpy as np

    return float(np.median(rates))


def failure_status(label: str, failures: list[str]) -> str | None:
    """The message of ``label``'s failure among a sitting's ``failures`` ("<label>: <message>")."""
    for failure in failures:
        if failure.startswith(label + ": "):
            return "failed in the last sitting: " + failure[len(label) + 2:][:120]
    return None


def stop_reason(history: Path) -> str | None:
    """Why a training failed for good, when the last line of its history is the non-finite event that
    made it stop (more than :data:`mdann.config.MAX_FAULTS` faults; such a run does not resume). None
    for a run that is going on, was interrupted or finished."""
    from mdann.config import MAX_FAULTS, fault_stop_reason

    try:
        lines = history.read_text().splitlines()
        record = json.loads(lines[-1]) if lines else None
        if isinstance(record, dict) and record.get("event") == "non-finite" and int(record["faults"]) > MAX_FAULTS:
            return fault_stop_reason(int(record["faults"]), int(record["last_fault_step"]), float(record["lr_scale"]))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def run_status(layout: Layout, setting: Setting, model: str, steps: int, failures: list[str], seed: int = 0) -> str:
    """What a run without metrics (``seed``'s of ``model`` on ``setting``) is waiting for, read from
    its run directory: failed for good (stopped by numerical faults, in whichever sitting), failed in
    the last recorded sitting, unfinished (at its last logged step), to be trained again (a history
    without a checkpoint to resume from), trained but not yet evaluated, or not started."""
    run = layout.run(setting, model, seed)
    stopped = stop_reason(run / "history.jsonl")
    if stopped:
        return f"failed: {stopped[:120]}"
    label = f"{setting.key} · {model}" + (f" · seed {seed}" if seed else "")
    failed = failure_status(label, failures) or failure_status(f"{setting.key} · dataset", failures)
    if failed:
        return failed
    records = history_records(run / "history.jsonl")
    if not records:
        return "not started"
    step = records[-1][0]
    if step >= steps:
        return "trained, not yet evaluated"
    if not (run / CHECKPOINT).exists():
        return f"to be trained again: its history reached step {step} of {steps}, but it has no checkpoint to resume from"
    return f"unfinished: step {step} of {steps}"


def unevaluated_seeds(layout: Layout, setting: Setting, model: str, seeds: int, steps: int, failures: list[str]) -> dict[int, str]:
    """``{seed: status}`` (:func:`run_status`) of the seeds below ``seeds`` that a cell's across-seed
    summaries still lack, for a cell that has some evaluated seed (a cell without any is pending as a
    whole); seeds stopped for good by numerical faults are left to :func:`mdann.report.failed_trainings`."""
    evaluated = {seed for seed, _, _ in _evaluated_seeds(layout, setting, model)}
    if not evaluated:
        return {}
    statuses = {seed: run_status(layout, setting, model, steps, failures, seed) for seed in range(seeds) if seed not in evaluated}
    return {seed: status for seed, status in statuses.items() if not status.startswith("failed: ")}


def pending_summary(statuses: dict[str, str]) -> str:
    """``{"100": "not started", "200": "not started", "300": "training: …"}`` as
    ``"100, 200: not started; 300: training: …"`` (the keys of one status together)."""
    grouped: dict[str, list[str]] = {}
    for key, status in statuses.items():
        grouped.setdefault(status, []).append(key)
    return "; ".join(f"{', '.join(keys)}: {status}" for status, keys in grouped.items())


def paper_entry(reported: dict[str, Any] | None, model: str) -> dict[str, Any] | None:
    """A method's reported ``(mean, std)`` pairs (from :mod:`mdann.paper`) as results entries."""
    reported = (reported or {}).get(model)
    if reported is None:
        return None
    return {key: {"mean": mean, "std": std} for key, (mean, std) in reported.items()}


MAST_KEYS = (
    "max_height", "extended_height_analytic", "deployment_time", "deployment_time_analytic", "max_speed_error",
    "max_constraint_error", "max_velocity_constraint_error", "max_acceleration_constraint_error", "wall_seconds",
    "max_abs_u_error_closed_form", "max_abs_u_difference_to_exact", "training_seconds", "final_loss", "solver", "paper_solver",
)


def mast_results(layout: Layout, reported: dict[int, dict[str, float]]) -> dict[str, Any]:
    """``{"<n>": {"exact": {...}, "learned": {...}, "paper": {...}}}`` from ``root/mast/n=<n>/*.json``,
    with ``reported[n]`` as the paper's entry."""
    table: dict[str, Any] = {}
    for path in sorted(layout.mast_directory.glob("n=*/*.json")):
        summary = _io.read_json_or_none(path)
        if summary is None:
            continue
        units = str(summary["units"])
        table.setdefault(units, {})[summary["control"]] = {key: summary[key] for key in MAST_KEYS if key in summary}
    for units, entry in table.items():
        if int(units) in reported:
            entry["paper"] = reported[int(units)]
    return dict(sorted(table.items(), key=lambda item: int(item[0])))


def box_values(directory: Path) -> dict[str, list[float]]:
    """Per-trajectory ``mse_e`` and ``mse_q`` of an evaluation directory, and ``mse_e_NAME`` of each
    other evaluation it holds (``mse_e_tight``: Figure 7's panels)."""
    values = dict((_io.read_json_or_none(directory / evaluation_files(PRIMARY_EVALUATION)[0]) or {}).get("per_trajectory", {}))
    for name in EXTRA_EVALUATIONS:
        other = (_io.read_json_or_none(directory / evaluation_files(name)[0]) or {}).get("per_trajectory", {})
        if "mse_e" in other:
            values[f"mse_e_{name}"] = other["mse_e"]
    return values


def carried_means(entry: dict[str, Any]) -> dict[str, dict[str, float]]:
    """The figure data of a carried cell: its summary only, means and standard deviations over its
    ``count`` test trajectories (its per-trajectory values were not kept)."""
    summaries = {key: entry[key] for key in ("mse_e", "mse_q") if key in entry}
    for name in EXTRA_EVALUATIONS:
        if "mse_e" in entry.get(name, {}):
            summaries[f"mse_e_{name}"] = entry[name]["mse_e"]
    return {"means": {key: value["mean"] for key, value in summaries.items()},
            "stds": {key: value["std"] for key, value in summaries.items()}, "count": entry.get("n_trajectories")}
