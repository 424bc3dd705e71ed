"""Ground-truth datasets: generation per the paper protocol, the on-disk format, validation on load.

A dataset directory holds ``train.npz`` and ``test.npz`` (float64 arrays ``t``, ``q``, ``v``,
``energy``, ``position_residual``, ``velocity_residual``) and ``dataset.json``, the sidecar: system and
parameters, protocol, seeds, solver, summary, SHA-256 of each array file, versions and precision. The
sidecar is written last, so a directory with a sidecar is complete; every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mdann import _io
from mdann._memory import require_memory
from mdann.provenance import machine, versions
from mdann.errors import ConfigurationError, DatasetError, SimulationError
from mdann.mechanics import body_count, choose_kkt_solver, kinetic_energy, velocity_constraint
from mdann.simulate import PAPER_ATOL, PAPER_RTOL, SOLVERS, require_float64, simulate
from mdann.systems import AbstractBenchmarkSystem, system_from_record

FORMAT = "mdann-dataset"
FORMAT_VERSION = 1
SPLITS = ("train", "test")
ARRAYS = ("t", "q", "v", "energy", "position_residual", "velocity_residual")
EXACT_ARRAYS = ("q_exact", "v_exact")  # beside noisy states only
NOISE_STREAM = 7  # the noise of seed s is drawn from numpy's Generator seeded with (s, NOISE_STREAM)
TEST_SEED_OFFSET = 2  # Finzi et al.: train, validation and test seeds are s, s + 1, s + 2


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """The data protocol (docs/method.md). Defaults: 100 train trajectories on [0, 5] s, 100 test on [0, 15] s,
    output every 0.01 s, ground truth by Dopri8 at rtol 1e-10 / atol 1e-12.

    ``noise`` (not in the paper) is the standard deviation of Gaussian noise added to every recorded
    position (m) and velocity (m/s) of the training split, drawn from ``seed``; the exact training
    states are kept beside the noisy ones and the test split stays exact, so models learn from noisy
    data and are scored against the true dynamics."""

    n_train: int = 100
    n_test: int = 100
    t_train: float = 5.0
    t_test: float = 15.0
    dt: float = 0.01
    seed: int = 0
    solver: str = "dopri8"
    rtol: float = 1e-10
    atol: float = 1e-12
    max_steps: int = 1_000_000
    noise: float = 0.0

    def __post_init__(self) -> None:
        for name in ("n_train", "n_test", "max_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ConfigurationError(f"{name.replace('_', '-')} must be a positive integer, got {value!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigurationError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name in ("t_train", "t_test", "dt", "rtol", "atol"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigurationError(f"{name.replace('_', '-')} must be positive and finite, got {value!r}")
        if not isinstance(self.noise, (int, float)) or not math.isfinite(self.noise) or self.noise < 0:
            raise ConfigurationError(f"noise must be a non-negative finite standard deviation, got {self.noise!r}")
        for name in ("t_train", "t_test"):
            self.samples(getattr(self, name))
        if self.solver not in SOLVERS:
            raise ConfigurationError(f"unknown solver {self.solver!r}; choose one of {', '.join(SOLVERS)}")

    @classmethod
    def paper_tolerances(cls, **overrides: Any) -> DatasetConfig:
        """The seed paper's solver setting: dopri5 at rtol 1e-6, atol 1e-9."""
        return cls(**{"solver": "dopri5", "rtol": PAPER_RTOL, "atol": PAPER_ATOL, **overrides})

    def samples(self, t_end: float) -> int:
        """Number of grid points on ``[0, t_end]`` with step ``dt`` (both ends included)."""
        steps = round(t_end / self.dt)
        if steps < 1 or abs(steps * self.dt - t_end) > 1e-9 * max(t_end, 1.0):
            raise ConfigurationError(f"t-end {t_end:g} must be a positive whole multiple of dt {self.dt:g}")
        return steps + 1

    def time_grid(self, t_end: float) -> np.ndarray:
        return np.linspace(0.0, t_end, self.samples(t_end))

    def seeds(self) -> dict[str, int]:
        return {"train": self.seed, "test": self.seed + TEST_SEED_OFFSET}

    def to_json(self) -> dict[str, Any]:
        """The protocol as the sidecar records it (``noise`` only when there is some, so that the
        sidecars of noise-free datasets are those written before the option existed)."""
        record = dataclasses.asdict(self)
        if not self.noise:
            del record["noise"]
        return record


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One split: ``q``, ``v`` of shape ``(trajectories, samples, bodies, dim)`` on the grid ``t``;
    energies and constraint residuals are those of these states. A split with noise added
    (:attr:`DatasetConfig.noise`) also holds the exact states, ``q_exact`` and ``v_exact``."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    energy: np.ndarray
    position_residual: np.ndarray
    velocity_residual: np.ndarray
    q_exact: np.ndarray | None = None
    v_exact: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        names = ARRAYS + (EXACT_ARRAYS if self.q_exact is not None else ())
        return {name: getattr(self, name) for name in names}


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A validated dataset: the system that produced it, its protocol (``None`` for trajectories
    imported by :mod:`mdann.measured`, whose sidecar says where they came from), both splits and the sidecar."""

    system: AbstractBenchmarkSystem
    config: DatasetConfig | None
    train: Trajectories
    test: Trajectories
    metadata: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        """SHA-256 over the recorded split files' hashes: identifies the dataset (for checkpoints and
        scores). Arrays generated again on a machine whose floating point differs keep the recorded
        fingerprint once they agree within :data:`REGENERATION_TOLERANCE`; their own hashes sit
        under each split's ``regenerated`` entry."""
        hashes = "".join(self.metadata["splits"][split]["sha256"] for split in SPLITS)
        return hashlib.sha256(hashes.encode()).hexdigest()


