"""Training: windows, the integrator floor, every model learns, resume is bit-identical."""

import json
import shutil

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdann
from mdann import models
from mdann.models import true_dynamics
from mdann import rollout
from mdann.rollout import Dopri5, PerWindowRK4, RK4, rollout_batch
from mdann.train import Guard, TrainConfig, build_model, build_optimizer, load_run, make_step, parse_schedule, train
from mdann.windows import (
    choose_integrator,
    group_levels,
    integrator_floor,
    loss_scales,
    make_windows,
    order_by_difficulty,
    window_difficulty,
    window_losses,
)


def test_windows_are_the_non_overlapping_chunks_of_each_trajectory(tiny_datasets):
    _, dataset = tiny_datasets["double"]
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5)
    assert windows.q.shape == (4 * 4, 5, 2, 2)  # 21 samples -> 4 windows of 5, the last sample dropped
    np.testing.assert_array_equal(windows.q[1, 0], dataset.train.q[0, 5])
    np.testing.assert_array_equal(windows.q[4, 0], dataset.train.q[1, 0])
    np.testing.assert_allclose(windows.times, [0.0, 0.01, 0.02, 0.03, 0.04])
    with pytest.raises(mdann.ConfigurationError, match="too short"):
        make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 30)


def test_integrator_floor_ranks_integrators(tiny_datasets):
    _, coupled = tiny_datasets["coupled"]
    windows = make_windows(coupled.train.q, coupled.train.v, coupled.train.t, 5)
    scales = loss_scales(coupled.train.q, coupled.train.v, "std")
    assert integrator_floor(coupled, windows, RK4(1), scales)["max"] < 1e-12
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    scales = loss_scales(double.train.q, double.train.v, "std")
    coarse = integrator_floor(double, windows, RK4(1), scales)["mean"]
    fine = integrator_floor(double, windows, RK4(4), scales)["mean"]
    assert fine < coarse / 100  # RK4's error falls as h⁴: four substeps cut it by ≈ 4⁴
    loose = integrator_floor(double, windows, Dopri5(rtol=1e-3, atol=1e-5), scales)["mean"]
    tight = integrator_floor(double, windows, Dopri5(rtol=1e-6, atol=1e-8), scales)["mean"]
    assert tight < loose / 100  # dopri5's local error control: 1000× tighter tolerances, ≳ 1000^(5/4)× lower floor


def test_dopri5_tolerances_are_the_configured_ones(tiny_datasets):
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    scales = loss_scales(double.train.q, double.train.v, "std")
    chosen, floor = choose_integrator(TrainConfig(model="clnn", integrator="dopri5", rtol=1e-4, atol=1e-6), double, windows, scales, lambda _: None)
    assert (chosen.method, chosen.rtol, chosen.atol) == ("dopri5", 1e-4, 1e-6)
    assert floor["integrator"] == "dopri5 rtol 0.0001 atol 1e-06, batch in 5 groups by difficulty"
    default, _ = choose_integrator(TrainConfig(model="clnn", integrator="dopri5"), double, windows, scales, lambda _: None)
    assert (default.rtol, default.atol) == (1e-6, 1e-8)


