"""A run's training history as TensorBoard event files (``mdann export RUN --tensorboard DIR``).

Every numeric field of ``history.jsonl`` becomes a scalar at its step (``loss``, ``grad_norm``,
``lr``; a list such as the learned ``masses`` one scalar per entry, ``masses/0``, ``masses/1``, ...).
The history keeps no clock time, so an event's wall time is the training's own seconds since the run
began, summed over its sittings: TensorBoard's *relative* axis is training time. The ``tensorboard``
package (``pip install 'mdann[tensorboard]'``) writes the files; it is imported only here.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path

from mdann.errors import ConfigurationError, MdannError
from mdann.runs import readable_history, sitting_timing

SKIPPED_FIELDS = ("step", "seconds", "sitting_start")


def history_scalars(history: Path) -> list[tuple[int, float, dict[str, float]]]:
    """``(step, training seconds since the run began, {tag: value})`` of each record of
    ``history.jsonl``; a lost value (null, not finite) is left out."""
    records = readable_history(history)
    if not records:
        raise MdannError(f"{history} holds no training history")
    offset, previous_seconds, rows = 0.0, 0.0, []
    for (step, seconds, starts), record in zip(sitting_timing(records), records, strict=True):
        if starts and rows:
            offset += previous_seconds  # the earlier sittings' time
        previous_seconds = seconds
        values: dict[str, float] = {}
        for name, value in record.items():
            if name in SKIPPED_FIELDS:
                continue
            items = enumerate(value) if isinstance(value, list) else [(None, value)]
            for index, item in items:
                if isinstance(item, (int, float)) and not isinstance(item, bool) and math.isfinite(item):
                    values[name if index is None else f"{name}/{index}"] = float(item)
        rows.append((step, offset + seconds, values))
    return rows


def export_tensorboard(run: str | os.PathLike, directory: str | os.PathLike) -> tuple[Path, int]:
    """Write the history of run directory ``run`` as one TensorBoard event file in ``directory``
    (created if needed; refused if it already holds event files, so a second export does not
    double every curve). Returns the file and the number of records written."""
    try:
        from tensorboard.compat.proto import event_pb2, summary_pb2
        from tensorboard.summary.writer.event_file_writer import EventFileWriter
    except ImportError:
        raise ConfigurationError("--tensorboard needs TensorBoard: pip install 'mdann[tensorboard]'") from None
    history = Path(run) / "history.jsonl"
    if not history.exists():
        raise MdannError(f"no training history in {run} ({history.name} is missing)")
    rows = history_scalars(history)
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise ConfigurationError(f"--tensorboard {directory} exists and is not a directory")
    if directory.is_dir() and any(directory.glob("events.out.tfevents.*")):
        raise ConfigurationError(f"{directory} already holds TensorBoard event files; choose another directory or empty it")
    directory.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".export-", dir=directory))
    try:
        writer = EventFileWriter(str(staging))
        for step, seconds, values in rows:
            summary = summary_pb2.Summary(value=[summary_pb2.Summary.Value(tag=tag, simple_value=value) for tag, value in values.items()])
            writer.add_event(event_pb2.Event(wall_time=seconds, step=step, summary=summary))
        writer.close()
        (written,) = staging.glob("events.out.tfevents.*")
        target = directory / written.name
        os.replace(written, target)  # the whole file appears at once
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target, len(rows)


__all__ = ["export_tensorboard", "history_scalars"]
