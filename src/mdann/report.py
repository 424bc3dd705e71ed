"""``report.md``, ``results.json`` and the figures of a reproduction directory, from the metrics
the runs left on disk (so a report can be rebuilt at any time without recomputing anything)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mdann import _io, figures, paper
from mdann.errors import MdannError
from mdann.experiments import EXPERIMENTS, MODEL_ORDER, Setting

TABLE_KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s", "mse_v", "mse_state", "mse_q_body_summed")
SCALAR_KEYS = (
    "failed_rollouts", "fallback_rollouts", "max_constraint_violation", "relative_error_geomean",
    "relative_error_geomean_100_steps", "energy_relative_error_geomean", "trained_steps", "n_trajectories",
)
NOTES_FILE = "notes.md"
CARRIED_FILE = "carried.json"
FLOOR = "exact"  # the exact dynamics' entry among the methods of a figure
CARRIED_MARK = " †"


def _run_dir(out: Path, setting: Setting, model: str) -> Path:
    return out / "runs" / setting.key / model


def read_carried(out: Path) -> dict[str, Any]:
    """``out/carried.json``: ``{"source": "<where the entries come from>", "cells": {"<setting key>":
    {"<model>": entry}}}``, the results entries of finished runs whose directories were lost (a
    machine that went away) kept as their summaries, so that a reproduction neither retrains nor
    drops them. Empty cells without the file; a file that is not such a record is an error."""
    path = out / CARRIED_FILE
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


def carried_entry(carried: dict[str, Any], setting: Setting, model: str) -> dict[str, Any] | None:
    """The carried entry of one cell, marked ``"carried": True`` (None when it has none)."""
    entry = carried["cells"].get(setting.key, {}).get(model)
    return None if entry is None else {**entry, "carried": True}


def _entry(out: Path, setting: Setting, model: str, carried: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The results entry of one run: from its metrics, else carried (None when it has neither)."""
    run = _run_dir(out, setting, model)
    metrics = _io.read_json_or_none(run / "metrics.json")
    if metrics is None:
        return None if carried is None else carried_entry(carried, setting, model)
    entry: dict[str, Any] = {key: metrics[key] for key in TABLE_KEYS + SCALAR_KEYS if key in metrics}
    for key in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s"):
        if f"{key}_across_seeds" in metrics:
            entry[f"{key}_across_seeds"] = metrics[f"{key}_across_seeds"]
    if "mass_ratios" in metrics:
        entry["mass_ratios"] = metrics["mass_ratios"]
    tight = _tight_entry(run)
    if tight:
        entry["tight"] = tight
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


TIGHT_KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s", "fallback_rollouts", "failed_rollouts", "integrator")


def _tight_entry(directory: Path) -> dict[str, Any] | None:
    """The main errors of the evaluation with the tight solver, when ``directory`` has one."""
    from mdann.metrics import TIGHT_METRICS_FILE

    metrics = _io.read_json_or_none(directory / TIGHT_METRICS_FILE)
    return None if metrics is None else {key: metrics[key] for key in TIGHT_KEYS if key in metrics}


def _floor_directory(out: Path, setting: Setting) -> Path:
    from mdann.metrics import FLOOR_DIRECTORY

    return out / "data" / setting.key / FLOOR_DIRECTORY


def _floor_entry(out: Path, setting: Setting) -> dict[str, Any] | None:
    """The results entry of the exact dynamics scored like a model (None before it was computed)."""
    metrics = _io.read_json_or_none(_floor_directory(out, setting) / "metrics.json")
    if metrics is None:
        return None
    entry = {key: metrics[key] for key in TABLE_KEYS + SCALAR_KEYS if key in metrics}
    tight = _tight_entry(_floor_directory(out, setting))
    if tight:
        entry["tight"] = tight
    return entry


def evaluation_floors(out: Path, names: list[str]) -> dict[str, Any]:
    """``{"<experiment>": entry}``, ``{"stiffness": {"<m2>": entry}}``: the exact dynamics through the
    evaluation integrator, the error the solver alone leaves in every method's entry."""
    floors: dict[str, Any] = {}
    for name in names:
        if name == "table3":
            continue
        for setting in EXPERIMENTS[name].settings:
            entry = _floor_entry(out, setting)
            if entry is None:
                continue
            if name == "stiffness":
                floors.setdefault(name, {})[f"{dict(setting.parameters)['m2']:g}"] = entry
            else:
                floors[name] = entry
    return floors


