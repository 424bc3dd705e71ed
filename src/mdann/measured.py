"""Measured trajectories as a dataset: ``mdann import FILE --system SYSTEM --out DIR``.

The input is an ``.npz`` archive or a ``.csv`` table of trajectories of a known system (a built-in one
or ``FILE.py:FACTORY``) on one common, uniform time grid:

- **npz**: ``t`` of shape ``(samples,)`` or ``(trajectories, samples)``; ``q`` of shape
  ``(trajectories, samples, bodies, dim)`` or ``(trajectories, samples, bodies·dim)``; optionally
  ``v`` of ``q``'s shape.
- **csv**: a header row, then one row per sample: ``trajectory`` (any label), ``t``, ``q1 … qN``
  and optionally ``v1 … vN``, the flat coordinates body by body (``x, y[, z]`` of body 1, then body 2,
  ...); a trajectory's rows are consecutive and in time order.

Absent velocities are estimated from the positions (:data:`VELOCITY_METHODS`). The result is the
format of :mod:`mdann.data`, with energies and constraint residuals computed by the system, and a
sidecar that says where the data came from (``imported``) instead of a generation protocol: an
imported dataset is never regenerated. Positions whose constraint residual exceeds a stated
tolerance are refused, not projected.
"""

from __future__ import annotations

import csv
import datetime
import time
from pathlib import Path
from typing import Any

import numpy as np

from mdann import _io
from mdann.config import IMPORT_TOLERANCE
from mdann.data import FORMAT, FORMAT_VERSION, Dataset, Trajectories, energies_and_residuals, summarize
from mdann.errors import DatasetError
from mdann.mechanics import body_count
from mdann.provenance import machine, versions
from mdann.simulate import require_float64
from mdann.systems import AbstractBenchmarkSystem

VELOCITY_METHODS = {
    "differences": "second-order central differences, second-order one-sided at both ends (numpy.gradient, edge_order=2)",
    "spline": "derivative of the interpolating cubic spline through each coordinate (not-a-knot ends; scipy CubicSpline)",
    "smoothing-spline": "derivative of a cubic smoothing spline per coordinate, its smoothing chosen by generalized "
    "cross-validation (scipy make_smoothing_spline), for noisy positions",
}
"""How :func:`import_trajectories` estimates velocities that the file does not hold."""
GRID_TOLERANCE = 1e-6
"""How far (relative to the step) sample times may stray from one uniform grid, and trajectories' grids from each other."""