# --------------------------------------------------------------------------------------------------
# Generation


@eqx.filter_jit
def _state_checks(system: AbstractBenchmarkSystem, q: jax.Array, v: jax.Array, t: jax.Array):
    """Energy, ``Φ`` and ``Φ̇`` of a batch of states at time ``t`` each."""
    phi = jax.vmap(system.constraints)(q, t)
    phi_dot = jax.vmap(lambda q_, v_, t_: velocity_constraint(system, q_, v_, t_))(q, v, t)
    return system.energy(q, v), phi, phi_dot


def energies_and_residuals(system: AbstractBenchmarkSystem, q: np.ndarray, v: np.ndarray, t: np.ndarray):
    """Energy and position and velocity constraint residuals at every saved state."""
    flat_q = jnp.asarray(q.reshape((-1,) + q.shape[-2:]))
    flat_v = jnp.asarray(v.reshape((-1,) + v.shape[-2:]))
    flat_t = jnp.asarray(np.broadcast_to(t, q.shape[:2]).reshape(-1))
    energy, phi, phi_dot = _state_checks(system, flat_q, flat_v, flat_t)
    lead = q.shape[:2]
    return (
        np.asarray(energy).reshape(lead),
        np.asarray(phi).reshape(lead + (-1,)),
        np.asarray(phi_dot).reshape(lead + (-1,)),
    )


