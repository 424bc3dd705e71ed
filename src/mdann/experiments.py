"""The experiments of a reproduction as objects: each owns its settings (the datasets it trains every
method on), how its results are collected from a reproduction directory, what is still pending,
its figures, its section of ``report.md`` and its console table. The paper's Tables 1–3 and the
stiffness sweep are instances (:data:`EXPERIMENTS`); a new table or sweep is a new instance.

Three kinds: :class:`MethodTable` (every method on one setting), :class:`ParameterSweep` (every
method on a system at several values of one parameter), :class:`MastDeployment` (the scissor mast).
This floor imports no JAX (``mdann --help`` lists the presets and experiments); the runner and the
report build on it.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

from mdann import _io, paper
from mdann.catalog import EXTRA_EVALUATIONS, LABELS, MODEL_NAMES, PRIMARY_EVALUATION
from mdann.errors import ConfigurationError
from mdann.runs import (
    CARRIED_FILE,
    FLOOR,
    MODEL_FILE,
    Layout,
    Setting,
    box_values,
    carried_entry,
    carried_mark,
    carried_means,
    failure_status,
    floor_entry,
    has_metrics,
    mast_results,
    paper_entry,
    pending_summary,
    run_entry,
    run_status,
    training_losses,
)

MODEL_ORDER = MODEL_NAMES  # the order of the tables' rows
STIFFNESS_MASSES = (100.0, 200.0, 300.0, 400.0)
FIGURE_SEED = 0  # the seed whose runs the trajectory, error-curve, sweep and loss figures draw; tables and claims use every seed
NOISE = "noise"  # a sweep over this parameter varies the training data's noise, not the system
NOISE_LEVELS = (0.0, 0.001, 0.01, 0.03)  # σ of the noise study, in m and m/s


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
    evaluations: tuple[str, ...] = (PRIMARY_EVALUATION,)  # how every run and the exact dynamics are scored (catalog.EVALUATION_NAMES)


PRESETS = {
    "smoke": Preset(
        "smoke", "pipeline check: 10 training / 5 test trajectories, 20 steps of 50 windows", 10, 5, 20, batch=50,
        mast_units=(1, 2), learned_mast_units=(), control_steps=(10, 10),  # learned control: tests/test_mast.py
    ),
    "quick": Preset("quick", "the paper's data, 400 optimizer steps (minutes per experiment)", 100, 100, 400, control_steps=(300, 800)),
    "paper": Preset(
        "paper", "the full paper protocol: 100 / 100 trajectories, 8000 steps of 200 windows", 100, 100, 8000, evaluations=("spec", "tight"),
        learned_mast_units=(5, 10, 15),
    ),
}


# --------------------------------------------------------------------------------------------------
# Formatting shared by the sections


def _value(stats: dict[str, float] | None, mark: str = "") -> str:
    if not stats or stats.get("mean") is None:
        return "—"
    return f"{stats['mean']:.3e} ± {stats['std']:.2e}{mark}"


def _seed_cell(entry: dict[str, Any], key: str, mark: str = "") -> str:
    """``mean ± std (seeds)`` of ``key`` across the seeds of a cell; a cell of one seed has its mean and ``(1)``
    (no spread across one seed), a cell of none ``—``."""
    summary = entry.get(f"{key}_across_seeds")
    if summary is not None:
        return f"{_value(summary)} ({len(entry.get('seeds', []))})"
    single = entry.get(key)
    return "—" if not single or single.get("mean") is None else f"{single['mean']:.3e} (1){mark}"


def _cell(stats: dict[str, Any] | None) -> str:
    """A console table's ``mean ± std``."""
    return "—" if not stats or stats.get("mean") is None else f"{stats['mean']:.2e} ± {stats['std']:.1e}"


def _carried_note(entries: list[dict[str, Any]], source: str | None) -> list[str]:
    """The footnote of a section where any of ``entries`` is carried."""
    if not any(entry.get("carried") for entry in entries):
        return []
    return [f"† Carried ({CARRIED_FILE}) from {source}: the summary of a finished run whose directory was lost; "
            "its per-trajectory values and curves were not kept (a sweep's figure then shows every cell as a mean with its 95 % interval; a table's "
            "figures are those drawn when its curves existed).", ""]


def _ratio(ours: dict[str, float] | None, theirs: dict[str, float] | None) -> str:
    if not ours or not theirs or ours.get("mean") is None or not theirs["mean"]:
        return "—"
    return f"{ours['mean'] / theirs['mean']:.2g}×"


def _evaluation_heading(name: str, entries: list[dict[str, Any]]) -> str:
    """The heading of the tables of the extra evaluation ``name`` over ``entries`` (which hold it)."""
    integrator = next(entry[name].get("integrator", f"the {name} solver") for entry in entries)
    return f"Evaluated again with {integrator} (not the protocol's solver; the paper preset only), mean ± std over test trajectories:"


def _label(model: str, entry: dict[str, Any]) -> str:
    return LABELS[model] + carried_mark(entry)


