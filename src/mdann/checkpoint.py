"""A run's checkpoint and the model it holds: the file format (a JSON header line with the SHA-256
of what follows, then the Equinox leaves of the model and its optimizer state), writing it
atomically, reading it back, and the trained model of a run directory.

This floor sits below training and evaluation: evaluating a run needs the model, not the optimizer.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mdann import _io
from mdann._version import __version__
from mdann.catalog import CHECKPOINT
from mdann.data import Dataset
from mdann.errors import MdannError
from mdann.models import AbstractDynamicsModel, make_model
from mdann.systems import system_from_record

SUMMARY = "run.json"
CHECKPOINT_FORMAT = "mdann-checkpoint"
CHECKPOINT_VERSION = 1
MODEL_FORMAT = "mdann-model"  # a weights-only model file (`mdann export`)
MODEL_VERSION = 1
DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def position_normalization(q: np.ndarray) -> tuple[np.ndarray, float]:
    """MDANN's fixed isotropic input map: mean position ``μ`` (per axis) and scalar RMS spread ``σ``."""
    flat = q.reshape(-1, q.shape[-1])
    center = flat.mean(axis=0)
    return center, float(np.sqrt(np.mean(np.sum((flat - center) ** 2, axis=-1))))


def fresh_model(
    model: str,
    system: Any,
    dim: int,
    *,
    normalization: tuple[Any, Any] | None,
    options: dict[str, Any],
    seed: int,
    seeds: int = 1,
    dtype: str = "float32",
) -> AbstractDynamicsModel:
    """The freshly initialized model ``model`` for ``system`` in ``dim`` dimensions (deterministic in
    ``seed``); with ``seeds > 1`` the models of seeds ``seed, ..., seed + seeds - 1``, stacked along a
    leading axis."""

    def build(key):
        return make_model(model, system, dim, key=key, dtype=DTYPES[dtype], normalization=normalization, options=options)

    if seeds == 1:
        return build(jax.random.PRNGKey(seed))
    keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(seeds)])
    return eqx.filter_vmap(build)(keys)


def _template(config: dict[str, Any], system_record: dict[str, Any]) -> AbstractDynamicsModel:
    """A model of the structure ``config`` describes, for the system of ``system_record``. Every array
    of a model, its input normalization and its copy of the system's parameters included, is a leaf
    that a checkpoint stores, so the template's values do not matter, only its structure."""
    system = system_from_record(system_record)
    return fresh_model(
        config["model"], system, system.dim, normalization=(np.zeros(system.dim), 1.0), options=config["options"],
        seed=config["seed"], seeds=config.get("seeds", 1), dtype=config["dtype"],
    )


def unstack_models(model: AbstractDynamicsModel, seeds: int) -> list[AbstractDynamicsModel]:
    """The ``seeds`` models of a stacked (vectorized) model, one per seed."""
    if seeds == 1:
        return [model]
    return [jax.tree_util.tree_map(lambda leaf, i=i: leaf[i] if eqx.is_array(leaf) else leaf, model) for i in range(seeds)]


def save_checkpoint(path: Path, header: dict[str, Any], model, opt_state) -> None:
    """Header line (JSON, with the SHA-256 of what follows it) + Equinox leaves of ``(model,
    opt_state)``, written atomically."""
    write_weights_file(path, header, (model, opt_state))


def read_checkpoint_header(path: Path) -> dict[str, Any]:
    """The header of the checkpoint at ``path``, or an error saying why it is not one mdann can read."""
    if not path.is_file():
        raise MdannError(f"no checkpoint at {path}")
    with path.open("rb") as stream:
        line = stream.readline()
    try:
        header = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise MdannError(f"{path} is not an mdann checkpoint (unreadable header)") from None
    if not isinstance(header, dict) or header.get("format") != CHECKPOINT_FORMAT:
        raise MdannError(f"{path} is not an mdann checkpoint")
    if header.get("format_version") != CHECKPOINT_VERSION:
        raise MdannError(f"{path} has checkpoint format {header.get('format_version')}, expected {CHECKPOINT_VERSION}")
    return header