def test_a_batch_solved_in_groups_is_each_group_solved_alone(tiny_datasets):
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    grouped = Dopri5(rtol=1e-4, atol=1e-6, groups=5)
    assert windows.count == 16 and grouped.group_count(16) == 4 and grouped.group_count(7) == 1
    assert RK4(2).group_count(16) == 1  # fixed steps: nothing to gain
    difficulty = window_difficulty(double, windows, grouped)
    index = order_by_difficulty(np.arange(windows.count), difficulty)
    assert list(difficulty[index]) == sorted(difficulty) and difficulty.max() > difficulty.min()
    model, times = true_dynamics(double.system), jnp.asarray(windows.times)
    q0, v0 = jnp.asarray(windows.q[index, 0]), jnp.asarray(windows.v[index, 0])
    q, v, ok = rollout_batch(model, q0, v0, times, grouped)
    alone = Dopri5(rtol=1e-4, atol=1e-6)
    for rows in np.split(np.arange(16), 4):
        q_alone, v_alone, _ = rollout_batch(model, q0[rows], v0[rows], times, alone)
        np.testing.assert_allclose(q[rows], q_alone, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(v[rows], v_alone, rtol=1e-12, atol=1e-14)
    assert bool(jnp.all(ok))
    # each group meets the tolerance: positions within a few rtol of the data (the dense reference)
    assert float(jnp.max(jnp.abs(q - windows.q[index]))) < 1e-4


def test_fixed_step_scan_takes_the_steps_of_diffrax_own_loop(tiny_datasets, monkeypatch):
    """The scan of RK4 steps (stages kept for the backward pass) against Diffrax's step-to loop, float64."""
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    model, times = true_dynamics(double.system), jnp.asarray(windows.times)
    q0, v0 = jnp.asarray(windows.q[:, 0]), jnp.asarray(windows.v[:, 0])
    scanned = rollout_batch(model, q0, v0, times, RK4(4))
    monkeypatch.setattr(rollout, "SCAN_LIMIT", 0)
    looped = rollout_batch(model, q0, v0, times, RK4(4))
    for a, b in zip(scanned[:2], looped[:2]):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
    assert bool(jnp.all(scanned[2]))


def test_a_per_window_schedule_gives_each_window_the_substeps_it_needs(tiny_datasets):
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    scales = loss_scales(double.train.q, double.train.v, "std")
    schedule = PerWindowRK4(32, 1e-9, groups=4)
    assert schedule.substep_choices == (1, 2, 4, 8, 16, 32) and schedule.group_count(16) == 4
    with pytest.raises(mdann.ConfigurationError, match="power of two"):
        PerWindowRK4(12, 1e-9)
    required = window_difficulty(double, windows, schedule)
    assert required.min() < required.max() < len(schedule.substep_choices) - 1  # some windows need more, none hits the cap
    model, times = true_dynamics(double.system), jnp.asarray(windows.times)
    index = order_by_difficulty(np.arange(windows.count), required)
    levels = group_levels(index, required, schedule)
    assert list(levels) == [required[rows].max() for rows in np.split(index, 4)]
    args = (jnp.asarray(windows.q[index]), jnp.asarray(windows.v[index]), times, schedule, *map(jnp.asarray, scales))
    losses = np.asarray(window_losses(model, *args, levels=jnp.asarray(levels)))
    assert losses.max() <= 1e-9  # every window meets the tolerance with its group's substeps
    for level, rows in zip(levels, np.split(np.arange(16), 4)):  # each group is the plain RK4 solve of its count
        plain = RK4(schedule.substep_choices[level])
        alone = window_losses(model, args[0][rows], args[1][rows], times, plain, *map(jnp.asarray, scales))
        np.testing.assert_allclose(losses[rows], alone, rtol=1e-10, atol=1e-20)
    floor = integrator_floor(double, windows, schedule, scales)
    assert floor["max"] <= 1e-9 and floor["integrator"].startswith("rk4 with 1-32 substeps per window")


def test_a_per_window_training_step_is_the_mean_of_its_groups(tiny_datasets):
    """The grouped value and gradient (the substeps chosen outside the differentiation) against the
    gradient of the mean window loss with every group at the same substeps."""
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    scales = [jnp.asarray(s) for s in loss_scales(double.train.q, double.train.v, "std")]
    config = TrainConfig(model="clnn", options={"width": 16}, steps=10, batch=16, dtype="float64")
    model = build_model(config, double)
    params, static = eqx.partition(model, models.trainable_mask(model))
    optimizer = build_optimizer(config)
    schedule = PerWindowRK4(4, 1e-9, groups=4)
    q, v, times = jnp.asarray(windows.q), jnp.asarray(windows.v), jnp.asarray(windows.times)
    guard = Guard.fresh(1, jnp.float64)
    grouped = make_step(optimizer, schedule)(params, static, optimizer.init(params), guard, jnp.asarray(0), q, v, times, *scales,
                                            jnp.asarray([2, 2, 2, 2], jnp.int32))
    plain = make_step(optimizer, RK4(4))(params, static, optimizer.init(params), guard, jnp.asarray(0), q, v, times, *scales)
    np.testing.assert_allclose(grouped[3], plain[3], rtol=1e-12)  # the loss
    np.testing.assert_allclose(grouped[4], plain[4], rtol=1e-10)  # the gradient norm
    for a, b in zip(jax.tree_util.tree_leaves(grouped[0]), jax.tree_util.tree_leaves(plain[0])):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)  # the updated parameters


