"""The ablation grid: the global multiscale potential, the arms as methods, and the paired comparison."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import wilcoxon

from mdann.catalog import LABELS, VARIANTS, method_model
from mdann.errors import ConfigurationError
from mdann.experiments import ABLATION_ARMS, EXPERIMENTS, paired_comparison
from mdann.models import MultiscaleGlobalPotential, make_model, parameter_count
from mdann.reproduce import TrainingTask, training_config
from mdann.rollout import RK4
from mdann.runs import Layout
from mdann.systems import make_system


def test_the_global_potential_is_the_sum_of_its_subnetworks_at_the_scaled_positions():
    system = make_system("double-pendulum", {})
    center, spread = np.array([0.1, -0.5]), 0.7
    model = make_model("mdann", system, 2, key=jax.random.PRNGKey(3), dtype=jnp.float64, normalization=(center, spread),
                       options={"potential": "global", "width": "16"})
    potential = model.potential
    assert isinstance(potential, MultiscaleGlobalPotential)
    q = jnp.array([[0.3, -0.9], [1.1, -1.4]])
    x = ((q - center) / spread).reshape(-1)
    expected = 0.0
    for k, alpha in enumerate(potential.scales):  # each subnetwork called on its own
        net = jax.tree_util.tree_map(lambda leaf: leaf[k] if eqx.is_array(leaf) else leaf, potential.nets)
        expected += net(alpha * x)
    np.testing.assert_allclose(potential(q), expected, rtol=1e-12)
    force = jax.grad(potential)(q)  # the force the KKT core uses, against central differences
    step = 1e-6
    for index in np.ndindex(q.shape):
        bump = jnp.zeros_like(q).at[index].set(step)
        np.testing.assert_allclose(force[index], (potential(q + bump) - potential(q - bump)) / (2 * step), rtol=1e-6, atol=1e-9)


def test_the_global_arm_has_about_mdanns_parameters_and_bad_options_are_refused():
    system = make_system("double-pendulum", {})
    build = lambda **options: make_model("mdann", system, 2, key=jax.random.PRNGKey(0), options=options)  # noqa: E731
    modular = parameter_count(build())
    model, options = method_model("mdann-global")
    assert model == "mdann"
    assert abs(parameter_count(build(**options)) - modular) / modular < 0.03
    with pytest.raises(ConfigurationError, match="unknown potential"):
        build(potential="pairwise")
    with pytest.raises(ConfigurationError, match="per_body_nets"):
        build(potential="global", per_body_nets="true")


def test_an_ablation_arm_trains_as_mdann_with_its_options():
    setting = EXPERIMENTS["ablation"].settings[1]
    config = training_config(TrainingTask(setting, "mdann-global-single-scale", "", "", 10, 8, 0, RK4(1)))
    assert config.model == "mdann" and config.options == dict(VARIANTS["mdann-global-single-scale"][1])
    assert training_config(TrainingTask(setting, "clnn", "", "", 10, 8, 0, RK4(1))).options == {}


def test_a_paired_comparison_matches_its_definition():
    rng = np.random.default_rng(0)
    base = 10 ** rng.normal(size=(2, 30))
    better = base * 10 ** rng.normal(-0.3, 0.2, size=base.shape)  # the first arm about 2x lower
    result = paired_comparison(list(better), list(base))
    log_ratio = np.log10(better / base).ravel()
    assert result["pairs"] == 60
    assert result["median_ratio"] == pytest.approx(10 ** np.median(log_ratio))
    assert result["share_lower"] == pytest.approx(np.mean(log_ratio < 0))
    assert result["p_value"] == pytest.approx(wilcoxon(log_ratio).pvalue) and result["p_value"] < 1e-6
    same = paired_comparison(list(base), list(base))
    assert same["median_ratio"] == 1.0 and same["p_value"] == 1.0
    diverged = paired_comparison([[np.inf, 1.0, 2.0]], [[1.0, 2.0, 4.0]])  # a diverged rollout ranks as worst
    assert diverged["share_lower"] == pytest.approx(2 / 3)
    assert paired_comparison([], []) is None


def test_the_ablation_collects_paired_differences_over_the_seeds_both_arms_have(tmp_path, write_metrics, monkeypatch):
    layout = Layout(tmp_path)
    experiment = EXPERIMENTS["ablation"]
    setting = experiment.settings[1]
    rng = np.random.default_rng(1)
    values = {}
    for method, seeds in (("mdann", (0, 1)), ("mdann-single-scale", (0, 1, 2)), ("mdann-global", (0,)), ("clnn", (1, 2))):
        for seed in seeds:
            values[method, seed] = write_metrics(layout.run(setting, method, seed), list(10 ** rng.normal(size=5)))
    table, pairs = experiment.collect(layout, None)
    rows = {(r["first"], r["second"], r["metric"]): r for r in table["paired"][setting.key]}
    scale = rows["mdann", "mdann-single-scale", "mse_e"]
    assert scale["seeds"] == [0, 1] and scale["pairs"] == 10  # seed 2 has no partner
    expected = np.log10(np.concatenate([values["mdann", s] for s in (0, 1)]) / np.concatenate([values["mdann-single-scale", s] for s in (0, 1)]))
    assert scale["median_ratio"] == pytest.approx(10 ** np.median(expected))
    assert rows["mdann", "mdann-global", "mse_q"]["pairs"] == 5
    assert ("mdann-global", "mdann-global-single-scale", "mse_e") not in rows  # an arm not evaluated
    beside_clnn = rows["mdann-single-scale", "clnn", "mse_e"]  # the tables' CLNN runs of the setting, where they exist
    assert beside_clnn["seeds"] == [1, 2] and beside_clnn["comparison"] == "modular potential, one scale, against CLNN"
    expected = np.log10(np.concatenate([values["mdann-single-scale", s] for s in (1, 2)]) / np.concatenate([values["clnn", s] for s in (1, 2)]))
    assert beside_clnn["median_ratio"] == pytest.approx(10 ** np.median(expected))
    assert rows["mdann", "clnn", "mse_e"]["seeds"] == [1]  # MDANN beside CLNN too, over the one seed both have
    assert set(table["cells"]) == {"mdann", "mdann-single-scale", "mdann-global"}  # CLNN is not an arm
    text = "\n".join(experiment.markdown(table, [], 3, {"mdann-global-single-scale": {setting.key: "not started"}}, {}, None))
    assert "| double-pendulum-m2=100 | scales 1…16 against one scale, modular potential | MSE_E | 2 | 10 |" in text
    across = table["cells"]["mdann-single-scale"][setting.key]["mse_e_across_seeds"]  # three seeds; MDANN has two, the global arm one
    assert np.isclose(across["mean"], np.mean([np.mean(values["mdann-single-scale", s]) for s in range(3)]))
    assert f"| {setting.key} | {LABELS['mdann-single-scale']} | 0, 1, 2 | " in text and f"{across['mean']:.3e} ± {across['std']:.2e}" in text
    assert f"| {setting.key} | {LABELS['mdann-global']} | 0 |" not in text
    assert "not started" in text
    assert experiment.reported_methods() == ABLATION_ARMS
    console = experiment.console({"ablation": table})
    assert console[0].startswith("setting") and len(console) == 1 + len(table["paired"][setting.key])
    layout.figures.mkdir()
    assert experiment.draw_figures(layout, table, pairs) == ["ablation_paired.png"]
    assert (layout.figures / "ablation_paired.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from mdann import figures

    titles = []
    monkeypatch.setattr(figures, "_save", lambda figure, path: titles.extend(axis.get_title() for axis in figure.axes))
    experiment.draw_figures(layout, table, pairs)
    assert titles == [f"{setting.key} (1–2 seeds)"]  # MDANN against the global arm and against CLNN: one seed each


def test_the_paired_figure_draws_each_comparison_on_its_own_labelled_row_in_every_panel(tmp_path, monkeypatch):
    """A setting with fewer comparisons (the double pendulum while its arms train) keeps the rows and labels of
    the others: each box's median lies on the row labelled with its comparison, in every panel."""
    from mdann import figures

    panels = {"coupled": {"p": np.full(5, -0.5), "q": np.full(5, 0.25), "r": np.full(5, 1.0)},
              "double": {"r": np.full(5, 1.0), "q": np.full(5, 0.25)}}
    medians = {"p": -0.5, "q": 0.25, "r": 1.0}
    order, rows = figures.comparison_rows(panels)
    assert order == ["p", "q", "r"] and rows["double"] == [(2, "q"), (1, "r")]
    drawn = []
    monkeypatch.setattr(figures, "_save", lambda figure, path: drawn.append(figure))
    figures.paired_ratio_figure(panels, tmp_path / "paired.png", title="t", metric="MSE_E")
    axes = drawn[0].axes
    labels = {round(tick): text.get_text() for tick, text in zip(axes[0].get_yticks(), axes[0].get_yticklabels())}
    assert labels == {3: "p", 2: "q", 1: "r"}
    for axis, panel in zip(axes, panels):
        found = {}
        for line in axis.get_lines():  # a horizontal box's median: a vertical segment as tall as the box (0.5)
            x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
            if x.size == 2 and x[0] == x[1] and 0.4 < abs(y[1] - y[0]) < 0.6:  # not the zero line (axes height)
                found[labels[round(y.mean())]] = x[0]
        assert found == {label: medians[label] for label in panels[panel]}


