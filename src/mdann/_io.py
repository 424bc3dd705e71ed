"""Atomic file writes: a reader never sees half a file, and a crash never leaves a truncated one."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from typing import TYPE_CHECKING

from mdann.errors import MdannError

LOCK_FILE = ".lock"
LOCK_HEARTBEAT_SECONDS = 30.0  # how often a held lock's modification time is refreshed
LOCK_STALE_SECONDS = 120.0  # a lock of another host without a heartbeat for this long is taken over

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
    """An exclusive lock on an output directory: a ``.lock`` file holding the owner's host and pid
    (JSON), whose modification time the owner refreshes every ``heartbeat`` seconds while it holds it.

    A second mdann process writing into the directory fails clearly. A lock is taken over when its
    holder is gone: on this host, when its pid no longer exists; on another host sharing the file
    system (whose processes cannot be seen from here), when its heartbeat is older than ``stale``
    seconds — said in one line on standard error. A lock of an earlier version (a bare pid) counts as
    this host's."""

    def __init__(self, directory: Path, *, heartbeat: float = LOCK_HEARTBEAT_SECONDS, stale: float = LOCK_STALE_SECONDS):
        self.path = Path(directory) / LOCK_FILE
        self.heartbeat, self.stale = heartbeat, stale
        self._stop = threading.Event()
        self._beating: threading.Thread | None = None

    def __enter__(self) -> DirectoryLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                self._refuse_or_take_over()
                continue
            with os.fdopen(handle, "w") as stream:
                stream.write(json.dumps({"host": socket.gethostname(), "pid": os.getpid()}))
            self._stop.clear()
            self._beating = threading.Thread(target=self._beat, name="mdann-lock-heartbeat", daemon=True)
            self._beating.start()
            return self
        raise MdannError(f"could not lock {self.path.parent}")

    def _refuse_or_take_over(self) -> None:
        """Raise when the lock's holder may still be running; else remove its lock."""
        host, pid = self._holder()
        here = socket.gethostname()
        if host is None or host == here:
            if pid is not None and _process_alive(pid):
                raise MdannError(f"{self.path.parent} is in use by another mdann process (pid {pid}); wait for it or choose another --out")
        else:
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return  # released meanwhile
            if age <= self.stale:
                raise MdannError(
                    f"{self.path.parent} is in use by mdann process {pid} on host {host} (its heartbeat {age:.0f} s ago); "
                    f"wait for it or choose another --out"
                )
            print(f"mdann: taking over the lock of {self.path.parent} from process {pid} on host {host}: "
                  f"no heartbeat for {age:.0f} s (more than {self.stale:.0f} s)", file=sys.stderr)
        self.path.unlink(missing_ok=True)

    def _holder(self) -> tuple[str | None, int | None]:
        """Host and pid recorded in the lock file (host None for a bare pid); (None, None) when unreadable."""
        try:
            text = self.path.read_text().strip()
        except OSError:
            return None, None
        try:
            record = json.loads(text)
        except json.JSONDecodeError:
            return None, None
        if isinstance(record, int):
            return None, record
        if isinstance(record, dict) and isinstance(record.get("pid"), int):
            return str(record.get("host")), record["pid"]
        return None, None

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat):
            try:
                os.utime(self.path)
            except OSError:
                return

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._beating is not None:
            self._beating.join()
        self.path.unlink(missing_ok=True)


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host still runs: one that has exited but whose parent has not
    collected it yet (a zombie, as a killed Ray worker is for a moment) holds nothing."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not _exited(pid)


def _exited(pid: int) -> bool:
    """Whether ``pid`` is a zombie, by its state in ``/proc/PID/stat`` (Linux; False where there is none)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    fields = stat.rpartition(")")[2].split()  # the command name, in brackets, may hold spaces
    return bool(fields) and fields[0] == "Z"
