"""The claims table: each rule against results built by hand, where the verdict is known."""

from __future__ import annotations

import copy

from mdann import paper
from mdann.claims import NOT_REPRODUCED, NOT_TESTABLE, REPRODUCED, evaluate_claims

MODELS = ("node", "mechanics-nn", "clnn", "mdann")


def _entry(mse_q: float, mse_e: float, **extra) -> dict:
    return {"mse_q": {"mean": mse_q, "std": 0.0}, "mse_e": {"mean": mse_e, "std": 0.0}, **extra}


def _paired(first: str, second: str, metric: str, ratio: float, p: float, seeds: int = 3) -> dict:
    return {"first": first, "second": second, "metric": metric, "comparison": "", "seeds": list(range(seeds)),
            "pairs": 100 * seeds, "median_ratio": ratio, "share_lower": 0.6, "p_value": p}


def _as_paper(reported: dict) -> dict:
    """Every method at exactly the paper's means, MDANN ahead of each baseline in paired comparisons."""
    table = {m: _entry(reported[m]["mse_q"][0], reported[m]["mse_e"][0], final_loss=1e-3 if m in ("node", "mechanics-nn") else 1e-2)
             for m in MODELS}
    table["mdann"]["paired"] = [_paired("mdann", m, metric, 0.5, 1e-4) for m in MODELS[:3] for metric in ("mse_q", "mse_e")]
    return table


def _by_claim(claims, start: str):
    found = [c for c in claims if c.claim.startswith(start)]
    assert len(found) == 1, start
    return found[0]


def test_the_papers_own_numbers_reproduce_every_table_claim():
    results = {"table1": _as_paper(paper.TABLE_1), "table2": _as_paper(paper.TABLE_2)}
    claims = evaluate_claims(results, ["table1", "table2"])
    assert len(claims) == 2 * (2 + len(MODELS)) + 1
    assert all(c.verdict == REPRODUCED for c in claims), [c for c in claims if c.verdict != REPRODUCED]
    assert "2.590e-3" in _by_claim(claims, "Table 1, MDANN").claim  # the paper's text/table mismatch, named


def test_a_swapped_ranking_and_a_value_beyond_the_papers_spread_are_not_reproduced():
    table = _as_paper(paper.TABLE_1)
    table["clnn"], table["mdann"] = copy.deepcopy(table["mdann"]), copy.deepcopy(table["clnn"])
    claims = evaluate_claims({"table1": table}, ["table1"])
    assert _by_claim(claims, "Table 1 (coupled pendulum): the methods rank").verdict == NOT_REPRODUCED
    mean, spread = paper.TABLE_1["mdann"]["mse_e"]
    assert mean + spread < table["mdann"]["mse_e"]["mean"]
    # CLNN's MSE_q (4.343e-2) lies within MDANN's reported 3.214e-2 ± 1.132e-2; its MSE_E (2.49) does not
    assert _by_claim(claims, "Table 1, MDANN").verdict == f"{NOT_REPRODUCED} (MSE_E)"
    assert _by_claim(claims, "Table 1, CLNN").verdict == REPRODUCED  # below the paper's values: beaten counts


def test_energy_errors_are_judged_by_the_tight_solver_where_a_cell_has_it():
    table = _as_paper(paper.TABLE_2)
    mean, spread = paper.TABLE_2["mdann"]["mse_e"]
    table["mdann"]["mse_e"]["mean"] = 40.0  # the protocol solver's floor hides the model
    claims = evaluate_claims({"table2": table}, ["table2"])
    assert _by_claim(claims, "Table 2, MDANN").verdict == f"{NOT_REPRODUCED} (MSE_E)"
    table["mdann"]["tight"] = {"mse_e": {"mean": mean + 0.5 * spread, "std": 0.0}}
    row = _by_claim(evaluate_claims({"table2": table}, ["table2"]), "Table 2, MDANN")
    assert row.verdict == REPRODUCED and "MSE_E: tight solver" in row.statistic