def test_a_two_part_step_equals_the_one_part_step_on_any_number_of_cores(tiny_datasets, monkeypatch):
    """The hardest group and the others as two compiled parts (two threads on two cores) against the
    one-program step, float64; on one core the same two parts run one after the other."""
    _, double = tiny_datasets["double"]
    windows = make_windows(double.train.q, double.train.v, double.train.t, 5)
    scales = [jnp.asarray(x) for x in loss_scales(double.train.q, double.train.v, "std")]
    grouped = Dopri5(rtol=1e-4, atol=1e-6, groups=4)
    difficulty = window_difficulty(double, windows, grouped)
    index = order_by_difficulty(np.arange(windows.count), difficulty)
    config = TrainConfig(model="mdann", options={"width": 8}, steps=10, batch=16, dtype="float64")
    model = build_model(config, double)
    params, static = eqx.partition(model, models.trainable_mask(model))
    optimizer = build_optimizer(config)
    step = make_step(optimizer, grouped)
    arguments = (params, static, optimizer.init(params), Guard.fresh(1, jnp.float64), jnp.asarray(0),
                 jnp.asarray(windows.q[index]), jnp.asarray(windows.v[index]), jnp.asarray(windows.times), *scales)
    traced = step(*arguments)  # the first call traces the two parts one after the other
    two_parts = step(*arguments)  # on two threads where this process has two cores
    one_part = step.whole(*arguments)
    np.testing.assert_allclose(two_parts[3], one_part[3], rtol=1e-12)  # the loss
    for a, b in zip(jax.tree_util.tree_leaves(two_parts[:2]), jax.tree_util.tree_leaves(one_part[:2])):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)  # parameters and optimizer state after the update
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    one_core = step(*arguments)
    for a, b, c in zip(jax.tree_util.tree_leaves(one_core), jax.tree_util.tree_leaves(two_parts), jax.tree_util.tree_leaves(traced)):
        np.testing.assert_array_equal(a, b)  # bit for bit: the result does not depend on the cores
        np.testing.assert_array_equal(a, c)


def mean_window_loss(model, dataset, config):
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    scales = loss_scales(dataset.train.q, dataset.train.v, config.loss_scale)
    losses = window_losses(model, jnp.asarray(windows.q, jnp.float32), jnp.asarray(windows.v, jnp.float32),
                           jnp.asarray(windows.times, jnp.float32), RK4(1),
                           jnp.asarray(scales[0], jnp.float32), jnp.asarray(scales[1], jnp.float32))
    return float(jnp.mean(losses))


@pytest.mark.parametrize("name", list(models.MODELS))
def test_short_training_lowers_the_loss(tiny_datasets, tmp_path, name):
    _, dataset = tiny_datasets["coupled"]
    config = TrainConfig(model=name, options={"width": 32}, steps=40, batch=8, lr=3e-3, integrator="rk4", log_every=10)
    before = mean_window_loss(build_model(config, dataset), dataset, config)
    result = train(dataset, config, tmp_path / name, report=lambda _: None, progress=False)
    after = mean_window_loss(result.model, dataset, config)
    assert after < 0.5 * before, (before, after)
    history = [json.loads(line) for line in (tmp_path / name / "history.jsonl").read_text().splitlines()]
    assert [h["step"] for h in history] == [10, 20, 30, 40] and all(np.isfinite(h["loss"]) for h in history)


@pytest.mark.parametrize("integrator", [{"integrator": "rk4", "substeps": 2}, {"integrator": "dopri5", "rtol": 1e-4, "atol": 1e-6}],
                         ids=["rk4", "dopri5-groups"])
