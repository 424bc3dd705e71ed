"""The baselines on angular coordinates: the pendulums' charts and the models that integrate in them."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mdann.cli import main
from mdann.errors import ConfigurationError
from mdann.experiments import EXPERIMENTS
from mdann.mechanics import constraint_jacobian
from mdann.models import InAngles, make_model
from mdann.systems import make_system

CHARTED = [("double-pendulum", {}), ("chain-pendulum", {"links": 3}), ("coupled-pendulum", {}), ("coupled-pendulum", {"planar": True})]


@pytest.mark.parametrize("name, parameters", CHARTED)
def test_a_chart_maps_angles_onto_the_constraint_manifold_and_back(name, parameters):
    system = make_system(name, parameters)
    bodies = system.mass.shape[0]
    key_angles, key_rates = jax.random.split(jax.random.PRNGKey(4))
    angles = 0.6 * jax.random.normal(key_angles, (bodies, system.angles_per_body))
    if name == "coupled-pendulum" and not parameters:
        angles = angles + jnp.array([jnp.pi, jnp.pi / 2])  # the chart's interior, around hanging
    rates = jax.random.normal(key_rates, angles.shape)
    q, v = system.from_angles(angles, rates)
    np.testing.assert_allclose(system.constraints(q, 0.0), 0.0, atol=1e-12)  # Φ = 0
    np.testing.assert_allclose(constraint_jacobian(system, q, 0.0) @ v.reshape(-1), 0.0, atol=1e-12)  # Φ̇ = 0
    step = 1e-6  # the velocity is the positions' time derivative along the rates (central differences)
    ahead, behind = system.from_angles(angles + step * rates, rates)[0], system.from_angles(angles - step * rates, rates)[0]
    np.testing.assert_allclose(v, (ahead - behind) / (2 * step), atol=1e-7)
    back_angles, back_rates = system.to_angles(q, v)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back_angles - angles))), 0.0, atol=1e-10)  # equal modulo 2π
    np.testing.assert_allclose(back_rates, rates, atol=1e-9)


def test_a_model_in_angles_stays_on_the_constraints_and_other_systems_are_refused():
    system = make_system("double-pendulum", {})
    model = make_model("node", system, 2, key=jax.random.PRNGKey(0), dtype=jnp.float64, options={"coords": "angular", "width": "16"})
    assert isinstance(model, InAngles) and model.inner.net.layers[0].weight.shape[1] == 4  # (θ1, θ2, ω1, ω2)
    from mdann.rollout import RK4, rollout

    q0, v0 = system.sample_initial_states(jax.random.PRNGKey(1), 1)
    q, v, ok = rollout(model, q0[0], v0[0], jnp.linspace(0.0, 0.5, 11), RK4(2))
    assert bool(ok)
    violation = jax.vmap(lambda x: system.constraints(x, 0.0))(q)
    assert float(jnp.max(jnp.abs(violation))) < 1e-12  # an untrained field, still on the manifold
    cartesian = make_model("node", system, 2, key=jax.random.PRNGKey(0), dtype=jnp.float64, options={"width": "16"})
    q, _, _ = rollout(cartesian, q0[0], v0[0], jnp.linspace(0.0, 0.5, 11), RK4(2))
    assert float(jnp.max(jnp.abs(jax.vmap(lambda x: system.constraints(x, 0.0))(q)))) > 1e-3
    with pytest.raises(ConfigurationError, match="no angular coordinates|has none"):
        make_model("mechanics-nn", _mast(), 3, key=jax.random.PRNGKey(0), options={"coords": "angular"})
    with pytest.raises(ConfigurationError, match="unknown coords"):
        make_model("node", system, 2, key=jax.random.PRNGKey(0), options={"coords": "polar"})


def _mast():
    from mdann.systems.mast import ScissorMast

    return ScissorMast(units=1)


def test_an_angular_baseline_trains_evaluates_and_exports_through_the_cli(tiny_datasets, tmp_path, capsys):
    data, _ = tiny_datasets["coupled"]
    run = tmp_path / "angular"
    assert main(["train", "mechanics-nn", "--data", str(data), "--out", str(run), "--steps", "3", "--batch", "4",
                 "--integrator", "rk4", "--option", "coords=angular", "--option", "width=8"]) == 0
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "model.eqx")]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "model.eqx"), "--data", str(data), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["max_constraint_violation"] < 1e-9 and np.isfinite(metrics["mse_q"]["mean"])


def test_the_angular_experiment_sets_each_baseline_beside_its_cartesian_form():
    experiment = EXPERIMENTS["angular"]
    assert experiment.reported_methods() == ("node", "node-angular", "mechanics-nn", "mechanics-nn-angular")
    table = {"coupled-pendulum": {"node-angular": {"mse_q": {"mean": 0.01, "std": 0.02}, "mse_e": {"mean": 3.0, "std": 1.0},
                                                    "max_constraint_violation": 2e-7}}}
    text = "\n".join(experiment.markdown(table, [], 1, {"node": {"coupled-pendulum": "not started"}}, {}, None))
    assert "| coupled-pendulum | NODE, angular | 1.000e-02 ± 2.00e-02 | 3.000e+00 ± 1.00e+00 | — | 2.0e-07 | 0 / 0 |" in text
    assert "| coupled-pendulum | NODE | not started |" in text
    console = experiment.console({"angular": table})
    assert console[0].startswith("setting") and "NODE, angular" in console[1] and "1.00e-02" in console[1]  # the CLI prints the title


def test_each_angular_baseline_is_compared_with_its_cartesian_form_by_paired_differences(tmp_path, write_metrics):
    """An angular method's entry carries its paired comparisons with the Cartesian form and with MDANN over the seeds both
    have (scipy's Wilcoxon test of the log ratios, computed here directly); the report shows it with the
    across-seed means, and a method evaluated in one coordinate only has none."""
    from scipy.stats import wilcoxon

    from mdann.runs import Layout

    layout = Layout(tmp_path)
    experiment = EXPERIMENTS["angular"]
    setting = experiment.settings[1]
    rng = np.random.default_rng(5)
    values = {}
    for method, seeds, scale in (("node", (0, 1, 2), 10.0), ("node-angular", (0, 1), 1.0), ("mechanics-nn", (0,), 1.0), ("mdann", (0,), 0.1)):
        for seed in seeds:
            values[method, seed] = write_metrics(layout.run(setting, method, seed), list(scale * 10 ** rng.normal(size=6)))
    table, _ = experiment.collect(layout, None)
    paired = table[setting.key]["node-angular"]["paired"]
    rows = {row["metric"]: row for row in paired if row["second"] == "node"}
    assert set(rows) == {"mse_e", "mse_q"} and rows["mse_e"]["seeds"] == [0, 1] and rows["mse_e"]["pairs"] == 12
    against_mdann = [row for row in paired if row["first"] == "mdann"]  # MDANN, too, against the baseline on angles
    assert {row["seeds"][0] for row in against_mdann} == {0} and all(row["pairs"] == 6 for row in against_mdann)
    assert len(against_mdann) == 2 and "mdann" not in table[setting.key]  # compared, not listed
    log_ratio = np.log10(np.concatenate([values["node-angular", s] for s in (0, 1)]) / np.concatenate([values["node", s] for s in (0, 1)]))
    assert rows["mse_e"]["p_value"] == pytest.approx(wilcoxon(log_ratio).pvalue)
    assert rows["mse_e"]["median_ratio"] == pytest.approx(10 ** np.median(log_ratio))
    assert "paired" not in table[setting.key]["node"] and "paired" not in table[setting.key]["mechanics-nn"]
    text = "\n".join(experiment.markdown(table, [], 3, {}, {}, None))
    assert f"| {setting.key} | NODE on angles against NODE | MSE_E | 2 | 12 | {rows['mse_e']['median_ratio']:.3g} |" in text
    node = table[setting.key]["node"]["mse_e_across_seeds"]
    assert f"| {setting.key} | NODE | 0, 1, 2 | " in text and f"{node['mean']:.3e} ± {node['std']:.2e}" in text
    assert np.isclose(node["mean"], np.mean([np.mean(values["node", s]) for s in range(3)]))
    assert len(experiment.console({"angular": table})) == 1 + 3  # a header and one line per method, "paired" is not one