def test_a_ranking_must_hold_for_every_seed():
    table = _as_paper(paper.TABLE_1)
    for m in MODELS:
        q, e = table[m]["mse_q"]["mean"], table[m]["mse_e"]["mean"]
        table[m].update(seeds=[0, 1], per_seed=[{"mse_q": {"mean": q, "std": 0}, "mse_e": {"mean": e, "std": 0}}] * 2,
                        mse_q_across_seeds={"mean": q, "std": 0}, mse_e_across_seeds={"mean": e, "std": 0})
    assert _by_claim(evaluate_claims({"table1": table}, ["table1"]), "Table 1 (coupled pendulum): the methods rank").verdict == REPRODUCED
    clnn_q = table["clnn"]["mse_q"]["mean"]
    table["mdann"]["per_seed"] = [table["mdann"]["per_seed"][0], {"mse_q": {"mean": 2 * clnn_q, "std": 0}, "mse_e": table["mdann"]["per_seed"][0]["mse_e"]}]
    row = _by_claim(evaluate_claims({"table1": table}, ["table1"]), "Table 1 (coupled pendulum): the methods rank")
    assert row.verdict == NOT_REPRODUCED and "(2 seeds)" in row.statistic


def test_the_stiffness_claims_follow_the_sweep():
    def sweep(values):  # model -> MSE_E at m2 = 100, 200, 300, 400
        return {m: {f"{mass:g}": _entry(0.1, value) for mass, value in zip((100, 200, 300, 400), values[m])} for m in MODELS}

    growing = {"node": [4, 5, 6, 7], "mechanics-nn": [3, 4, 5, 6], "clnn": [2, 3, 4, 5], "mdann": [1, 2, 3, 4]}
    claims = evaluate_claims({"stiffness": sweep(growing)}, ["stiffness"])
    assert _by_claim(claims, "Figure 7: the energy error grows").verdict == REPRODUCED
    assert _by_claim(claims, "Figure 7: MDANN has the lowest").verdict == REPRODUCED
    assert _by_claim(claims, "Radial scaling").verdict == NOT_TESTABLE
    flat = {**growing, "mechanics-nn": [3, 2, 5, 6], "mdann": [1, 2, 3, 5.5]}
    claims = evaluate_claims({"stiffness": sweep(flat)}, ["stiffness"])
    assert _by_claim(claims, "Figure 7: the energy error grows").verdict == f"{NOT_REPRODUCED} for MechanicsNN"
    row = _by_claim(claims, "Figure 7: MDANN has the lowest")
    assert row.verdict == NOT_REPRODUCED and "m2 = 400, seed 0: CLNN" in row.evidence
    partial = sweep(growing)
    del partial["node"]
    assert _by_claim(evaluate_claims({"stiffness": partial}, ["stiffness"]), "Figure 7: the energy").verdict == NOT_TESTABLE


def test_the_stiffness_claims_rest_only_on_masses_where_every_method_is_evaluated():
    """A method missing at a mass takes that mass out of both Figure 7 claims, and the verdict says so:
    CLNN beating MDANN at m2 = 400 where NODE is not in yet does not count, nor does NODE's lower error
    at m2 = 300 count as growth it was never measured at."""
    values = {"node": [4, 5, 6, 7], "mechanics-nn": [3, 4, 5, 6], "clnn": [2, 3, 4, 0.5], "mdann": [1, 2, 3, 4]}
    sweep = {m: {f"{mass:g}": _entry(0.1, value) for mass, value in zip((100, 200, 300, 400), values[m])} for m in MODELS}
    del sweep["node"]["400"]
    claims = evaluate_claims({"stiffness": sweep}, ["stiffness"])
    lowest = _by_claim(claims, "Figure 7: MDANN has the lowest")
    assert lowest.verdict == f"{REPRODUCED} at m2 = 100, 200, 300; not yet evaluated: NODE at m2 = 400"
    assert lowest.evidence == "MDANN lowest at m2 = 100, 200, 300"
    assert _by_claim(claims, "Figure 7: the energy error grows").verdict == f"{REPRODUCED} at m2 = 100, 200, 300; not yet evaluated: NODE at m2 = 400"
    for model in ("node", "mechanics-nn"):  # the baselines at m2 = 100 only, as in a run under way
        sweep[model] = {"100": sweep[model]["100"]}
    claims = evaluate_claims({"stiffness": sweep}, ["stiffness"])
    assert _by_claim(claims, "Figure 7: MDANN has the lowest").verdict.startswith(f"{REPRODUCED} at m2 = 100; not yet evaluated: NODE, MechanicsNN at m2 = 200;")
    assert _by_claim(claims, "Figure 7: the energy error grows").verdict == NOT_TESTABLE
    sweep["node"]["400"] = _entry(0.1, 7)
    sweep["mechanics-nn"]["400"] = _entry(0.1, 6)
    row = _by_claim(evaluate_claims({"stiffness": sweep}, ["stiffness"]), "Figure 7: MDANN has the lowest")
    assert row.verdict.startswith(f"{NOT_REPRODUCED} at m2 = 100, 400;") and "m2 = 400, seed 0: CLNN" in row.evidence


