"""The paper's claims set against a reproduction's results: for each claim our evidence, the statistic
it rests on, and a verdict — ``reproduced``, ``not reproduced`` or ``not testable here`` — decided by a
stated rule, never by hand, so that the table follows the results as seeds and sittings are added.

The rules (also printed under the table, :data:`RULES`):

- a reported value is reproduced when ours is at most the paper's mean plus its ± (both read as over
  test trajectories), so matching and beating the paper both count;
- a ranking or a trend is reproduced when it holds for the mean of every seed evaluated; across the
  stiffness sweep, at the masses where every method has been evaluated, the verdict naming the rest;
- energy errors are read from the tight evaluation where a cell has one (the protocol's solver leaves
  an error of its own, the exact dynamics' floor, that hides the better models' errors);
- an ingredient of MDANN (radial scaling, the modular potential) is judged by the ablation's paired
  per-trajectory comparison with and without it: median ratio below 1 at p < 0.05, two or more seeds,
  on every setting; a verdict against it names the settings where it does hold; MDANN's lead over
  CLNN is credited to the radial scaling only where MDANN beats CLNN by the same test and the
  single-scale arm does not;
- "MDANN outperforms the baselines" is judged the same way, by MDANN's paired comparison with each
  baseline on each setting, in MSE_q and in MSE_E.

Importable without JAX; reads only the ``results.json`` contents that :mod:`mdann.report` assembles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any, NamedTuple

from mdann import paper
from mdann.catalog import LABELS, MODEL_NAMES
from mdann.experiments import EXPERIMENTS, STIFFNESS_MASSES

REPRODUCED, NOT_REPRODUCED, NOT_TESTABLE = "reproduced", "not reproduced", "not testable here"
TIGHT = "tight"

RULES = (
    "Verdicts follow fixed rules: a reported value is reproduced when ours is at most the paper's mean plus its ± "
    "(matching or beating it); a ranking or trend when it holds for every evaluated seed's mean, in the stiffness sweep "
    "at the masses where every method is evaluated (the verdict names the others); energy errors come "
    "from the tight solver where a cell has it, since the protocol's solver alone leaves the exact dynamics' floor in "
    "every entry; an ingredient of MDANN when the ablation's paired per-trajectory comparison with and without it favours it at "
    "p < 0.05 (Wilcoxon signed-rank, two or more seeds) on every setting (one not reproduced names the settings where it "
    "holds), MDANN's lead over the baselines by the same test of MDANN against "
    "each of them, and that lead is credited to the radial scaling only where MDANN beats CLNN by that test and the "
    "single-scale arm does not. Means are over test trajectories; with several seeds, the mean across seeds of each seed's mean."
)


@dataclasses.dataclass(frozen=True)
class Claim:
    """One row of the claims table."""

    claim: str
    evidence: str
    statistic: str
    verdict: str

    def to_json(self) -> dict[str, str]:
        return dataclasses.asdict(self)


def _seed_means(entry: dict[str, Any], key: str) -> dict[int, float]:
    """Each evaluated seed's mean of ``key`` in ``entry`` (a cell's, or its tight evaluation's), by seed number."""
    seeds = entry.get("seeds")
    per_seed = entry.get("per_seed")
    if seeds and per_seed and len(seeds) == len(per_seed):
        return {int(seed): float(values[key]["mean"]) for seed, values in zip(seeds, per_seed) if values[key]["mean"] is not None}
    return {int(seeds[0]) if seeds else 0: _mean(entry.get(key))}


def _mean(statistic: dict[str, Any] | None) -> float:
    return float("inf") if not statistic or statistic.get("mean") is None else float(statistic["mean"])


def _has_tight(entry: dict[str, Any], key: str) -> bool:
    """Whether ``entry`` has a tight-solver evaluation of ``key``."""
    return TIGHT in entry and bool(entry[TIGHT].get(key))