def test_mdann_is_compared_with_each_baseline_by_paired_differences_in_the_tables_and_the_sweep(tmp_path, write_metrics):
    """Table 2's and the sweep's MDANN entries carry its paired comparison with each baseline evaluated
    beside it (scipy's Wilcoxon test of the log ratios, computed here directly), and the claims table
    judges "MDANN outperforms every baseline" by them: reproduced with two seeds where MDANN is lower
    throughout, not reproduced once a baseline is as good."""
    from mdann.claims import NOT_REPRODUCED, REPRODUCED, evaluate_claims
    from mdann.report import collect

    layout = Layout(tmp_path)
    setting = EXPERIMENTS["table2"].settings[0]
    rng = np.random.default_rng(2)
    values = {}
    for method, seeds, scale in (("mdann", (0, 1), 1.0), ("clnn", (0, 1), 10.0), ("node", (0,), 100.0)):
        for seed in seeds:
            energy, position = (list(scale * 10 ** rng.normal(size=12)) for _ in range(2))
            values[method, seed] = (write_metrics(layout.run(setting, method, seed), energy, position), position)
    results, _ = collect(layout, ["table2", "stiffness"])
    rows = {(r["second"], r["metric"]): r for r in results["table2"]["mdann"]["paired"]}
    assert set(rows) == {("clnn", "mse_e"), ("clnn", "mse_q"), ("node", "mse_e"), ("node", "mse_q")}
    assert rows["clnn", "mse_e"]["seeds"] == [0, 1] and rows["node", "mse_q"]["seeds"] == [0]
    log_ratio = np.log10(np.concatenate([values["mdann", s][0] for s in (0, 1)]) / np.concatenate([values["clnn", s][0] for s in (0, 1)]))
    assert rows["clnn", "mse_e"]["p_value"] == pytest.approx(wilcoxon(log_ratio).pvalue)
    assert rows["clnn", "mse_e"]["median_ratio"] == pytest.approx(10 ** np.median(log_ratio))
    assert results["stiffness"]["mdann"]["100"]["paired"] == results["table2"]["mdann"]["paired"]  # the same runs

    def verdict(name, start):
        return next(c for c in evaluate_claims(results, [name]) if c.claim.startswith(start)).verdict

    assert rows["clnn", "mse_e"]["p_value"] < 0.05 and rows["clnn", "mse_q"]["p_value"] < 0.05
    assert verdict("table2", "Table 2 (double pendulum, m2 = 100): MDANN outperforms") == (
        f"{REPRODUCED} where two or more seeds are in; the rest one seed; not yet compared with MechanicsNN")  # NODE has one seed
    table = "\n".join(EXPERIMENTS["table2"].markdown(results["table2"], [], 2, {}, {}, None))
    assert "| double-pendulum-m2=100 | MDANN against CLNN | MSE_E | 2 | 24 |" in table

    assert verdict("stiffness", "Figure 7: MDANN outperforms") == (  # the masses without runs, named
        f"{REPRODUCED} where two or more seeds are in; the rest one seed; not yet compared with MechanicsNN at m2 = 100; "
        + "; ".join(f"NODE, MechanicsNN, CLNN at m2 = {m}" for m in (200, 300, 400)))

    layout = Layout(tmp_path / "tie")  # CLNN twice and half MDANN's errors by turns: a median ratio of exactly 1
    for seed in (0, 1):
        energy, position = values["mdann", seed]
        write_metrics(layout.run(setting, "mdann", seed), energy, position)
        turns = np.resize([2.0, 0.5], len(energy))
        write_metrics(layout.run(setting, "clnn", seed), list(turns * energy), list(turns * position))
        write_metrics(layout.run(setting, "node", seed), list(100 * np.asarray(energy)), list(100 * np.asarray(position)))
    results, _ = collect(layout, ["table2", "stiffness"])
    rows = {(r["second"], r["metric"]): r for r in results["stiffness"]["mdann"]["100"]["paired"]}
    assert rows["clnn", "mse_e"]["median_ratio"] == pytest.approx(1.0) and rows["node", "mse_q"]["median_ratio"] == pytest.approx(0.01)
    assert verdict("stiffness", "Figure 7: MDANN outperforms") == (
        f"{NOT_REPRODUCED} (m2 = 100, against CLNN, MSE_q; m2 = 100, against CLNN, MSE_E)")