def test_resume_is_bit_identical_to_an_uninterrupted_run(tiny_datasets, tmp_path, integrator):
    _, dataset = tiny_datasets["double"]
    config = TrainConfig(model="clnn", options={"width": 16}, steps=12, batch=8, checkpoint_every=100, log_every=2, **integrator)
    straight = train(dataset, config, tmp_path / "straight", report=lambda _: None, progress=False)
    train(dataset, config, tmp_path / "pieces", until=5, report=lambda _: None, progress=False)
    resumed = train(dataset, config, tmp_path / "pieces", resume=True, report=lambda _: None, progress=False)
    for a, b in zip(jax.tree_util.tree_leaves(eqx.filter(straight.model, eqx.is_array)),
                    jax.tree_util.tree_leaves(eqx.filter(resumed.model, eqx.is_array))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    losses = lambda run: [json.loads(line)["loss"] for line in (tmp_path / run / "history.jsonl").read_text().splitlines()]  # noqa: E731
    assert losses("straight") == losses("pieces")
    loaded, header = load_run(tmp_path / "pieces", dataset)
    assert header["step"] == 12
    np.testing.assert_array_equal(np.asarray(loaded.mass()), np.asarray(resumed.model.mass()))


def test_an_integrator_chosen_beforehand_trains_bit_identically_without_measuring_its_floor_again(tiny_datasets, tmp_path, monkeypatch):
    """`mdann reproduce` chooses the training integrator once per dataset and hands it, with its floor,
    to every training: the run must be the one that choosing it again would give."""
    from mdann import train as train_module
    from mdann import windows as windows_module

    _, dataset = tiny_datasets["double"]
    config = TrainConfig(model="clnn", options={"width": 8}, steps=6, batch=8, log_every=2, integrator="dopri5", rtol=1e-4, atol=1e-6)
    itself = train(dataset, config, tmp_path / "itself", report=lambda _: None, progress=False)
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    chosen = choose_integrator(config, dataset, windows, loss_scales(dataset.train.q, dataset.train.v, config.loss_scale), lambda _: None)
    assert chosen[0].groups == windows_module.DIFFICULTY_GROUPS
    measured = []
    monkeypatch.setattr(windows_module, "integrator_floor", lambda *arguments, **options: measured.append(1))
    handed = train(dataset, config, tmp_path / "handed", report=lambda _: None, progress=False, integrator=chosen)
    assert measured == []
    for a, b in zip(_arrays(itself.model), _arrays(handed.model), strict=True):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "itself" / "checkpoint.eqx").read_bytes() == (tmp_path / "handed" / "checkpoint.eqx").read_bytes()


