"""Metrics against analytic values, and honest accounting of failed rollouts."""

import numpy as np
import pytest

from mdann.metrics import CURVES_FILE, METRICS_FILE, evaluate, evaluation_floor, predict, score
from mdann.models import AbstractDynamicsModel, true_dynamics

G = 9.81


def test_truth_scores_zero(tiny_datasets):
    _, dataset = tiny_datasets["double"]
    metrics = score(dataset.system, dataset.test, dataset.test.q, dataset.test.v)["metrics"]
    for key in ("mse_q", "mse_v", "mse_q_5s"):
        assert metrics[key] == {"mean": 0.0, "std": 0.0}, key
    for key in ("mse_e", "mse_e_5s"):  # the stored energy and the recomputed one differ by rounding
        assert metrics[key]["mean"] < 1e-20, key
    np.testing.assert_allclose(metrics["relative_error_geomean"], 1e-7, rtol=1e-12)  # the floor of the log-mean
    assert metrics["max_constraint_violation"] < 1e-9


def test_constant_offset_gives_the_analytic_errors(tiny_datasets):
    """Shift every position by c = (a, b): MSE_q = (a² + b²)/2 and, since V = g Σ m_i y_i,
    every energy shifts by g (m1 + m2) b, so MSE_E = (g (m1 + m2) b)²."""
    _, dataset = tiny_datasets["double"]
    offset = np.array([0.03, -0.02])
    metrics = score(dataset.system, dataset.test, dataset.test.q + offset, dataset.test.v)["metrics"]
    np.testing.assert_allclose(metrics["mse_q"]["mean"], np.mean(offset**2), rtol=1e-12)
    assert metrics["mse_q"]["std"] < 1e-15
    np.testing.assert_allclose(metrics["mse_e"]["mean"], (G * 101.0 * offset[1]) ** 2, rtol=1e-9)
    np.testing.assert_allclose(metrics["mse_q_body_summed"]["mean"], 4 * np.mean(offset**2), rtol=1e-12)


def test_energy_readings_of_a_constant_offset_are_analytic(tiny_datasets):
    """Eq. 14 read as a norm over time ÷ K: a constant energy error c at every one of the K steps
    gives |c| / √K."""
    _, dataset = tiny_datasets["double"]
    offset = np.array([0.0, -0.02])
    c = G * 101.0 * offset[1]
    steps = dataset.test.t.size - 1
    readings = score(dataset.system, dataset.test, dataset.test.q + offset, dataset.test.v)["metrics"]["mse_e_readings"]
    np.testing.assert_allclose(readings["norm_over_k"], abs(c) / np.sqrt(steps), rtol=1e-8)


def test_learned_energy_reading_is_in_the_models_own_units(tiny_datasets):
    """For the exact dynamics the model's own energy is the true one, so that reading equals SPEC's
    MSE_E; mass and potential scaled by 3 (the same motion) multiply it by 9: it is not gauge-free."""
    import equinox as eqx

    from mdann.models import ConstrainedLagrangian, FixedMass

    _, dataset = tiny_datasets["coupled"]
    system = dataset.system
    exact, _ = evaluate(true_dynamics(system), dataset)
    readings = exact.details["mse_e_readings"]
    np.testing.assert_allclose(readings["learned_energy"], exact.mse_e.mean, rtol=1e-6)
    np.testing.assert_allclose(readings["median"], np.median(exact.details["per_trajectory"]["mse_e"]), rtol=1e-12)
    np.testing.assert_allclose(exact.details["masses"]["learned"], [100.0, 1.0, 1.0])
    scaled_model = ConstrainedLagrangian(FixedMass(3.0 * np.asarray(system.mass)), eqx.Partial(lambda q, c: c * system.potential(q), c=3.0), system)
    scaled, _ = evaluate(scaled_model, dataset)
    np.testing.assert_allclose(scaled.mse_e.mean, exact.mse_e.mean, rtol=1e-4)
    np.testing.assert_allclose(scaled.details["mse_e_readings"]["learned_energy"], 9.0 * readings["learned_energy"], rtol=1e-4)


def test_accumulated_curve_ends_at_the_table_value(tiny_datasets):
    _, dataset = tiny_datasets["double"]
    rng = np.random.default_rng(0)
    q_hat = dataset.test.q + 0.01 * rng.normal(size=dataset.test.q.shape)
    scored = score(dataset.system, dataset.test, q_hat, dataset.test.v)
    np.testing.assert_allclose(scored["curves"]["accumulated_mse_q"][-1], scored["metrics"]["mse_q"]["mean"], rtol=1e-12)


def test_true_dynamics_evaluate_to_solver_tolerance(tiny_datasets):
    _, dataset = tiny_datasets["coupled"]
    metrics, _ = evaluate(true_dynamics(dataset.system), dataset)
    assert metrics.mse_q.mean < 1e-10 and metrics.failed_rollouts == 0 and metrics.fallback_rollouts == 0
    assert metrics.details["mass_ratios"]["learned"] == metrics.details["mass_ratios"]["true"]


