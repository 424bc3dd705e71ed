"""Atomic file writes: a reader never sees half a file, and a crash never leaves a truncated one."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from typing import TYPE_CHECKING

from mdann.errors import MdannError

LOCK_FILE = ".lock"

if TYPE_CHECKING:
    import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it, then rename it over ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(handle, 0o666 & ~_umask())  # mkstemp's 0600 would make results private to the user
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def json_safe(payload: Any) -> Any:
    """``payload`` with every non-finite float replaced by ``None``: strict JSON has no NaN or
    Infinity (a failed rollout's ``inf`` score is written as ``null``, beside its failure count)."""
    if isinstance(payload, float):
        return payload if math.isfinite(payload) else None
    if isinstance(payload, dict):
        return {key: json_safe(value) for key, value in payload.items()}
    if isinstance(payload, (list, tuple)):
        return [json_safe(value) for value in payload]
    return payload


def json_text(payload: Any, **options: Any) -> str:
    """Strict JSON text of ``payload`` (see :func:`json_safe`)."""
    return json.dumps(json_safe(payload), allow_nan=False, **options)


def atomic_write_json(path: str | os.PathLike, payload: Any) -> None:
    """Atomically write ``payload`` as indented, strict JSON."""
    atomic_write_bytes(path, (json_text(payload, indent=2) + "\n").encode())


def read_json_or_none(path: str | os.PathLike) -> Any | None:
    """The JSON document in ``path``, or None when it is missing or unreadable (a run not done yet)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """The bytes of an uncompressed ``.npz`` archive holding ``arrays``."""
    import numpy as np

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class DirectoryLock:
    """An exclusive lock on an output directory (a ``.lock`` file holding the owner's pid): a second mdann
    process writing into it fails clearly; a lock left by a process that no longer exists is taken over."""

    def __init__(self, directory: Path):
        self.path = Path(directory) / LOCK_FILE

    def __enter__(self) -> DirectoryLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                if self._holder_alive():
                    raise MdannError(
                        f"{self.path.parent} is in use by another mdann process (pid {self.path.read_text().strip()}); "
                        f"wait for it or choose another --out"
                    ) from None
                self.path.unlink(missing_ok=True)  # left by a process that no longer exists
                continue
            with os.fdopen(handle, "w") as stream:
                stream.write(str(os.getpid()))
            return self
        raise MdannError(f"could not lock {self.path.parent}")

    def _holder_alive(self) -> bool:
        try:
            pid = int(self.path.read_text().strip())
        except (OSError, ValueError):
            return False
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)