def _value(entry: dict[str, Any], key: str) -> tuple[float, str]:
    """The value of ``key`` a claim is judged on, and how it was read: for an energy error where the
    entry has a tight evaluation, its across-seed mean (or the one seed's mean), else the across-seed
    mean where there are several seeds, else the mean over test trajectories of the one seed; a cell
    carried from an earlier run's results says so."""
    several = f"{key}_across_seeds" in entry
    if entry.get("carried"):
        value, reading = _value({k: v for k, v in entry.items() if k != "carried"}, key)
        return value, f"{reading}, carried from an earlier run (†)"
    if key.startswith("mse_e") and _has_tight(entry, key):
        tight = entry[TIGHT]
        if f"{key}_across_seeds" in tight:
            return _mean(tight[f"{key}_across_seeds"]), f"tight solver, mean of {len(tight.get('seeds', []))} seeds"
        return _mean(tight[key]), "tight solver" + (", lowest seed" if several else "")
    if several:
        return _mean(entry[f"{key}_across_seeds"]), f"mean of {len(entry.get('seeds', []))} seeds"
    return _mean(entry.get(key)), "one seed"


def _orders_by_seed(table: dict[str, Any], key: str) -> dict[int, list[str]] | None:
    """Per seed evaluated for every method, the methods from the largest error to the smallest (an
    energy error by the tight evaluation's seeds where every method has one). None when a method is missing."""
    if any(model not in table for model in MODEL_NAMES):
        return None
    if key.startswith("mse_e") and all(_has_tight(table[m], key) for m in MODEL_NAMES):
        means = {m: _seed_means(table[m][TIGHT], key) for m in MODEL_NAMES}
    else:
        means = {m: _seed_means(table[m], key) for m in MODEL_NAMES}
    common = set.intersection(*(set(by_seed) for by_seed in means.values()))
    return {seed: sorted(MODEL_NAMES, key=lambda m: -means[m][seed]) for seed in sorted(common)}


def _format(value: float) -> str:
    return "—" if value != value or value == float("inf") else f"{value:.2e}"


def _ranking(table_name: str, title: str, results: dict[str, Any]) -> Claim:
    table = results.get(table_name, {})
    worst_to_best = " > ".join(LABELS[m] for m in MODEL_NAMES)
    claim = f"{title}: the methods rank {worst_to_best} (worst to best) on MSE_q and on MSE_E"
    orders = {key: _orders_by_seed(table, key) for key in ("mse_q", "mse_e")}
    if any(order is None or not order for order in orders.values()):
        return Claim(claim, "not every method has been evaluated", "—", NOT_TESTABLE)
    held = all(order == list(MODEL_NAMES) for by_seed in orders.values() for order in by_seed.values())

    def shown(key: str, name: str) -> str:
        by_seed = orders[key]
        first = next(iter(by_seed.values()))
        agree = all(order == first for order in by_seed.values())
        return f"{name} " + " > ".join(LABELS[m] for m in first) + ("" if agree else " (the seeds disagree)")

    seeds = max(len(by_seed) for by_seed in orders.values())
    tight = all(_has_tight(table[m], "mse_e") for m in MODEL_NAMES)
    energy_seeds = len(orders["mse_e"])
    statistic = "means over test trajectories, ordered per seed" + (f" ({seeds} seeds)" if seeds > 1 else "") + \
        ("; MSE_E by the tight solver" + (f" ({energy_seeds} seed(s))" if energy_seeds != seeds else "") if tight else "")
    return Claim(claim, f"ours: {shown('mse_q', 'MSE_q')}; {shown('mse_e', 'MSE_E')}", statistic, REPRODUCED if held else NOT_REPRODUCED)


def _reported_values(table_name: str, title: str, results: dict[str, Any], reported: dict[str, Any],
                     notes: dict[str, str] | None = None) -> list[Claim]:
    notes = notes or {}
    rows = []
    table = results.get(table_name, {})
    for model in MODEL_NAMES:
        values = reported[model]
        claim = f"{title}, {LABELS[model]}: MSE_q {values['mse_q'][0]:.3e} ± {values['mse_q'][1]:.2e} m², " \
                f"MSE_E {values['mse_e'][0]:.3e} ± {values['mse_e'][1]:.2e} J²"
        entry = table.get(model)
        if entry is None:
            rows.append(Claim(claim, "not evaluated yet", "—", NOT_TESTABLE))
            continue
        parts, failed, readings = [], [], []
        for key, name in (("mse_q", "MSE_q"), ("mse_e", "MSE_E")):
            ours, reading = _value(entry, key)
            readings.append(f"{name}: {reading}")
            mean, spread = values[key]
            parts.append(f"{name} {_format(ours)} ({ours / mean:.2g}× the paper's)")
            if not ours <= mean + spread:
                failed.append(name)
        verdict = REPRODUCED if not failed else f"{NOT_REPRODUCED} ({' and '.join(failed)})"
        rows.append(Claim(claim + notes.get(model, ""), "ours: " + ", ".join(parts), "means over test trajectories; " + "; ".join(readings), verdict))
    return rows