def generate_split(
    system: AbstractBenchmarkSystem,
    count: int,
    t_end: float,
    seed: int,
    config: DatasetConfig,
    *,
    segment_steps: int | None = None,
    chunk: int = 50,
    progress: Callable[[int], None] | None = None,
) -> Trajectories:
    """Sample ``count`` initial states with ``seed`` and integrate them on ``[0, t_end]``.

    Trajectories are integrated ``chunk`` at a time (the last chunk padded) and in time segments of
    ``segment_steps`` output steps, each continuing from the end of the previous one, so that one
    compiled solve serves every chunk, segment and split (see :func:`generate_dataset`).
    ``progress(k)`` is called with the number of trajectories finished after each chunk.
    """
    require_float64("ground-truth generation")
    steps = config.samples(t_end) - 1
    segment_steps = steps if segment_steps is None else segment_steps
    if steps % segment_steps:
        raise ConfigurationError(f"segment of {segment_steps} steps does not divide the {steps} steps of the split")
    q0, v0 = system.sample_initial_states(jax.random.PRNGKey(seed), count)
    segment_grid = np.arange(segment_steps + 1) * config.dt
    kkt = choose_kkt_solver(system, q0[0], 0.0)
    chunk = max(1, min(chunk, count))
    qs, vs = [], []
    for start in range(0, count, chunk):
        stop = min(start + chunk, count)
        pad = chunk - (stop - start)
        q = jnp.concatenate([q0[start:stop], jnp.repeat(q0[stop - 1 : stop], pad, axis=0)])
        v = jnp.concatenate([v0[start:stop], jnp.repeat(v0[stop - 1 : stop], pad, axis=0)])
        pieces_q, pieces_v = [np.asarray(q)[:, None]], [np.asarray(v)[:, None]]
        for segment in range(steps // segment_steps):
            try:
                solution = simulate(
                    system, q, v, segment * segment_steps * config.dt + segment_grid,
                    solver=config.solver, rtol=config.rtol, atol=config.atol, max_steps=config.max_steps, kkt=kkt,
                    initial_tolerance=1e-8 if segment == 0 else None,
                )
            except SimulationError as error:
                raise SimulationError(
                    f"ground truth failed for trajectory {start + error.trajectory} of the split with seed {seed} "
                    f"after t = {error.time:.6g} s: {error.reason}. Raise --max-steps (now {config.max_steps}) or "
                    "loosen --rtol/--atol",
                    trajectory=start + error.trajectory, time=error.time, reason=error.reason,
                ) from None
            pieces_q.append(np.asarray(solution.q[:, 1:]))
            pieces_v.append(np.asarray(solution.v[:, 1:]))
            q, v = solution.q[:, -1], solution.v[:, -1]
        qs.append(np.concatenate(pieces_q, axis=1)[: stop - start])
        vs.append(np.concatenate(pieces_v, axis=1)[: stop - start])
        if progress is not None:
            progress(stop - start)
    q, v = np.concatenate(qs), np.concatenate(vs)
    grid = config.time_grid(t_end)
    energy, phi, phi_dot = energies_and_residuals(system, q, v, grid)
    return Trajectories(t=grid, q=q, v=v, energy=energy, position_residual=phi, velocity_residual=phi_dot)


def with_noise(system: AbstractBenchmarkSystem, split: Trajectories, config: DatasetConfig) -> Trajectories:
    """``split`` with Gaussian noise of standard deviation ``config.noise`` on every position and
    velocity (numpy's PCG64, seeded by ``(config.seed, NOISE_STREAM)``: the same bits on every
    machine), the exact states kept; unchanged without noise."""
    if not config.noise:
        return split
    generator = np.random.default_rng((config.seed, NOISE_STREAM))
    q = split.q + config.noise * generator.standard_normal(split.q.shape)
    v = split.v + config.noise * generator.standard_normal(split.v.shape)
    energy, phi, phi_dot = energies_and_residuals(system, q, v, split.t)
    return Trajectories(t=split.t, q=q, v=v, energy=energy, position_residual=phi, velocity_residual=phi_dot,
                        q_exact=split.q, v_exact=split.v)


def summarize(system: AbstractBenchmarkSystem, split: Trajectories) -> dict[str, float]:
    """Conservation check of one split.

    ``max_relative_energy_drift`` is ``max_t |E(t) − E(0)|`` over the trajectory's energy scale
    ``max(|E(0)|, max_t T(t))`` (plain ``|E(0)|`` is meaningless when ``E(0)`` happens to be near 0).
    """
    kinetic = np.asarray(
        jax.vmap(jax.vmap(lambda v_: kinetic_energy(system.mass, v_)))(jnp.asarray(split.v))
    )
    drift = np.abs(split.energy - split.energy[:, :1]).max(axis=1)
    scale = np.maximum(np.abs(split.energy[:, 0]), kinetic.max(axis=1))
    return {
        "trajectories": int(split.q.shape[0]),
        "samples": int(split.q.shape[1]),
        "max_relative_energy_drift": float((drift / scale).max()),
        "median_relative_energy_drift": float(np.median(drift / scale)),
        "max_abs_energy_drift": float(drift.max()),
        "max_abs_position_residual": float(np.abs(split.position_residual).max(initial=0.0)),
        "max_abs_velocity_residual": float(np.abs(split.velocity_residual).max(initial=0.0)),
        "max_speed": float(np.linalg.norm(split.v, axis=-1).max()),
    }


def dataset_bytes(system: AbstractBenchmarkSystem, config: DatasetConfig, *, chunk: int = 50) -> int:
    """An estimate of the memory that generating, saving and loading back the dataset of ``config``
    takes at its peak: its arrays (states, energies and residuals, float64) about four times over
    (the solved pieces, their concatenation, the residual pass, the file's bytes), plus one chunk's
    solve of one segment."""
    bodies = body_count(system.mass, system.dim)
    q = jax.ShapeDtypeStruct((bodies, system.dim), jnp.float64)
    constraints = int(np.prod(jax.eval_shape(system.constraints, q, 0.0).shape))
    per_sample = 8 * (2 * bodies * system.dim + 1 + 2 * constraints)
    samples = config.n_train * config.samples(config.t_train) + config.n_test * config.samples(config.t_test)
    segment = math.gcd(config.samples(config.t_train) - 1, config.samples(config.t_test) - 1) + 1
    solve = min(chunk, max(config.n_train, config.n_test)) * segment * 8 * 2 * bodies * system.dim * 3
    exact = (4 * config.n_train * config.samples(config.t_train) * 8 * 2 * bodies * system.dim) if config.noise else 0  # q_exact, v_exact
    return 4 * samples * per_sample + solve + exact


def generate_dataset(
    system: AbstractBenchmarkSystem,
    config: DatasetConfig = DatasetConfig(),
    *,
    chunk: int = 50,
    progress: Callable[[int], None] | None = None,
    max_memory: str | None = None,
) -> Dataset:
    """Generate both splits of the protocol in ``config`` for ``system`` (float64).

    Both splits are integrated in segments of the greatest common divisor of their lengths (5 s for
    the paper's 5 s and 15 s), so one compilation serves both; restarting the adaptive solver at a
    segment boundary changes the result only at the level of the solver tolerance. Refused before
    anything is solved when :func:`dataset_bytes` exceeds the memory limit (``max_memory``, see
    :mod:`mdann._memory`).
    """
    require_memory(f"the dataset ({_sample_count(config):,} samples)", dataset_bytes(system, config, chunk=chunk), max_memory)
    started = time.perf_counter()
    seeds = config.seeds()
    segment_steps = math.gcd(config.samples(config.t_train) - 1, config.samples(config.t_test) - 1)
    common = dict(segment_steps=segment_steps, chunk=chunk, progress=progress)
    train = with_noise(system, generate_split(system, config.n_train, config.t_train, seeds["train"], config, **common), config)
    test = generate_split(system, config.n_test, config.t_test, seeds["test"], config, **common)
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "system": system.record(),
        "config": config.to_json(),
        "seeds": seeds,
        "summary": {"train": summarize(system, train), "test": summarize(system, test)},
        "precision": "float64",
        "wall_seconds": time.perf_counter() - started,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": versions(),
        "machine": {**machine(), "jax_backend": jax.default_backend()},
    }
    return Dataset(system=system, config=config, train=train, test=test, metadata=metadata)