def test_evaluation_floor_is_the_exact_dynamics_scored_and_kept(tiny_datasets, tmp_path):
    """The floor is the true model through the evaluation solver, written once and reused while the
    dataset is the same; a floor of another dataset is recomputed."""
    import json

    _, dataset = tiny_datasets["double"]
    floor = evaluation_floor(dataset, tmp_path / "floor")
    expected, _ = evaluate(true_dynamics(dataset.system), dataset)
    assert floor.mse_q == expected.mse_q and floor.mse_e == expected.mse_e
    assert 0 < floor.mse_q.mean < 1e-6  # the ground truth was solved by Dopri8 at 1e-10: only dopri5's error is left
    assert json.loads((tmp_path / "floor" / METRICS_FILE).read_text())["dataset_fingerprint"] == dataset.fingerprint
    written = (tmp_path / "floor" / CURVES_FILE).stat().st_mtime_ns
    assert evaluation_floor(dataset, tmp_path / "floor") == floor
    assert (tmp_path / "floor" / CURVES_FILE).stat().st_mtime_ns == written
    stale = json.loads((tmp_path / "floor" / METRICS_FILE).read_text())
    (tmp_path / "floor" / METRICS_FILE).write_text(json.dumps({**stale, "dataset_fingerprint": "another"}))
    assert evaluation_floor(dataset, tmp_path / "floor").dataset_fingerprint == dataset.fingerprint


def test_a_tighter_evaluation_solver_lowers_the_floor(tiny_datasets):
    from mdann.rollout import Dopri5

    _, dataset = tiny_datasets["double"]
    default, _ = evaluate(true_dynamics(dataset.system), dataset)
    tight, _ = evaluate(true_dynamics(dataset.system), dataset, integrator=Dopri5(rtol=1e-10, atol=1e-12, max_steps=100_000))
    assert tight.integrator == "dopri5 rtol 1e-10 atol 1e-12" != default.integrator
    assert tight.mse_q.mean < 1e-3 * default.mse_q.mean


def test_predictions_do_not_depend_on_the_chunking(tiny_datasets):
    """Each state has its own step-size controller, so solving the test states one at a time, in
    padded chunks of two, or all at once (the default chunk exceeds their number) agrees."""
    _, dataset = tiny_datasets["double"]
    model, (q0, v0), ts = true_dynamics(dataset.system), (dataset.test.q[:, 0], dataset.test.v[:, 0]), dataset.test.t
    assert q0.shape[0] == 3
    alone = predict(model, q0, v0, ts, chunk=1)
    for chunk in (2, 25):
        together = predict(model, q0, v0, ts, chunk=chunk)
        for expected, got in zip(alone, together):
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(alone[0], dataset.test.q, atol=1e-4)  # and they follow the truth


class Exploding(AbstractDynamicsModel):
    """q̇ = v, v̇ = q³·10⁴: blows up in finite time from |q| ~ 1 — no integrator can follow it."""

    def vector_field(self, t, z):
        q, v = z
        return v, 1e4 * q**3


def test_failed_rollouts_are_counted_not_dropped(tiny_datasets):
    _, dataset = tiny_datasets["double"]
    metrics, _ = evaluate(Exploding(), dataset)
    assert metrics.failed_rollouts == dataset.test.q.shape[0]
    assert metrics.details["flagged_trajectories"] == list(range(dataset.test.q.shape[0]))
    assert metrics.mse_q.mean == float("inf")


def test_failed_scores_are_written_as_strict_json_nulls(tiny_datasets, tmp_path):
    import json

    from mdann import _io

    _, dataset = tiny_datasets["double"]
    metrics, _ = evaluate(Exploding(), dataset)
    _io.atomic_write_json(tmp_path / "metrics.json", metrics.to_json())

    def refuse(constant):
        raise ValueError(constant)

    written = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=refuse)
    assert written["mse_q"]["mean"] is None and written["failed_rollouts"] == dataset.test.q.shape[0]
    from mdann.results import Metrics

    assert Metrics.from_json(written).mse_q.mean == float("inf")  # null reads back as the non-finite value it stands for


def test_metrics_go_to_json_and_back_unchanged(tiny_datasets, tmp_path):
    """The typed Metrics of an evaluation round-trip through metrics.json: the record read back equals
    the one written, a file read and written again is byte-identical, and a record that lacks a key
    the tables need is refused in one line."""
    import json

    from mdann import _io
    from mdann.errors import MdannError
    from mdann.results import Metrics

    _, dataset = tiny_datasets["coupled"]
    metrics, _ = evaluate(true_dynamics(dataset.system), dataset)
    _io.atomic_write_json(tmp_path / "metrics.json", metrics.to_json())
    written = (tmp_path / "metrics.json").read_bytes()
    back = Metrics.from_json(json.loads(written))
    assert back.to_json() == metrics.to_json() and back.mse_e.mean == metrics.mse_e.mean
    assert back.statistic("mse_v") == metrics.statistic("mse_v") and back.details["per_trajectory"] == metrics.details["per_trajectory"]
    _io.atomic_write_json(tmp_path / "again.json", back.to_json())
    assert (tmp_path / "again.json").read_bytes() == written
    with pytest.raises(MdannError, match="lacks mse_e"):
        Metrics.from_json({k: v for k, v in metrics.to_json().items() if k != "mse_e"})