def read_trajectories(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[str]]:
    """``(t, q, v or None, labels)`` of a ``.npz`` or ``.csv`` file: ``t`` ``(trajectories, samples)``,
    ``q`` and ``v`` ``(trajectories, samples, coordinates...)``, one label per trajectory."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no trajectory file at {path}")
    if path.suffix.lower() == ".npz":
        return _read_npz(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path)
    raise DatasetError(f"{path}: trajectories are read from .npz or .csv files, not {path.suffix or 'a file without a suffix'}")


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: np.asarray(archive[name], dtype=np.float64) for name in ("t", "q", "v") if name in archive.files}
    except (OSError, ValueError, TypeError) as error:
        raise DatasetError(f"{path} cannot be read as an npz archive of numbers ({error})") from None
    for name in ("t", "q"):
        if name not in arrays:
            raise DatasetError(f"{path} lacks the array {name!r} (it needs t and q, and may hold v)")
    q = arrays["q"]
    if q.ndim not in (3, 4):
        raise DatasetError(f"{path}: q has shape {q.shape}; it must be (trajectories, samples, bodies, dim) or (trajectories, samples, bodies·dim)")
    t = arrays["t"]
    if t.ndim == 1:
        t = np.broadcast_to(t, q.shape[:2])
    if t.shape != q.shape[:2]:
        raise DatasetError(f"{path}: t has shape {arrays['t'].shape}, but q's trajectories and samples are {q.shape[:2]}")
    v = arrays.get("v")
    if v is not None and v.shape != q.shape:
        raise DatasetError(f"{path}: v has shape {v.shape}, q has {q.shape}; they must match")
    return t, q, v, [str(i) for i in range(q.shape[0])]


def _read_csv(path: Path):
    with path.open(newline="") as handle:
        rows = csv.reader(handle)
        header = [name.strip() for name in next(rows, [])]
        if header[:2] != ["trajectory", "t"]:
            raise DatasetError(f"{path}: the header must begin with the columns trajectory,t (it begins {','.join(header[:2]) or 'empty'})")
        coordinates = header[2:]
        n = sum(1 for name in coordinates if name.startswith("q"))
        expected_q = [f"q{i}" for i in range(1, n + 1)]
        with_v = len(coordinates) == 2 * n
        if n == 0 or coordinates[:n] != expected_q or (len(coordinates) != n and not (with_v and coordinates[n:] == [f"v{i}" for i in range(1, n + 1)])):
            raise DatasetError(f"{path}: after trajectory,t the columns must be q1..qN and optionally v1..vN, got {','.join(coordinates)}")
        labels: list[str] = []
        samples: dict[str, list[list[float]]] = {}
        for line, row in enumerate(rows, start=2):
            if not row:
                continue
            if len(row) != len(header):
                raise DatasetError(f"{path}, line {line}: {len(row)} columns, the header has {len(header)}")
            label = row[0].strip()
            if label not in samples:
                samples[label] = []
                labels.append(label)
            elif labels[-1] != label:
                raise DatasetError(f"{path}, line {line}: the rows of trajectory {label!r} are not consecutive")
            try:
                samples[label].append([float(value) for value in row[1:]])
            except ValueError:
                bad = next(name for name, value in zip(header[1:], row[1:]) if not _is_number(value))
                raise DatasetError(f"{path}, line {line}: {row[header.index(bad)]!r} in column {bad} is not a number") from None
    if not labels:
        raise DatasetError(f"{path} holds no samples")
    lengths = {label: len(rows_) for label, rows_ in samples.items()}
    if len(set(lengths.values())) > 1:
        first, other = labels[0], next(label for label in labels if lengths[label] != lengths[labels[0]])
        raise DatasetError(f"{path}: ragged trajectories: {other!r} has {lengths[other]} samples, {first!r} has {lengths[first]}; "
                           "mdann needs every trajectory on one grid")
    table = np.asarray([samples[label] for label in labels], dtype=np.float64)  # (trajectories, samples, 1 + n [+ n])
    return table[..., 0], table[..., 1 : 1 + n], (table[..., 1 + n :] if with_v else None), labels


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def common_grid(path: Path, t: np.ndarray) -> np.ndarray:
    """The one uniform, increasing time grid every trajectory of ``t`` ``(trajectories, samples)`` shares."""
    if t.shape[1] < 2:
        raise DatasetError(f"{path}: a trajectory needs at least 2 samples, these have {t.shape[1]}")
    if not np.all(np.isfinite(t)):
        raise DatasetError(f"{path}: the times contain NaN or infinity")
    steps = np.diff(t, axis=1)
    if np.any(steps <= 0):
        j, k = np.argwhere(steps <= 0)[0]
        raise DatasetError(f"{path}: the times of trajectory {j} are not increasing (sample {k + 1}: {t[j, k + 1]:g} after {t[j, k]:g})")
    grid = t[0]
    dt = (grid[-1] - grid[0]) / (grid.size - 1)
    uniform = grid[0] + dt * np.arange(grid.size)
    if np.abs(grid - uniform).max() > GRID_TOLERANCE * dt:
        raise DatasetError(f"{path}: the times are not evenly spaced (steps from {steps[0].min():g} to {steps[0].max():g}); "
                           "resample the trajectories onto a uniform grid")
    offset = np.abs(t - grid).max(axis=1)
    if offset.max() > GRID_TOLERANCE * dt:
        j = int(np.argmax(offset))
        raise DatasetError(f"{path}: trajectory {j}'s times differ from trajectory 0's by up to {offset[j]:g}; mdann needs one common grid")
    return uniform


def estimate_velocities(t: np.ndarray, q: np.ndarray, method: str) -> np.ndarray:
    """Velocities of positions ``q`` ``(trajectories, samples, ...)`` on the grid ``t`` by ``method``
    (:data:`VELOCITY_METHODS`)."""
    if method == "differences":
        return np.gradient(q, t, axis=1, edge_order=2)
    from scipy.interpolate import CubicSpline, make_smoothing_spline

    if method == "spline":
        return CubicSpline(t, q, axis=1)(t, 1)
    if method == "smoothing-spline":
        flat = q.reshape(q.shape[0], q.shape[1], -1)
        rates = np.empty_like(flat)
        for j in range(flat.shape[0]):
            for c in range(flat.shape[2]):
                rates[j, :, c] = make_smoothing_spline(t, flat[j, :, c]).derivative()(t)
        return rates.reshape(q.shape)
    raise DatasetError(f"unknown velocity estimate {method!r}; choose one of {', '.join(VELOCITY_METHODS)}")


def _shaped(path: Path, name: str, values: np.ndarray, system: AbstractBenchmarkSystem) -> np.ndarray:
    """``values`` as ``(trajectories, samples, bodies, dim)`` of ``system``, or an error saying what it needs."""
    bodies = body_count(system.mass, system.dim)
    wanted = (bodies, system.dim)
    if values.shape[2:] == wanted:
        return values
    if values.ndim == 3 and values.shape[2] == bodies * system.dim:
        return values.reshape(values.shape[:2] + wanted)
    have = values.shape[2:] if values.ndim == 4 else f"{values.shape[2]} coordinates"
    raise DatasetError(f"{path}: {name} has {have} per sample; {system.name} needs {bodies} bodies × {system.dim} = "
                       f"{bodies * system.dim} coordinates")


def _load(path: Path, system: AbstractBenchmarkSystem, velocities: str, tolerance: float):
    """One file's trajectories, checked against ``system``, with velocities and what they came from."""
    t, q, v, labels = read_trajectories(path)
    grid = common_grid(path, t)
    q = _shaped(path, "q", q, system)
    for name, values in (("q", q), ("v", v)):
        if values is not None and not np.all(np.isfinite(values)):
            j, k = np.argwhere(~np.isfinite(values).reshape(values.shape[:2] + (-1,)).all(axis=-1))[0]
            raise DatasetError(f"{path}: {name} of trajectory {labels[j]!r} holds NaN or infinity at t = {grid[k]:g}")
    if v is None:
        v, source = estimate_velocities(grid, q, velocities), velocities
    else:
        v, source = _shaped(path, "v", v, system), "given"
    energy, phi, phi_dot = energies_and_residuals(system, q, v, grid)
    worst = np.abs(phi).max(axis=(1, 2), initial=0.0)
    if worst.max(initial=0.0) > tolerance:
        j = int(np.argmax(worst))
        k = int(np.argmax(np.abs(phi[j]).max(axis=-1)))
        raise DatasetError(
            f"{path}: the positions of trajectory {labels[j]!r} violate {system.name}'s constraints by {worst[j]:.3g} at t = {grid[k]:g}, "
            f"more than the tolerance {tolerance:g}: the wrong system or parameters, or noisier data (raise --tolerance)"
        )
    split = Trajectories(t=grid, q=np.ascontiguousarray(q), v=np.ascontiguousarray(v), energy=energy, position_residual=phi,
                         velocity_residual=phi_dot)
    return split, labels, {"file": str(path.resolve()), "sha256": _io.sha256_file(path), "velocities": source}