def _history_records(history: Path) -> list[tuple[int, float, bool]] | None:
    """``(step, seconds, starts a sitting)`` of each readable record of ``history.jsonl`` (None
    without a file). A sitting starts at a record marked ``sitting_start`` or, in a history written
    before records were marked, where ``seconds`` decrease (each sitting counts from its own start)."""
    try:
        lines = history.read_text().splitlines()
    except OSError:
        return None
    records: list[tuple[int, float, bool]] = []
    for line in lines:
        try:
            record = json.loads(line)
            step, seconds = int(record["step"]), float(record["seconds"])
        except (ValueError, KeyError, TypeError):
            continue
        starts = not records or bool(record.get("sitting_start")) or seconds < records[-1][1]
        records.append((step, seconds, starts))
    return records


def training_wall_time(history: Path) -> tuple[float, int] | None:
    """Wall seconds of a training over all its sittings, and their number, from ``history.jsonl``
    (``run.json`` describes only the last sitting). None when there is no readable history."""
    records = _history_records(history)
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
    records = _history_records(history) or []
    rates = [
        (seconds - previous_seconds) / (step - previous_step)
        for (previous_step, previous_seconds, _), (step, seconds, starts) in zip(records, records[1:])
        if not starts and step > previous_step
    ]
    return float(np.median(rates)) if rates else None


def _failure(label: str, failures: list[str]) -> str | None:
    """The message of ``label``'s failure among a sitting's ``failures`` ("<label>: <message>")."""
    for failure in failures:
        if failure.startswith(label + ": "):
            return "failed in the last sitting: " + failure[len(label) + 2:][:120]
    return None


def run_status(out: Path, setting: Setting, model: str, steps: int, failures: list[str]) -> str:
    """What a cell without metrics is waiting for, read from its run directory: failed in the last
    recorded sitting, unfinished (at its last logged step), trained but not yet evaluated, or not started."""
    failed = _failure(f"{setting.key} · {model}", failures)
    if failed:
        return failed
    records = _history_records(_run_dir(out, setting, model) / "history.jsonl")
    if not records:
        return "not started"
    step = records[-1][0]
    return "trained, not yet evaluated" if step >= steps else f"unfinished: step {step} of {steps}"


def pending(out: Path, names: list[str], preset: dict[str, Any], failures: list[str], carried: dict[str, Any] | None = None) -> dict[str, Any]:
    """The status of every cell that has no result yet, shaped like the results: ``{"<experiment>":
    {"<method>": status}}``; ``{"stiffness": {"<method>": {"<m2>": status}}}``; ``{"table3": {"<n>":
    {"<control>": status}}}``. Empty once the reproduction is complete."""
    cells: dict[str, Any] = {}
    for name in names:
        if name == "table3":
            for control, units in (("exact", preset["mast_units"]), ("learned", preset["learned_mast_units"])):
                for n in units:
                    if _io.read_json_or_none(out / "mast" / f"n={n}" / f"{control}.json") is None:
                        status = _failure(f"mast n={n} · {control}", failures) or "not yet deployed"
                        cells.setdefault(name, {}).setdefault(str(n), {})[control] = status
            continue
        for setting in EXPERIMENTS[name].settings:
            for model in MODEL_ORDER:
                if _io.read_json_or_none(_run_dir(out, setting, model) / "metrics.json") is not None:
                    continue
                if carried is not None and carried_entry(carried, setting, model) is not None:
                    continue
                status = run_status(out, setting, model, preset["steps"], failures)
                if name == "stiffness":
                    cells.setdefault(name, {}).setdefault(model, {})[f"{dict(setting.parameters)['m2']:g}"] = status
                else:
                    cells.setdefault(name, {})[model] = status
    return cells


def pending_summary(statuses: dict[str, str]) -> str:
    """``{"100": "not started", "200": "not started", "300": "training: …"}`` as
    ``"100, 200: not started; 300: training: …"`` (the keys of one status together)."""
    grouped: dict[str, list[str]] = {}
    for key, status in statuses.items():
        grouped.setdefault(status, []).append(key)
    return "; ".join(f"{', '.join(keys)}: {status}" for status, keys in grouped.items())


def _paper_entry(experiment: str, model: str) -> dict[str, Any] | None:
    reported = paper.REPORTED.get(experiment, {}).get(model)
    if reported is None:
        return None
    return {key: {"mean": mean, "std": std} for key, (mean, std) in reported.items()}