def _arrays(model) -> list[np.ndarray]:
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def test_a_one_stage_schedule_is_the_plain_training(tiny_datasets, tmp_path):
    _, dataset = tiny_datasets["coupled"]
    plain = TrainConfig(model="clnn", options={"width": 16}, steps=8, batch=8, window=5, integrator="rk4", log_every=4)
    staged = TrainConfig(model="clnn", options={"width": 16}, steps=8, schedule=((5, 8, 8),), integrator="rk4", log_every=4)
    first = train(dataset, plain, tmp_path / "plain", report=lambda _: None, progress=False)
    second = train(dataset, staged, tmp_path / "staged", report=lambda _: None, progress=False)
    for a, b in zip(_arrays(first.model), _arrays(second.model)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("integrator", [{"integrator": "rk4"}, {"integrator": "dopri5", "rtol": 1e-4, "atol": 1e-6}], ids=["rk4", "dopri5-groups"])
def test_a_window_curriculum_runs_its_stages_in_order_and_resumes_bit_identically(tiny_datasets, tmp_path, integrator):
    """Stages of 5-, 10- and 20-sample windows: the history logs each step's window, and a run
    interrupted inside the second stage and resumed ends with the uninterrupted run's parameters."""
    _, dataset = tiny_datasets["double"]
    config = TrainConfig(model="clnn", options={"width": 16}, steps=12, schedule=((5, 8, 4), (10, 4, 4), (20, 2, 4)),
                         checkpoint_every=100, log_every=2, **integrator)
    straight = train(dataset, config, tmp_path / "straight", report=lambda _: None, progress=False)
    train(dataset, config, tmp_path / "pieces", until=6, report=lambda _: None, progress=False)
    resumed = train(dataset, config, tmp_path / "pieces", resume=True, report=lambda _: None, progress=False)
    for a, b in zip(_arrays(straight.model), _arrays(resumed.model)):
        np.testing.assert_array_equal(a, b)
    history = [json.loads(line) for line in (tmp_path / "pieces" / "history.jsonl").read_text().splitlines()]
    assert [(h["step"], h["window"]) for h in history] == [(2, 5), (4, 5), (6, 10), (8, 10), (10, 20), (12, 20)]
    assert all(len(h["masses"]) == 2 for h in history)
    loaded, header = load_run(tmp_path / "pieces", dataset)
    assert header["config"]["schedule"] == [[5, 8, 4], [10, 4, 4], [20, 2, 4]]
    with pytest.raises(mdann.ConfigurationError, match="add up to 12 steps, not the 10"):
        TrainConfig(model="clnn", steps=10, schedule=((5, 8, 4), (10, 4, 8)))
    with pytest.raises(mdann.ConfigurationError, match="leave --window and --batch"):
        TrainConfig(model="clnn", steps=4, window=7, schedule=((5, 8, 4),))
    with pytest.raises(mdann.ConfigurationError, match="WINDOWxBATCH:STEPS"):
        parse_schedule("5x200:2000,50:300")
    assert parse_schedule("5x200:2000, 50x20:300") == ((5, 200, 2000), (50, 20, 300))


def test_a_warm_start_continues_from_the_initial_run(tiny_datasets, tmp_path):
    """--init: one step at a tiny learning rate leaves every parameter within that rate (Adam's step
    bound) of the initial run's trained model, while a fresh initialization is far from it; a run of
    another shape is refused."""
    _, dataset = tiny_datasets["coupled"]
    base = TrainConfig(model="clnn", options={"width": 16}, steps=30, batch=8, integrator="rk4", log_every=10)
    first = train(dataset, base, tmp_path / "first", report=lambda _: None, progress=False)
    warm = train(dataset, TrainConfig(**{**base.to_json(), "steps": 1, "lr": 1e-7, "window": 3, "init": str(tmp_path / "first")}),
                 tmp_path / "warm", report=lambda _: None, progress=False)
    arrays = lambda model: jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))  # noqa: E731
    for trained, continued in zip(arrays(first.model), arrays(warm.model)):
        np.testing.assert_allclose(np.asarray(continued), np.asarray(trained), rtol=0, atol=2e-7)
    fresh = build_model(base, dataset)
    assert max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(arrays(fresh), arrays(first.model))) > 1e-3
    with pytest.raises(mdann.MdannError, match="holds a clnn run with options"):
        train(dataset, TrainConfig(**{**base.to_json(), "options": {"width": 8}, "init": str(tmp_path / "first")}),
              tmp_path / "other", report=lambda _: None, progress=False)


def test_run_directory_misuse_is_refused(tiny_datasets, tmp_path):
    path, dataset = tiny_datasets["double"]
    config = TrainConfig(model="node", options={"width": 8}, steps=2, batch=4, integrator="rk4", log_every=1)
    with pytest.raises(mdann.MdannError, match="nothing to resume"):
        train(dataset, config, tmp_path / "run", resume=True, report=lambda _: None, progress=False)
    train(dataset, config, tmp_path / "run", report=lambda _: None, progress=False)
    with pytest.raises(mdann.MdannError, match="already holds a run"):
        train(dataset, config, tmp_path / "run", report=lambda _: None, progress=False)
    with pytest.raises(mdann.MdannError, match="already finished"):
        train(dataset, config, tmp_path / "run", resume=True, report=lambda _: None, progress=False)
    with pytest.raises(mdann.MdannError, match="different options \\(lr=0.003\\)"):
        train(dataset, TrainConfig(**{**config.to_json(), "lr": 1e-3}), tmp_path / "run", resume=True, report=lambda _: None, progress=False)
    _, coupled = tiny_datasets["coupled"]
    with pytest.raises(mdann.MdannError, match="trained on double-pendulum"):
        load_run(tmp_path / "run", coupled)
    truncated = tmp_path / "truncated"
    shutil.copytree(tmp_path / "run", truncated)
    data = (truncated / "checkpoint.eqx").read_bytes()
    (truncated / "checkpoint.eqx").write_bytes(data[: len(data) - 100])
    with pytest.raises(mdann.MdannError, match="truncated"):
        load_run(truncated, dataset)


