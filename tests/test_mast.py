"""The scissor mast (MAST.md): geometry, constraint rank, exact inverse dynamics against the closed
form and the independent reference figures of MAST.md §6–7, and a forward check."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mdann import simulate
from mdann.cli import main
from mdann.control import exact_inverse_dynamics
from mdann.errors import ConfigurationError, SimulationError
from mdann.mechanics import constraint_jacobian, constraint_rank, velocity_constraint
from mdann.systems.mast import ScissorMast


@pytest.fixture(scope="module")
def deployment_5():
    return exact_inverse_dynamics(ScissorMast(5))


@pytest.mark.parametrize("units", [1, 5, 15])
def test_one_degree_of_freedom_and_rank_at_several_angles(units):
    mast = ScissorMast(units)
    for degrees in (10.0, 27.5, 45.0, 60.0):
        theta = math.radians(degrees)
        q, v = mast.configuration(theta), mast.deployment_velocity(theta)
        jacobian = constraint_jacobian(mast, q, 0.0)
        assert jacobian.shape == (19 * units + 10, 12 * units + 12)
        assert constraint_rank(jacobian) == 12 * units + 11  # degrees of freedom: 1
        assert float(jnp.abs(mast.constraints(q, 0.0)).max()) < 1e-14
        assert float(jnp.abs(velocity_constraint(mast, q, v, 0.0)).max()) < 1e-14
        # the one free direction is the deployment velocity
        null = np.linalg.svd(np.asarray(jacobian))[2][-1]
        direction = np.asarray(v).reshape(-1) / np.linalg.norm(np.asarray(v))
        assert abs(abs(null @ direction) - 1.0) < 1e-12


@pytest.mark.parametrize("units, folded, extended, time", [(5, 1.3892, 5.6569, 14.2256), (10, 2.7784, 11.3137, 28.4511), (15, 4.1676, 16.9706, 42.6767)])
def test_heights_and_deployment_time_match_mast_md(units, folded, extended, time):
    mast = ScissorMast(units)
    assert mast.folded_height == pytest.approx(folded, abs=1e-4)
    assert mast.extended_height == pytest.approx(extended, abs=1e-4)
    assert mast.deployment_time == pytest.approx(time, abs=1e-4)
    assert float(mast.mass.sum()) == pytest.approx(1152.0 * units)


def test_exact_inverse_dynamics_meets_the_closed_form(deployment_5):
    d = deployment_5
    mast = d.mast
    closed_form = np.asarray(jax.vmap(mast.closed_form_control)(d.t))
    assert np.abs(d.u - closed_form).max() < 1e-6
    assert d.details["max_abs_u_power_balance_difference"] < 1e-6  # a second route to u
    assert abs(d.deployment_time - mast.deployment_time) < 1e-9
    assert abs(d.q[-1, 20:, 2].max() - mast.extended_height) < 1e-9
    assert d.speed_error.max() < 1e-9
    assert d.position_violation.max() < 1e-9
    assert d.velocity_violation.max() < 1e-9
    assert d.acceleration_violation.max() < 1e-9
    # MAST.md §7, independent numpy/scipy implementation
    for t, u in ((0.0, 202.909), (2.0, 140.246), (5.0, 94.115), (10.0, 57.796)):
        index = int(np.argmin(np.abs(d.t - t)))
        assert abs(d.t[index] - t) < 1e-9 and d.u[index] == pytest.approx(u, abs=1e-3)
    assert d.u[-1] == pytest.approx(41.835, abs=1e-3)
    # every level rises at 0.3 k / n m/s
    np.testing.assert_allclose(d.levels_speed[-1], 0.3 * np.arange(6) / 5, atol=1e-9)


@pytest.mark.parametrize("count", [5, 8, 11])
def test_chunked_map_without_a_remainder_batch_equals_a_plain_map(count):
    from mdann.control import _map_in_chunks

    samples = (jnp.linspace(0.0, 1.0, count), jnp.arange(3.0 * count).reshape(count, 3))
    function = lambda pair: (jnp.sin(pair[0]) * jnp.sum(pair[1]), pair[1] ** 2)  # noqa: E731
    expected = jax.lax.map(function, samples)
    got = _map_in_chunks(function, samples, chunk=4)
    for a, b in zip(got, expected):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-14)


def test_summary_is_json_with_sampled_u(deployment_5):
    summary = json.loads(json.dumps(deployment_5.summary()))
    for key in ("units", "control", "max_height", "deployment_time", "max_speed_error", "max_constraint_error",
                "max_velocity_constraint_error", "max_acceleration_constraint_error", "wall_seconds"):
        assert key in summary
    assert len(summary["t"]) == len(summary["u"]) == len(deployment_5.t)


def test_consistent_mass_variant():
    d = exact_inverse_dynamics(ScissorMast(5, consistent_mass=True))
    assert d.u[0] == pytest.approx(202.109, abs=1e-3)
    assert d.u[-1] == pytest.approx(39.675, abs=1e-3)
    assert d.speed_error.max() < 1e-9 and d.position_violation.max() < 1e-9


def test_forward_simulation_driven_by_the_exact_pull_holds_the_speed(deployment_5):
    reference = ScissorMast(5)
    driven_by_u = ScissorMast(5, control=reference.closed_form_control)  # = the exact u to 1e-8 N (above)
    q0, v0 = reference.initial_state()
    ts = jnp.linspace(0.0, reference.deployment_time, 143)
    solution = simulate(driven_by_u, q0, v0, ts, rtol=1e-12, atol=1e-14)
    top_speed = np.asarray(solution.v[:, 20:, 2])
    assert np.abs(top_speed - 0.3).max() < 1e-8
    assert abs(float(solution.q[-1, 20, 2]) - reference.extended_height) < 1e-8


def test_an_event_that_never_occurs_is_a_clear_error():
    mast = ScissorMast(1, driven=True)
    q0, v0 = mast.initial_state()
    with pytest.raises(SimulationError, match="event did not occur before t = 1"):
        simulate(mast, q0, v0, jnp.linspace(0.0, 1.0, 11), event=mast.deployment_event)


@pytest.mark.parametrize("arguments", [{"units": 0}, {"units": 2.5}, {"units": 2, "theta0_degrees": 50.0}, {"units": 2, "density": -1.0}])
def test_bad_mast_parameters(arguments):
    with pytest.raises(ConfigurationError):
        ScissorMast(**arguments)


def test_mast_cli_json_and_figures(tmp_path, capsys):
    assert main(["mast", "--units", "2", "--json", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["units"] == 2 and summary["control"] == "exact"
    assert len(summary["t"]) == len(summary["u"]) > 10
    assert summary["max_height"] == pytest.approx(2 * 1.6 / math.sqrt(2), abs=1e-9)
    assert (tmp_path / "deployment.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "mast_3d.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "deployment.gif").read_bytes()[:4] == b"GIF8"
    assert json.loads((tmp_path / "deployment.json").read_text())["units"] == 2


def test_mast_cli_rejects_bad_units(capsys):
    assert main(["mast", "--units", "0"]) == 2
    assert "--units: must be positive" in capsys.readouterr().err


def test_control_loss_gradient_matches_finite_differences():
    import equinox as eqx

    from mdann.control import ControlNetwork, _mechanism, _speed_loss
    from mdann.mechanics import choose_kkt_solver

    mast = _mechanism(ScissorMast(1))
    q0, v0 = mast.initial_state()
    kkt = choose_kkt_solver(mast, q0)
    ts = jnp.linspace(0.0, mast.deployment_time, 12)
    network = ControlNetwork(mast.deployment_time, 100.0, width=8, depth=2, scales=(1.0, 4.0), key=jax.random.PRNGKey(3))
    # a non-zero output layer, so that every parameter has a gradient
    network = eqx.tree_at(lambda n: n.subnets[0].layers[-1].weight, network, jnp.full((1, 8), 0.05))
    params, static = eqx.partition(network, eqx.is_inexact_array)

    def loss(p):
        return _speed_loss(p, static, mast, kkt, q0, v0, ts, 1e-12, 1e-14)

    gradient = jax.grad(loss)(params)
    direction = jax.tree_util.tree_map(lambda x: jnp.sin(jnp.arange(x.size, dtype=x.dtype).reshape(x.shape) + 1.0), params)
    analytic = sum(float(jnp.vdot(g, d)) for g, d in zip(jax.tree_util.tree_leaves(gradient), jax.tree_util.tree_leaves(direction)))
    step = 1e-5
    shifted = lambda sign: jax.tree_util.tree_map(lambda p, d: p + sign * step * d, params, direction)  # noqa: E731
    numeric = (float(loss(shifted(1.0))) - float(loss(shifted(-1.0)))) / (2 * step)
    assert analytic == pytest.approx(numeric, rel=1e-5)


LEARNED_1 = dict(adam_steps=30, lbfgs_steps=40, width=8, samples=24)  # a one-unit control, trained in seconds


@pytest.fixture(scope="module")
def learned_1():
    from mdann.control import learn_control

    return learn_control(ScissorMast(1), **LEARNED_1)


def test_learned_control_tracks_the_speed_and_approaches_the_exact_pull(learned_1):
    from mdann.control import deploy

    mast, training = ScissorMast(1), learned_1
    losses = [record["loss"] for record in training.history]
    assert losses[-1] < 1e-4 * losses[0]
    # each L-BFGS step evaluates the loss at least once in its line search; Adam has none
    assert all(record["linesearch_steps"] >= 1 for record in training.history if record["phase"] == "lbfgs")
    assert not any("linesearch_steps" in record for record in training.history if record["phase"] == "adam")
    deployment = deploy(mast, training.network)
    exact = exact_inverse_dynamics(mast)
    assert deployment.speed_error.max() < 1e-3  # m/s, after 70 steps on one unit
    assert deployment.position_violation.max() < 1e-8  # the constraints hold whatever the control
    assert abs(deployment.deployment_time - mast.deployment_time) < 1e-2
    exact_u = np.interp(deployment.t, exact.t, exact.u)
    assert np.abs(deployment.u - exact_u).max() < 0.05 * np.abs(exact_u).max()
    # the same control deployed with the paper's solver: the same motion, looser constraints
    paper = deploy(mast, training.network, solver="dopri5", rtol=1e-6, atol=1e-9)
    assert paper.details["solver"] == "dopri5 rtol 1e-06 atol 1e-09"
    assert abs(paper.deployment_time - deployment.deployment_time) < 1e-4
    assert deployment.position_violation.max() < paper.position_violation.max() < 1e-4


def _interrupt_at(phase: str, step: int):
    """A progress report that stops the training (as Ctrl-C would) once it has logged ``phase`` ``step``."""
    def report(record):
        if (record["phase"], record["step"]) == (phase, step):
            raise KeyboardInterrupt
    return report


def test_an_interrupted_control_training_resumes_to_the_uninterrupted_result(tmp_path, learned_1):
    from mdann.checkpoint import read_checkpoint_header
    from mdann.control import learn_control
    from mdann.errors import MdannError

    mast, options, reference = ScissorMast(1), LEARNED_1, learned_1
    path = tmp_path / "control.checkpoint.eqx"
    for phase, step in (("adam", 10), ("lbfgs", 10)):  # stopped in each phase, then resumed
        with pytest.raises(KeyboardInterrupt):
            learn_control(mast, **options, checkpoint=path, report=_interrupt_at(phase, step))
        header = read_checkpoint_header(path)
        assert (header["phase"], header["done"]) == (phase, step + 1)
    resumed = learn_control(mast, **options, checkpoint=path)
    assert [(r["phase"], r["step"], r["loss"]) for r in resumed.history] == [(r["phase"], r["step"], r["loss"]) for r in reference.history]
    for leaf, expected in zip(jax.tree_util.tree_leaves(resumed.network), jax.tree_util.tree_leaves(reference.network)):
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(expected))
    # a finished checkpoint gives the trained network again without training
    again = learn_control(mast, **options, checkpoint=path, report=_interrupt_at("adam", 0))
    np.testing.assert_array_equal(np.asarray(again.network(jnp.asarray(1.0))), np.asarray(reference.network(jnp.asarray(1.0))))
    with pytest.raises(MdannError, match="other settings \\(lbfgs_steps\\)"):
        learn_control(mast, **{**options, "lbfgs_steps": 50}, checkpoint=path)


def test_training_times_cover_the_deployment_uniformly_or_at_chebyshev_points():
    from mdann.control import training_times

    uniform = np.asarray(training_times(10.0, 11))
    np.testing.assert_allclose(uniform, np.arange(11.0), atol=1e-12)
    chebyshev = np.asarray(training_times(10.0, 11, "chebyshev"))
    assert chebyshev[0] == pytest.approx(0.0, abs=1e-12) and chebyshev[-1] == pytest.approx(10.0)
    gaps = np.diff(chebyshev)
    assert np.all(gaps > 0) and gaps[0] < gaps[5] and gaps[-1] < gaps[5]  # denser at both ends
    np.testing.assert_allclose(gaps, gaps[::-1], rtol=1e-12)  # symmetric about T/2
    with pytest.raises(ConfigurationError, match="sampling must be one of"):
        training_times(10.0, 11, "random")


def test_a_saved_control_is_the_trained_network_and_deploys_alike_from_the_command_line(tmp_path, learned_1, capsys):
    from mdann.control import deploy, load_control, save_control
    from mdann.errors import MdannError

    path = tmp_path / "control.eqx"
    header = save_control(path, learned_1)
    assert header["settings"] == learned_1.settings and header["history"] == learned_1.history
    assert path.stat().st_size < 100_000  # weights only: no optimizer state (a checkpoint of it is larger)
    loaded = load_control(path)
    assert loaded.mast.parameters() == ScissorMast(1).parameters() and loaded.history == learned_1.history
    for leaf, expected in zip(jax.tree_util.tree_leaves(loaded.network), jax.tree_util.tree_leaves(learned_1.network)):
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(expected))
    trained = deploy(ScissorMast(1), learned_1.network)

    assert main(["mast", "--control-file", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["units"], summary["control"], summary["lbfgs_steps"]) == (1, "learned", LEARNED_1["lbfgs_steps"])
    assert summary["max_speed_error"] == pytest.approx(float(trained.speed_error.max()), rel=1e-9)
    assert summary["final_loss"] == learned_1.history[-1]["loss"]

    # a mast or training option beside the file would describe another control: refused, not ignored
    for extra, named in ((["--units", "2"], "--units"), (["--lbfgs-steps", "5"], "--lbfgs-steps"), (["--control", "exact"], "--control exact")):
        assert main(["mast", "--control-file", str(path), *extra]) == 2
        assert named in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.eqx"
    corrupt.write_bytes(path.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(MdannError, match="corrupt"):
        load_control(corrupt)
    assert main(["mast", "--control-file", str(tmp_path / "missing.eqx")]) == 2
    assert "no mast control file at" in capsys.readouterr().err


def test_table3s_learned_control_keeps_its_weights_and_a_summary_without_them_is_completed_from_the_checkpoint(tmp_path):
    """A learned control's deployment writes the weights-only control file and removes the training's
    checkpoint; a summary written before control files existed (n = 5 and 10 of results/paper) is
    completed from the finished checkpoint without training again."""
    from mdann.control import learn_control, load_control
    from mdann.reproduce import MastTask, control_checkpoint, control_file, run_mast_task

    summary = tmp_path / "mast" / "n=1" / "learned.json"
    task = MastTask(1, "learned", (10, 10), str(summary), str(tmp_path / "figures"))
    summary.parent.mkdir(parents=True)
    reference = learn_control(ScissorMast(1), adam_steps=10, lbfgs_steps=10, checkpoint=control_checkpoint(summary))
    summary.write_text(json.dumps({"task": task.config}))  # the older summary: no control file beside it

    assert run_mast_task(task) == {"label": "mast n=1 · learned", "skipped": False}
    assert not control_checkpoint(summary).exists()
    kept = load_control(control_file(summary))
    assert kept.history == reference.history  # resumed at its end: not one step trained again
    for leaf, expected in zip(jax.tree_util.tree_leaves(kept.network), jax.tree_util.tree_leaves(reference.network)):
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(expected))
    written = json.loads(summary.read_text())
    assert written["task"] == task.config and written["final_loss"] == reference.history[-1]["loss"]
    assert "max_speed_error" in written["paper_solver"]
    assert run_mast_task(task)["skipped"]  # summary and weights both on disk
    assert set(task.reads) == {str(summary), str(control_file(summary)), str(control_checkpoint(summary))}