def test_a_carried_cell_is_named_in_the_sweeps_statistic():
    sweep = {m: {"100": _entry(0.1, scale)} for m, scale in zip(MODELS, (4, 3, 2, 1))}
    sweep["clnn"]["100"]["carried"] = True
    row = _by_claim(evaluate_claims({"stiffness": sweep}, ["stiffness"]), "Figure 7: MDANN has the lowest")
    assert row.statistic == "means over test trajectories, judged per seed (seed(s) 0); cells read as: one seed; one seed, carried from an earlier run (†)"


def test_overfitting_needs_the_baselines_to_fit_the_training_data_at_least_as_well():
    table = _as_paper(paper.TABLE_2)
    assert _by_claim(evaluate_claims({"table2": table}, ["table2"]), "NODE and MechanicsNN").verdict == REPRODUCED
    table["node"]["final_loss"] = table["mechanics-nn"]["final_loss"] = 1.0
    row = _by_claim(evaluate_claims({"table2": table}, ["table2"]), "NODE and MechanicsNN")
    assert row.verdict.startswith(NOT_REPRODUCED) and "underfit" in row.verdict


def test_the_mast_claims_judge_each_deployed_learned_control_with_the_papers_solver():
    deployed = {"paper_solver": {"max_speed_error": 5e-6, "max_constraint_error": 1e-6}}
    results = {"table3": {"5": {"learned": deployed}, "10": {"exact": {}}, "15": {}}}
    speed, constraint = (c for c in evaluate_claims(results, ["table3"]) if c.claim.startswith("Table 3"))
    assert speed.verdict == f"{REPRODUCED} at n = 5; the rest not deployed" and "n = 10: not deployed" in speed.evidence
    assert constraint.verdict == f"{NOT_REPRODUCED} (n = 5)"  # 1e-6 against the paper's 8.5e-8
    assert all(c.verdict == NOT_TESTABLE for c in evaluate_claims({"table3": {}}, ["table3"]))


def test_only_the_experiments_run_are_judged():
    claims = evaluate_claims({"table2": _as_paper(paper.TABLE_2)}, ["table2"])
    assert not [c for c in claims if c.claim.startswith(("Table 1", "Figure 7", "Table 3", "Radial"))]


def test_mdanns_lead_is_judged_by_its_paired_comparison_with_each_baseline():
    table = _as_paper(paper.TABLE_1)

    def verdict():
        return _by_claim(evaluate_claims({"table1": table}, ["table1"]), "Table 1 (coupled pendulum): MDANN outperforms").verdict

    table["mdann"]["paired"].append(_paired("mdann", "clnn", "mse_e_tight", 1.3, 1e-3))  # the tight solver's energy error rules
    assert verdict() == f"{NOT_REPRODUCED} (against CLNN, MSE_E)"
    table["mdann"]["paired"][-1] = _paired("mdann", "clnn", "mse_e_tight", 0.9, 0.2)  # lower, but not significantly
    assert verdict() == f"{NOT_REPRODUCED} (against CLNN, MSE_E)"
    table["mdann"]["paired"] = [row for row in table["mdann"]["paired"] if row["second"] != "node"]
    table["mdann"]["paired"][-1] = _paired("mdann", "clnn", "mse_e_tight", 0.9, 0.01)
    assert verdict() == f"{REPRODUCED}; not yet compared with NODE"
    table["mdann"]["paired"] = [_paired(**{**row, "seeds": 1}) for row in
                                ({k: r[k] for k in ("first", "second", "metric")} | {"ratio": r["median_ratio"], "p": r["p_value"]}
                                 for r in table["mdann"]["paired"])]
    assert verdict() == f"{NOT_TESTABLE} (one seed so far)"
    del table["mdann"]["paired"]
    assert verdict() == NOT_TESTABLE