def _sweep_masses(sweep: dict[str, Any]) -> list[str]:
    """The sweep's masses as results.json spells them: the experiment's and any other a cell has."""
    return sorted({f"{mass:g}" for mass in STIFFNESS_MASSES} | {mass for by_mass in sweep.values() for mass in by_mass}, key=float)


class Cell(NamedTuple):
    """A sweep cell's MSE_E as a claim reads it (of `_value`), that reading in words, and each seed's MSE_E."""

    value: float
    reading: str
    by_seed: dict[int, float]


def _energy_by_seed(entry: dict[str, Any]) -> dict[int, float]:
    """Each evaluated seed's MSE_E in a sweep cell, by the tight solver where the cell has it (as `_value`)."""
    return _seed_means(entry[TIGHT] if _has_tight(entry, "mse_e") else entry, "mse_e")


def _sweep_energy(results: dict[str, Any]) -> tuple[dict[str, dict[str, Cell]], str]:
    """Each method's MSE_E (a `Cell`) at every mass of the sweep where every method has been evaluated,
    and the methods not yet evaluated at the other masses, in words."""
    sweep = results.get("stiffness", {})
    complete, absent = {}, []
    for mass in _sweep_masses(sweep):
        missing = [LABELS[model] for model in MODEL_NAMES if mass not in sweep.get(model, {})]
        if missing:
            absent.append(f"{', '.join(missing)} at m2 = {mass}")
        else:
            complete[mass] = {model: Cell(*_value(sweep[model][mass], "mse_e"), _energy_by_seed(sweep[model][mass])) for model in MODEL_NAMES}
    return complete, "; ".join(absent)


def _common_seeds(cells: Iterable[Cell]) -> list[int]:
    """The seeds evaluated in every one of ``cells``."""
    return sorted(set.intersection(*(set(cell.by_seed) for cell in cells)))


def _readings_statistic(complete: dict[str, dict[str, Cell]], seeds: Iterable[int]) -> str:
    """How the cells of ``complete`` (of `_sweep_energy`) were read, each distinct reading once (cells can
    differ in seeds and solver), and the seeds the verdict was judged on, one by one."""
    readings = {cell.reading for by_model in complete.values() for cell in by_model.values()}
    return (f"means over test trajectories, judged per seed (seed(s) {_seeds_named(sorted(set(seeds)))}); cells read as: "
            + "; ".join(sorted(readings)))


def _so_far(verdict: str, masses: Iterable[str], absent: str) -> str:
    """``verdict`` qualified by the masses it rests on where some methods are not yet evaluated at the others."""
    return f"{verdict} at m2 = {', '.join(masses)}; not yet evaluated: {absent}" if absent else verdict


def _seeds_named(seeds: Iterable[int]) -> str:
    return ", ".join(map(str, seeds))


def _rises(series: list[float]) -> bool:
    return all(b > a for a, b in zip(series, series[1:]))


def _energy_grows(results: dict[str, Any]) -> Claim:
    """Reproduced when, for each method, every seed evaluated at all the complete masses has its MSE_E
    rise from each mass to the next (each seed is one replicate of the whole sweep)."""
    claim = "Figure 7: the energy error grows with m2 (100 to 400 kg)"
    complete, absent = _sweep_energy(results)
    if len(complete) < 2:
        return Claim(claim, f"fewer than two masses have every method evaluated (not yet evaluated: {absent})", "—", NOT_TESTABLE)
    seeds = {model: _common_seeds(complete[mass][model] for mass in complete) for model in MODEL_NAMES}
    if not all(seeds.values()):
        return Claim(claim, "no seed is evaluated at every mass for " + ", ".join(LABELS[m] for m in MODEL_NAMES if not seeds[m]),
                     "—", NOT_TESTABLE)
    flat = {model: [seed for seed in seeds[model] if not _rises([complete[mass][model].by_seed[seed] for mass in complete])]
            for model in MODEL_NAMES}
    evidence = "; ".join(f"{LABELS[m]} " + ", ".join(_format(complete[mass][m].value) for mass in complete)
                         + (f" (does not grow for seed(s) {_seeds_named(flat[m])})" if flat[m] else "") for m in MODEL_NAMES)
    verdict = REPRODUCED if not any(flat.values()) else f"{NOT_REPRODUCED} for {', '.join(LABELS[m] for m in MODEL_NAMES if flat[m])}"
    statistic = _readings_statistic(complete, (seed for by_model in seeds.values() for seed in by_model))
    return Claim(claim, f"MSE_E at m2 = {', '.join(complete)}: {evidence}", statistic, _so_far(verdict, complete, absent))


