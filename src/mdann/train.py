"""Training (docs/method.md): an MSE on (q, v) over windows of the training trajectories (:mod:`mdann.windows`,
which also chooses the integrator by its floor), AdamW with cosine decay and clipping, the compiled
step, atomic checkpoints and exact resume.

A run directory holds ``checkpoint.eqx`` (a JSON header line, then the Equinox leaves of the model and
the optimizer state; no pickle), ``history.jsonl`` (one JSON object per logged step) and ``run.json``
(the summary, written at the end).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import json
import math
import os
import time
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from mdann import _io
from mdann._memory import require_memory
from mdann.checkpoint import (
    CHECKPOINT,
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    DTYPES,
    SUMMARY,
    fresh_model,
    load_checkpoint,
    load_run,
    position_normalization,
    read_checkpoint_header,
    save_checkpoint,
    unstack_models,
)
from mdann.config import MAX_FAULTS, Stage, TrainConfig, fault_stop_reason, parse_schedule
from mdann.data import Dataset
from mdann.errors import ConfigurationError, MdannError
from mdann.models import (
    AbstractDynamicsModel,
    ConstrainedLagrangian,
    body_masses,
    cast_floating,
    parameter_count,
    trainable_mask,
)
from mdann.rollout import Integrator
from mdann.windows import (
    choose_integrator,
    group_levels,
    loss_scales,
    make_windows,
    order_by_difficulty,
    window_difficulty,
    window_losses,
    windows_per_trajectory,
)

HISTORY = "history.jsonl"
BOOKKEEPING = ("checkpoint_every", "log_every")  # options that do not change the numbers; free on resume


# --------------------------------------------------------------------------------------------------
# Model, optimizer, step


def build_model(config: TrainConfig, dataset: Dataset) -> AbstractDynamicsModel:
    """The freshly initialized model of ``config`` for ``dataset`` (deterministic in ``config.seed``);
    with ``config.seeds > 1`` the models of all seeds, stacked along a leading axis."""
    return fresh_model(
        config.model, dataset.system, dataset.train.q.shape[-1], normalization=position_normalization(dataset.train.q),
        options=config.options, seed=config.seed, seeds=config.seeds, dtype=config.dtype,
    )


def build_schedule(config: TrainConfig) -> optax.Schedule:
    """Cosine annealing from ``lr`` to 0 over ``steps``."""
    return _schedule(config.lr, config.steps)


def _schedule(lr: float, steps: int) -> optax.Schedule:
    return optax.cosine_decay_schedule(lr, steps)


def build_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    return _optimizer(*_optimizer_settings(config))


def _optimizer_settings(config: TrainConfig) -> tuple:
    """The fields of ``config`` that determine the optimizer."""
    return config.optimizer, config.lr, config.weight_decay, config.clip, config.steps, config.mass_lr_factor


def _optimizer(kind: str, lr: float, weight_decay: float, clip: float, steps: int, mass_lr_factor: float = 1.0) -> optax.GradientTransformation:
    schedule = _schedule(lr, steps)
    core = optax.adamw(schedule, weight_decay=weight_decay) if kind == "adamw" else optax.adam(schedule)
    parts = ([optax.clip_by_global_norm(clip)] if clip > 0 else []) + [core]
    if mass_lr_factor != 1.0:
        parts.append(scale_mass_updates(mass_lr_factor))
    return optax.chain(*parts) if len(parts) > 1 else core


def scale_mass_updates(factor: float) -> optax.GradientTransformation:
    """Multiply the updates of a constrained model's mass parameters by ``factor`` (their own
    learning rate, ``factor × lr``); the identity for models without a learned mass."""

    def update(updates, state, params=None):
        if not isinstance(updates, ConstrainedLagrangian):
            return updates, state
        scaled = jax.tree_util.tree_map(lambda u: factor * u, updates.mass)
        return eqx.tree_at(lambda tree: tree.mass, updates, scaled), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def init_optimizer_state(optimizer: optax.GradientTransformation, params, seeds: int):
    """The optimizer state of (stacked, when ``seeds > 1``) parameters."""
    return optimizer.init(params) if seeds == 1 else eqx.filter_vmap(optimizer.init)(params)


def batch_indices(seed: int, step: int, count: int, batch: int) -> np.ndarray:
    """Windows of optimizer step ``step``: epoch-wise permutations, a pure function of (seed, step),
    so that a resumed run sees exactly the batches an uninterrupted one would."""
    batch = min(batch, count)
    per_epoch = count // batch
    epoch, position = divmod(step, per_epoch)
    return _epoch_permutation(seed, epoch, count)[position * batch : (position + 1) * batch]


@functools.lru_cache(maxsize=4)
def _epoch_permutation(seed: int, epoch: int, count: int) -> np.ndarray:
    """The window order of one epoch (drawn once, not at every step: 0.1 ms saved per step)."""
    permutation = np.random.default_rng([seed, epoch]).permutation(count)
    permutation.flags.writeable = False
    return permutation


def make_step(optimizer: optax.GradientTransformation, integrator: Integrator, seeds: int = 1, losses: Callable | None = None):
    """One compiled optimizer step: loss, gradient, clipped AdamW update, scaled by ``guard.lr_scale``
    (vectorized over stacked models, optimizer states, guards and batches when ``seeds > 1``).
    ``losses`` computes the per-window losses (default :func:`window_losses`).

    A non-finite loss or gradient is caught inside the step: the parameters and optimizer state stay
    those of the last good step, the learning-rate factor is halved and the fault is counted in the
    returned :class:`Guard`; the loop reads it when it logs.
    """
    losses = window_losses if losses is None else losses

    def value_and_grad(params, static, q, v, times, scale_q, scale_v, levels):
        if integrator.per_window:
            return _per_window_value_and_grad(losses, integrator, params, static, q, v, times, scale_q, scale_v, levels)

        def loss_fn(p):
            model = eqx.combine(p, static)
            return jnp.mean(losses(model, q, v, times, integrator, scale_q, scale_v))

        return eqx.filter_value_and_grad(loss_fn)(params)

    def update(params, opt_state, guard, step_number, loss, grads):
        grad_norm = optax.tree.norm(grads)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        updates, new_opt_state = optimizer.update(grads, opt_state, params)
        updates = jax.tree_util.tree_map(lambda u: u * guard.lr_scale.astype(u.dtype), updates)
        new_params = eqx.apply_updates(params, updates)
        keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)  # noqa: E731
        new_guard = Guard(
            lr_scale=jnp.where(finite, guard.lr_scale, 0.5 * guard.lr_scale),
            faults=guard.faults + jnp.where(finite, 0, 1),
            last_fault=jnp.where(finite, guard.last_fault, step_number),
        )
        return keep(new_params, params), keep(new_opt_state, opt_state), new_guard, loss, grad_norm

    def step(params, static, opt_state, guard, step_number, q, v, times, scale_q, scale_v, levels=None):
        loss, grads = value_and_grad(params, static, q, v, times, scale_q, scale_v, levels)
        return update(params, opt_state, guard, step_number, loss, grads)

    if integrator.adaptive and integrator.groups > 1 and seeds == 1:
        return TwoPartStep(losses, integrator, eqx.filter_jit(step), eqx.filter_jit(update))
    if seeds > 1:  # one substep schedule for all seeds (group_levels takes the hardest over seeds)
        step = eqx.filter_vmap(step, in_axes=(0, 0, 0, 0, None, 0, 0, None, None, None, None))
    return eqx.filter_jit(step)


_PART_POOL = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mdann-step")


def _usable_cores() -> int:
    """Cores this process may run on (its affinity where the platform has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _part_loss_and_grad(losses: Callable, integrator: Integrator, params, static, q, v, times, scale_q, scale_v):
    """Summed window loss of a part of a batch and its gradient."""
    def total(p):
        return jnp.sum(losses(eqx.combine(p, static), q, v, times, integrator, scale_q, scale_v))

    return eqx.filter_value_and_grad(total)(params)


_compiled_part = eqx.filter_jit(_part_loss_and_grad)


class TwoPartStep:
    """The training step of an adaptive solver whose batch is sorted into difficulty groups, as
    two compiled parts that run at once on two threads when the process may use two cores: the
    hardest group alone, and the other groups (on the double pendulum they take about as many
    solver steps as each other). XLA:CPU runs each program on its calling thread with little
    parallelism inside it at these sizes; two programs on two threads use both cores (an MDANN
    double-pendulum step at step 600: 411 -> 221 ms, benchmarks/RESULTS.md). The parts' losses and gradients are
    added in a fixed order, so the result does not depend on the number of cores, and the update
    (clipping, AdamW, the non-finite guard) is the same compiled function as the one-part step's.
    Call it like :func:`make_step`'s result."""

    def __init__(self, losses: Callable, integrator: Integrator, whole: Callable, update: Callable):
        self.losses, self.integrator, self.whole, self.update = losses, integrator, whole, update
        # the kinds of arguments whose parts have been traced, each with its static part kept alive so
        # that its id is not reused: JAX must not trace the two parts on two threads at once
        self._traced: dict[tuple, Any] = {}

    def _parts(self, batch: int) -> tuple[int, Integrator, Integrator] | None:
        """Where a batch of ``batch`` sorted windows splits, and the integrators of its easy and hard
        parts; None when it is solved as one group."""
        groups = self.integrator.group_count(batch)
        if groups == 1:
            return None
        return batch - batch // groups, dataclasses.replace(self.integrator, groups=groups - 1), dataclasses.replace(self.integrator, groups=1)

    def working_memory(self, params, static, opt_state, guard, step_number, q, v, times, scale_q, scale_v, levels=None) -> int:
        """Bytes of the two parts, which run at once (:func:`step_working_memory`); the update after
        them holds the parameters and optimizer state that :func:`check_training` counts."""
        parts = self._parts(q.shape[0])
        if parts is None:
            return compiled_memory(self.whole, params, static, opt_state, guard, step_number, q, v, times, scale_q, scale_v, levels)
        split, easy, hard = parts
        return (compiled_memory(_compiled_part, self.losses, easy, params, static, q[:split], v[:split], times, scale_q, scale_v)
                + compiled_memory(_compiled_part, self.losses, hard, params, static, q[split:], v[split:], times, scale_q, scale_v))

    def __call__(self, params, static, opt_state, guard, step_number, q, v, times, scale_q, scale_v, levels=None):
        batch = q.shape[0]
        parts = self._parts(batch)
        if parts is None:
            return self.whole(params, static, opt_state, guard, step_number, q, v, times, scale_q, scale_v, levels)
        split, easy, hard = parts
        arguments = (times, scale_q, scale_v)
        leaves, structure = jax.tree_util.tree_flatten(params)
        key = (id(static), structure, tuple((leaf.shape, leaf.dtype) for leaf in leaves), q.shape, q.dtype, times.shape)
        if key in self._traced and _usable_cores() > 1:
            pending = _PART_POOL.submit(_compiled_part, self.losses, hard, params, static, q[split:], v[split:], *arguments)
            easy_part = _compiled_part(self.losses, easy, params, static, q[:split], v[:split], *arguments)
            hard_part = pending.result()
        else:
            easy_part = _compiled_part(self.losses, easy, params, static, q[:split], v[:split], *arguments)
            hard_part = _compiled_part(self.losses, hard, params, static, q[split:], v[split:], *arguments)
            self._traced[key] = static  # the first call of a kind traces both parts here, one after the other
        loss, grads = _combine_parts(easy_part, hard_part, batch)
        return self.update(params, opt_state, guard, step_number, loss, grads)


@eqx.filter_jit
def _combine_parts(first, second, batch: int):
    """The mean loss and gradient of a batch from its two parts' sums (in this order)."""
    return jax.tree_util.tree_map(lambda a, b: (a + b) / batch, first, second)


def _per_window_value_and_grad(losses: Callable, integrator: Integrator, params, static, q, v, times, scale_q, scale_v, levels):
    """Mean window loss and its gradient for a per-window RK4 schedule: the sorted batch in groups,
    each integrated with the substeps of its level. The choice of substeps (``lax.switch``) is made
    outside the differentiation, one group at a time, so each group stores only the stages of the
    substeps it takes (a switch inside the loss would keep residuals for every branch)."""
    batch = q.shape[0]
    groups = integrator.group_count(batch)
    split = lambda x: x.reshape((groups, batch // groups) + x.shape[1:])  # noqa: E731

    def branch(substeps: int):
        plain = integrator.with_substeps(substeps)

        def group_sum(p, q_group, v_group):
            return jnp.sum(losses(eqx.combine(p, static), q_group, v_group, times, plain, scale_q, scale_v))

        value_and_grad = eqx.filter_value_and_grad(group_sum)
        return lambda p, q_group, v_group: value_and_grad(p, q_group, v_group)

    branches = [branch(k) for k in integrator.substep_choices]

    def accumulate(total, group):
        level, q_group, v_group = group
        value, grads = jax.lax.switch(level, branches, params, q_group, v_group)
        return jax.tree_util.tree_map(jnp.add, total, (value, grads)), None

    zero = (jnp.zeros((), q.dtype), jax.tree_util.tree_map(jnp.zeros_like, params))
    (total, grads), _ = jax.lax.scan(accumulate, zero, (jnp.asarray(levels), split(q), split(v)))
    return total / batch, jax.tree_util.tree_map(lambda g: g / batch, grads)


def compiled_memory(function: Callable, *args) -> int:
    """Bytes XLA assigns to one call of ``function`` (an ``eqx.filter_jit``) on ``args``: arguments,
    outputs and temporaries, all fixed when the program is compiled. Compiling here is not wasted:
    the call that follows finds the program in JAX's compilation cache."""
    stats = function.lower(*args).compile().compiled.memory_analysis()
    return int(stats.argument_size_in_bytes + stats.output_size_in_bytes + stats.temp_size_in_bytes)


def step_working_memory(step: Callable, args: tuple) -> int:
    """Bytes one call of the training step ``step`` (:func:`make_step`'s result) needs on ``args``:
    the residuals its reverse pass keeps for every solver step of the batch, the activations of the
    model, the batch, parameters and optimizer state, as XLA's buffer assignment counts them."""
    return step.working_memory(*args) if isinstance(step, TwoPartStep) else compiled_memory(step, *args)


def training_step(config: TrainConfig, integrator: Integrator):
    """The compiled step of ``config`` with ``integrator`` (:func:`make_step`), shared by every
    training in this process with the same optimizer settings, integrator and seed count: the
    models and batches are arguments, so a sweep over systems of the same shapes (the stiffness
    sweep in one worker) compiles each model's step once."""
    # the loss function is part of the key, so a replaced window_losses (as tests do) gets its own step
    return _shared_step(_optimizer_settings(config), integrator, config.seeds, window_losses)


@functools.lru_cache(maxsize=16)
def _shared_step(optimizer_settings: tuple, integrator: Integrator, seeds: int, losses: Callable):
    return make_step(_optimizer(*optimizer_settings), integrator, seeds, losses)


class Guard(eqx.Module):
    """Numerical-fault state of a training run: the learning-rate factor (halved at each fault), the
    number of faults and the step of the last one (per seed when several are trained at once)."""

    lr_scale: Array
    faults: Array
    last_fault: Array

    @staticmethod
    def fresh(seeds: int, dtype) -> Guard:
        shape = () if seeds == 1 else (seeds,)
        return Guard(jnp.ones(shape, dtype), jnp.zeros(shape, jnp.int32), jnp.full(shape, -1, jnp.int32))

    def to_json(self) -> dict[str, Any]:
        return {name: np.asarray(getattr(self, name)).tolist() for name in ("lr_scale", "faults", "last_fault")}

    def summary(self) -> tuple[int, int, float]:
        """The most faults of any seed, the last one's step (counted from 1, as the history counts steps)
        and the lowest learning-rate factor."""
        return int(np.max(np.asarray(self.faults))), int(np.max(np.asarray(self.last_fault))) + 1, float(np.min(np.asarray(self.lr_scale)))

    @staticmethod
    def from_json(record: dict[str, Any] | None, seeds: int, dtype) -> Guard:
        if record is None:  # checkpoints written before the guard existed
            return Guard.fresh(seeds, dtype)
        return Guard(jnp.asarray(record["lr_scale"], dtype), jnp.asarray(record["faults"], jnp.int32), jnp.asarray(record["last_fault"], jnp.int32))


# --------------------------------------------------------------------------------------------------
# Checkpoints


def _header(config: TrainConfig, dataset: Dataset, step: int, integrator: Integrator, floor: dict, extra: dict | None = None):
    return {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "step": step,
        "config": config.to_json(),
        "integrator": integrator.to_json(),
        "integrator_floor": floor,
        "dataset_fingerprint": dataset.fingerprint,
        "system": dataset.metadata["system"],
        "jax": jax.__version__,
        **(extra or {}),
    }


# --------------------------------------------------------------------------------------------------
# The loop


@dataclasses.dataclass
class TrainResult:
    model: AbstractDynamicsModel
    summary: dict[str, Any]


def _learned_masses(model: AbstractDynamicsModel, seeds: int, dim: int) -> list | None:
    """The per-body masses of a constrained model in absolute terms (a list per seed when
    ``seeds > 1``), for the history: the gauge ``(M, V) → (cM, cV)`` leaves their scale to training."""
    if not isinstance(model, ConstrainedLagrangian):
        return None
    per_seed = [[float(f"{m:.6g}") for m in body_masses(one, dim)] for one in unstack_models(model, seeds)]
    return per_seed[0] if seeds == 1 else per_seed


def _read_history(path: Path, up_to_step: int) -> list[str]:
    """Logged lines with ``step <= up_to_step`` (a torn last line from a crash is dropped)."""
    if not path.exists():
        return []
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= up_to_step:
                kept.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    return kept


def _resume_state(config: TrainConfig, dataset: Dataset, checkpoint_path: Path, model, opt_state):
    """Model, optimizer state, integrator, floor and step of the checkpoint to resume, after checking
    that it belongs to this configuration and dataset and is not finished."""
    header = read_checkpoint_header(checkpoint_path)
    # a field added to TrainConfig after the checkpoint was written has its default there
    recorded = {**TrainConfig(model=config.model).to_json(), **header["config"]}
    differing = [
        name for name, value in config.to_json().items() if name not in BOOKKEEPING and recorded.get(name) != value
    ]
    if differing:
        described = ", ".join(f"{name}={recorded.get(name)!r}" for name in differing)
        raise MdannError(f"{checkpoint_path} was written with different options ({described}); resume with the same options")
    if header["dataset_fingerprint"] != dataset.fingerprint:
        raise MdannError(f"{checkpoint_path} was trained on a different dataset (fingerprint differs)")
    if header["step"] >= config.steps:
        raise MdannError(f"the run in {checkpoint_path.parent} is already finished ({header['step']} of {config.steps} steps)")
    header, model, opt_state = load_checkpoint(checkpoint_path, model, opt_state)
    guard = Guard.from_json(header.get("guard"), config.seeds, DTYPES[config.dtype])
    return model, opt_state, guard, Integrator.from_json(header["integrator"]), header["integrator_floor"], header["step"]


def _stop_for_faults(step: int, guard: Guard, checkpoint_path: Path, *, resuming: bool = False) -> typing.NoReturn:
    """End a run that had more than :data:`MAX_FAULTS` non-finite steps. Its history ends with the
    non-finite event that made it stop (:func:`mdann.runs.stop_reason` reads it from there). Such a run
    has failed: resuming it with the same options is refused, as it could only go on at a learning
    rate that no other run had."""
    reason = fault_stop_reason(*guard.summary())
    remedy = "train again in a new run with a lower --lr, a finer --integrator or --dtype float64"
    if resuming:
        raise MdannError(f"{checkpoint_path.parent} cannot resume, it failed at step {step}: {reason}; {remedy}")
    raise MdannError(f"{reason}; {remedy} (the last good state is checkpointed in {checkpoint_path})")


def _finite_or_none(value: float) -> float | None:
    """A logged number, or ``None`` (JSON null) for the loss of a skipped, non-finite step."""
    return value if math.isfinite(value) else None


def train(
    dataset: Dataset,
    config: TrainConfig,
    out: str | Path,
    *,
    resume: bool = False,
    until: int | None = None,
    report: Callable[[str], None] = print,
    progress: bool = True,
    max_memory: str | None = None,
    integrator: tuple[Integrator, dict[str, float]] | None = None,
) -> TrainResult:
    """Train ``config.model`` on ``dataset`` into the run directory ``out`` (see module docstring).

    ``until`` stops after that many steps with a checkpoint, to be continued with ``resume=True``
    (a long run done in sittings); the result equals an uninterrupted run bit for bit. A
    configuration :func:`check_training` refuses (``max_memory`` its memory limit) writes nothing.
    ``integrator`` is the training integrator with its floor, when the caller has already chosen
    it by :func:`choose_integrator` for this ``config`` on ``dataset`` (``mdann reproduce`` does so
    once per dataset): it is used as it is, and its floor is not measured again.
    """
    out = Path(out)
    checkpoint_path = out / CHECKPOINT
    if resume and not checkpoint_path.exists():
        raise MdannError(f"nothing to resume: {checkpoint_path} does not exist")
    check_training(config, dataset, max_memory=max_memory)  # a refused configuration writes nothing
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise MdannError(f"cannot create the run directory {out}: {error.strerror}") from None
    if not os.access(out, os.W_OK):
        raise MdannError(f"the run directory {out} is not writable")
    try:
        with _io.DirectoryLock(out):
            if not resume and checkpoint_path.exists():
                raise MdannError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
            return _train_locked(dataset, config, out, resume=resume, until=until, report=report, progress=progress,
                                 integrator=integrator, max_memory=max_memory)
    except ConfigurationError:  # a training step beyond the memory limit, refused before it wrote anything
        if created and not any(out.iterdir()):
            out.rmdir()
        raise


OPTIMIZER_COPIES = 5  # parameters, gradients, two AdamW moments, the update: floats held per parameter


def check_training(config: TrainConfig, dataset: Dataset, *, max_memory: str | None = None) -> None:
    """Refuse, before anything is written or allocated, a configuration that cannot train on
    ``dataset``: model options out of range, windows longer than the trajectories, a batch larger
    than the windows, or parameters and optimizer state beyond the memory limit."""
    shapes = eqx.filter_eval_shape(lambda: build_model(config, dataset))  # options checked, nothing allocated
    floats = sum(int(np.prod(leaf.shape)) for leaf in jax.tree_util.tree_leaves(shapes)
                 if isinstance(leaf, jax.ShapeDtypeStruct) and jnp.issubdtype(leaf.dtype, jnp.inexact))
    require_memory(f"{config.model}'s parameters and optimizer state ({floats:,} parameters)",
                   OPTIMIZER_COPIES * floats * np.dtype(DTYPES[config.dtype]).itemsize, max_memory)
    trajectories, samples = dataset.train.q.shape[:2]
    for stage in config.stages():
        count = trajectories * windows_per_trajectory(samples, stage.window)
        if count < 1:
            raise ConfigurationError(f"the training trajectories hold {samples} samples, too few for windows of {stage.window}")
        if stage.batch > count:
            raise ConfigurationError(f"a batch of {stage.batch} windows is more than the {count} windows of {stage.window} samples "
                                     f"in the training data; choose a batch of at most {count}")


class TrainState(typing.NamedTuple):
    """What a training step replaces: the steps done, the trainable parameters, the optimizer state
    and the numerical-fault guard (the order of :func:`_train_locked`'s ``checkpoint``)."""

    steps_done: int
    params: Any
    opt_state: Any
    guard: Guard


def _train_locked(dataset: Dataset, config: TrainConfig, out: Path, *, resume: bool, until: int | None,
                  report: Callable[[str], None], progress: bool, integrator: tuple[Integrator, dict[str, float]] | None,
                  max_memory: str | None = None) -> TrainResult:
    """:func:`train` once the run directory exists and is locked."""
    checkpoint_path = out / CHECKPOINT
    dtype = DTYPES[config.dtype]
    stages = config.stages()
    windows_of = {stage.window: make_windows(dataset.train.q, dataset.train.v, dataset.train.t, stage.window) for stage in stages}
    longest = max(stages, key=lambda stage: stage.window)
    windows = windows_of[longest.window]  # the integrator is chosen on the hardest windows
    scales = loss_scales(dataset.train.q, dataset.train.v, config.loss_scale)
    model = build_model(config, dataset)
    if config.init is not None and not resume:
        model = _initial_model(config, dataset, model)
    params, static = eqx.partition(model, trainable_mask(model))
    optimizer = build_optimizer(config)
    opt_state = init_optimizer_state(optimizer, params, config.seeds)
    guard = Guard.fresh(config.seeds, dtype)
    if resume:
        model, opt_state, guard, integrator, floor, start = _resume_state(config, dataset, checkpoint_path, model, opt_state)
        params, static = eqx.partition(model, trainable_mask(model))
        if guard.summary()[0] > MAX_FAULTS:
            _stop_for_faults(start, guard, checkpoint_path, resuming=True)
        report(f"resuming {config.model} from step {start} of {config.steps}")
    elif integrator is not None:
        integrator, floor = integrator
        report(f"integrator floor, {floor['integrator']}: mean {floor['mean']:.2e}, max {floor['max']:.2e} (measured when the data was prepared)")
        start = 0
    else:
        integrator, floor = choose_integrator(config, dataset, windows, scales, report, batch=longest.batch)
        start = 0
    seeds_note = f" × {config.seeds} seeds at once" if config.seeds > 1 else ""
    plan = ", then ".join(f"{windows_of[stage.window].count} windows of {stage.window} ({stage.batch} a step, {stage.stop - stage.first} steps)"
                          for stage in stages) if config.schedule else f"{windows.count} windows of {config.window}"
    report(f"{config.model}: {parameter_count(model) // config.seeds} parameters{seeds_note}, {plan}, training with {integrator.describe()}")

    history_path = out / HISTORY
    step_fn = training_step(config, integrator)
    seed_list = [config.seed + i for i in range(config.seeds)]
    scale_q, scale_v = jnp.asarray(scales[0], dtype), jnp.asarray(scales[1], dtype)

    @functools.lru_cache(maxsize=1)
    def stage_arrays(stage: Stage):
        """The stage's windows as host arrays of the training dtype, their times and difficulty.

        Batches are gathered on the host and sent whole: 0.06 ms per step against 0.8 ms for two
        gathers dispatched to the device (XLA:CPU runs a step synchronously, so the loop's own time adds up)."""
        stage_windows = windows_of[stage.window]
        return (np.asarray(stage_windows.q, dtype=np.dtype(dtype)), np.asarray(stage_windows.v, dtype=np.dtype(dtype)),
                jnp.asarray(stage_windows.times, dtype), window_difficulty(dataset, stage_windows, integrator))

    def stage_at(step: int) -> Stage:
        return next(stage for stage in stages if stage.first <= step < stage.stop)

    def checkpoint(step: int, params, opt_state, guard: Guard) -> None:
        header = _header(config, dataset, step, integrator, floor, {"guard": guard.to_json()})
        save_checkpoint(checkpoint_path, header, eqx.combine(params, static), opt_state)

    def fault_check(done: int, state: TrainState, reported: int, history) -> int:
        """Log new numerical faults into ``history``; stop the run (``state``, the last good one,
        checkpointed) after too many."""
        faults, last, scale = state.guard.summary()
        if faults > reported:
            report(f"non-finite loss or gradient at step {last}: step skipped, learning rate lowered to ×{scale:g} ({faults} so far)")
            history.write(json.dumps({"step": done, "event": "non-finite", "faults": faults, "last_fault_step": last, "lr_scale": scale}) + "\n")
            history.flush()
        if faults > MAX_FAULTS:
            checkpoint(*state)
            _stop_for_faults(done, state.guard, checkpoint_path)
        return faults

    from tqdm import tqdm

    def step_arguments(step: int, state: TrainState) -> tuple:
        """The arguments of ``step_fn`` for training step ``step`` from ``state``."""
        stage = stage_at(step)
        window_q, window_v, times, difficulty = stage_arrays(stage)
        ordered = order_by_difficulty(np.stack([batch_indices(s, step, window_q.shape[0], stage.batch) for s in seed_list]), difficulty)
        levels = group_levels(ordered, difficulty, integrator)
        index = ordered[0] if config.seeds == 1 else ordered
        return (state.params, static, state.opt_state, state.guard, jnp.asarray(step, jnp.int32), jnp.asarray(window_q[index]),
                jnp.asarray(window_v[index]), times, scale_q, scale_v, None if levels is None else jnp.asarray(levels))

    started = first_step = time.perf_counter()  # the check below compiles the step: its time is the first step's
    for stage in stages:
        if stage.stop > start:
            require_memory(f"a training step of {config.model} ({stage.batch} windows of {stage.window} samples, {integrator.describe()})",
                           step_working_memory(step_fn, step_arguments(max(stage.first, start), TrainState(start, params, opt_state, guard))),
                           max_memory)
    _io.atomic_write_bytes(history_path, "".join(line + "\n" for line in _read_history(history_path, start)).encode())
    loss = grad_norm = jnp.nan
    first_record = True
    with history_path.open("a") as history, tqdm(
        total=config.steps, initial=start, desc=f"training {config.model}", unit="step", disable=None if progress else True
    ) as bar:
        stop = config.steps if until is None else min(until, config.steps)
        state = TrainState(start, params, opt_state, guard)  # replaced as one object
        reported_faults = int(np.max(np.asarray(guard.faults)))
        try:
            for step in range(start, stop):
                stage = stage_at(step)
                new_params, new_opt_state, new_guard, loss, grad_norm = step_fn(*step_arguments(step, state))
                state = TrainState(step + 1, new_params, new_opt_state, new_guard)  # an interrupt sees the old or the new state, never a mix
                done = step + 1
                if step == start:
                    jax.block_until_ready(loss)
                    first_step = time.perf_counter()  # the first step includes compilation
                if done % config.log_every == 0 or done == config.steps:
                    reported_faults = fault_check(done, state, reported_faults, history)
                    seed_losses = np.atleast_1d(np.asarray(loss, dtype=np.float64))
                    value = float(seed_losses.mean())
                    lr = float(build_schedule(config)(step)) * float(np.mean(np.asarray(new_guard.lr_scale)))
                    record = {"step": done, "loss": _finite_or_none(value), "grad_norm": _finite_or_none(float(np.mean(grad_norm))), "lr": lr,
                              "seconds": round(time.perf_counter() - started, 3)}
                    if first_record:  # `seconds` restart here; marked, as a slow restart need not show a decrease
                        record["sitting_start"], first_record = True, False
                    if config.seeds > 1:
                        record["seed_losses"] = [_finite_or_none(x) for x in seed_losses.tolist()]
                    if config.schedule:
                        record["window"] = stage.window
                    masses = _learned_masses(eqx.combine(new_params, static), config.seeds, dataset.train.q.shape[-1])
                    if masses is not None:
                        record["masses"] = masses
                    history.write(json.dumps(record) + "\n")
                    history.flush()
                    bar.set_postfix(loss=f"{value:.3e}")
                bar.update(1)
                if done % config.checkpoint_every == 0 or done in (config.steps, stop):
                    checkpoint(*state)
            fault_check(stop, state, reported_faults, history)
        except KeyboardInterrupt:
            if state.steps_done > start:
                checkpoint(*state)
                report(f"interrupted: step {state.steps_done} checkpointed in {checkpoint_path}; continue with --resume")
            raise
    wall = time.perf_counter() - started
    _, params, opt_state, guard = state
    model = eqx.combine(params, static)
    summary = {
        "model": config.model,
        "system": dataset.metadata["system"],
        "steps": config.steps,
        "completed_steps": stop,
        "final_loss": _finite_or_none(float(np.mean(np.asarray(loss)))),
        "parameters": parameter_count(model) // config.seeds,
        "integrator": integrator.describe(),
        "integrator_floor": floor,
        "numerical_faults": int(np.max(np.asarray(guard.faults))),
        "seconds": wall,
        "first_step_seconds": first_step - started,
        "seconds_per_step": (started + wall - first_step) / (stop - start - 1) if stop - start > 1 else wall,
        "config": config.to_json(),
        "dataset_fingerprint": dataset.fingerprint,
    }
    _io.atomic_write_json(out / SUMMARY, summary)
    return TrainResult(model=model, summary=summary)


def _initial_model(config: TrainConfig, dataset: Dataset, template: AbstractDynamicsModel) -> AbstractDynamicsModel:
    """The trained model of run ``config.init``, which must have the structure ``config`` builds."""
    initial, header = load_run(config.init, dataset)
    leaves, template_leaves = jax.tree_util.tree_leaves(initial), jax.tree_util.tree_leaves(template)
    if jax.tree_util.tree_structure(initial) != jax.tree_util.tree_structure(template) or any(
        np.shape(leaf) != np.shape(other) for leaf, other in zip(leaves, template_leaves)
    ):
        raise MdannError(
            f"--init {config.init} holds a {header['config']['model']} run with options {header['config']['options']} and "
            f"{header['config'].get('seeds', 1)} seed(s); this {config.model} training has options {config.options} and "
            f"{config.seeds} seed(s)"
        )
    return cast_floating(initial, DTYPES[config.dtype])


__all__ = ["TrainConfig", "TrainResult", "load_run", "train", "unstack_models"]