def test_an_ingredient_is_judged_by_the_ablations_paired_comparison():
    def row(first, second, ratio, p, seeds):
        return _paired(first, second, "mse_e_tight", ratio, p, seeds)

    def results(ratio_100, p_100, ratio_400, p_400, seeds=3):
        return {"ablation": {"paired": {
            "double-pendulum-m2=100": [row("mdann", "mdann-single-scale", ratio_100, p_100, seeds)],
            "double-pendulum-m2=400": [row("mdann", "mdann-single-scale", ratio_400, p_400, seeds)],
        }}}

    def verdict(r):
        return _by_claim(evaluate_claims(r, ["ablation"]), "Radial scaling").verdict

    assert verdict(results(0.7, 1e-4, 0.8, 1e-3)) == REPRODUCED
    assert verdict(results(0.7, 1e-4, 0.95, 0.3)) == f"{NOT_REPRODUCED} (double-pendulum-m2=400); it holds on double-pendulum-m2=100"
    assert verdict(results(1.2, 1e-4, 0.8, 1e-3)) == (  # significant, the wrong way at 100; where it holds is named
        f"{NOT_REPRODUCED} (double-pendulum-m2=100); it holds on double-pendulum-m2=400")
    assert verdict(results(1.2, 1e-4, 0.95, 0.3)) == f"{NOT_REPRODUCED} (double-pendulum-m2=100; double-pendulum-m2=400)"
    assert verdict(results(0.7, 1e-4, 0.8, 1e-3, seeds=1)) == f"{NOT_TESTABLE} (one seed so far)"
    one_seed_at_400 = results(1.2, 1e-4, 0.8, 1e-3)
    one_seed_at_400["ablation"]["paired"]["double-pendulum-m2=400"] = [row("mdann", "mdann-single-scale", 0.9, 0.3, 1)]
    assert verdict(one_seed_at_400) == f"{NOT_REPRODUCED} (double-pendulum-m2=100); one seed so far on double-pendulum-m2=400"
    assert verdict({}) == NOT_TESTABLE
    # a verdict reached on some of the ablation's settings of the claim's systems names the others
    only_100 = {"ablation": {"paired": {"double-pendulum-m2=100": results(0.7, 1e-4, 0.8, 1e-3)["ablation"]["paired"]["double-pendulum-m2=100"]}}}
    assert verdict(only_100) == f"{REPRODUCED}; not yet evaluated on double-pendulum-m2=400"
    coupled = {"ablation": {"paired": {"coupled-pendulum": [row("mdann", "mdann-global", 1.3, 1e-6, 3)]}}}
    assert _by_claim(evaluate_claims(coupled, ["ablation"]), "MDANN's modular potential").verdict == (
        f"{NOT_REPRODUCED} (coupled-pendulum); not yet evaluated on double-pendulum-m2=100, double-pendulum-m2=400")
    assert verdict(coupled) == NOT_TESTABLE  # the coupled pendulum does not count for the claim about the double pendulum
    assert _by_claim(evaluate_claims({}, ["ablation"]), "Radial scaling").evidence.endswith("both arms on the double pendulum")
    modular = _by_claim(evaluate_claims({}, ["ablation"]), "MDANN's modular potential")
    assert modular.verdict == NOT_TESTABLE and modular.evidence.endswith("both arms on the coupled pendulum or the double pendulum")