def _best_at_every_mass(results: dict[str, Any]) -> Claim:
    """Reproduced when MDANN's MSE_E is the lowest at every complete mass for every seed evaluated for
    every method there."""
    claim = "Figure 7: MDANN has the lowest energy error at every mass"
    complete, absent = _sweep_energy(results)
    if not complete:
        return Claim(claim, f"no mass has every method evaluated (not yet evaluated: {absent})", "—", NOT_TESTABLE)
    lost, judged = [], {}
    for mass, by_model in complete.items():
        judged[mass] = _common_seeds(by_model.values())
        for seed in judged[mass]:
            best = min(MODEL_NAMES, key=lambda m: by_model[m].by_seed[seed])
            if best != "mdann":
                lost.append(f"m2 = {mass}, seed {seed}: {LABELS[best]} {_format(by_model[best].by_seed[seed])} "
                            f"against MDANN {_format(by_model['mdann'].by_seed[seed])}")
    evidence = f"MDANN lowest at m2 = {', '.join(m for m in complete if judged[m])}" if not lost else "; ".join(lost)
    verdict = NOT_REPRODUCED if lost else REPRODUCED if any(judged.values()) else NOT_TESTABLE
    statistic = _readings_statistic(complete, (seed for seeds in judged.values() for seed in seeds))
    return Claim(claim, evidence, statistic, _so_far(verdict, complete, absent))


def _baselines_overfit(results: dict[str, Any]) -> Claim:
    claim = "NODE and MechanicsNN predict worse because they overfit the training data"
    rows = []
    verdicts = []
    for table_name, title in (("table1", "Table 1"), ("table2", "Table 2")):
        table = results.get(table_name, {})
        losses = {m: table[m].get("final_loss") for m in MODEL_NAMES if m in table}
        if len(losses) < len(MODEL_NAMES) or any(value is None for value in losses.values()):
            continue
        lagrangian = min(losses["clnn"], losses["mdann"])
        baseline = min(losses["node"], losses["mechanics-nn"])
        rows.append(f"{title}: final training loss NODE {_format(losses['node'])}, MechanicsNN {_format(losses['mechanics-nn'])}, "
                    f"CLNN {_format(losses['clnn'])}, MDANN {_format(losses['mdann'])}")
        verdicts.append(baseline <= lagrangian)
    if not rows:
        return Claim(claim, "no complete table with training losses", "—", NOT_TESTABLE)
    verdict = REPRODUCED if all(verdicts) else (
        f"{NOT_REPRODUCED}: the baselines end with higher training losses than CLNN and MDANN (they underfit)")
    return Claim(claim, "; ".join(rows), "the last logged training loss (seed 0); overfitting needs a training loss at least as low", verdict)


SIGNIFICANCE = 0.05  # a paired comparison favours its first method when its median ratio is below 1 at p below this


ENERGY_METRICS = ("mse_e_tight", "mse_e")  # the tight solver's where there is one


def _comparison(rows: list[dict[str, Any]], first: str, second: str, metrics: tuple[str, ...]) -> dict[str, Any] | None:
    """The paired comparison of ``first`` against ``second`` by the first of ``metrics`` that ``rows`` has."""
    found = {c["metric"]: c for c in rows if c["first"] == first and c["second"] == second}
    return next((found[metric] for metric in metrics if metric in found), None)