def _checked_payload(path: Path) -> tuple[dict[str, Any], bytes]:
    """The header and the leaves' bytes, checked against the header's SHA-256."""
    header = read_checkpoint_header(path)
    with path.open("rb") as stream:
        stream.readline()
        leaves = stream.read()
    recorded = header.get("payload_sha256")  # absent in checkpoints written before it was recorded
    if recorded is not None and hashlib.sha256(leaves).hexdigest() != recorded:
        raise MdannError(f"{path} is corrupt: its contents do not match the SHA-256 in its header")
    return header, leaves


def deserialise_leaves(path: Path, leaves: bytes, template):
    """``template`` with the leaves read from ``path``'s payload: a clear error for a truncated file or
    one of another structure."""
    try:
        return eqx.tree_deserialise_leaves(io.BytesIO(leaves), template)
    except Exception as error:  # truncated file or a different model structure
        raise MdannError(f"{path} is truncated or belongs to a different model ({type(error).__name__})") from None


def load_checkpoint(path: Path, template_model, template_opt_state) -> tuple[dict[str, Any], Any, Any]:
    """Read a checkpoint into templates of the same structure; clear errors for truncation."""
    header, leaves = _checked_payload(path)
    model, opt_state = deserialise_leaves(path, leaves, (template_model, template_opt_state))
    return header, model, opt_state


def load_run(run: str | Path, dataset: Dataset) -> tuple[AbstractDynamicsModel, dict[str, Any]]:
    """The trained model of run directory ``run`` (its last checkpoint) and the checkpoint header,
    refused unless it was trained on ``dataset``'s system. Only the model's leaves are read (they
    come first in the file); the optimizer state is not built."""
    return _run_model(Path(run), dataset)


def _run_model(run: Path, dataset: Dataset | None = None) -> tuple[AbstractDynamicsModel, dict[str, Any]]:
    """The model in ``run``'s checkpoint, checked against its hash, ``dataset``'s system (when given)
    and the run's ``run.json``, built from the header alone."""
    path = run / CHECKPOINT
    header, leaves = _checked_payload(path)
    if dataset is not None:
        require_same_system(header, dataset, f"the run in {run}")
    check_against_summary(run, path, header)
    return deserialise_leaves(path, leaves, _template(header["config"], header["system"])), header


def require_same_system(header: dict[str, Any], dataset: Dataset, what: str) -> None:
    """Refuse to score a model on a dataset of another system or other parameters."""
    if header["system"] != dataset.metadata["system"]:
        raise MdannError(
            f"{what} was trained on {header['system']['name']} {header['system']['parameters']}, "
            f"not on the dataset's {dataset.metadata['system']['name']} {dataset.metadata['system']['parameters']}"
        )


def check_against_summary(run: Path, path: Path, header: dict[str, Any]) -> None:
    """Refuse a checkpoint whose method, options, seed or dataset differ from the ``run.json`` that a
    finished training wrote beside it (another run's checkpoint copied in)."""
    summary = _io.read_json_or_none(run / SUMMARY)
    if not isinstance(summary, dict) or not isinstance(summary.get("config"), dict):
        return  # a training still running has no run.json yet
    recorded = summary["config"]
    differing = [name for name in ("model", "options", "seed", "seeds") if recorded.get(name) != header["config"].get(name)]
    if summary.get("dataset_fingerprint") not in (None, header.get("dataset_fingerprint")):
        differing.append("dataset")
    if differing:
        described = ", ".join(f"{name} {header['config'].get(name)!r} against {recorded.get(name)!r}" for name in differing if name != "dataset")
        raise MdannError(
            f"{path} does not belong to the run in {run}: its {', '.join(differing)} differ from {run / SUMMARY}"
            + (f" ({described})" if described else "")
        )




# --------------------------------------------------------------------------------------------------
# Weights-only model files