def test_the_lead_over_clnn_is_credited_to_radial_scaling_only_where_mdann_leads_and_the_single_scale_arm_does_not():
    def against_clnn(without: tuple, lead: tuple = (0.03, 1e-50)) -> list[dict]:
        """MDANN's and the single-scale arm's paired comparisons with CLNN: (median ratio, p[, seeds]) each."""
        return [_paired("mdann", "clnn", "mse_e_tight", *lead), _paired("mdann-single-scale", "clnn", "mse_e_tight", *without)]

    def results(at_100: list, at_400: list | None = None):
        paired = {"double-pendulum-m2=100": at_100} | ({} if at_400 is None else {"double-pendulum-m2=400": at_400})
        return {"ablation": {"paired": paired}}

    def judged(r):
        return _by_claim(evaluate_claims(r, ["ablation"]), "MDANN's lead over CLNN")

    kept = judged(results(against_clnn((0.07, 1e-40)), against_clnn((0.5, 1e-3))))
    assert kept.verdict == (f"{NOT_REPRODUCED}: without the radial scaling MDANN still beats CLNN "
                            "(double-pendulum-m2=100, double-pendulum-m2=400)")
    assert "double-pendulum-m2=100, single-scale MDANN against CLNN: median ratio 0.07" in kept.evidence
    assert "double-pendulum-m2=400, MDANN against CLNN: median ratio 0.03" in kept.evidence
    assert judged(results(against_clnn((1.3, 1e-4)), against_clnn((0.9, 0.4)))).verdict == REPRODUCED  # behind CLNN, or no significant lead
    assert judged(results(against_clnn((1.3, 1e-4)))).verdict == f"{REPRODUCED}; not yet evaluated on double-pendulum-m2=400"
    no_lead = judged(results(against_clnn((1.3, 1e-4)), against_clnn((1.5, 1e-6), lead=(1.2, 1e-3))))
    assert no_lead.verdict == f"{NOT_REPRODUCED}: MDANN does not beat CLNN (double-pendulum-m2=400)"  # no lead to credit
    assert judged(results(against_clnn((0.07, 1e-40, 1)))).verdict == f"{NOT_TESTABLE} (one seed so far)"
    one_seed_at_400 = [_paired("mdann", "clnn", "mse_e_tight", 0.05, 1e-9, 1), _paired("mdann-single-scale", "clnn", "mse_e_tight", 0.1, 1e-9, 1)]
    assert judged(results(against_clnn((0.07, 1e-40)), one_seed_at_400)).verdict == (  # compared, on one seed: not "not yet evaluated"
        f"{NOT_REPRODUCED}: without the radial scaling MDANN still beats CLNN (double-pendulum-m2=100); one seed so far on double-pendulum-m2=400")
    assert judged(results(against_clnn((1.3, 1e-4))[1:])).verdict == NOT_TESTABLE  # MDANN not yet beside CLNN
    assert judged({}).verdict == NOT_TESTABLE
    coupled = {"ablation": {"paired": {"coupled-pendulum": against_clnn((0.5, 1e-9))}}}
    assert judged(coupled).verdict == NOT_TESTABLE  # the claim is about the stiff double pendulum


def test_the_sweeps_claims_name_each_distinct_reading_of_its_cells_once():
    def cell(mse_e: float, tight: bool, seeds: int) -> dict:
        entry = {"mse_e": {"mean": mse_e}, "mse_q": {"mean": 1.0}}
        if tight:
            entry["tight"] = {"mse_e": {"mean": mse_e}}
        if seeds > 1:
            entry |= {"mse_e_across_seeds": {"mean": mse_e}, "seeds": list(range(seeds))}
        return entry

    sweep = {model: {"100": cell(scale, True, 3), "200": cell(2 * scale, False, 1)}
             for model, scale in (("node", 10.0), ("mechanics-nn", 10.0), ("clnn", 5.0), ("mdann", 1.0))}
    row = _by_claim(evaluate_claims({"stiffness": sweep}, ["stiffness"]), "Figure 7: MDANN has the lowest energy error")
    assert row.verdict.startswith(f"{REPRODUCED} at m2 = 100, 200; not yet evaluated:")
    assert row.statistic == "means over test trajectories, judged per seed (seed(s) 0); cells read as: one seed; tight solver, lowest seed"