# --------------------------------------------------------------------------------------------------
# Files


def save_dataset(dataset: Dataset, directory: str | Path) -> Path:
    """Write the dataset atomically into ``directory`` (array files first, the sidecar last)."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    _io.atomic_write_json(root / "dataset.json", _save_arrays(dataset, root))
    return root


def _save_arrays(dataset: Dataset, root: Path) -> dict[str, Any]:
    """Write both splits' array files atomically into ``root``; returns the sidecar that describes them."""
    metadata = json.loads(json.dumps(dataset.metadata))
    metadata["splits"] = {}
    for split in SPLITS:
        trajectories: Trajectories = getattr(dataset, split)
        payload = _io.npz_bytes(trajectories.arrays())
        _io.atomic_write_bytes(root / f"{split}.npz", payload)
        metadata["splits"][split] = {
            "file": f"{split}.npz",
            "sha256": _io.sha256_hex(payload),
            "trajectories": int(trajectories.q.shape[0]),
            "samples": int(trajectories.q.shape[1]),
            "bodies": int(trajectories.q.shape[2]),
            "dim": int(trajectories.q.shape[3]),
            "constraints": int(trajectories.position_residual.shape[-1]),
            "end_states": _end_states(trajectories),
        }
    return metadata


def read_sidecar(directory: str | Path) -> dict[str, Any]:
    """The parsed ``dataset.json`` of ``directory``, or a :class:`DatasetError` saying what is wrong."""
    root = Path(directory)
    if not root.is_dir():
        raise DatasetError(f"no dataset directory at {root}")
    sidecar = root / "dataset.json"
    if not sidecar.is_file():
        raise DatasetError(f"{root} is not a dataset: dataset.json is missing (create one with `mdann simulate`)")
    try:
        metadata = json.loads(sidecar.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(f"{sidecar} is not valid JSON ({error})") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise DatasetError(f"{sidecar} is not an mdann dataset sidecar")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{sidecar} has format version {metadata.get('format_version')}, expected {FORMAT_VERSION}")
    for key in ("system", "splits") + (() if "imported" in metadata else ("config",)):
        if key not in metadata:
            raise DatasetError(f"{sidecar} lacks the {key!r} entry")
    return metadata


def _load_split(root: Path, split: str, entry: dict[str, Any], config: DatasetConfig | None) -> Trajectories:
    """One split's arrays, checked against the sidecar's entry (hash, shapes, dtypes, finiteness) and
    the protocol's time grid, or, for an imported dataset, against an increasing grid."""
    path = root / entry["file"]
    if not path.is_file():
        raise DatasetError(f"{path} is missing")
    if _io.sha256_file(path) != entry.get("regenerated", entry)["sha256"]:
        raise DatasetError(f"{path} does not match its sidecar (SHA-256 differs): the file is truncated, corrupt or was replaced")
    noisy = config is not None and bool(config.noise) and split == "train"
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in ARRAYS + (EXACT_ARRAYS if noisy else ())}
    except (zipfile.BadZipFile, OSError, ValueError, KeyError) as error:
        raise DatasetError(f"{path} cannot be read as a dataset split ({error})") from None
    n, samples, bodies, dim, constraints = (
        entry["trajectories"], entry["samples"], entry["bodies"], entry["dim"], entry["constraints"],
    )
    expected = {
        "t": (samples,),
        "q": (n, samples, bodies, dim),
        "v": (n, samples, bodies, dim),
        "energy": (n, samples),
        "position_residual": (n, samples, constraints),
        "velocity_residual": (n, samples, constraints),
    } | ({name: (n, samples, bodies, dim) for name in EXACT_ARRAYS} if noisy else {})
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise DatasetError(f"{path}: array {name!r} has shape {arrays[name].shape}, the sidecar says {shape}")
        if arrays[name].dtype != np.float64:
            raise DatasetError(f"{path}: array {name!r} is {arrays[name].dtype}, expected float64")
        if not np.all(np.isfinite(arrays[name])):
            raise DatasetError(f"{path}: array {name!r} contains NaN or infinity")
    if config is None:
        if np.any(np.diff(arrays["t"]) <= 0):
            raise DatasetError(f"{path}: the time grid is not increasing")
        return Trajectories(**arrays)
    t_end = getattr(config, f"t_{split}")
    grid = config.time_grid(t_end)
    if n != getattr(config, f"n_{split}"):
        raise DatasetError(f"{path} holds {n} trajectories, the sidecar's config says n_{split} = {getattr(config, f'n_{split}')}")
    if grid.shape != arrays["t"].shape or not np.allclose(arrays["t"], grid, rtol=0, atol=1e-12):
        raise DatasetError(
            f"{path}: the time grid ({arrays['t'].size} samples from {arrays['t'][0]:g} to {arrays['t'][-1]:g} s) disagrees with "
            f"the sidecar's config (dt {config.dt:g}, t_{split} {t_end:g}: {grid.size} samples)"
        )
    return Trajectories(**arrays)