def export_model(run: str | Path, out: str | Path) -> dict[str, Any]:
    """Write the trained model of run directory ``run`` to ``out`` without its optimizer state: a JSON
    header line (method, options, seeds, dtype, the system's name and parameters, the training's step
    and dataset fingerprint, the payload's SHA-256) and the Equinox leaves of the model. The file loads
    with :func:`load_model` alone, without the dataset. Returns the header."""
    run, out = Path(run), Path(out)
    model, header = load_model(run)
    record = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_VERSION,
        "config": {name: header["config"][name] for name in ("model", "options", "seed", "dtype")}
        | {"seeds": header["config"].get("seeds", 1)},
        "system": header["system"],
        "trained_steps": header["step"],
        "dataset_fingerprint": header.get("dataset_fingerprint"),
        "mdann": __version__,
    }
    if out.is_dir():
        raise MdannError(f"--out {out} is a directory; give the model file's path, e.g. {out / 'model.eqx'}")
    return write_weights_file(out, record, model)


def write_weights_file(path: Path, header: dict[str, Any], tree) -> dict[str, Any]:
    """Write ``header`` (a JSON line, with the SHA-256 of what follows added) and the Equinox leaves
    of ``tree`` to ``path`` atomically: the layout of every weights-only file mdann writes (a trained
    model, a learned mast control). Returns the header written."""
    payload = io.BytesIO()
    eqx.tree_serialise_leaves(payload, tree)
    leaves = payload.getvalue()
    header = {**header, "payload_sha256": hashlib.sha256(leaves).hexdigest()}
    _io.atomic_write_bytes(path, (_io.json_text(header) + "\n").encode() + leaves)
    return header


def read_weights_file(path: Path, file_format: str, version: int, what: str, checkpoint_hint: str) -> tuple[dict[str, Any], bytes]:
    """The header and the leaves' bytes of the weights-only file at ``path`` (:func:`write_weights_file`)
    of format ``file_format``, checked against the header's SHA-256; ``what`` names the kind of file
    in the errors. A training checkpoint given instead is refused with ``checkpoint_hint``."""
    if not path.is_file():
        raise MdannError(f"no {what} at {path}")
    with path.open("rb") as stream:
        line = stream.readline()
        leaves = stream.read()
    try:
        header = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise MdannError(f"{path} is not an mdann {what} (unreadable header)") from None
    if isinstance(header, dict) and header.get("format") == CHECKPOINT_FORMAT:
        raise MdannError(f"{path} is a training checkpoint; {checkpoint_hint}")
    if not isinstance(header, dict) or header.get("format") != file_format:
        raise MdannError(f"{path} is not an mdann {what}")
    if header.get("format_version") != version:
        raise MdannError(f"{path} has {what} format {header.get('format_version')}, expected {version}")
    if hashlib.sha256(leaves).hexdigest() != header.get("payload_sha256"):
        raise MdannError(f"{path} is corrupt: its contents do not match the SHA-256 in its header")
    return header, leaves


def read_model_header(path: str | Path) -> dict[str, Any] | None:
    """The header of the model file at ``path`` once its contents match their SHA-256; None for a
    missing, unreadable or corrupt file."""
    try:
        return _read_model_file(Path(path))[0]
    except (MdannError, OSError):
        return None


def _read_model_file(path: Path) -> tuple[dict[str, Any], bytes]:
    return read_weights_file(path, MODEL_FORMAT, MODEL_VERSION, "model file", "give its run directory, or export it with `mdann export`")


def load_model(source: str | Path) -> tuple[AbstractDynamicsModel, dict[str, Any]]:
    """The trained model of a run directory (its last checkpoint) or of a model file from
    :func:`export_model`, with its header, built from the header alone: no dataset is needed. The
    header's ``config`` names the method, options and seeds, ``system`` the system it was trained on."""
    source = Path(source)
    if not source.exists():
        raise MdannError(f"no run directory or model file at {source}")
    if source.is_dir():
        return _run_model(source)
    header, leaves = _read_model_file(source)
    return deserialise_leaves(source, leaves, _template(header["config"], header["system"])), header