MAST_KEYS = (
    "max_height", "extended_height_analytic", "deployment_time", "deployment_time_analytic", "max_speed_error",
    "max_constraint_error", "max_velocity_constraint_error", "max_acceleration_constraint_error", "wall_seconds",
    "max_abs_u_error_closed_form", "max_abs_u_difference_to_exact", "training_seconds", "final_loss", "solver",
)


def _mast_results(out: Path) -> dict[str, Any]:
    """``{"<n>": {"exact": {...}, "learned": {...}, "paper": {...}}}`` from ``out/mast/n=<n>/*.json``."""
    table: dict[str, Any] = {}
    for path in sorted((out / "mast").glob("n=*/*.json")):
        summary = _io.read_json_or_none(path)
        if summary is None:
            continue
        units = str(summary["units"])
        table.setdefault(units, {})[summary["control"]] = {key: summary[key] for key in MAST_KEYS if key in summary}
    for units, entry in table.items():
        if int(units) in paper.TABLE_3:
            entry["paper"] = paper.TABLE_3[int(units)]
    return dict(sorted(table.items(), key=lambda item: int(item[0])))


def _box_values(directory: Path) -> dict[str, list[float]]:
    """Per-trajectory ``mse_e`` and ``mse_q`` of an evaluation directory, and ``mse_e_tight`` when it
    was also evaluated with the tight solver (Figure 7's panels)."""
    from mdann.metrics import METRICS_FILE, TIGHT_METRICS_FILE

    values = dict((_io.read_json_or_none(directory / METRICS_FILE) or {}).get("per_trajectory", {}))
    tight = (_io.read_json_or_none(directory / TIGHT_METRICS_FILE) or {}).get("per_trajectory", {})
    if "mse_e" in tight:
        values["mse_e_tight"] = tight["mse_e"]
    return values


def _carried_means(entry: dict[str, Any]) -> dict[str, dict[str, float]]:
    """The box-plot data of a carried cell: its means only (its per-trajectory values were not kept)."""
    means = {key: entry[key]["mean"] for key in ("mse_e", "mse_q") if key in entry}
    if "mse_e" in entry.get("tight", {}):
        means["mse_e_tight"] = entry["tight"]["mse_e"]["mean"]
    return {"means": means}