RESIDUAL_TOLERANCE = 1e-10
"""How far the constraint residuals ``Φ(q)``, ``Φ̇(q, v)`` recomputed from a loaded split's states may
differ from the residual arrays stored beside them (the same function wrote both)."""


def _check_residuals(system: AbstractBenchmarkSystem, path: Path, split: Trajectories) -> None:
    """Refuse a split whose states do not have the constraint residuals recorded beside them (states
    moved off the constraint manifold after generation)."""
    _, phi, phi_dot = energies_and_residuals(system, split.q, split.v, split.t)
    for name, recomputed, stored in (("Φ(q)", phi, split.position_residual), ("Φ̇(q, v)", phi_dot, split.velocity_residual)):
        worst = np.abs(recomputed - stored)
        if worst.max(initial=0.0) > RESIDUAL_TOLERANCE:
            j, k, c = np.unravel_index(np.argmax(worst), worst.shape)
            raise DatasetError(
                f"{path}: the stored states do not satisfy the constraint residuals recorded with them ({name} of trajectory {j} "
                f"at sample {k}, constraint {c}: {recomputed[j, k, c]:.3g} recomputed, {stored[j, k, c]:.3g} recorded)"
            )


def holds_dataset(directory: str | Path, system: AbstractBenchmarkSystem, config: DatasetConfig) -> bool:
    """Whether ``directory`` holds a dataset of this system and protocol (by its sidecar); a directory
    that holds a *different* dataset raises :class:`DatasetError` unless it is to be overwritten."""
    root = Path(directory)
    if not (root / "dataset.json").exists():
        return False
    existing = read_sidecar(root)
    return existing.get("system") == system.record() and existing.get("config") == config.to_json()


