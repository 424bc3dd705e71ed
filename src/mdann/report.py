"""``report.md``, ``results.json`` and the figures of a reproduction directory, from the metrics
the runs left on disk (so a report can be rebuilt at any time without recomputing anything). Each
experiment collects, draws and renders its own section (:mod:`mdann.experiments`); this module
assembles them with the protocol, the sittings and the notes."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from mdann import _io, claims
from mdann.config import short_number, training_defaults
from mdann.experiments import EXPERIMENTS
from mdann.runs import Layout, Setting, read_carried, stop_reason, unevaluated_seeds


def collect(layout: Layout, names: list[str], carried: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(results by experiment, per-trajectory data for the figures by experiment)."""
    results: dict[str, Any] = {}
    per_trajectory: dict[str, Any] = {}
    for name in names:
        results[name], per_trajectory[name] = EXPERIMENTS[name].collect(layout, carried)
    return results, per_trajectory


def pending(
    layout: Layout, names: list[str], preset: dict[str, Any], failures: list[str], carried: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The status of every cell that has no result yet, by experiment, shaped like its results
    (empty once the reproduction is complete)."""
    cells = {name: EXPERIMENTS[name].pending(layout, preset, failures, carried) for name in names}
    return {name: statuses for name, statuses in cells.items() if statuses}


def evaluation_floors(layout: Layout, names: list[str]) -> dict[str, Any]:
    """The exact dynamics through the evaluation integrator, by experiment: the error the solver
    alone leaves in every method's entry."""
    floors = {name: EXPERIMENTS[name].floor(layout) for name in names}
    return {name: entry for name, entry in floors.items() if entry}


def regenerated_datasets(layout: Layout, names: list[str]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{setting: {split: {"deviation", "beyond_tolerance"}}}`` of the datasets whose arrays were
    generated again with other hashes than their sidecars record (another processor; see
    :func:`mdann.data.ensure_dataset`): how far the arrays scored on lie from the recorded ones."""
    found: dict[str, dict[str, dict[str, Any]]] = {}
    for setting in dict.fromkeys(s for name in names for s in EXPERIMENTS[name].settings):
        sidecar = _io.read_json_or_none(layout.data(setting) / "dataset.json") or {}
        for split, entry in sidecar.get("splits", {}).items():
            again = entry.get("regenerated") if isinstance(entry, dict) else None
            if isinstance(again, dict) and "deviation" in again:
                found.setdefault(setting.key, {})[split] = {"deviation": again["deviation"], "beyond_tolerance": "beyond_tolerance" in again}
    return found


def _trained_cells(names: list[str]) -> list[tuple[Setting, str]]:
    """``(setting, method)`` of every training the experiments ``names`` run, each once (a setting
    shared by experiments, such as the ablation's and Table 2's, is read once)."""
    return list(dict.fromkeys((s, m) for name in names for s in EXPERIMENTS[name].settings for m in EXPERIMENTS[name].trained_methods()))


def failed_trainings(layout: Layout, names: list[str], seeds: int) -> dict[str, dict[str, str]]:
    """``{setting: {run: reason}}`` of the trainings of every seed that numerical faults stopped for
    good (:func:`mdann.runs.stop_reason`): their cells report the seeds that did train."""
    found: dict[str, dict[str, str]] = {}
    for (setting, method), seed in itertools.product(_trained_cells(names), range(seeds)):
        run = layout.run(setting, method, seed)
        reason = stop_reason(run / "history.jsonl")
        if reason is not None:
            found.setdefault(setting.key, {})[run.name] = reason
    return found


def _failed_trainings_line(failed: dict[str, dict[str, str]]) -> list[str]:
    if not failed:
        return []
    cells = "; ".join(f"{key} {run} ({reason})" for key, runs in failed.items() for run, reason in runs.items())
    return [f"- Trainings that failed: {cells}. A failed training does not resume with the same options; the across-seed "
            "summaries count the seeds that trained."]


def unevaluated_trainings(layout: Layout, names: list[str], seeds: int, steps: int, failures: list[str]) -> dict[str, dict[str, str]]:
    """``{setting: {run: status}}`` of the seeds that cells with some evaluated seed still lack
    (:func:`mdann.runs.unevaluated_seeds`): what their across-seed summaries wait for."""
    found: dict[str, dict[str, str]] = {}
    for setting, method in _trained_cells(names):
        for seed, status in unevaluated_seeds(layout, setting, method, seeds, steps, failures).items():
            found.setdefault(setting.key, {})[layout.run(setting, method, seed).name] = status
    return found


def _unevaluated_trainings_line(unevaluated: dict[str, dict[str, str]]) -> list[str]:
    if not unevaluated:
        return []
    cells = "; ".join(f"{key} " + ", ".join(f"{run} ({status})" for run, status in runs.items()) for key, runs in unevaluated.items())
    return [f"- Seeds not yet evaluated, of cells that have others (their across-seed summaries count the evaluated ones): {cells}."]


def _holds_carried(value: Any) -> bool:
    """Whether any results entry within ``value`` (nested dicts and lists) is carried: a carried
    record whose cells have all been trained again gives the report no † to explain."""
    if isinstance(value, dict):
        return value.get("carried") is True or any(_holds_carried(item) for item in value.values())
    return isinstance(value, list) and any(_holds_carried(item) for item in value)


def incomplete_trainings_lines(results: dict[str, Any]) -> list[str]:
    """The report's bullets on trainings that failed and seeds not yet evaluated (empty when neither):
    what a reproduction still lacks beyond the cells its tables list as not yet run."""
    return (_failed_trainings_line(results.get("failed_trainings", {}))
            + _unevaluated_trainings_line(results.get("unevaluated_trainings", {})))


def _regeneration_line(regenerated: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    if not regenerated:
        return []
    from mdann.data import REGENERATION_TOLERANCE

    beyond = f" (beyond the {short_number(REGENERATION_TOLERANCE)} tolerance, accepted)"
    cells = "; ".join(
        f"{key} " + ", ".join(f"{split} {entry['deviation']:.1e}" + (beyond if entry["beyond_tolerance"] else "")
                              for split, entry in splits.items())
        for key, splits in regenerated.items()
    )
    return [f"- Ground truth generated again on another processor than the one that recorded it, largest deviation from the "
            f"recorded arrays, as its sidecar measured it: {cells}. Runs are scored on the arrays present when they were evaluated."]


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


def _machine_line(machine: dict[str, Any]) -> str:
    """The report's machine: platform, processor model and vector instruction sets (when recorded), cores."""
    parts = [machine["platform"]]
    if machine.get("cpu"):
        parts.append(machine["cpu"] + (f" ({', '.join(machine['simd'])})" if machine.get("simd") else ""))
    return ", ".join(parts + [f"{machine['cpus']} CPU cores"])


def markdown(results: dict[str, Any], names: list[str], context: dict[str, Any], written: dict[str, list[str]], notes: str | None) -> str:
    from mdann.metrics import EVALUATION_INTEGRATOR as E

    D = training_defaults()  # what reproduce's trainings use beside the preset's budget
    preset = context["preset"]
    sittings = context["sittings"]
    lines = [
        "# mdann reproduction of Huang & Ding (2024)",
        "",
        f"Preset **{preset['name']}**: {preset['description']}.  ",
        f"Command: `{context.get('command') or 'mdann reproduce'}`  ",
        f"Wall time: {_wall_time(context['wall_seconds'])} over {len(sittings)} sitting(s){_interrupted(sittings)} "
        f"(a sitting that found everything on disk only rebuilds the report).  ",
        f"Machine: {_machine_line(context['machine'])}.  ",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in results["versions"].items() if k != "mdann_commit") + ".  ",
        f"Code: {_code_revisions(sittings)}.",
        "",
        "## Protocol",
        "",
        f"- Data: {preset['n_train']} training trajectories of 5 s and {preset['n_test']} test trajectories of "
        f"{preset['t_test']:g} s, Δt = 0.01 s; ground truth Dopri8 at rtol 1e-10 / atol 1e-12 (float64); seeds train 0, test 2.",
        f"- Training: {preset['steps']} AdamW steps (lr {short_number(D['lr'])}, cosine to 0, weight decay "
        f"{short_number(D['weight_decay'])}, clip {D['clip']:g}) of {preset['batch']} windows of {D['window']} samples; MSE on "
        f"(q, v) scaled by their training std; {D['dtype']}; "
        f"{context['seeds']} model seed(s).",
        "- Training integrator per setting, chosen by the integrator floor (true dynamics through it, scaled MSE per window):",
    ]
    for key, record in context["integrators"].items():
        floor = record["floor"]
        lines.append(f"  - {key}: {floor['integrator']} (floor mean {floor['mean']:.1e}, worst window {floor['max']:.1e})")
    lines += _regeneration_line(results.get("regenerated_datasets", {}))
    lines += incomplete_trainings_lines(results)
    lines += [
        f"- Evaluation: every test trajectory rolled out from its true initial state with {E.method} (rtol {short_number(E.rtol)}, "
        f"atol {short_number(E.atol)}) "
        "in float64; MSE_q = mean over time (t > 0), bodies and axes of the squared position error; MSE_E = mean over time "
        "of the squared error of the *true* energy; ± is the std over test trajectories (our reading of the paper's ±).",
        "- Training s/step: the median over its logged 10-step intervals, and the mean (its wall time over all sittings, "
        "from its history, divided by its steps; it includes compilation and any time the run was paused), on whatever else "
        "the machine was doing (two trainings at once, one per core); a record of this run, not a benchmark "
        "(benchmarks/ has those).",
        "",
    ]
    for name in names:
        lines += EXPERIMENTS[name].markdown(
            results.get(name, {}), written.get(name, []), context["seeds"], results["pending"].get(name, {}),
            results["evaluation_floor"].get(name, {}), results.get("carried_from"),
        )
    if results.get("claims"):
        lines += claims.markdown([claims.Claim(**row) for row in results["claims"]])
    if notes:
        lines += ["## Discussion", "", notes.strip(), ""]
    return "\n".join(lines)


def write_outputs(out: Path, names: list[str], context: dict[str, Any]) -> dict[str, Any]:
    """Write ``results.json``, ``report.md`` and ``figures/`` into ``out``; return the results."""
    from mdann.provenance import versions

    layout = Layout(Path(out))
    carried = read_carried(layout)
    tables, per_trajectory = collect(layout, names, carried)
    sittings = context["sittings"]
    failures = sittings[-1].get("failures", []) if sittings else []
    waiting = pending(layout, names, context["preset"], failures, carried)
    results: dict[str, Any] = {
        "preset": context["preset"]["name"],
        "preset_settings": context["preset"],
        "seeds": context["seeds"],
        "command": context.get("command"),
        "wall_seconds": context["wall_seconds"],
        "machine": context["machine"],
        "versions": versions(),
        **tables,
        "pending": waiting,
        "evaluation_floor": evaluation_floors(layout, names),
        "regenerated_datasets": regenerated_datasets(layout, names),
        "failed_trainings": failed_trainings(layout, names, context["seeds"]),
        "unevaluated_trainings": unevaluated_trainings(layout, names, context["seeds"], context["preset"]["steps"], failures),
    }
    if _holds_carried(tables):
        results["carried_from"] = carried["source"]
    results["claims"] = [claim.to_json() for claim in claims.evaluate_claims(results, names)]
    written = {name: EXPERIMENTS[name].draw_figures(layout, tables[name], per_trajectory[name]) for name in names}
    notes = layout.notes.read_text() if layout.notes.exists() else None
    _io.atomic_write_json(layout.results, results)
    _io.atomic_write_bytes(layout.report, markdown(results, names, context, written, notes).encode())
    return results