def _subset(split: Trajectories, rows: slice) -> Trajectories:
    return Trajectories(t=split.t, **{name: getattr(split, name)[rows] for name in ("q", "v", "energy", "position_residual", "velocity_residual")})


def import_trajectories(
    system: AbstractBenchmarkSystem,
    path: str | Path,
    *,
    test_path: str | Path | None = None,
    n_test: int | None = None,
    velocities: str = "differences",
    tolerance: float = IMPORT_TOLERANCE,
) -> Dataset:
    """A dataset of ``system`` from measured trajectories (see the module's formats).

    The test split is ``test_path``'s trajectories, or else the last ``n_test`` of ``path`` (default a
    fifth, at least one). Velocities absent from a file are estimated by ``velocities``
    (:data:`VELOCITY_METHODS`); positions off the constraints by more than ``tolerance`` are refused.
    """
    if velocities not in VELOCITY_METHODS:
        raise DatasetError(f"unknown velocity estimate {velocities!r}; choose one of {', '.join(VELOCITY_METHODS)}")
    if not (tolerance > 0 and np.isfinite(tolerance)):
        raise DatasetError(f"the constraint tolerance must be positive and finite, got {tolerance}")
    require_float64("importing trajectories")
    started = time.perf_counter()
    path = Path(path)
    data, labels, source = _load(path, system, velocities, tolerance)
    if test_path is not None:
        if n_test is not None:
            raise DatasetError("give the test trajectories as a file (--test) or as a count of the file's last ones (--n-test), not both")
        train, train_labels = data, labels
        test, test_labels, test_source = _load(Path(test_path), system, velocities, tolerance)
        sources = {"train": source, "test": test_source}
    else:
        count = len(labels)
        n_test = max(1, count // 5) if n_test is None else n_test
        if not 1 <= n_test < count:
            raise DatasetError(f"{path} holds {count} trajectories; --n-test {n_test} must leave at least one for training (or pass --test FILE)")
        rows = count - n_test
        train, test = _subset(data, slice(0, rows)), _subset(data, slice(rows, None))
        train_labels, test_labels = labels[:rows], labels[rows:]
        sources = {"train": source, "test": source}
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "system": system.record(),
        "imported": {
            split: {**sources[split], "trajectories": split_labels}
            for split, split_labels in (("train", train_labels), ("test", test_labels))
        } | {"velocity_methods": {method: VELOCITY_METHODS[method] for method in {s["velocities"] for s in sources.values()} - {"given"}},
             "tolerance": tolerance},
        "summary": {"train": summarize(system, train), "test": summarize(system, test)},
        "precision": "float64",
        "wall_seconds": time.perf_counter() - started,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": versions(),
        "machine": machine(),
    }
    return Dataset(system=system, config=None, train=train, test=test, metadata=metadata)


def describe_import(metadata: dict[str, Any]) -> str:
    """One line on where an imported dataset came from, for the CLI's summary."""
    imported = metadata["imported"]
    parts = []
    for split in ("train", "test"):
        entry = imported[split]
        how = "velocities given" if entry["velocities"] == "given" else f"velocities by {entry['velocities']}"
        parts.append(f"{split} from {Path(entry['file']).name} ({how})")
    return "imported: " + "; ".join(parts) + f"; constraint tolerance {imported['tolerance']:g}"