def _sample_count(config: DatasetConfig) -> int:
    return config.n_train * config.samples(config.t_train) + config.n_test * config.samples(config.t_test)


def ensure_dataset(
    system: AbstractBenchmarkSystem,
    config: DatasetConfig,
    directory: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    max_memory: str | None = None,
    accept_regenerated: bool = False,
) -> tuple[Dataset, bool]:
    """The dataset of ``system`` and ``config`` in ``directory``: reused (validated) when the sidecar
    matches, else generated and saved. Returns ``(dataset, reused)``. A directory that holds a
    different dataset is replaced only with ``overwrite``. A matching sidecar whose array files are
    all absent (a reproduction under git keeps the sidecar, not the arrays) is generated again, and
    the new arrays must be the recorded data: the same bits, or on another machine the same within
    :data:`REGENERATION_TOLERANCE` (see :func:`_regenerate`), or, with ``accept_regenerated``, any
    deviation, which the sidecar then records as beyond the tolerance."""
    root = Path(directory)
    if root.exists() and not root.is_dir():
        raise ConfigurationError(f"{root} exists and is not a directory")
    if holds_dataset(root, system, config):
        recorded = read_sidecar(root)["splits"]
        if any((root / recorded[split]["file"]).exists() for split in SPLITS):
            return load_dataset(root), True
        return _regenerate(system, config, root, progress=progress, max_memory=max_memory, accept=accept_regenerated), False
    if (root / "dataset.json").exists() and not overwrite:
        raise DatasetError(f"{root} already holds a different dataset; choose another --out or pass --overwrite")
    require_memory(f"the dataset ({_sample_count(config):,} samples)", dataset_bytes(system, config), max_memory)  # before any file
    root.mkdir(parents=True, exist_ok=True)
    with _io.DirectoryLock(root):  # two generations into one directory: the second one is refused
        save_dataset(generate_dataset(system, config, progress=progress, max_memory=max_memory), root)
    return load_dataset(root), False  # as a later reader will see it (sidecar with file hashes)


REGENERATION_TOLERANCE = 1e-6
"""How far arrays generated again may lie from the recorded ones and still be the same dataset: the
largest difference of an end state (every trajectory's last position and velocity), over the
largest recorded magnitude (at least 1). Ground truth is bit-identical on one machine, but XLA's
CPU code differs between processors (vector width, fused multiply-adds), and in the last bits
its results do too. A sidecar written before end states were recorded is compared by its
summary instead: the largest speed (relative) and the energy drifts and constraint residuals
(absolute), a weaker check."""


def _end_states(split: Trajectories) -> dict[str, list]:
    """Every trajectory's last position and velocity, for comparing arrays generated again."""
    return {"q": split.q[:, -1].tolist(), "v": split.v[:, -1].tolist()}


def _regeneration_deviation(recorded: dict[str, Any], produced: dict[str, Any], split: str) -> tuple[float, str]:
    """How far the ``produced`` sidecar's ``split`` lies from the ``recorded`` one, and what was compared."""
    if "end_states" in recorded["splits"][split]:
        deviation = 0.0
        for name in ("q", "v"):
            old = np.asarray(recorded["splits"][split]["end_states"][name])
            new = np.asarray(produced["splits"][split]["end_states"][name])
            if old.shape != new.shape:
                return math.inf, "end states"
            deviation = max(deviation, float(np.abs(new - old).max(initial=0.0) / max(1.0, np.abs(old).max(initial=0.0))))
        return deviation, "end states"
    old, new = recorded["summary"][split], produced["summary"][split]
    deviations = [abs(new["max_speed"] - old["max_speed"]) / max(1.0, abs(old["max_speed"]))]
    deviations += [abs(new[key] - old[key]) for key in old if key.startswith("max_abs_")]
    return max(deviations), "summary (largest speed, energy drift, constraint residuals)"