@pytest.mark.parametrize(
    "change, message",
    [({"steps": 0}, "steps must be a positive"), ({"batch": -1}, "batch must be a positive"), ({"lr": 0.0}, "lr must be positive"),
     ({"dtype": "float16"}, "dtype must be one of"), ({"window": 1}, "at least 2 samples"), ({"integrator": "euler"}, "integrator must be one of"),
     ({"rtol": 1e-4}, "tolerance of --integrator dopri5, not of 'auto'"), ({"integrator": "dopri5", "atol": -1.0}, "atol must be positive")],
)
def test_config_validation(change, message):
    with pytest.raises(mdann.ConfigurationError, match=message):
        TrainConfig(**{"model": "clnn", **change})


def test_seeds_trained_at_once_equal_separate_runs(tiny_datasets, tmp_path):
    _, dataset = tiny_datasets["coupled"]
    common = dict(model="clnn", options={"width": 8}, steps=6, batch=8, integrator="rk4", log_every=3)
    together = train(dataset, TrainConfig(**common, seed=3, seeds=2), tmp_path / "both", report=lambda _: None, progress=False)
    from mdann.train import unstack_models

    for index, one in enumerate(unstack_models(together.model, 2)):
        alone = train(dataset, TrainConfig(**common, seed=3 + index), tmp_path / f"seed{index}", report=lambda _: None, progress=False)
        for a, b in zip(jax.tree_util.tree_leaves(eqx.filter(one, eqx.is_inexact_array)),
                        jax.tree_util.tree_leaves(eqx.filter(alone.model, eqx.is_inexact_array))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-6)
    history = [json.loads(line) for line in (tmp_path / "both" / "history.jsonl").read_text().splitlines()]
    assert len(history[-1]["seed_losses"]) == 2


def test_float64_training_keeps_float64_parameters(tiny_datasets, tmp_path):
    _, dataset = tiny_datasets["double"]
    config = TrainConfig(model="clnn", options={"width": 8}, steps=2, batch=4, integrator="rk4", dtype="float64", log_every=1)
    result = train(dataset, config, tmp_path / "f64", report=lambda _: None, progress=False)
    dtypes = {leaf.dtype for leaf in jax.tree_util.tree_leaves(eqx.filter(result.model, eqx.is_inexact_array))}
    assert dtypes == {jnp.dtype("float64")}
    default = build_model(TrainConfig(model="clnn", options={"width": 8}), dataset)
    assert {leaf.dtype for leaf in jax.tree_util.tree_leaves(eqx.filter(default, eqx.is_inexact_array))} == {jnp.dtype("float32")}


def _poison_windows(monkeypatch, windows_q0: np.ndarray | None) -> None:
    """Make the training loss NaN for every batch holding one of the windows that start at
    ``windows_q0`` (all batches when ``None``): a numerical fault injected inside the compiled step."""
    import mdann.train as train_module

    original = train_module.window_losses

    def poisoned(model, q, v, *rest):
        losses = original(model, q, v, *rest)
        if windows_q0 is None:
            return losses * jnp.nan
        starts = q[:, 0].reshape(q.shape[0], -1)
        hit = jnp.any(jnp.all(starts[:, None, :] == jnp.asarray(windows_q0, q.dtype)[None], axis=-1))
        return losses + jnp.where(hit, jnp.nan, 0.0)

    monkeypatch.setattr(train_module, "window_losses", poisoned)