def collect(out: Path, names: list[str], carried: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(results by experiment, per-trajectory data for the figures)."""
    results: dict[str, Any] = {}
    per_trajectory: dict[str, Any] = {}
    for name in names:
        experiment = EXPERIMENTS[name]
        if name == "table3":
            results[name] = _mast_results(out)
            continue
        if name == "stiffness":
            table: dict[str, Any] = {}
            boxes: dict[str, Any] = {}
            for model in MODEL_ORDER:
                for setting in experiment.settings:
                    mass = dict(setting.parameters)["m2"]
                    entry = _entry(out, setting, model, carried)
                    if entry is None:
                        continue
                    table.setdefault(model, {})[f"{mass:g}"] = entry
                    boxes.setdefault(model, {})[mass] = _carried_means(entry) if entry.get("carried") else _box_values(_run_dir(out, setting, model))
            for setting in experiment.settings:
                if boxes and _floor_entry(out, setting) is not None:
                    boxes.setdefault(FLOOR, {})[dict(setting.parameters)["m2"]] = _box_values(_floor_directory(out, setting))
            results[name] = table
            per_trajectory[name] = boxes
        else:
            (setting,) = experiment.settings
            table = {}
            for model in MODEL_ORDER:
                entry = _entry(out, setting, model, carried)
                if entry is None:
                    continue
                reported = _paper_entry(name, model)
                if reported:
                    entry["paper"] = reported
                table[model] = entry
            results[name] = table
    return results, per_trajectory


def _figures(out: Path, names: list[str], per_trajectory: dict[str, Any], tables: dict[str, Any]) -> dict[str, list[str]]:
    """Draw each experiment's figures from its runs' files. A table whose methods include a carried
    one keeps the figures already on disk (drawn when that run's curves existed) rather than
    redrawing them without it."""
    from mdann.data import load_dataset

    written: dict[str, list[str]] = {}
    directory = out / "figures"
    for name in names:
        experiment = EXPERIMENTS[name]
        files = []
        if name == "table3":
            written[name] = sorted(path.name for path in directory.glob("table3_*.png"))
            continue
        if name == "stiffness":
            if per_trajectory.get(name):
                path = directory / "stiffness_boxplot.png"
                figures.stiffness_figure(per_trajectory[name], path, title=experiment.title + " (per-trajectory errors, 15 s)")
                files.append(path.name)
        elif any(entry.get("carried") for entry in tables.get(name, {}).values()):
            files += [file for file in (f"{name}_trajectories.png", f"{name}_accumulated_error.png") if (directory / file).exists()]
        else:
            (setting,) = experiment.settings
            curves = {}
            for model in MODEL_ORDER:
                path = _run_dir(out, setting, model) / "curves.npz"
                if path.exists():
                    with np.load(path) as archive:
                        curves[model] = {key: archive[key] for key in archive.files}
            if curves:
                truth = load_dataset(out / "data" / setting.key).test
                path = directory / f"{name}_trajectories.png"
                figures.trajectory_figure(
                    truth.t, truth.q[0], {m: c["example_q"] for m, c in curves.items()}, path,
                    title=f"{experiment.title}: test trajectory 1",
                )
                files.append(path.name)
                floor_curves = _floor_directory(out, setting) / "curves.npz"
                if floor_curves.exists():
                    with np.load(floor_curves) as archive:
                        curves[FLOOR] = {key: archive[key] for key in archive.files}
                path = directory / f"{name}_accumulated_error.png"
                figures.accumulated_error_figure(curves, path, title=f"{experiment.title}: mean over test trajectories")
                files.append(path.name)
        written[name] = files
    return written


def _value(stats: dict[str, float] | None, mark: str = "") -> str:
    if not stats or stats.get("mean") is None:
        return "—"
    return f"{stats['mean']:.3e} ± {stats['std']:.2e}{mark}"


def _carried_note(entries: list[dict[str, Any]], source: str | None) -> list[str]:
    """The footnote of a section where any of ``entries`` is carried."""
    if not any(entry.get("carried") for entry in entries):
        return []
    return [f"† Carried ({CARRIED_FILE}) from {source}: the summary of a finished run whose directory was lost; "
            "its per-trajectory values and curves were not kept (the box plot marks its mean with a diamond; a table's "
            "figures are those drawn when its curves existed).", ""]


def _ratio(ours: dict[str, float] | None, theirs: dict[str, float] | None) -> str:
    if not ours or not theirs or ours.get("mean") is None or not theirs["mean"]:
        return "—"
    return f"{ours['mean'] / theirs['mean']:.2g}×"


def _tight_heading(entries: list[dict[str, Any]]) -> str:
    integrator = next(entry["tight"].get("integrator", "a tighter solver") for entry in entries)
    return f"Evaluated again with {integrator} (not SPEC's solver; the paper preset only), mean ± std over test trajectories:"


def _tight_table(table: dict[str, Any], floor: dict[str, Any]) -> list[str]:
    """The methods' and the exact dynamics' errors with the tight evaluation solver, where evaluated."""
    rows = [(_label(m, table[m]), table[m]) for m in MODEL_ORDER if "tight" in table.get(m, {})]
    if "tight" in floor:
        rows.append((figures.LABELS[FLOOR], floor))
    if not rows:
        return []
    lines = ["", _tight_heading([entry for _, entry in rows]), "",
             "| method | MSE_q (m²) | MSE_E (J²) | MSE_q first 5 s | MSE_E first 5 s | RK4 fallbacks / failed |", "|---|---|---|---|---|---|"]
    for label, entry in rows:
        tight = entry["tight"]
        lines.append(f"| {label} | " + " | ".join(_value(tight.get(k)) for k in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s"))
                     + f" | {tight.get('fallback_rollouts', 0)} / {tight.get('failed_rollouts', 0)} |")
    return lines


FLOOR_NOTE = (
    "The last row is the exact dynamics (true mass matrix and potential) rolled out by the same evaluation "
    "integrator as the methods: the error the integrator alone leaves. An entry near it measures the evaluation "
    "solver more than the method (errors of a model and of the solver can also partly cancel)."
)


def carried_mark(entry: dict[str, Any]) -> str:
    """The mark of a carried entry in a table (empty for any other)."""
    return CARRIED_MARK if entry.get("carried") else ""


def _label(model: str, entry: dict[str, Any]) -> str:
    return figures.LABELS[model] + carried_mark(entry)


def _experiment_section(
    name: str, table: dict[str, Any], files: list[str], seeds: int, waiting: dict[str, Any], floor: dict[str, Any],
    carried_source: str | None = None,
) -> list[str]:
    """One experiment's section of ``report.md``; ``waiting`` holds the status of its cells without
    metrics, ``floor`` the exact dynamics' entry (for ``stiffness`` by m2), ``carried_source`` where
    its carried entries (marked †) come from."""
    experiment = EXPERIMENTS[name]
    lines = [f"## {experiment.title}", ""]
    if name == "table3":
        lines += [
            "| n | control | max height (m) | paper | deployment time (s) | max speed error (m/s) | paper | max abs Φ "
            "| paper (constraint error) | max abs Φ̇ | max abs Φ̈ | max abs u − exact (N) | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for units, entry in table.items():
            reported = entry.get("paper", {})
            for control in ("exact", "learned"):
                row = entry.get(control)
                if row is None:
                    continue
                difference = row.get("max_abs_u_difference_to_exact", row.get("max_abs_u_error_closed_form"))
                lines.append(
                    f"| {units} | {control} | {row['max_height']:.6f} | {reported.get('max_height', '—')} "
                    f"| {row['deployment_time']:.6f} | {row['max_speed_error']:.2e} | {reported.get('speed_error', '—')} "
                    f"| {row['max_constraint_error']:.2e} | {reported.get('constraint_error', '—')} "
                    f"| {row['max_velocity_constraint_error']:.2e} | {row['max_acceleration_constraint_error']:.2e} "
                    f"| {'—' if difference is None else f'{difference:.2e}'} | {row['wall_seconds'] + row.get('training_seconds', 0.0):.1f} |"
                )
        for units, statuses in waiting.items():
            for control, status in statuses.items():
                lines.append(f"| {units} | {control} | {status} |" + " |" * 11)
        lines += [
            "",
            "Exact: inverse dynamics with the driving constraint (u from its multiplier; the last column compares it "
            "with the closed form of MAST.md §5). Learned: u_θ(t), a multiscale network trained through the DAE by "
            "Adam then L-BFGS, deployed forward without the driving constraint (the last column compares it with the "
            "exact u). Violations are max-abs over all 19n + 10 rows. The paper's deployment time for n = 5 (15.88 s) "
            "does not follow from its stated geometry (MAST.md §6); ours is the analytic 14.2256 s.",
            "",
        ]
    elif name == "stiffness":
        masses = sorted({float(m) for by_mass in table.values() for m in by_mass})
        for key, label in (("mse_e", "MSE_E (J², 15 s)"), ("mse_q", "MSE_q (m², 15 s)"), ("mse_q_5s", "MSE_q (m², first 5 s)")):
            lines += [f"{label}, mean ± std over test trajectories:", ""]
            lines.append("| m2 | " + " | ".join(figures.LABELS[m] for m in MODEL_ORDER if m in table) + f" | {figures.LABELS[FLOOR]} |")
            lines.append("|---" * (2 + sum(m in table for m in MODEL_ORDER)) + "|")
            for mass in masses:
                cells = [_value((entry := table[m].get(f"{mass:g}", {})).get(key), carried_mark(entry)) for m in MODEL_ORDER if m in table]
                lines.append(f"| {mass:g} | " + " | ".join(cells) + f" | {_value(floor.get(f'{mass:g}', {}).get(key))} |")
            lines.append("")
        lines += [FLOOR_NOTE.replace("The last row", "The last column"), ""]
        tight_entries = [by_mass[f"{mass:g}"] for by_mass in [*table.values(), floor] for mass in masses if "tight" in by_mass.get(f"{mass:g}", {})]
        if tight_entries:
            lines += [_tight_heading(tight_entries).replace("mean ± std", "MSE_E (J², 15 s), mean ± std"), ""]
            lines.append("| m2 | " + " | ".join(figures.LABELS[m] for m in MODEL_ORDER if m in table) + f" | {figures.LABELS[FLOOR]} |")
            lines.append("|---" * (2 + sum(m in table for m in MODEL_ORDER)) + "|")
            for mass in masses:
                cells = [_value((entry := table[m].get(f"{mass:g}", {})).get("tight", {}).get("mse_e"), carried_mark(entry))
                         for m in MODEL_ORDER if m in table]
                cells.append(_value(floor.get(f"{mass:g}", {}).get("tight", {}).get("mse_e")))
                lines.append(f"| {mass:g} | " + " | ".join(cells) + " |")
            lines.append("")
        missing = [f"- {figures.LABELS[m]}, m2 = {pending_summary(waiting[m])}" for m in MODEL_ORDER if m in waiting]
        if missing:
            lines += ["Not yet in these tables:", "", *missing, ""]
        lines += _carried_note([entry for by_mass in table.values() for entry in by_mass.values()], carried_source)
        lines += [f"Paper: {paper.STIFFNESS_CLAIMS}", ""]
    else:
        lines += [
            "| method | MSE_q (m²) ours | paper | ours / paper | MSE_E (J²) ours | paper | ours / paper "
            "| MSE_q first 5 s | MSE_E first 5 s | max abs Φ | RK4 fallbacks / failed | training s/step: median / mean |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for model in MODEL_ORDER:
            entry = table.get(model)
            if entry is None:
                lines.append(f"| {figures.LABELS[model]} | {waiting.get(model, 'not run')} | | | | | | | | | | |")
                continue
            reported = entry.get("paper", {})
            violation = entry.get("max_constraint_violation")
            lines.append(
                f"| {_label(model, entry)} | {_value(entry.get('mse_q'))} | {_value(reported.get('mse_q'))} "
                f"| {_ratio(entry.get('mse_q'), reported.get('mse_q'))} | {_value(entry.get('mse_e'))} "
                f"| {_value(reported.get('mse_e'))} | {_ratio(entry.get('mse_e'), reported.get('mse_e'))} "
                f"| {_value(entry.get('mse_q_5s'))} | {_value(entry.get('mse_e_5s'))} "
                f"| {'—' if model in ('node', 'mechanics-nn') or violation is None else f'{violation:.1e}'} "
                f"| {entry.get('fallback_rollouts', 0)} / {entry.get('failed_rollouts', 0)} "
                f"| {_step_times(entry)} |"
            )
        if floor:
            lines.append(
                f"| {figures.LABELS[FLOOR]} | {_value(floor.get('mse_q'))} | | | {_value(floor.get('mse_e'))} | | "
                f"| {_value(floor.get('mse_q_5s'))} | {_value(floor.get('mse_e_5s'))} | {floor.get('max_constraint_violation', 0):.1e} "
                f"| {floor.get('fallback_rollouts', 0)} / {floor.get('failed_rollouts', 0)} | |"
            )
            lines += ["", FLOOR_NOTE]
        lines += _tight_table(table, floor)
        lines.append("")
        lines += _carried_note(list(table.values()), carried_source)
        if seeds > 1:
            lines += ["Across seeds (mean ± std of the per-seed trajectory means):", "",
                      "| method | MSE_q | MSE_E | MSE_q first 5 s | MSE_E first 5 s |", "|---|---|---|---|---|"]
            for model in MODEL_ORDER:
                entry = table.get(model, {})
                if "mse_q_across_seeds" in entry:
                    lines.append(
                        f"| {figures.LABELS[model]} | " + " | ".join(_value(entry.get(f"{k}_across_seeds")) for k in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s")) + " |"
                    )
            lines.append("")
    lines += [f"![{file}](figures/{file})" for file in files]
    return lines + [""]


def _step_times(entry: dict[str, Any]) -> str:
    median, mean = entry.get("train_median_seconds_per_step"), entry.get("train_seconds_per_step")
    return " / ".join("—" if value is None else f"{value:.3f}" for value in (median, mean))


def _wall_time(seconds: float) -> str:
    hours, rest = divmod(round(seconds), 3600)
    return f"{seconds:.0f} s ({hours} h {rest // 60} min)" if hours else f"{seconds:.0f} s"


def _interrupted(sittings: list[dict[str, Any]]) -> str:
    count = sum(bool(sitting.get("interrupted")) for sitting in sittings)
    return f", {count} of them interrupted and resumed" if count else ""


def _code_revisions(sittings: list[dict[str, Any]]) -> str:
    """The git commits of mdann's source over the sittings, in order, with the sittings of each
    (a sitting recorded before commits were, or run from outside a checkout, counts as unknown)."""
    if not sittings:
        return "no sitting recorded"
    runs: list[tuple[str, list[int]]] = []
    for number, sitting in enumerate(sittings, start=1):
        commit = sitting.get("mdann_commit") or "unknown"
        if runs and runs[-1][0] == commit:
            runs[-1][1].append(number)
        else:
            runs.append((commit, [number]))

    def span(numbers: list[int]) -> str:
        return f"sitting {numbers[0]}" if len(numbers) == 1 else f"sittings {numbers[0]}–{numbers[-1]}"
    return "mdann commit " + ", ".join(f"{commit} ({span(numbers)})" for commit, numbers in runs)


def markdown(results: dict[str, Any], names: list[str], context: dict[str, Any], written: dict[str, list[str]], notes: str | None) -> str:
    preset = context["preset"]
    sittings = context["sittings"]
    lines = [
        "# mdann reproduction of Huang & Ding (2024)",
        "",
        f"Preset **{preset['name']}**: {preset['description']}.  ",
        f"Command: `{context.get('command') or 'mdann reproduce'}`  ",
        f"Wall time: {_wall_time(context['wall_seconds'])} over {len(sittings)} sitting(s){_interrupted(sittings)} "
        f"(a sitting that found everything on disk only rebuilds the report).  ",
        f"Machine: {context['machine']['platform']}, {context['machine']['cpus']} CPU cores.  ",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in results["versions"].items() if k != "mdann_commit") + ".  ",
        f"Code: {_code_revisions(sittings)}.",
        "",
        "## Protocol",
        "",
        f"- Data: {preset['n_train']} training trajectories of 5 s and {preset['n_test']} test trajectories of "
        f"{preset['t_test']:g} s, Δt = 0.01 s; ground truth Dopri8 at rtol 1e-10 / atol 1e-12 (float64); seeds train 0, test 2.",
        f"- Training: {preset['steps']} AdamW steps (lr 3e-3, cosine to 0, weight decay 1e-4, clip 1) of "
        f"{preset['batch']} windows of 5 samples; MSE on (q, v) scaled by their training std; float32; "
        f"{context['seeds']} model seed(s).",
        "- Training integrator per setting, chosen by the integrator floor (true dynamics through it, scaled MSE per window):",
    ]
    for key, record in context["integrators"].items():
        floor = record["floor"]
        lines.append(f"  - {key}: {floor['integrator']} (floor mean {floor['mean']:.1e}, worst window {floor['max']:.1e})")
    lines += [
        "- Evaluation: every test trajectory rolled out from its true initial state with dopri5 (rtol 1e-6, atol 1e-9) "
        "in float64; MSE_q = mean over time (t > 0), bodies and axes of the squared position error; MSE_E = mean over time "
        "of the squared error of the *true* energy; ± is the std over test trajectories (SPEC A18).",
        "- Training s/step: the median over its logged 10-step intervals, and the mean (its wall time over all sittings, "
        "from its history, divided by its steps; it includes compilation and any time the run was paused), on whatever else "
        "the machine was doing (two trainings at once, one per core); a record of this run, not a benchmark "
        "(benchmarks/ has those).",
        "",
    ]
    for name in names:
        lines += _experiment_section(
            name, results.get(name, {}), written.get(name, []), context["seeds"], results["pending"].get(name, {}),
            results["evaluation_floor"].get(name, {}), results.get("carried_from"),
        )
    if notes:
        lines += ["## Discussion", "", notes.strip(), ""]
    return "\n".join(lines)


def write_outputs(out: Path, names: list[str], context: dict[str, Any]) -> dict[str, Any]:
    """Write ``results.json``, ``report.md`` and ``figures/`` into ``out``; return the results."""
    from mdann.data import _versions

    carried = read_carried(out)
    tables, per_trajectory = collect(out, names, carried)
    sittings = context["sittings"]
    waiting = pending(out, names, context["preset"], sittings[-1].get("failures", []) if sittings else [], carried)
    results: dict[str, Any] = {
        "preset": context["preset"]["name"],
        "preset_settings": context["preset"],
        "seeds": context["seeds"],
        "command": context.get("command"),
        "wall_seconds": context["wall_seconds"],
        "machine": context["machine"],
        "versions": _versions(),
        **tables,
        "pending": waiting,
        "evaluation_floor": evaluation_floors(out, names),
    }
    if carried["cells"]:
        results["carried_from"] = carried["source"]
    written = _figures(out, names, per_trajectory, tables)
    notes_path = out / NOTES_FILE
    notes = notes_path.read_text() if notes_path.exists() else None
    _io.atomic_write_json(out / "results.json", results)
    _io.atomic_write_bytes(out / "report.md", markdown(results, names, context, written, notes).encode())
    return results