def _regenerate(system: AbstractBenchmarkSystem, config: DatasetConfig, root: Path, *,
                progress: Callable[[int], None] | None, max_memory: str | None, accept: bool = False) -> Dataset:
    """Generate the arrays of the dataset whose sidecar ``root`` keeps and check them against it:
    the same bits, or (another machine's floating point) within :data:`REGENERATION_TOLERANCE`, in
    which case the sidecar keeps its record and notes the new arrays' hashes and their deviation.
    A larger deviation is refused unless ``accept``: a chaotic system's long test trajectories
    carry the last-bit differences far, and its ground truth is then defined only up to them (the
    evaluation floor shows how far a change of solver moves it); the sidecar then says so."""
    require_memory(f"the dataset ({_sample_count(config):,} samples)", dataset_bytes(system, config), max_memory)
    as_recorded = (root / "dataset.json").read_bytes()  # never overwritten until the new arrays are judged
    sidecar = read_sidecar(root)
    with _io.DirectoryLock(root):
        produced = _save_arrays(generate_dataset(system, config, progress=progress, max_memory=max_memory), root)
        for split in SPLITS:
            entry = sidecar["splits"][split]
            entry.pop("regenerated", None)
            if produced["splits"][split]["sha256"] == entry["sha256"]:
                continue
            deviation, compared = _regeneration_deviation(sidecar, produced, split)
            beyond = not deviation <= REGENERATION_TOLERANCE
            if beyond and not (accept and math.isfinite(deviation)):
                for name in SPLITS:
                    (root / sidecar["splits"][name]["file"]).unlink(missing_ok=True)
                raise DatasetError(
                    f"the {split} arrays generated again in {root} differ from those its sidecar recorded by {deviation:.3g} "
                    f"(compared: {compared}; at most {REGENERATION_TOLERANCE:g} is the same data): the runs scored on the "
                    "recorded data would not match these; the sidecar is kept as recorded (`mdann reproduce "
                    "--accept-regenerated` scores on these arrays and records the deviation)"
                )
            entry["regenerated"] = {
                "sha256": produced["splits"][split]["sha256"],
                "deviation": deviation,
                "compared": compared,
                "created": produced["created"],
                "machine": produced["machine"],
                "versions": produced["versions"],
                **({"beyond_tolerance": REGENERATION_TOLERANCE} if beyond else {}),
            }
        if sidecar != json.loads(as_recorded):  # the same bits leave the sidecar as it was
            _io.atomic_write_json(root / "dataset.json", sidecar)
    return load_dataset(root)


def load_dataset(directory: str | Path) -> Dataset:
    """Read and validate a dataset: sidecar, hashes, shapes, dtypes, finiteness, system parameters."""
    root = Path(directory)
    metadata = read_sidecar(root)
    try:
        config = None if "imported" in metadata else DatasetConfig(**metadata["config"])
        system = system_from_record(metadata["system"])
    except (TypeError, KeyError, ConfigurationError) as error:
        raise DatasetError(f"{root / 'dataset.json'} describes an invalid system or config ({error})") from None
    bodies = body_count(system.mass, system.dim)
    splits = {}
    for split in SPLITS:
        entry = metadata["splits"].get(split)
        if not isinstance(entry, dict):
            raise DatasetError(f"{root / 'dataset.json'} lacks the {split!r} split")
        trajectories = _load_split(root, split, entry, config)
        if trajectories.q.shape[2:] != (bodies, system.dim):
            raise DatasetError(
                f"{root}: the {split} arrays have bodies and dimension {trajectories.q.shape[2:]}, "
                f"but the sidecar's system {system.name} has {(bodies, system.dim)}"
            )
        _check_residuals(system, root / entry["file"], trajectories)
        splits[split] = trajectories
    return Dataset(system=system, config=config, train=splits["train"], test=splits["test"], metadata=metadata)
