"""Training windows and what a training integrator needs of them (docs/method.md): all non-overlapping
windows of the training trajectories, the loss scales, the window loss, each window's difficulty
(how hard its true dynamics are to integrate), and the integrator floor — the loss of the *true*
dynamics pushed through a candidate integrator — by which the training integrator is chosen, once
per dataset."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mdann.config import TrainConfig
from mdann.data import Dataset
from mdann.errors import ConfigurationError
from mdann.models import true_dynamics
from mdann.rollout import RK4, Dopri5, Integrator, PerWindowRK4, rollout_batch, step_counts, substep_levels

DIFFICULTY_GROUPS = 5  # dopri5 solves each batch, sorted by window difficulty, in this many groups
DOPRI5_DEFAULT = Dopri5(rtol=1e-6, atol=1e-8, groups=DIFFICULTY_GROUPS)  # the finest candidate; --integrator dopri5
# --integrator rk4-per-window: each window the fewest of 1, 2, ..., 32 RK4 substeps its true dynamics need
PER_WINDOW_DEFAULT = PerWindowRK4(32, 1e-7, groups=DIFFICULTY_GROUPS)
AUTO_CANDIDATES = (  # the per-window RK4 schedule is not among them: 2.5x slower than dopri5 (benchmarks/RESULTS.md)
    RK4(1),
    RK4(2),
    RK4(4),
    RK4(8),
    Dopri5(rtol=1e-4, atol=1e-6, groups=DIFFICULTY_GROUPS),
    Dopri5(rtol=1e-5, atol=1e-7, groups=DIFFICULTY_GROUPS),
    DOPRI5_DEFAULT,
)



@dataclasses.dataclass(frozen=True)
class Windows:
    """All non-overlapping windows of ``length`` samples (the last sample of each trajectory dropped
    when it does not fill a window): ``q``, ``v`` of shape ``(windows, length, bodies, dim)``."""

    q: np.ndarray
    v: np.ndarray
    times: np.ndarray

    @property
    def count(self) -> int:
        return self.q.shape[0]


def windows_per_trajectory(samples: int, length: int) -> int:
    """How many non-overlapping windows of ``length`` samples a trajectory of ``samples`` holds (its
    last sample is never a window's first); 0 when not one fits."""
    return (samples - 1) // length


def make_windows(q: np.ndarray, v: np.ndarray, t: np.ndarray, length: int) -> Windows:
    trajectories, samples = q.shape[:2]
    per_trajectory = windows_per_trajectory(samples, length)
    if per_trajectory < 1:
        raise ConfigurationError(f"trajectories of {samples} samples are too short for windows of {length}")
    used = per_trajectory * length
    shape = (trajectories * per_trajectory, length) + q.shape[2:]
    return Windows(q=q[:, :used].reshape(shape), v=v[:, :used].reshape(shape), times=t[:length] - t[0])


def exact_windows(dataset: Dataset, windows: Windows) -> Windows:
    """``windows`` as cut from the exact training states where noise was added to them (``windows``
    itself otherwise)."""
    train = dataset.train
    if train.q_exact is None:
        return windows
    return make_windows(train.q_exact, train.v_exact, train.t, windows.q.shape[1])


def loss_scales(q: np.ndarray, v: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-component standard deviations of positions and velocities (``"std"``), or ones (``"none"``)."""
    if kind == "none":
        return np.ones(q.shape[-2:]), np.ones(v.shape[-2:])
    flat_q, flat_v = q.reshape((-1,) + q.shape[-2:]), v.reshape((-1,) + v.shape[-2:])
    return np.maximum(flat_q.std(axis=0), 1e-8), np.maximum(flat_v.std(axis=0), 1e-8)


def window_losses(model, q: jax.Array, v: jax.Array, times, integrator: Integrator, scale_q, scale_v, levels=None) -> jax.Array:
    """Scaled MSE of each window: mean over samples, bodies, axes, and (q, v). ``levels``: the substep
    level of each group for a per-window schedule (:func:`~mdann.rollout.substep_levels`)."""
    q_hat, v_hat, _ = rollout_batch(model, q[:, 0], v[:, 0], times, integrator, levels=levels)
    error_q = jnp.mean(((q_hat - q) / scale_q) ** 2, axis=(1, 2, 3))
    error_v = jnp.mean(((v_hat - v) / scale_v) ** 2, axis=(1, 2, 3))
    return 0.5 * (error_q + error_v)


_compiled_window_losses = eqx.filter_jit(window_losses)
_compiled_step_counts = eqx.filter_jit(step_counts)
_difficulty_cache: dict[tuple, np.ndarray] = {}


def window_difficulty(dataset: Dataset, windows: Windows, integrator: Integrator, *, chunk: int = 1000) -> np.ndarray | None:
    """Solver steps the *true* dynamics take on each window alone at ``integrator``'s tolerance
    (float64), or ``None`` when ``integrator`` does not solve batches in groups.

    Sorting a batch by this number puts the few windows that need many small steps (a light bob
    whipped round) in the same group, so that the others keep their own larger steps: 2.8× faster
    MDANN training steps on the double pendulum (benchmarks/RESULTS.md). The batch itself, and so
    the loss being minimized, is unchanged.

    For a per-window RK4 schedule the difficulty is the index, into the schedule's substep choices,
    of the fewest substeps whose window loss (:func:`required_substep_levels`) meets its tolerance."""
    if integrator.per_window:
        return required_substep_levels(dataset, windows, integrator)
    if not integrator.adaptive or integrator.groups == 1:
        return None
    key = (dataset.fingerprint, windows.count, windows.q.shape[1], integrator.method, integrator.rtol, integrator.atol, integrator.max_steps)
    if key not in _difficulty_cache:
        model = true_dynamics(dataset.system)
        times = jnp.asarray(windows.times)
        counts = [
            np.asarray(_compiled_step_counts(model, jnp.asarray(windows.q[i : i + chunk, 0]), jnp.asarray(windows.v[i : i + chunk, 0]), times, integrator))
            for i in range(0, windows.count, chunk)
        ]
        _difficulty_cache[key] = np.concatenate(counts)
    return _difficulty_cache[key]


def required_substep_levels(dataset: Dataset, windows: Windows, integrator: Integrator, *, chunk: int = 2000) -> np.ndarray:
    """For each window, the index into ``integrator.substep_choices`` of the fewest RK4 substeps with
    which the *true* dynamics (float64; the window loss on std-scaled positions and velocities, the
    training default) reach at most ``integrator.window_tolerance``; the largest choice where none does."""
    key = ("per-window", dataset.fingerprint, windows.count, windows.q.shape[1], integrator.substeps, integrator.window_tolerance)
    if key not in _difficulty_cache:
        windows = exact_windows(dataset, windows)
        model = true_dynamics(dataset.system)
        times = jnp.asarray(windows.times)
        scales = [jnp.asarray(s) for s in loss_scales(dataset.train.q, dataset.train.v, "std")]
        required = np.full(windows.count, len(integrator.substep_choices) - 1)
        pending = np.arange(windows.count)
        for level, substeps in enumerate(integrator.substep_choices[:-1]):
            plain = integrator.with_substeps(substeps)
            losses = np.concatenate([
                np.asarray(_compiled_window_losses(model, jnp.asarray(windows.q[rows]), jnp.asarray(windows.v[rows]), times, plain, *scales))
                for rows in np.array_split(pending, max(1, -(-pending.size // chunk)))
            ]) if pending.size else np.zeros(0)
            met = np.isfinite(losses) & (losses <= integrator.window_tolerance)
            required[pending[met]] = level
            pending = pending[~met]
        _difficulty_cache[key] = required
    return _difficulty_cache[key]


def group_levels(index: np.ndarray, difficulty: np.ndarray | None, integrator: Integrator) -> np.ndarray | None:
    """The substep level of each group of a batch ``index`` sorted by :func:`order_by_difficulty`
    (one row, or one row per seed: then one schedule for all seeds), or ``None`` unless
    ``integrator`` is a per-window schedule."""
    if not integrator.per_window:
        return None
    return substep_levels(difficulty[index], integrator.group_count(index.shape[-1])).astype(np.int32)


def order_by_difficulty(index: np.ndarray, difficulty: np.ndarray | None) -> np.ndarray:
    """The windows ``index`` (one row per seed, or one row) from easiest to hardest, ties by index."""
    if difficulty is None:
        return index
    if index.ndim == 2:
        return np.stack([order_by_difficulty(row, difficulty) for row in index])
    return index[np.lexsort((index, difficulty[index]))]


def integrator_floor(dataset: Dataset, windows: Windows, integrator: Integrator, scales, *, chunk: int = 200) -> dict[str, float]:
    """The loss of the *true* dynamics pushed through ``integrator`` on every window (float64), in
    random batches of ``chunk`` ordered as in training: the best a training run with this
    integrator can do. On noisy data the windows of the exact states are used, so that the floor
    measures the integrator, not the noise."""
    windows = exact_windows(dataset, windows)
    model = true_dynamics(dataset.system)
    times = jnp.asarray(windows.times)
    difficulty = window_difficulty(dataset, windows, integrator)
    shuffled = np.random.default_rng(0).permutation(windows.count)
    values = []
    for start in range(0, windows.count, chunk):
        index = order_by_difficulty(shuffled[start : start + chunk], difficulty)
        q = jnp.asarray(windows.q[index])
        v = jnp.asarray(windows.v[index])
        levels = group_levels(index, difficulty, integrator)
        values.append(np.asarray(_compiled_window_losses(
            model, q, v, times, integrator, jnp.asarray(scales[0]), jnp.asarray(scales[1]), None if levels is None else jnp.asarray(levels)
        )))
    losses = np.concatenate(values)
    losses = np.where(np.isfinite(losses), losses, np.inf)
    return {
        "integrator": integrator.describe(),
        "mean": float(losses.mean()),
        "median": float(np.median(losses)),
        "p99": float(np.quantile(losses, 0.99)),
        "max": float(losses.max()),
        "fraction_above_1e-2": float(np.mean(losses > 1e-2)),
    }


def choose_integrator(
    config: TrainConfig, dataset: Dataset, windows: Windows, scales, report: Callable[[str], None], *, batch: int | None = None
) -> tuple[Integrator, dict[str, float]]:
    """The training integrator of ``config`` and its measured floor on ``windows`` in batches of
    ``batch`` (default ``config.batch``), printed through ``report``."""
    if config.integrator == "rk4":
        candidates: tuple[Integrator, ...] = (RK4(config.substeps),)
    elif config.integrator == "rk4-per-window":
        substeps = PER_WINDOW_DEFAULT.substeps if config.substeps == 1 else config.substeps
        candidates = (dataclasses.replace(PER_WINDOW_DEFAULT, substeps=substeps),)
    elif config.integrator == "dopri5":
        candidates = (
            Dopri5(
                rtol=DOPRI5_DEFAULT.rtol if config.rtol is None else config.rtol,
                atol=DOPRI5_DEFAULT.atol if config.atol is None else config.atol,
                groups=DIFFICULTY_GROUPS,
            ),
        )
    else:
        candidates = AUTO_CANDIDATES
    for candidate in candidates:
        floor = integrator_floor(dataset, windows, candidate, scales, chunk=config.batch if batch is None else batch)
        report(
            f"integrator floor, {floor['integrator']}: mean {floor['mean']:.2e}, median {floor['median']:.2e}, "
            f"p99 {floor['p99']:.2e}, max {floor['max']:.2e}, {100 * floor['fraction_above_1e-2']:.1f}% of windows above 1e-2"
        )
        if floor["mean"] <= config.floor_target and floor["max"] <= 1000 * config.floor_target:
            break
    return candidate, floor  # the first acceptable one, else the last (finest) candidate


__all__ = [
    "AUTO_CANDIDATES", "DIFFICULTY_GROUPS", "DOPRI5_DEFAULT", "PER_WINDOW_DEFAULT", "Windows", "choose_integrator", "exact_windows", "group_levels",
    "integrator_floor", "loss_scales", "make_windows", "order_by_difficulty", "window_difficulty", "window_losses",
    "windows_per_trajectory",
]