def test_the_sweeps_claims_hold_for_every_seed_not_only_for_the_mean_across_seeds():
    """Each seed is one replicate of the sweep: a trend or a lead that the across-seed means show but one
    seed does not is not reproduced, and the verdict's evidence names that seed."""
    def cell(*seed_means: float) -> dict:
        per_seed = [{"mse_q": {"mean": 1.0}, "mse_e": {"mean": value}} for value in seed_means]
        mean = sum(seed_means) / len(seed_means)
        return {"mse_q": {"mean": 1.0}, "mse_e": {"mean": seed_means[0]}, "seeds": list(range(len(seed_means))),
                "per_seed": per_seed, "mse_q_across_seeds": {"mean": 1.0}, "mse_e_across_seeds": {"mean": mean}}

    sweep = {"node": {"100": cell(10, 10), "200": cell(20, 20)}, "mechanics-nn": {"100": cell(3, 9), "200": cell(12, 8)},
             "clnn": {"100": cell(2, 2), "200": cell(3, 0.5)}, "mdann": {"100": cell(1, 1), "200": cell(2, 1)}}
    claims = evaluate_claims({"stiffness": sweep}, ["stiffness"])
    grows = _by_claim(claims, "Figure 7: the energy error grows")  # means: MechanicsNN 6 to 10, MDANN 1 to 1.5
    assert grows.verdict.startswith(f"{NOT_REPRODUCED} for MechanicsNN, CLNN, MDANN at m2 = 100, 200; not yet evaluated:")
    assert "MechanicsNN 6.00e+00, 1.00e+01 (does not grow for seed(s) 1)" in grows.evidence
    assert "judged per seed (seed(s) 0, 1)" in grows.statistic
    lowest = _by_claim(claims, "Figure 7: MDANN has the lowest")  # the means at m2 = 200: CLNN 1.75, MDANN 1.5
    assert lowest.verdict.startswith(NOT_REPRODUCED) and lowest.evidence == "m2 = 200, seed 1: CLNN 5.00e-01 against MDANN 1.00e+00"
    sweep["clnn"]["200"] = cell(3, 4)
    sweep["mechanics-nn"]["200"] = cell(12, 10)
    sweep["mdann"]["200"] = cell(2, 1.5)
    claims = evaluate_claims({"stiffness": sweep}, ["stiffness"])
    assert _by_claim(claims, "Figure 7: the energy error grows").verdict.startswith(f"{REPRODUCED} at m2 = 100, 200;")
    assert _by_claim(claims, "Figure 7: MDANN has the lowest").verdict.startswith(f"{REPRODUCED} at m2 = 100, 200;")
    del sweep["mdann"]["200"]["per_seed"][1], sweep["mdann"]["200"]["seeds"][1]  # seed 1 not yet evaluated there
    row = _by_claim(evaluate_claims({"stiffness": sweep}, ["stiffness"]), "Figure 7: the energy error grows")
    assert row.verdict.startswith(REPRODUCED) and "judged per seed (seed(s) 0, 1)" in row.statistic


def test_energy_claims_read_the_tight_solver_over_every_seed(tmp_path, write_metrics):
    """A cell's tight evaluation is summarized across its seeds like the protocol's (each seed's mean over
    trajectories, then their mean), and the claims read it there: Table 1's values as the tight mean of
    the seeds, its ranking per seed of the tight evaluation, so that a seed with another order counts."""
    import numpy as np

    from mdann.experiments import EXPERIMENTS
    from mdann.runs import Layout, run_entry

    layout = Layout(tmp_path)
    setting = EXPERIMENTS["table1"].settings[0]
    tight = {"node": (40.0, 40.0), "mechanics-nn": (30.0, 30.0), "clnn": (20.0, 5.0), "mdann": (10.0, 10.0)}  # CLNN's seed 1 beats MDANN's
    for rank, model in enumerate(MODELS):
        for seed in (0, 1):
            run = layout.run(setting, model, seed)
            write_metrics(run, [1e3 * (4 - rank)] * 3)  # the protocol's solver: the paper's order at its floor
            write_metrics(run, [tight[model][seed], 2 * tight[model][seed]], file="metrics_tight.json")
    entries = {model: run_entry(layout, setting, model) for model in MODELS}
    summary = entries["clnn"]["tight"]
    assert summary["seeds"] == [0, 1] and np.isclose(summary["mse_e_across_seeds"]["mean"], np.mean([1.5 * 20.0, 1.5 * 5.0]))
    assert entries["clnn"]["tight"]["mse_e"]["mean"] == 1.5 * 20.0  # the lowest seed's own statistics stay
    claims = evaluate_claims({"table1": entries}, ["table1"])
    row = _by_claim(claims, "Table 1, CLNN")
    assert "MSE_E: tight solver, mean of 2 seeds" in row.statistic and f"MSE_E {1.5 * 12.5:.2e}" in row.evidence
    ranking = _by_claim(claims, "Table 1 (coupled pendulum): the methods rank")
    assert ranking.verdict == NOT_REPRODUCED and "(the seeds disagree)" in ranking.evidence.split("MSE_E")[1]
    assert "(2 seeds)" in ranking.statistic and "MSE_E by the tight solver" in ranking.statistic
    for entry in entries.values():  # only the lowest seed evaluated by the tight solver: the statistic says so
        for key in ("seeds", "per_seed", "mse_e_across_seeds"):
            entry["tight"].pop(key)
    ranking = _by_claim(evaluate_claims({"table1": entries}, ["table1"]), "Table 1 (coupled pendulum): the methods rank")
    assert ranking.statistic.endswith("(2 seeds); MSE_E by the tight solver (1 seed(s))")