def _paired_evidence(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """The paired comparisons ``rows`` (label, comparison) in words: median ratio, share of pairs, p, seeds."""
    return "; ".join(f"{label}: median ratio {c['median_ratio']:.3g}, lower in {100 * c['share_lower']:.0f} % of {c['pairs']} pairs, "
                     f"p = {c['p_value']:.2g} ({len(c['seeds'])} seed(s))" for label, c in rows)


def _favours_first(comparison: dict[str, Any]) -> bool:
    """Whether a paired comparison favours its first method: median ratio below 1 at p < :data:`SIGNIFICANCE`."""
    return comparison["median_ratio"] < 1 and comparison["p_value"] < SIGNIFICANCE


def _judge_paired(claim: str, rows: list[tuple[str, dict[str, Any]]], statistic: str, missing: str,
                  name_held: bool = False) -> Claim:
    """A claim that ``first`` beats ``second`` in every paired comparison of ``rows`` (label, comparison):
    reproduced when each has its median ratio below 1 at Wilcoxon p < 0.05 with two or more seeds; not
    reproduced when one with two or more seeds does not; not testable with fewer seeds (or ``missing``
    when there is no comparison at all). A comparison with one seed does not decide; the verdict says it is there.
    With ``name_held``, a claim not reproduced also names the comparisons where it does hold."""
    if not rows:
        return Claim(claim, missing, "—", NOT_TESTABLE)
    evidence = _paired_evidence(rows)
    enough = [(label, c) for label, c in rows if len(c["seeds"]) >= 2]
    helped = [_favours_first(c) for _, c in enough]
    if not enough:
        verdict = f"{NOT_TESTABLE} (one seed so far)"
    elif not all(helped):
        verdict = f"{NOT_REPRODUCED} (" + "; ".join(label for (label, _), ok in zip(enough, helped) if not ok) + ")"
        held = [label for (label, _), ok in zip(enough, helped) if ok]
        if name_held and held:
            verdict += f"; it holds on {', '.join(held)}"
        verdict += _one_seed_so_far([label for label, c in rows if len(c["seeds"]) < 2])
    elif len(enough) == len(rows):
        verdict = REPRODUCED
    else:
        verdict = f"{REPRODUCED} where two or more seeds are in; the rest one seed"
    return Claim(claim, evidence, statistic, verdict)


def _one_seed_so_far(labels: list[str]) -> str:
    """The verdict's note naming the comparisons that have one seed so far (empty without any)."""
    return f"; one seed so far on {', '.join(labels)}" if labels else ""


def _metric_name(rows: list[tuple[str, dict[str, Any]]]) -> str:
    energy = [c["metric"] for _, c in rows if c["metric"].startswith("mse_e")]
    return "MSE_E by the tight solver" if energy and all(m == "mse_e_tight" for m in energy) else "MSE_E"


def _ingredient(results: dict[str, Any], claim: str, first: str, second: str, systems: tuple[str, ...]) -> Claim:
    """An ingredient of MDANN judged by the ablation's paired comparison of arms ``first`` (with it)
    and ``second`` (without) on every setting of ``systems``: it must lower the energy error on each.
    A verdict reached before every such setting of the ablation has the comparison names the ones missing."""
    paired = results.get("ablation", {}).get("paired", {})
    rows = [(key, c) for key, comparisons in paired.items() if key.startswith(systems)
            if (c := _comparison(comparisons, first, second, ENERGY_METRICS)) is not None]
    names = " or the ".join(system.replace("-", " ") for system in systems)
    missing = f"the ablation (`mdann reproduce ablation`) has not yet evaluated both arms on the {names}"
    judged = _judge_paired(claim, rows, f"paired per-trajectory {_metric_name(rows)} ratio with/without, Wilcoxon signed-rank, "
                           f"p < {SIGNIFICANCE}", missing, name_held=True)
    compared = {key for key, _ in rows}
    waiting = [setting.key for setting in EXPERIMENTS["ablation"].settings if setting.key.startswith(systems) and setting.key not in compared]
    if rows and waiting:
        return dataclasses.replace(judged, verdict=f"{judged.verdict}; not yet evaluated on {', '.join(waiting)}")
    return judged


BASELINES = tuple(model for model in MODEL_NAMES if model != "mdann")


def _baseline_rows(label: str, entry: dict[str, Any]) -> tuple[list[tuple[str, dict[str, Any]]], list[str]]:
    """MDANN's paired comparisons with each baseline in its ``entry``, by MSE_q and by MSE_E, and the
    baselines it has none with."""
    rows, absent = [], []
    for baseline in BASELINES:
        found = [(f"{label}against {LABELS[baseline]}, {name}", c) for metrics, name in ((("mse_q",), "MSE_q"), (ENERGY_METRICS, "MSE_E"))
                 if (c := _comparison(entry.get("paired", []), "mdann", baseline, metrics)) is not None]
        rows += found
        if not found:
            absent.append(LABELS[baseline])
    return rows, absent


def _lead(claim: str, rows: list[tuple[str, dict[str, Any]]], absent: str) -> Claim:
    """MDANN's lead over the baselines judged by its paired comparisons ``rows``; a verdict in its
    favour says which comparisons (``absent``, in words) are not in yet."""
    judged = _judge_paired(claim, rows, f"paired per-trajectory ratio MDANN / baseline over the seeds both have ({_metric_name(rows)}), "
                           f"Wilcoxon signed-rank, p < {SIGNIFICANCE}", "MDANN and the baselines have no per-trajectory values side by side yet")
    if absent and judged.verdict.startswith(REPRODUCED):
        return dataclasses.replace(judged, verdict=f"{judged.verdict}; not yet compared with {absent}")
    return judged


def _outperforms(table_name: str, title: str, results: dict[str, Any]) -> Claim:
    rows, absent = _baseline_rows("", results.get(table_name, {}).get("mdann", {}))
    return _lead(f"{title}: MDANN outperforms every baseline, in MSE_q and in MSE_E", rows, ", ".join(absent))


def _outperforms_at_every_mass(results: dict[str, Any]) -> Claim:
    sweep = results.get("stiffness", {})
    rows, absent = [], []
    for mass in _sweep_masses(sweep):
        found, missing = _baseline_rows(f"m2 = {mass}, ", sweep.get("mdann", {}).get(mass, {}))
        rows += found
        if missing:
            absent.append(f"{', '.join(missing)} at m2 = {mass}")
    return _lead("Figure 7: MDANN outperforms every baseline at every mass, in MSE_q and in MSE_E", rows, "; ".join(absent))


def _radial_scaling(results: dict[str, Any]) -> Claim:
    return _ingredient(results, "Radial scaling (scales 1…16) improves MDANN's learning of fast subprocesses (the stiff double pendulum)",
                       "mdann", "mdann-single-scale", ("double-pendulum",))


def _lead_needs_radial_scaling(results: dict[str, Any]) -> Claim:
    """MDANN's lead over CLNN on the stiff double pendulum credited to its radial scaling, as the paper credits
    the multiscale module: judged by the ablation's paired energy-error comparisons of MDANN and of its
    single-scale arm with CLNN. Reproduced when, on every double-pendulum setting compared, MDANN beats CLNN
    and the arm without the radial scaling does not; not reproduced where the single-scale arm leads too (the
    lead stands without the radial scaling) or where MDANN does not lead (there is no lead to credit)."""
    claim = "MDANN's lead over CLNN on the stiff double pendulum comes from its radial scaling (without it, no lead)"
    by_setting = {}
    for key, comparisons in results.get("ablation", {}).get("paired", {}).items():
        pair = tuple(_comparison(comparisons, first, "clnn", ENERGY_METRICS) for first in ("mdann", "mdann-single-scale"))
        if key.startswith("double-pendulum") and None not in pair:
            by_setting[key] = pair
    if not by_setting:
        return Claim(claim, "the ablation has not yet set MDANN and its single-scale arm beside CLNN on the double pendulum", "—",
                     NOT_TESTABLE)
    rows = [row for key, (lead, without) in by_setting.items()
            for row in ((f"{key}, MDANN against CLNN", lead), (f"{key}, single-scale MDANN against CLNN", without))]
    statistic = (f"paired per-trajectory ratios MDANN / CLNN and single-scale MDANN / CLNN ({_metric_name(rows)}), Wilcoxon "
                 f"signed-rank, p < {SIGNIFICANCE}; a lead without the radial scaling, or none with it, refutes the claim")
    enough = {key: pair for key, pair in by_setting.items() if all(len(c["seeds"]) >= 2 for c in pair)}
    if not enough:
        return Claim(claim, _paired_evidence(rows), statistic, f"{NOT_TESTABLE} (one seed so far)")
    no_lead = [key for key, (lead, _) in enough.items() if not _favours_first(lead)]
    kept = [key for key, (lead, without) in enough.items() if _favours_first(lead) and _favours_first(without)]
    reasons = ([f"without the radial scaling MDANN still beats CLNN ({', '.join(kept)})"] if kept else []) + (
        [f"MDANN does not beat CLNN ({', '.join(no_lead)})"] if no_lead else [])
    verdict = f"{NOT_REPRODUCED}: {'; '.join(reasons)}" if reasons else REPRODUCED
    verdict += _one_seed_so_far([key for key in by_setting if key not in enough])
    waiting = [setting.key for setting in EXPERIMENTS["ablation"].settings
               if setting.key.startswith("double-pendulum") and setting.key not in by_setting]
    if waiting:
        verdict = f"{verdict}; not yet evaluated on {', '.join(waiting)}"
    return Claim(claim, _paired_evidence(rows), statistic, verdict)


def _modularity(results: dict[str, Any]) -> Claim:
    return _ingredient(results, "MDANN's modular potential (per-body and pairwise terms) beats one global potential",
                       "mdann", "mdann-global", ("coupled-pendulum", "double-pendulum"))


def _mast(results: dict[str, Any]) -> list[Claim]:
    table = results.get("table3", {})
    rows = []
    for key, name, unit in (("speed_error", "top-node speed error", "m/s"), ("constraint_error", "constraint error", "")):
        claim = f"Table 3: the learned control's {name} at n = 5, 10, 15: " + ", ".join(
            f"{paper.TABLE_3[n][key]:.1e}" for n in (5, 10, 15)) + (f" {unit}" if unit else "")
        parts, failed = [], []
        for n in (5, 10, 15):
            learned = table.get(str(n), {}).get("learned")
            deployed = None if learned is None else learned.get("paper_solver")
            if deployed is None:
                parts.append(f"n = {n}: not deployed")
                continue
            ours = deployed["max_speed_error" if key == "speed_error" else "max_constraint_error"]
            parts.append(f"n = {n}: {ours:.1e}")
            if not ours <= paper.TABLE_3[n][key]:
                failed.append(f"n = {n}")
        tested = [p for p in parts if "not deployed" not in p]
        verdict = NOT_TESTABLE if not tested else REPRODUCED if not failed else f"{NOT_REPRODUCED} ({', '.join(failed)})"
        if tested and len(tested) < 3 and not failed:
            verdict = f"{REPRODUCED} at {', '.join(p.split(':')[0] for p in tested)}; the rest not deployed"
        rows.append(Claim(claim, "ours: " + "; ".join(parts), "maximum over the deployment, learned control deployed with the paper's dopri5 "
                          "(rtol 1e-6, atol 1e-9)", verdict))
    return rows


def evaluate_claims(results: dict[str, Any], experiments: list[str]) -> list[Claim]:
    """The paper's claims that ``experiments`` speak to, judged on ``results`` (the contents of
    ``results.json``); a claim whose cells are not all evaluated yet is not testable here."""
    claims: list[Claim] = []
    if "table1" in experiments:
        claims += [_ranking("table1", "Table 1 (coupled pendulum)", results), _outperforms("table1", "Table 1 (coupled pendulum)", results)]
        claims += _reported_values("table1", "Table 1", results, paper.TABLE_1, {"mdann": " (the paper's text says 2.590e-3)"})
    if "table2" in experiments:
        claims += [_ranking("table2", "Table 2 (double pendulum, m2 = 100)", results),
                   _outperforms("table2", "Table 2 (double pendulum, m2 = 100)", results)]
        claims += _reported_values("table2", "Table 2", results, paper.TABLE_2)
    if "stiffness" in experiments:
        claims += [_energy_grows(results), _best_at_every_mass(results), _outperforms_at_every_mass(results)]
    if "table1" in experiments or "table2" in experiments:
        claims.append(_baselines_overfit(results))
    if "stiffness" in experiments or "ablation" in experiments:
        claims.append(_radial_scaling(results))
    if "ablation" in experiments:
        claims += [_lead_needs_radial_scaling(results), _modularity(results)]
    if "table3" in experiments:
        claims += _mast(results)
    return claims


def markdown(claims: list[Claim]) -> list[str]:
    """The claims table of ``report.md``."""
    lines = ["## The paper's claims, judged", "", "| claim | our evidence | statistic | verdict |", "|---|---|---|---|"]
    lines += [f"| {c.claim} | {c.evidence} | {c.statistic} | **{c.verdict}** |" for c in claims]
    return lines + ["", RULES, ""]


__all__ = ["NOT_REPRODUCED", "NOT_TESTABLE", "REPRODUCED", "RULES", "Claim", "evaluate_claims", "markdown"]