def test_a_non_finite_step_is_skipped_and_the_learning_rate_halved(tiny_datasets, tmp_path, monkeypatch):
    from mdann.train import CHECKPOINT, batch_indices, read_checkpoint_header

    _, dataset = tiny_datasets["coupled"]
    config = TrainConfig(model="node", options={"width": 8}, steps=6, batch=8, integrator="rk4", log_every=1)
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    poisoned_window = 3
    faulty = [k for k in range(config.steps) if poisoned_window in batch_indices(config.seed, k, windows.count, config.batch)]
    assert 0 < len(faulty) < config.steps
    clean = train(dataset, config, tmp_path / "clean", until=faulty[0], report=lambda _: None, progress=False) if faulty[0] else None
    _poison_windows(monkeypatch, windows.q[poisoned_window, 0].reshape(1, -1))
    messages = []
    result = train(dataset, config, tmp_path / "faulty", until=faulty[0] + 1, report=messages.append, progress=False)
    before = clean.model if clean else build_model(config, dataset)
    for a, b in zip(jax.tree_util.tree_leaves(eqx.filter(before, eqx.is_array)), jax.tree_util.tree_leaves(eqx.filter(result.model, eqx.is_array))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the faulty step changed nothing
    assert any(f"non-finite loss or gradient at step {faulty[0] + 1}" in m and "×0.5" in m for m in messages)

    result = train(dataset, config, tmp_path / "faulty", resume=True, report=messages.append, progress=False)
    assert result.summary["numerical_faults"] == len(faulty)
    guard = read_checkpoint_header(tmp_path / "faulty" / CHECKPOINT)["guard"]
    assert guard["faults"] == len(faulty) and guard["lr_scale"] == 0.5 ** len(faulty) and guard["last_fault"] == faulty[-1]
    history = [json.loads(line) for line in (tmp_path / "faulty" / "history.jsonl").read_text().splitlines()]
    events = [h for h in history if h.get("event") == "non-finite"]
    assert [e["last_fault_step"] for e in events] == [k + 1 for k in faulty]
    losses = {h["step"]: h["loss"] for h in history if "loss" in h}
    assert all((losses[k + 1] is None) == (k in faulty) for k in range(config.steps))


def test_repeated_numerical_faults_stop_the_run_with_the_last_good_state(tiny_datasets, tmp_path, monkeypatch):
    from mdann.train import MAX_FAULTS

    _, dataset = tiny_datasets["coupled"]
    config = TrainConfig(model="node", options={"width": 8}, steps=MAX_FAULTS + 4, batch=8, integrator="rk4", log_every=1)
    _poison_windows(monkeypatch, None)
    with pytest.raises(mdann.MdannError, match=f"training stopped: {MAX_FAULTS + 1} non-finite losses.*lower --lr"):
        train(dataset, config, tmp_path / "run", report=lambda _: None, progress=False)
    saved, header = load_run(tmp_path / "run", dataset)
    assert header["step"] == MAX_FAULTS + 1 and header["guard"]["lr_scale"] == 0.5 ** (MAX_FAULTS + 1)
    for a, b in zip(jax.tree_util.tree_leaves(eqx.filter(build_model(config, dataset), eqx.is_array)),
                    jax.tree_util.tree_leaves(eqx.filter(saved, eqx.is_array))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the run has failed for good: the same options do not resume it (only at a learning rate ×2⁻⁹ could
    # they go on), and its history says why, for the reproduction's report
    history = (tmp_path / "run" / "history.jsonl").read_text()
    with pytest.raises(mdann.MdannError, match=f"cannot resume, it failed at step {MAX_FAULTS + 1}: training stopped: {MAX_FAULTS + 1} non-finite losses"):
        train(dataset, config, tmp_path / "run", resume=True, report=lambda _: None, progress=False)
    assert (tmp_path / "run" / "history.jsonl").read_text() == history
    from mdann.experiments import EXPERIMENTS
    from mdann.report import failed_trainings
    from mdann.runs import Layout, stop_reason

    reason = stop_reason(tmp_path / "run" / "history.jsonl")
    assert reason == f"training stopped: {MAX_FAULTS + 1} non-finite losses or gradients (the last at step {MAX_FAULTS + 1}) " \
                     f"although the learning rate was lowered to ×{0.5 ** (MAX_FAULTS + 1):g}"
    layout = Layout(tmp_path / "reproduction")
    setting = EXPERIMENTS["table1"].settings[0]
    shutil.copytree(tmp_path / "run", layout.run(setting, "node", 1))
    assert failed_trainings(layout, ["table1"], seeds=2) == {setting.key: {"node-seed1": reason}}
    assert failed_trainings(layout, ["table1"], seeds=1) == {}  # seed 1 is not among the reproduction's seeds
    assert EXPERIMENTS["ablation"].settings[0] == setting
    shutil.copytree(tmp_path / "run", layout.run(setting, "clnn"))  # CLNN: not an arm, but the ablation trains it
    assert failed_trainings(layout, ["ablation"], seeds=2) == {setting.key: {"clnn": reason}}


def test_a_mass_learning_rate_factor_moves_only_the_masses_faster(tiny_datasets, tmp_path):
    """One AdamW step moves each parameter by about the learning rate (Adam's first step is
    lr · sign(g)); with mass_lr_factor = 10 the log-masses move 10× as far, every other parameter
    exactly as before."""
    _, dataset = tiny_datasets["coupled"]
    base = dict(model="clnn", options={"width": 16}, steps=1, batch=8, lr=1e-3, clip=0.0, weight_decay=0.0, integrator="rk4")
    initial = build_model(TrainConfig(**base), dataset)
    plain = train(dataset, TrainConfig(**base), tmp_path / "plain", report=lambda _: None, progress=False).model
    fast = train(dataset, TrainConfig(**base, mass_lr_factor=10.0), tmp_path / "fast", report=lambda _: None, progress=False).model
    moved = lambda model: np.asarray(model.mass.log_mass - initial.mass.log_mass)  # noqa: E731
    np.testing.assert_allclose(moved(fast), 10.0 * moved(plain), rtol=1e-4)
    np.testing.assert_allclose(np.abs(moved(plain)), 1e-3, rtol=1e-2)
    for a, b in zip(_arrays(plain.potential), _arrays(fast.potential)):
        np.testing.assert_array_equal(a, b)


def test_every_integrator_goes_to_json_and_back_and_old_records_still_load():
    """Each kind of the hierarchy round-trips through JSON exactly (equal, same kind, same
    description), and the flat records that earlier checkpoints and integrator.json files hold
    (every field of every kind) read back as the kind they describe."""
    import json

    from mdann.rollout import INTEGRATORS, Bosh3, Dopri8, Integrator, Tsit5

    kinds = [RK4(4), PerWindowRK4(16, 1e-8, groups=5), Dopri5(rtol=1e-4, atol=1e-6, groups=5),
             Tsit5(rtol=1e-5), Bosh3(max_steps=99), Dopri8(atol=1e-12)]
    assert {type(kind) for kind in kinds} == set(INTEGRATORS.values())
    for integrator in kinds:
        back = Integrator.from_json(json.loads(json.dumps(integrator.to_json())))
        assert back == integrator and type(back) is type(integrator) and back.describe() == integrator.describe()
    old = {"substeps": 1, "rtol": 1e-6, "atol": 1e-9, "max_steps": 16384, "groups": 1, "window_tolerance": None}
    assert Integrator.from_json({**old, "method": "rk4", "substeps": 2}) == RK4(2)
    assert Integrator.from_json({**old, "method": "dopri5", "rtol": 1e-4, "atol": 1e-6, "groups": 5}) == Dopri5(rtol=1e-4, atol=1e-6, groups=5)
    assert Integrator.from_json({**old, "method": "rk4", "substeps": 32, "window_tolerance": 1e-7, "groups": 5}) == PerWindowRK4(32, 1e-7, groups=5)
    with pytest.raises(mdann.ConfigurationError, match="unknown integrator 'euler'"):
        Integrator.from_json({"method": "euler"})