def _extra_evaluation_tables(table: dict[str, Any], floor: dict[str, Any]) -> list[str]:
    """For each evaluation beside the protocol's (:data:`mdann.catalog.EXTRA_EVALUATIONS`), the methods' and
    the exact dynamics' errors with it, where evaluated."""
    lines: list[str] = []
    for name in EXTRA_EVALUATIONS:
        rows = [(_label(m, table[m]), table[m]) for m in MODEL_ORDER if name in table.get(m, {})]
        if name in floor:
            rows.append((LABELS[FLOOR], floor))
        if not rows:
            continue
        lines += ["", _evaluation_heading(name, [entry for _, entry in rows]), "",
                  "| method | MSE_q (m²) | MSE_E (J²) | MSE_q first 5 s | MSE_E first 5 s | RK4 fallbacks / failed |", "|---|---|---|---|---|---|"]
        for label, entry in rows:
            other = entry[name]
            lines.append(f"| {label} | " + " | ".join(_value(other.get(k)) for k in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s"))
                         + f" | {other.get('fallback_rollouts', 0)} / {other.get('failed_rollouts', 0)} |")
    return lines


FLOOR_NOTE = (
    "The last row is the exact dynamics (true mass matrix and potential) rolled out by the same evaluation "
    "integrator as the methods: the error the integrator alone leaves. An entry near it measures the evaluation "
    "solver more than the method (errors of a model and of the solver can also partly cancel)."
)


def _step_times(entry: dict[str, Any]) -> str:
    median, mean = entry.get("train_median_seconds_per_step"), entry.get("train_seconds_per_step")
    return " / ".join("—" if value is None else f"{value:.3f}" for value in (median, mean))


def _curves(path) -> dict[str, Any] | None:
    """The arrays of a run's ``curves.npz`` (None without one)."""
    if not path.exists():
        return None
    import numpy as np

    with np.load(path) as archive:
        return {key: archive[key] for key in archive.files}


def _setting_key(setting: Setting) -> str:
    return setting.key


# --------------------------------------------------------------------------------------------------
# The experiments


@dataclasses.dataclass(frozen=True)
class AbstractExperiment(abc.ABC):
    """One table or figure of a reproduction. ``settings`` are the datasets every method is trained
    on; the methods return plain data shaped as in ``results.json``."""

    name: str
    title: str
    deploys_mast: ClassVar[bool] = False

    def reported_methods(self) -> tuple[str, ...]:
        """The methods this experiment trains and reports: all four, unless it names fewer."""
        return MODEL_ORDER

    def trained_methods(self) -> tuple[str, ...]:
        """The methods a reproduction of this experiment trains on its settings: those it reports and
        those it sets them beside."""
        return self.reported_methods()

    @property
    @abc.abstractmethod
    def settings(self) -> tuple[Setting, ...]:
        """The settings whose datasets this experiment trains every method on (none for the mast)."""

    @abc.abstractmethod
    def collect(self, layout: Layout, carried: dict[str, Any] | None) -> tuple[dict[str, Any], Any]:
        """``(table, per-trajectory data for the figures or None)`` from what ``layout`` holds."""

    @abc.abstractmethod
    def floor(self, layout: Layout) -> dict[str, Any] | None:
        """The exact dynamics' entry (scored like a model by the evaluation solver), None before it exists."""

    @abc.abstractmethod
    def pending(self, layout: Layout, preset: dict[str, Any], failures: list[str], carried: dict[str, Any] | None) -> dict[str, Any]:
        """The status of every cell without a result, shaped like the table; empty once complete."""

    @abc.abstractmethod
    def draw_figures(self, layout: Layout, table: dict[str, Any], per_trajectory: Any) -> list[str]:
        """Draw this experiment's figures into ``layout.figures``; the file names, in order."""

    @abc.abstractmethod
    def markdown(self, table: dict[str, Any], files: list[str], seeds: int, waiting: dict[str, Any], floor: dict[str, Any],
                 carried_source: str | None) -> list[str]:
        """This experiment's section of ``report.md``."""

    @abc.abstractmethod
    def console(self, results: dict[str, Any]) -> list[str]:
        """The table that ``mdann reproduce`` prints, from ``results.json``'s contents."""

    def _draw_training_losses(self, layout: Layout, panels: dict[str, Setting]) -> list[str]:
        """``{name}_training_loss.png``: every trained method's loss curve, one panel per setting of
        ``panels`` (its title -> setting), a training still without its model file marked unfinished;
        nothing when no run has a history."""
        histories = {
            title: {model: losses for model in MODEL_ORDER if (losses := training_losses(layout.run(setting, model, FIGURE_SEED) / "history.jsonl"))}
            for title, setting in panels.items()
        }
        histories = {title: by_model for title, by_model in histories.items() if by_model}
        if not histories:
            return []
        unfinished = {title: {model for model in by_model if not (layout.run(panels[title], model, FIGURE_SEED) / MODEL_FILE).exists()}
                      for title, by_model in histories.items()}
        from mdann import figures

        path = layout.figures / f"{self.name}_training_loss.png"
        figures.training_loss_figure(histories, path, title=f"{self.title}: training loss, seed {FIGURE_SEED}", unfinished=unfinished)
        return [path.name]

    def _floors_by(self, layout: Layout, key: Callable[[Setting], str]) -> dict[str, Any] | None:
        """The exact dynamics' entry of each of :attr:`settings` that has one, by ``key(setting)`` (None without any)."""
        entries = {key(setting): entry for setting in self.settings if (entry := floor_entry(layout, setting)) is not None}
        return entries or None

    def _statuses_by(self, layout: Layout, preset: dict[str, Any], failures: list[str], carried: dict[str, Any] | None,
                     key: Callable[[Setting], str]) -> dict[str, Any]:
        """``{method: {key(setting): status}}`` of every cell of :attr:`settings` without a result."""
        cells: dict[str, Any] = {}
        for setting in self.settings:
            for method, status in self._method_statuses(layout, setting, preset, failures, carried).items():
                cells.setdefault(method, {})[key(setting)] = status
        return cells

    def _method_statuses(self, layout: Layout, setting: Setting, preset: dict[str, Any], failures: list[str],
                         carried: dict[str, Any] | None) -> dict[str, str]:
        """``{method: status}`` of the methods of ``setting`` that have neither metrics nor a carried entry."""
        statuses = {}
        for model in self.reported_methods():
            if has_metrics(layout, setting, model) or carried_entry(carried, setting, model) is not None:
                continue
            statuses[model] = run_status(layout, setting, model, preset["steps"], failures)
        return statuses


def paired_comparison(first: list[list[float]], second: list[list[float]]) -> dict[str, Any] | None:
    """Paired per-trajectory errors of two arms, one list per seed evaluated for both (trajectory i of
    seed s against trajectory i of seed s): the pair count, the median of their ratio first/second, the
    share of pairs where the first is lower, and the two-sided Wilcoxon signed-rank p-value of the log
    ratios (an infinite error, a diverged rollout, ranks as worse than any finite one). None without pairs."""
    import numpy as np
    from scipy.stats import wilcoxon

    if not first or sum(len(x) for x in first) == 0 or [len(x) for x in first] != [len(x) for x in second]:
        return None
    log_ratio = np.clip(_log_ratios(first, second), -1e6, 1e6)  # an infinite error ranks beyond every finite ratio
    nonzero = log_ratio[log_ratio != 0]
    p_value = float(wilcoxon(nonzero).pvalue) if nonzero.size >= 2 else 1.0
    return {"pairs": int(log_ratio.size), "median_ratio": float(10 ** np.median(log_ratio)),
            "share_lower": float(np.mean(log_ratio < 0)), "p_value": p_value}


def _log_ratios(first: list[list[float]], second: list[list[float]]) -> Any:
    """``log10(first / second)`` of every pair (the seeds' lists concatenated); infinite against
    infinite (two diverged rollouts) is a tie."""
    import numpy as np

    a, b = (np.concatenate([np.asarray(x, dtype=float) for x in arms]) for arms in (first, second))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.log10(np.maximum(a, 1e-300)) - np.log10(np.maximum(b, 1e-300))
    return np.where(np.isnan(ratios), 0.0, ratios)


PAIRED_METRICS = ("mse_e_tight", "mse_e", "mse_q")  # the tight solver's energy error first: it alone resolves MDANN's
PAIRED_NAMES = {"mse_e_tight": "MSE_E (tight solver)", "mse_e": "MSE_E", "mse_q": "MSE_q"}


def _per_seed(layout: Layout, setting: Setting, method: str, key: str) -> dict[int, list[float]]:
    """Per-trajectory ``key`` of each evaluated seed of ``method`` on ``setting``, by seed."""
    return {seed: values[key] for seed, run in layout.seed_runs(setting, method) if key in (values := box_values(run))}


def paired_rows(layout: Layout, setting: Setting, comparisons: Sequence[tuple[str, str, str]]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """:func:`paired_comparison` of each ``(first, second, what)`` of ``comparisons`` on ``setting``, for
    every metric of :data:`PAIRED_METRICS` both have, over the seeds both have evaluated: the rows of
    ``results.json``, and the pairs themselves (metric -> what -> (first's, second's) per seed)."""
    rows: list[dict[str, Any]] = []
    pairs: dict[str, Any] = {}
    for first, second, what in comparisons:
        for key in PAIRED_METRICS:
            a, b = _per_seed(layout, setting, first, key), _per_seed(layout, setting, second, key)
            common = sorted(set(a) & set(b))
            result = paired_comparison([a[s] for s in common], [b[s] for s in common])
            if result is not None:
                rows.append({"first": first, "second": second, "comparison": what, "metric": key, "seeds": common, **result})
                pairs.setdefault(key, {})[what] = ([a[s] for s in common], [b[s] for s in common])
    return rows, pairs


def _paired_markdown(rows_by_key: dict[str, list[dict[str, Any]]], column: str) -> list[str]:
    """The paired comparisons as a markdown table, one row per comparison and metric, ``column`` naming
    what the keys of ``rows_by_key`` are (a setting, a parameter value)."""
    lines = [f"| {column} | comparison | error | seeds | pairs | median ratio | first lower in | p |", "|---|---|---|---|---|---|---|---|"]
    for key, rows in rows_by_key.items():
        lines += [f"| {key} | {row['comparison']} | {PAIRED_NAMES[row['metric']]} | {len(row['seeds'])} | {row['pairs']} | "
                  f"{row['median_ratio']:.3g} | {100 * row['share_lower']:.0f} % | {row['p_value']:.2g} |" for row in rows]
    return lines


def _across_seeds_markdown(cells: list[tuple[tuple[str, ...], str, dict[str, Any]]], seeds: int, columns: tuple[str, ...] = ("setting",),
                           note: str = "") -> list[str]:
    """The across-seed table of the ``(leading cells, method, entry)`` cells that have two or more seeds
    evaluated (``columns`` naming the leading cells): each one's mean ± std over its seeds of the seeds'
    means over test trajectories, MSE_E also by the evaluations beside the protocol's."""
    lines = [f"Across seeds (mean ± std over the seeds evaluated, of {seeds}, of each seed's mean over the test "
             f"trajectories; MSE_E also by the evaluations beside the protocol's, with their seeds in brackets{note}):", "",
             "| " + "".join(f"{column} | " for column in columns) + "method | seeds | MSE_q | MSE_E | MSE_q first 5 s | MSE_E first 5 s | "
             + " | ".join(f"MSE_E, {name} solver (seeds)" for name in EXTRA_EVALUATIONS) + " |",
             "|---" * (len(columns) + 6 + len(EXTRA_EVALUATIONS)) + "|"]
    several = [(leading, method, entry) for leading, method, entry in cells if "mse_q_across_seeds" in entry]
    for leading, method, entry in several:
        lines.append("| " + "".join(f"{cell} | " for cell in leading) + f"{LABELS[method]} | {', '.join(str(seed) for seed in entry.get('seeds', []))} | "
                     + " | ".join(_value(entry.get(f"{k}_across_seeds")) for k in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s"))
                     + " | " + " | ".join(_seed_cell(entry.get(name, {}), "mse_e") for name in EXTRA_EVALUATIONS) + " |")
    if not several:
        lines.append("| " + "— | " * len(columns) + "no method has two or more seeds evaluated yet |" + " |" * (4 + len(EXTRA_EVALUATIONS)))
    return lines + [""]


def _ratios(values: Sequence[float], digits: str = ".4g") -> str:
    return " : ".join(f"{value:{digits}}" for value in values)


def _mass_ratio_markdown(cells: list[tuple[tuple[str, ...], str, dict[str, Any]]], columns: tuple[str, ...] = ("setting",)) -> list[str]:
    """The mass ratios (each body's mass over the first body's) learned by each evaluated seed of the
    ``(leading cells, method, entry)`` cells whose models learn a mass matrix, beside the true ones
    (``columns`` naming the leading cells); nothing where no model learns one."""
    learning = [(leading, method, entry) for leading, method, entry in cells if "mass_ratios" in entry]
    if not learning:
        return []
    lines = ["Learned mass ratios (each body's mass over the first body's), by seed, for the models that learn a mass matrix:", "",
             "| " + "".join(f"{column} | " for column in columns) + "method | true | learned |", "|---" * (len(columns) + 3) + "|"]
    for leading, method, entry in learning:
        learned = entry.get("mass_ratios_per_seed", [entry["mass_ratios"]["learned"]])
        seeds = entry.get("seeds", [0])
        by_seed = "; ".join(f"seed {seed}: {_ratios(ratios, '#.4g')}" for seed, ratios in zip(seeds, learned))
        lines.append("| " + "".join(f"{cell} | " for cell in leading) + f"{_label(method, entry)} | {_ratios(entry['mass_ratios']['true'])} | {by_seed} |")
    return lines + [""]


PAIRED_NOTE = ("Paired comparisons (trajectory i of seed s of one method against the same trajectory and seed of the other; "
               "ratio = first / second, so below 1 favours the first; p: two-sided Wilcoxon signed-rank test of the log ratios):")
BASELINE_COMPARISONS = tuple(("mdann", model, f"MDANN against {LABELS[model]}") for model in MODEL_ORDER if model != "mdann")


def _against_baselines(layout: Layout, setting: Setting, table: dict[str, Any]) -> None:
    """Add to MDANN's entry of ``table`` (method -> entry on ``setting``) its paired comparisons with
    each baseline evaluated beside it (``paired``), where both have per-trajectory values."""
    if "mdann" in table:
        rows, _ = paired_rows(layout, setting, BASELINE_COMPARISONS)
        if rows:
            table["mdann"]["paired"] = rows


@dataclasses.dataclass(frozen=True)
class MethodTable(AbstractExperiment):
    """Every method on one setting, beside the paper's reported values (``reported``: method ->
    metric -> (mean, std)); Tables 1 and 2."""

    setting: Setting
    reported: dict[str, dict[str, tuple[float, float]]] | None = None

    @property
    def settings(self) -> tuple[Setting, ...]:
        return (self.setting,)

    def collect(self, layout, carried):
        table = {}
        for model in MODEL_ORDER:
            entry = run_entry(layout, self.setting, model, carried)
            if entry is None:
                continue
            reported = paper_entry(self.reported, model)
            if reported:
                entry["paper"] = reported
            table[model] = entry
        _against_baselines(layout, self.setting, table)
        return table, None

    def floor(self, layout):
        return floor_entry(layout, self.setting)

    def pending(self, layout, preset, failures, carried):
        return self._method_statuses(layout, self.setting, preset, failures, carried)

    def draw_figures(self, layout, table, per_trajectory):
        """A table whose methods include a carried one keeps the figures already on disk (drawn when
        that run's curves existed) rather than redrawing them without it."""
        directory = layout.figures
        losses = self._draw_training_losses(layout, {self.setting.key: self.setting})
        if any(entry.get("carried") for entry in table.values()):
            kept = [file for file in (f"{self.name}_trajectories.png", f"{self.name}_accumulated_error.png") if (directory / file).exists()]
            return kept + losses
        curves = {model: c for model in MODEL_ORDER if (c := _curves(layout.run(self.setting, model, FIGURE_SEED) / "curves.npz")) is not None}
        if not curves:
            return losses
        from mdann import figures
        from mdann.catalog import evaluation_files
        from mdann.data import load_dataset
        from mdann.metrics import EVALUATIONS

        dataset = load_dataset(layout.data(self.setting))
        truth = dataset.test
        masses = dataset.system.mass if dataset.system.mass.ndim == 1 else None
        files = []
        path = directory / f"{self.name}_trajectories.png"
        figures.trajectory_figure(truth.t, truth.q[0], {m: c["example_q"] for m, c in curves.items()}, path,
                                  title=f"{self.title}: test trajectory 1, seed {FIGURE_SEED}", masses=None if masses is None else [float(m) for m in masses])
        files.append(path.name)
        floor_curves = _curves(layout.floor(self.setting) / "curves.npz")
        if floor_curves is not None:
            curves[FLOOR] = floor_curves
        tight_name = "tight"
        tight_file = evaluation_files(tight_name)[1]
        tight = {model: c for model in curves if (c := _curves(
            (layout.floor(self.setting) if model == FLOOR else layout.run(self.setting, model, FIGURE_SEED)) / tight_file)) is not None}
        path = directory / f"{self.name}_accumulated_error.png"
        figures.accumulated_error_figure(
            curves, path, title=f"{self.title}: mean over test trajectories, seed {FIGURE_SEED}",
            tight_curves=tight if set(tight) == set(curves) else None,  # a row of its own only when every curve has one
            solver_labels=(EVALUATIONS[PRIMARY_EVALUATION].integrator.describe(), EVALUATIONS[tight_name].integrator.describe()),
        )
        files.append(path.name)
        return files + losses

    def markdown(self, table, files, seeds, waiting, floor, carried_source):
        lines = [f"## {self.title}", "",
                 "| method | MSE_q (m²) ours | paper | ours / paper | MSE_E (J²) ours | paper | ours / paper "
                 "| MSE_q first 5 s | MSE_E first 5 s | max abs Φ | RK4 fallbacks / failed | training s/step: median / mean |",
                 "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for model in MODEL_ORDER:
            entry = table.get(model)
            if entry is None:
                lines.append(f"| {LABELS[model]} | {waiting.get(model, 'not run')} | | | | | | | | | | |")
                continue
            reported = entry.get("paper", {})
            violation = entry.get("max_constraint_violation")
            lines.append(
                f"| {_label(model, entry)} | {_value(entry.get('mse_q'))} | {_value(reported.get('mse_q'))} "
                f"| {_ratio(entry.get('mse_q'), reported.get('mse_q'))} | {_value(entry.get('mse_e'))} "
                f"| {_value(reported.get('mse_e'))} | {_ratio(entry.get('mse_e'), reported.get('mse_e'))} "
                f"| {_value(entry.get('mse_q_5s'))} | {_value(entry.get('mse_e_5s'))} "
                f"| {'—' if violation is None else f'{violation:.1e}'} "  # every method's, the unconstrained ones' too
                f"| {entry.get('fallback_rollouts', 0)} / {entry.get('failed_rollouts', 0)} "
                f"| {_step_times(entry)} |"
            )
        if floor:
            lines.append(
                f"| {LABELS[FLOOR]} | {_value(floor.get('mse_q'))} | | | {_value(floor.get('mse_e'))} | | "
                f"| {_value(floor.get('mse_q_5s'))} | {_value(floor.get('mse_e_5s'))} | {floor.get('max_constraint_violation', 0):.1e} "
                f"| {floor.get('fallback_rollouts', 0)} / {floor.get('failed_rollouts', 0)} | |"
            )
            lines += ["", FLOOR_NOTE]
        lines += _extra_evaluation_tables(table, floor)
        lines.append("")
        lines += _carried_note(list(table.values()), carried_source)
        if seeds > 1:
            lines += _across_seeds_markdown([((), model, table.get(model, {})) for model in MODEL_ORDER], seeds, columns=(),
                                            note="; the table above shows the lowest seed's mean ± std over trajectories")
        lines += _mass_ratio_markdown([((), model, table[model]) for model in MODEL_ORDER if model in table], columns=())
        if table.get("mdann", {}).get("paired"):
            lines += [PAIRED_NOTE, "", *_paired_markdown({self.setting.key: table["mdann"]["paired"]}, "setting"), ""]
        lines += [f"![{file}](figures/{file})" for file in files]
        return lines + [""]

    def console(self, results):
        table = results.get(self.name, {})
        floor = results.get("evaluation_floor", {}).get(self.name, {})
        extra = [name for name in EXTRA_EVALUATIONS if any(name in entry for entry in [*table.values(), floor])]  # the paper preset's "tight"
        lines = [f"{'method':<13}{'MSE_q ours':>22}{'MSE_q paper':>22}{'MSE_E ours':>22}{'MSE_E paper':>22}"
                 + "".join(f"{f'MSE_E {name} solver':>22}" for name in extra)]
        for model in MODEL_ORDER:
            entry = table.get(model)
            if entry is None:
                lines.append(f"{LABELS[model]:<13}  {results.get('pending', {}).get(self.name, {}).get(model, 'not run')}")
                continue
            reported = entry.get("paper", {})
            lines.append(
                f"{LABELS[model] + carried_mark(entry):<13}{_cell(entry.get('mse_q')):>22}{_cell(reported.get('mse_q')):>22}"
                f"{_cell(entry.get('mse_e')):>22}{_cell(reported.get('mse_e')):>22}"
                + "".join(f"{_cell(entry.get(name, {}).get('mse_e')):>22}" for name in extra)
            )
        if floor:  # the exact dynamics through the same evaluation solver: what the solver alone leaves
            lines.append(f"{'exact (floor)':<13}{_cell(floor.get('mse_q')):>22}{'':>22}{_cell(floor.get('mse_e')):>22}"
                         + (f"{'':>22}" if extra else "") + "".join(f"{_cell(floor.get(name, {}).get('mse_e')):>22}" for name in extra))
        return lines


@dataclasses.dataclass(frozen=True)
class ParameterSweep(AbstractExperiment):
    """Every method on ``system`` at each of ``values`` of its parameter ``parameter`` (the others at
    ``fixed``); the stiffness sweep of Figure 7 is the double pendulum over m2. Results are keyed by
    the value as ``f"{value:g}"``. The parameter ``noise`` is the training data's
    (:attr:`mdann.runs.Setting.noise`), not the system's."""

    system: str
    parameter: str
    values: tuple[float, ...]
    unit: str = ""
    fixed: tuple[tuple[str, float], ...] = ()
    claims: str | None = None  # what the paper says of this sweep, quoted under its tables
    methods: tuple[str, ...] = MODEL_ORDER

    def reported_methods(self) -> tuple[str, ...]:
        return self.methods

    @property
    def settings(self) -> tuple[Setting, ...]:
        if self.parameter == NOISE:
            return tuple(Setting(self.system, self.fixed, noise=value) for value in self.values)
        return tuple(Setting(self.system, (*self.fixed, (self.parameter, value))) for value in self.values)

    def _parameter(self, setting: Setting) -> float:
        return setting.noise if self.parameter == NOISE else dict(setting.parameters)[self.parameter]

    def _key(self, setting: Setting) -> str:
        return f"{self._parameter(setting):g}"

    def collect(self, layout, carried):
        table: dict[str, Any] = {}
        boxes: dict[str, Any] = {}
        for model in MODEL_ORDER:
            for setting in self.settings:
                entry = run_entry(layout, setting, model, carried)
                if entry is None:
                    continue
                table.setdefault(model, {})[self._key(setting)] = entry
                value = self._parameter(setting)
                boxes.setdefault(model, {})[value] = carried_means(entry) if entry.get("carried") else box_values(layout.run(setting, model, FIGURE_SEED))
        for setting in self.settings:
            if boxes and floor_entry(layout, setting) is not None:
                boxes.setdefault(FLOOR, {})[self._parameter(setting)] = box_values(layout.floor(setting))
            _against_baselines(layout, setting, {model: by_value[self._key(setting)] for model, by_value in table.items()
                                                 if self._key(setting) in by_value})
        return table, boxes

    def floor(self, layout):
        return self._floors_by(layout, self._key)

    def pending(self, layout, preset, failures, carried):
        return self._statuses_by(layout, preset, failures, carried, self._key)

    def draw_figures(self, layout, table, per_trajectory):
        losses = self._draw_training_losses(layout, {f"{self.parameter} = {self._key(s)}": s for s in self.settings})
        if not per_trajectory:
            return losses
        from mdann import figures

        path = layout.figures / f"{self.name}_boxplot.png"
        figures.stiffness_figure(per_trajectory, path, title=f"{self.title} (seed {FIGURE_SEED}'s per-trajectory errors, 15 s)",
                                 axis_label=f"{self.parameter} ({self.unit})" if self.unit else self.parameter)
        return [path.name, *losses]

    def markdown(self, table, files, seeds, waiting, floor, carried_source):
        lines = [f"## {self.title}", ""]
        values = sorted({float(v) for by_value in table.values() for v in by_value})
        header = f"| {self.parameter} | " + " | ".join(LABELS[m] for m in MODEL_ORDER if m in table) + f" | {LABELS[FLOOR]} |"
        rule = "|---" * (2 + sum(m in table for m in MODEL_ORDER)) + "|"
        for key, label in (("mse_e", "MSE_E (J², 15 s)"), ("mse_q", "MSE_q (m², 15 s)"), ("mse_q_5s", "MSE_q (m², first 5 s)")):
            lines += [f"{label}, mean ± std over test trajectories:", "", header, rule]
            for value in values:
                cells = [_value((entry := table[m].get(f"{value:g}", {})).get(key), carried_mark(entry)) for m in MODEL_ORDER if m in table]
                lines.append(f"| {value:g} | " + " | ".join(cells) + f" | {_value(floor.get(f'{value:g}', {}).get(key))} |")
            lines.append("")
        lines += [FLOOR_NOTE.replace("The last row", "The last column"), ""]
        if seeds > 1:
            lines += [f"MSE_E (J², 15 s), mean ± std across the seeds evaluated (of {seeds}; their number in brackets) "
                      "of each seed's mean over test trajectories; the tables above show the lowest seed's:", "", header, rule]
            for value in values:
                cells = [_seed_cell(entry := table[m].get(f"{value:g}", {}), "mse_e", carried_mark(entry)) for m in MODEL_ORDER if m in table]
                lines.append(f"| {value:g} | " + " | ".join(cells) + " | |")
            lines.append("")
            for name in EXTRA_EVALUATIONS:
                if not any("mse_e_across_seeds" in entry.get(name, {}) for by_value in table.values() for entry in by_value.values()):
                    continue
                lines += [f"The same by the {name} solver:", "", header, rule]
                for value in values:
                    cells = [_seed_cell((entry := table[m].get(f"{value:g}", {})).get(name, {}), "mse_e", carried_mark(entry))
                             for m in MODEL_ORDER if m in table]
                    lines.append(f"| {value:g} | " + " | ".join(cells) + " | |")
                lines.append("")
        for name in EXTRA_EVALUATIONS:
            evaluated = [by_value[f"{v:g}"] for by_value in [*table.values(), floor] for v in values if name in by_value.get(f"{v:g}", {})]
            if not evaluated:
                continue
            lines += [_evaluation_heading(name, evaluated).replace("mean ± std", "MSE_E (J², 15 s), mean ± std"), "", header, rule]
            for value in values:
                cells = [_value((entry := table[m].get(f"{value:g}", {})).get(name, {}).get("mse_e"), carried_mark(entry))
                         for m in MODEL_ORDER if m in table]
                cells.append(_value(floor.get(f"{value:g}", {}).get(name, {}).get("mse_e")))
                lines.append(f"| {value:g} | " + " | ".join(cells) + " |")
            lines.append("")
        lines += _mass_ratio_markdown([((f"{value:g}",), model, table[model][f"{value:g}"])
                                       for value in values for model in MODEL_ORDER if f"{value:g}" in table.get(model, {})],
                                      columns=(self.parameter,))
        paired = {key: entry["paired"] for key, entry in table.get("mdann", {}).items() if entry.get("paired")}
        if paired:
            lines += [PAIRED_NOTE, "", *_paired_markdown(paired, self.parameter), ""]
        missing = [f"- {LABELS[m]}, {self.parameter} = {pending_summary(waiting[m])}" for m in MODEL_ORDER if m in waiting]
        if missing:
            lines += ["Not yet in these tables:", "", *missing, ""]
        lines += _carried_note([entry for by_value in table.values() for entry in by_value.values()], carried_source)
        if self.claims:
            lines += [f"Paper: {self.claims}", ""]
        lines += [f"![{file}](figures/{file})" for file in files]
        return lines + [""]

    def console(self, results):
        table = results.get(self.name, {})
        floor = results.get("evaluation_floor", {}).get(self.name, {})
        values = sorted({float(v) for by_value in table.values() for v in by_value})
        lines = [f"{f'MSE_E (J²) by {self.parameter}':<16}" + "".join(f"{LABELS[m]:>22}" for m in MODEL_ORDER if m in table)
                 + f"{'exact, same solver':>22}"]
        for value in values:
            lines.append(f"{value:<16g}" + "".join(f"{_cell((e := table[m].get(f'{value:g}', {})).get('mse_e')) + carried_mark(e):>22}"
                                                   for m in MODEL_ORDER if m in table)
                         + f"{_cell(floor.get(f'{value:g}', {}).get('mse_e')):>22}")
        waiting = results.get("pending", {}).get(self.name, {})
        for model in MODEL_ORDER:
            if model in waiting:
                lines.append(f"  {LABELS[model]}, {self.parameter} = {pending_summary(waiting[model])}")
        return lines


@dataclasses.dataclass(frozen=True)
class MastDeployment(AbstractExperiment):
    """The scissor mast deployed at 0.3 m/s for the preset's unit counts, by exact inverse dynamics and
    by the learned control (Table 3); ``reported``: units -> the paper's values."""

    reported: dict[int, dict[str, float]] = dataclasses.field(default_factory=dict)
    deploys_mast: ClassVar[bool] = True
    CONTROLS: ClassVar[tuple[str, ...]] = ("exact", "learned")

    @property
    def settings(self) -> tuple[Setting, ...]:
        return ()

    @staticmethod
    def deployments(preset: Any) -> list[tuple[str, int]]:
        """``(control, units)`` of every deployment of a preset (a :class:`Preset` or its JSON dict)."""
        record = dataclasses.asdict(preset) if dataclasses.is_dataclass(preset) else preset
        return [(control, n) for control, units in (("exact", record["mast_units"]), ("learned", record["learned_mast_units"])) for n in units]

    def collect(self, layout, carried):
        return mast_results(layout, self.reported), None

    def floor(self, layout):
        return None

    def pending(self, layout, preset, failures, carried):
        cells: dict[str, Any] = {}
        for control, n in self.deployments(preset):
            if _io.read_json_or_none(layout.mast(n, control)) is None:
                status = failure_status(f"mast n={n} · {control}", failures) or "not yet deployed"
                cells.setdefault(str(n), {})[control] = status
        return cells

    def draw_figures(self, layout, table, per_trajectory):
        return sorted(path.name for path in layout.figures.glob(f"{self.name}_*.png"))  # drawn by each deployment

    def markdown(self, table, files, seeds, waiting, floor, carried_source):
        lines = [
            f"## {self.title}", "",
            "| n | control | solver | max height (m) | paper | deployment time (s) | max speed error (m/s) | paper | max abs Φ "
            "| paper (constraint error) | max abs Φ̇ | max abs Φ̈ | max abs u − exact (N) | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for units, entry in table.items():
            reported = entry.get("paper", {})
            for control in self.CONTROLS:
                row = entry.get(control)
                if row is None:
                    continue
                # the paper's values (of its learned control) stand beside our learned rows only
                theirs = reported if control == "learned" else {}
                difference = row.get("max_abs_u_difference_to_exact", row.get("max_abs_u_error_closed_form"))
                label = "exact (ours: inverse dynamics)" if control == "exact" else control
                lines.append(self._row(units, label, row, theirs, difference, f"{row['wall_seconds'] + row.get('training_seconds', 0.0):.1f}"))
                if "paper_solver" in row:
                    lines.append(self._row(units, "learned, deployed again", {**row["paper_solver"]}, theirs, None, ""))
        for units, statuses in waiting.items():
            for control, status in statuses.items():
                lines.append(f"| {units} | {control} | {status} |" + " |" * 12)
        lines += [
            "",
            "Exact: inverse dynamics with the driving constraint (u from its multiplier; the u column compares it "
            "with its closed form from the power balance); the paper has no such row, so none of its values stand beside it. "
            "Learned: u_θ(t), a multiscale network trained through the DAE by Adam then L-BFGS, deployed forward without "
            "the driving constraint (the u column compares it with the exact u), with our solver and deployed again with "
            "the paper's (dopri5, rtol 1e-6, atol 1e-9), the like-for-like row for the paper's values. "
            "Violations are max-abs over all 19n + 10 rows. The paper's deployment time for n = 5 (15.88 s) "
            "does not follow from its stated geometry (rods at 10° to the horizontal give 14.23 s); ours is the analytic 14.2256 s.",
            "",
        ]
        lines += [f"![{file}](figures/{file})" for file in files]
        return lines + [""]

    @staticmethod
    def _row(units: str, label: str, row: dict[str, Any], theirs: dict[str, Any], difference: float | None, wall: str) -> str:
        """One deployment's row of Table 3 (``theirs``: the paper's values to set beside it, or none)."""
        return (
            f"| {units} | {label} | {row.get('solver', '—')} | {row['max_height']:.6f} | {theirs.get('max_height', '—')} "
            f"| {row['deployment_time']:.6f} | {row['max_speed_error']:.2e} | {theirs.get('speed_error', '—')} "
            f"| {row['max_constraint_error']:.2e} | {theirs.get('constraint_error', '—')} "
            f"| {row['max_velocity_constraint_error']:.2e} | {row['max_acceleration_constraint_error']:.2e} "
            f"| {'—' if difference is None else f'{difference:.2e}'} | {wall} |"
        )

    def console(self, results):
        lines = [f"{'n':<4}{'control':<9}{'max height':>12}{'paper':>8}{'max speed err':>15}{'paper':>8}{'max |Φ|':>10}{'paper':>9}"]
        for units, entry in results.get(self.name, {}).items():
            reported = entry.get("paper", {})
            for control in self.CONTROLS:
                if control in entry:
                    row = entry[control]
                    theirs = reported if control == "learned" else {}  # the paper's values are of its learned control
                    lines.append(
                        f"{units:<4}{control:<9}{row['max_height']:>12.4f}{theirs.get('max_height', '—')!s:>8}"
                        f"{row['max_speed_error']:>15.2e}{theirs.get('speed_error', '—')!s:>8}"
                        f"{row['max_constraint_error']:>10.1e}{theirs.get('constraint_error', '—')!s:>9}"
                    )
        for units, statuses in results.get("pending", {}).get(self.name, {}).items():
            for control, status in statuses.items():
                lines.append(f"{units:<4}{control:<9}  {status}")
        return lines


ABLATION_ARMS = ("mdann", "mdann-single-scale", "mdann-global", "mdann-global-single-scale")  # {modular, global} × {1…16, one scale}
ABLATION_COMPARISONS = (  # (better-by-hypothesis arm, the other, what differs)
    ("mdann", "mdann-single-scale", "scales 1…16 against one scale, modular potential"),
    ("mdann-global", "mdann-global-single-scale", "scales 1…16 against one scale, global potential"),
    ("mdann", "mdann-global", "modular against global potential, scales 1…16"),
    ("mdann-single-scale", "mdann-global-single-scale", "modular against global potential, one scale"),
    # whether MDANN's lead over CLNN needs the radial scaling: MDANN with it and without it beside the tables' CLNN runs
    # of the same setting, where they exist
    ("mdann", "clnn", "MDANN against CLNN"),
    ("mdann-single-scale", "clnn", "modular potential, one scale, against CLNN"),
)


@dataclasses.dataclass(frozen=True)
class AblationGrid(AbstractExperiment):
    """MDANN's two ingredients taken apart: its potential {modular (per-body + pairwise), global} ×
    {radially scaled inputs 1…16, one scale}, each arm trained like a method (:data:`mdann.catalog.VARIANTS`;
    the modular, multiscale arm is MDANN itself, shared with the tables) on each of ``settings_`` with
    every seed, and compared by paired per-trajectory differences on the same test trajectories and
    seeds (:func:`paired_comparison`), not by overlapping spreads. MDANN and its single-scale arm are also
    set beside CLNN, which a reproduction of the ablation therefore trains on its settings too (the runs
    the tables and the sweep share): whether MDANN's lead over CLNN needs the radial scaling."""

    settings_: tuple[Setting, ...] = ()

    def reported_methods(self) -> tuple[str, ...]:
        return ABLATION_ARMS

    def trained_methods(self) -> tuple[str, ...]:
        """The arms, and CLNN, which MDANN and its single-scale arm are set beside."""
        return tuple(dict.fromkeys([*ABLATION_ARMS, *(method for first, second, _ in ABLATION_COMPARISONS for method in (first, second))]))

    @property
    def settings(self) -> tuple[Setting, ...]:
        return self.settings_

    def collect(self, layout, carried):
        cells: dict[str, Any] = {}
        paired: dict[str, Any] = {}
        pairs: dict[str, Any] = {}  # the figure's data: setting -> metric -> comparison -> (first's, second's) per seed
        for setting in self.settings:
            for method in ABLATION_ARMS:
                entry = run_entry(layout, setting, method)
                if entry is not None:
                    cells.setdefault(method, {})[setting.key] = entry
            rows, pairs_here = paired_rows(layout, setting, ABLATION_COMPARISONS)
            if rows:
                paired[setting.key], pairs[setting.key] = rows, pairs_here
        return {"cells": cells, "paired": paired}, pairs

    def floor(self, layout):
        return self._floors_by(layout, _setting_key)

    def pending(self, layout, preset, failures, carried):
        return self._statuses_by(layout, preset, failures, None, _setting_key)

    def draw_figures(self, layout, table, per_trajectory):
        """``ablation_paired.png``: the paired log ratios of every comparison, one panel per setting, by the
        tight solver's MSE_E where every setting has it, else the protocol's; each panel's title says over
        how many seeds its comparisons pool their pairs."""
        if not per_trajectory:
            return []
        from mdann import figures

        metric = "mse_e_tight" if all("mse_e_tight" in by_metric for by_metric in per_trajectory.values()) else "mse_e"
        panels = {}
        for key, by_metric in per_trajectory.items():
            if metric in by_metric:
                seeds = sorted({len(first) for first, _ in by_metric[metric].values()})
                counted = f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}–{seeds[-1]}"
                panels[f"{key} ({counted} seed{'s' if seeds[-1] > 1 else ''})"] = {
                    what: _log_ratios(first, second) for what, (first, second) in by_metric[metric].items()}
        if not panels:
            return []
        path = layout.figures / f"{self.name}_paired.png"
        figures.paired_ratio_figure(panels, path, title=self.title, metric=PAIRED_NAMES[metric])
        return [path.name]

    def markdown(self, table, files, seeds, waiting, floor, carried_source):
        lines = [f"## {self.title}", "",
                 "Each arm trained like a method, with every seed; the modular, multiscale arm is MDANN itself. Means over test "
                 "trajectories of the lowest seed (MSE_E by the tight solver where the runs have it):", "",
                 "| setting | " + " | ".join(LABELS[m] for m in ABLATION_ARMS) + " |", "|---" * (1 + len(ABLATION_ARMS)) + "|"]
        cells = table.get("cells", {})
        for setting in self.settings:
            values = []
            for method in ABLATION_ARMS:
                entry = cells.get(method, {}).get(setting.key)
                if entry is None:
                    values.append(waiting.get(method, {}).get(setting.key, "not run"))
                    continue
                energy = entry.get("tight", {}).get("mse_e") or entry.get("mse_e")
                values.append(f"MSE_E {_value(energy)}; MSE_q {_value(entry.get('mse_q'))}")
            lines.append(f"| {setting.key} | " + " | ".join(values) + " |")
        lines.append("")
        if seeds > 1:
            lines += _across_seeds_markdown([((setting.key,), method, cells.get(method, {}).get(setting.key, {}))
                                             for setting in self.settings for method in ABLATION_ARMS], seeds)
        lines += _mass_ratio_markdown([((setting.key,), method, cells[method][setting.key])
                                       for setting in self.settings for method in ABLATION_ARMS if setting.key in cells.get(method, {})])
        lines += [PAIRED_NOTE, "", *_paired_markdown(table.get("paired", {}), "setting")]
        if not table.get("paired"):
            lines.append("| — | no pair of arms evaluated yet | | | | | | |")
        lines += [""] + [f"![{file}](figures/{file})" for file in files]
        return lines + [""]

    def console(self, results):
        lines = [f"{'setting':<24}{'comparison':<52}{'error':<22}{'ratio':>8}{'p':>10}"]
        for key, rows in results.get(self.name, {}).get("paired", {}).items():
            for row in rows:
                lines.append(f"{key:<24}{row['comparison']:<52}{PAIRED_NAMES[row['metric']]:<22}{row['median_ratio']:>8.3g}{row['p_value']:>10.2g}")
        return lines


ANGULAR_COMPARISONS = {  # each angular baseline against its Cartesian form, and MDANN against it
    angular: ((angular, cartesian, f"{LABELS[cartesian]} on angles against {LABELS[cartesian]}"),
              ("mdann", angular, f"MDANN against {LABELS[cartesian]} on angles"))
    for angular, cartesian in (("node-angular", "node"), ("mechanics-nn-angular", "mechanics-nn"))
}


@dataclasses.dataclass(frozen=True)
class CoordinateComparison(AbstractExperiment):
    """The unconstrained baselines on the Cartesian state (the paper's setting) beside the same
    networks on the systems' angular coordinates (the anchors' setting), each scored on Cartesian
    states like every method, on each of ``settings_``."""

    settings_: tuple[Setting, ...] = ()
    methods: tuple[str, ...] = ("node", "node-angular", "mechanics-nn", "mechanics-nn-angular")

    def reported_methods(self) -> tuple[str, ...]:
        return self.methods

    @property
    def settings(self) -> tuple[Setting, ...]:
        return self.settings_

    def collect(self, layout, carried):
        """Each method's entry by setting; an angular method's entry also carries its paired comparisons
        (``paired``) with the same network on the Cartesian state and with MDANN on the same setting,
        over the seeds both have evaluated."""
        table: dict[str, Any] = {}
        for setting in self.settings:
            for method in self.methods:
                entry = run_entry(layout, setting, method, carried)
                if entry is not None:
                    table.setdefault(setting.key, {})[method] = entry
            for method, comparisons in ANGULAR_COMPARISONS.items():
                entry = table.get(setting.key, {}).get(method)
                rows, _ = paired_rows(layout, setting, comparisons) if entry is not None else ([], None)
                if rows:
                    entry["paired"] = rows
        return table, None

    def floor(self, layout):
        return self._floors_by(layout, _setting_key)

    def pending(self, layout, preset, failures, carried):
        return self._statuses_by(layout, preset, failures, carried, _setting_key)

    def draw_figures(self, layout, table, per_trajectory):
        return []

    def markdown(self, table, files, seeds, waiting, floor, carried_source):
        lines = [f"## {self.title}", "",
                 "Mean ± std over test trajectories (the lowest seed's), every prediction scored on Cartesian states; MSE_E "
                 "also by the tight solver where the runs have it:", "",
                 "| setting | method | MSE_q (m²) | MSE_E (J²) | MSE_E, tight solver | max abs Φ | RK4 fallbacks / failed |",
                 "|---|---|---|---|---|---|---|"]
        for setting in self.settings:
            for method in self.methods:
                entry = table.get(setting.key, {}).get(method)
                if entry is None:
                    lines.append(f"| {setting.key} | {LABELS[method]} | {waiting.get(method, {}).get(setting.key, 'not run')} | | | | |")
                    continue
                violation = entry.get("max_constraint_violation")
                lines.append(
                    f"| {setting.key} | {LABELS[method]} | {_value(entry.get('mse_q'))} | {_value(entry.get('mse_e'))} "
                    f"| {_value(entry.get('tight', {}).get('mse_e'))} | {'—' if violation is None else f'{violation:.1e}'} "
                    f"| {entry.get('fallback_rollouts', 0)} / {entry.get('failed_rollouts', 0)} |"
                )
        lines.append("")
        if seeds > 1:
            lines += _across_seeds_markdown([((setting.key,), method, table.get(setting.key, {}).get(method, {}))
                                             for setting in self.settings for method in self.methods], seeds)
        paired = {key: rows for key, by_method in table.items() if (rows := [r for m in self.methods for r in by_method.get(m, {}).get("paired", [])])}
        lines += [PAIRED_NOTE, "", *_paired_markdown(paired, "setting")]
        if not paired:
            lines.append("| — | no method evaluated on both coordinates yet | | | | | | |")
        return lines + [""]

    def console(self, results):
        lines = [f"{'setting':<26}{'method':<24}{'MSE_q':>22}{'MSE_E':>22}"]
        for key, by_method in results.get(self.name, {}).items():
            for method, entry in by_method.items():
                lines.append(f"{key:<26}{LABELS[method]:<24}{_cell(entry.get('mse_q')):>22}{_cell(entry.get('mse_e')):>22}")
        return lines


EXPERIMENTS: dict[str, AbstractExperiment] = {
    experiment.name: experiment
    for experiment in (
        MethodTable("table1", "Table 1: coupled pendulum (m1 = 100, m2 = m3 = 1, k = 10)", setting=Setting("coupled-pendulum"),
                    reported=paper.TABLE_1),
        MethodTable("table2", "Table 2: double pendulum (m1 = 1, m2 = 100)", setting=Setting("double-pendulum", (("m2", 100.0),)),
                    reported=paper.TABLE_2),
        ParameterSweep("stiffness", "Figure 7: stiffness sweep, double pendulum m2 = 100, 200, 300, 400", system="double-pendulum",
                       parameter="m2", values=STIFFNESS_MASSES, unit="kg", claims=paper.STIFFNESS_CLAIMS),
        MastDeployment("table3", "Table 3: scissor mast deployment at 0.3 m/s", reported=paper.TABLE_3),
        ParameterSweep("coupling", "Coupling sweep (not in the paper): coupled pendulum, spring constant k = 2.5, 10, 40 N/m",
                       system="coupled-pendulum", parameter="k", values=(2.5, 10.0, 40.0), unit="N/m"),
        ParameterSweep(NOISE, "Noise study (not in the paper): double pendulum m2 = 100, Gaussian noise of σ on the training "
                       "positions (m) and velocities (m/s), scored on exact test trajectories", system="double-pendulum",
                       parameter=NOISE, values=NOISE_LEVELS, unit="m, m/s", fixed=(("m2", 100.0),), methods=("clnn", "mdann")),
        CoordinateComparison("angular", "Angular baselines (not in the paper): NODE and MechanicsNN on the Cartesian state "
                             "and on the systems' angles", settings_=(Setting("coupled-pendulum"), Setting("double-pendulum", (("m2", 100.0),)))),
        AblationGrid("ablation", "Ablation (not in the paper): MDANN's potential, modular or global, with or without radial scaling",
                     settings_=(Setting("coupled-pendulum"), Setting("double-pendulum", (("m2", 100.0),)),
                                Setting("double-pendulum", (("m2", 400.0),)))),
    )
}
ALL = ("table1", "table2", "stiffness", "table3")  # the paper's experiments: what `all` runs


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
