"""Tasks on a Ray cluster: the executor of ``mdann reproduce --executor ray``.

:class:`RayExecutor` runs :mod:`mdann.workers` tasks as Ray tasks, each with the CPUs (and GPUs)
it asks for, so that :func:`mdann.workers.run_tasks` drives a cluster as it drives the local pool.
Ray is imported only here, and only when the executor is entered (``pip install mdann[ray]``).

Two ways of storing what the tasks write:

- ``storage="shared"`` (the default): every node sees the reproduction's directory at the same path
  (one machine, or a shared file system); tasks read and write their directories there, so a task
  whose worker dies is retried by Ray and resumes from its last checkpoint.
- ``storage="driver"``: nodes share no files. The files a task reads (its dataset, its run so far)
  travel with it, it runs in a scratch directory of its node, and what it wrote or changed comes
  back with its result and is written by the driver, atomically, where the local pool would have
  written it. A retried task starts again from what the driver sent; a training's progress is seen
  only when it ends.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from mdann import _io, runtime
from mdann.errors import ConfigurationError

STORAGES = ("shared", "driver")
RETRIES = 3  # Ray's retries of a task whose worker process or node died (not of a task that raised)
STOP_SECONDS = 120.0  # how long an interrupted driver waits for cancelled trainings to checkpoint


CORE_CLAIMS = "mdann-cores"  # lock files, one per core, in the node's temporary directory


@contextlib.contextmanager
def claimed_cores(count: int) -> Iterator[tuple[int, ...]]:
    """Pin this process, for the block, to ``count`` cores of its node that no other task of this
    node holds (a held ``flock`` on a file per core; a process that dies releases its own), as the
    local pool pins its workers: Ray counts a task's CPUs but does not say which cores to use, and
    unpinned, every training's XLA threads share all cores (1.1x slower steps on 2 cores). Yields the
    cores; none, and no pinning, when the task asks for the whole node or too few are free."""
    if not hasattr(os, "sched_setaffinity"):  # Linux only, as fcntl is POSIX only
        yield ()
        return
    available = sorted(os.sched_getaffinity(0))
    held = _lock_free_cores(available, count) if count < len(available) else []
    try:
        cores = tuple(core for core, _ in held)
        if cores:
            os.sched_setaffinity(0, set(cores))
        try:
            yield cores
        finally:
            if cores:
                os.sched_setaffinity(0, set(available))
    finally:
        for _, handle in held:
            os.close(handle)


def _lock_free_cores(available: list[int], count: int) -> list[tuple[int, int]]:
    """``count`` of the ``available`` cores, each with the open claim file this process now holds
    locked; none when fewer are free (or claims cannot be made here)."""
    import fcntl

    directory = Path(tempfile.gettempdir()) / CORE_CLAIMS
    try:
        directory.mkdir(exist_ok=True)
    except OSError:
        return []
    held: list[tuple[int, int]] = []
    for core in available:
        try:
            handle = os.open(directory / str(core), os.O_CREAT | os.O_RDONLY, 0o644)
        except OSError:  # another user's claim file: that core counts as taken
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(handle)
            continue
        held.append((core, handle))
        if len(held) == count:
            return held
    for _, handle in held:
        os.close(handle)
    return []


def _in_worker(function: Callable[..., Any], arguments: tuple, cpus: float) -> Any:
    """Run a task's function in a Ray worker with JAX configured as in mdann's own workers, pinned
    to as many cores as the task's CPUs (:func:`claimed_cores`)."""
    runtime.configure()
    with claimed_cores(max(1, int(cpus))):
        return function(*arguments)


def pack(root: Path, paths: Iterable[str]) -> dict[str, bytes]:
    """The contents of every file at or below ``paths`` (inside ``root``), keyed by their path
    relative to ``root``."""
    files: dict[str, bytes] = {}
    for path in map(Path, paths):
        found = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else []
        files.update({Path(os.path.relpath(file, root)).as_posix(): file.read_bytes() for file in found})
    return files


def unpack(root: Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` (relative path → contents) below ``root``, each atomically."""
    for relative, data in files.items():
        target = root / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        _io.atomic_write_bytes(target, data)


def _in_worker_staged(task: Any, root: str, inputs: dict[str, bytes], cpus: float) -> tuple[Any, dict[str, bytes]]:
    """Run ``task`` (moved from ``root`` to a scratch directory holding ``inputs``) in a Ray worker;
    return its result and the files it wrote or changed, relative to the root."""
    scratch = Path(tempfile.mkdtemp(prefix="mdann-task-"))
    try:
        unpack(scratch, inputs)
        function, arguments = task.moved(root, str(scratch)).work
        result = _in_worker(function, arguments, cpus)
        outputs = {name: data for name, data in pack(scratch, [str(scratch)]).items() if inputs.get(name) != data}
        return result, outputs
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


@dataclasses.dataclass(frozen=True)
class RayCluster:
    """Where and how tasks run on Ray: the cluster at ``address`` (``"auto"``: the one this machine
    belongs to; ``ray://host:port`` or ``host:port``), or a head node started on this machine with its
    CPUs for the run when ``address`` is None; ``cpus_per_task`` CPUs and ``gpus_per_task`` GPUs for
    each task; ``storage`` ``"shared"`` or ``"driver"`` (see the module's docstring)."""

    address: str | None = None
    cpus_per_task: float = 1.0
    gpus_per_task: float = 0.0
    storage: str = "shared"

    def __post_init__(self):
        if self.storage not in STORAGES:
            raise ConfigurationError(f"unknown storage {self.storage!r}; choose from {', '.join(STORAGES)}")
        if not self.cpus_per_task > 0 or not self.gpus_per_task >= 0:
            raise ConfigurationError(
                f"a task needs a positive number of CPUs and a number of GPUs ≥ 0, got {self.cpus_per_task:g} and {self.gpus_per_task:g}"
            )


class RayExecutor:
    """An executor of :mod:`mdann.workers` tasks on the Ray ``cluster``, for tasks whose paths lie
    under ``root`` (the reproduction's directory; a relative one is made absolute for the workers,
    which run in other directories). Entering it connects to the cluster or starts a local head node
    (stopped when the block is left); a Ray this process has already initialized is used as it is.

    A task that raises is not retried; one whose worker dies is, up to :data:`RETRIES` times.
    Leaving the block by an exception (Ctrl-C) cancels the running tasks (a training writes its
    checkpoint) and waits up to :data:`STOP_SECONDS` for them."""

    def __init__(self, cluster: RayCluster, root: str | os.PathLike):
        self.cluster = cluster
        self.root = str(root)  # as the tasks' paths name it (perhaps relative to this process's directory)
        self.absolute_root = str(Path(root).resolve())  # as a worker in another directory finds it
        self._running: list[Any] = []  # object references of submitted tasks not yet finished
        self._started_ray = False

    # -- the block ---------------------------------------------------------------------------------

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError:
            raise ConfigurationError("--executor ray needs Ray: pip install 'mdann[ray]'") from None
        self._ray = ray
        address = self.cluster.address
        if not ray.is_initialized():
            options: dict[str, Any] = {"runtime_env": {"env_vars": worker_environment()}, "logging_level": logging.WARNING,
                                       "log_to_driver": False}
            if address is None:
                options.update(num_cpus=os.cpu_count() or 1, include_dashboard=False)
            if address is not None:
                _require_reachable(address)
            try:
                ray.init(address=address, **options)
            except (ConnectionError, ValueError, RuntimeError) as error:
                first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
                raise ConfigurationError(f"cannot connect to the Ray cluster at {address}: {first_line}") from None
            self._started_ray = True
        self._remote = ray.remote(_in_worker)
        self._remote_staged = ray.remote(_in_worker_staged)
        return self

    def __exit__(self, kind, value, traceback) -> bool:
        try:
            if kind is not None:
                self._stop_running()
        finally:
            if self._started_ray:
                self._ray.shutdown()
        return False

    def _stop_running(self) -> None:
        running = list(self._running)  # a task leaves the list as it finishes
        for reference in running:
            self._ray.cancel(reference)  # KeyboardInterrupt in the task: a training checkpoints
        if running:
            self._ray.wait(running, num_returns=len(running), timeout=STOP_SECONDS)

    # -- tasks -------------------------------------------------------------------------------------

    @property
    def slots(self) -> int:
        """How many tasks of ``cpus_per_task`` CPUs (and ``gpus_per_task`` GPUs) the cluster runs at once."""
        resources = self._ray.cluster_resources()
        cpus, gpus = self.cluster.cpus_per_task, self.cluster.gpus_per_task
        slots = int(resources.get("CPU", 0) // cpus)
        if gpus:
            slots = min(slots, int(resources.get("GPU", 0) // gpus))
        if slots < 1:
            raise ConfigurationError(
                f"the Ray cluster has {resources.get('CPU', 0):g} CPU(s) and {resources.get('GPU', 0):g} GPU(s), "
                f"too few for one task of {cpus:g} CPU(s) and {gpus:g} GPU(s)"
            )
        return slots

    def submit_task(self, task: Any) -> concurrent.futures.Future:
        """Start ``task`` on the cluster; its future holds the task's own result or exception."""
        options = {"name": task.label, "num_cpus": self.cluster.cpus_per_task, "num_gpus": self.cluster.gpus_per_task,
                   "max_retries": RETRIES, "retry_exceptions": False}
        if self.cluster.storage == "driver":
            inputs = pack(Path(self.root), task.reads)
            reference = self._remote_staged.options(**options).remote(task, self.root, inputs, self.cluster.cpus_per_task)
        else:
            if self.absolute_root != self.root:
                task = task.moved(self.root, self.absolute_root)
            function, arguments = task.work
            reference = self._remote.options(**options).remote(function, arguments, self.cluster.cpus_per_task)
        self._running.append(reference)
        future: concurrent.futures.Future = concurrent.futures.Future()
        reference.future().add_done_callback(lambda done: self._finish(reference, done, future))
        return future

    def _finish(self, reference: Any, done: concurrent.futures.Future, future: concurrent.futures.Future) -> None:
        """Hand a finished Ray task's outcome to ``future``: its own exception rather than Ray's
        wrapper (whose text is the remote traceback), and, with driver storage, its files written first."""
        self._running.remove(reference)
        error = done.exception()
        if error is not None:
            future.set_exception(getattr(error, "cause", None) or error)
            return
        result = done.result()
        if self.cluster.storage == "driver":
            result, outputs = result
            try:
                unpack(Path(self.root), outputs)
            except OSError as write_error:
                future.set_exception(write_error)
                return
        future.set_result(result)


def _require_reachable(address: str, seconds: float = 5.0) -> None:
    """A one-line error, within ``seconds``, when nothing listens at a ``host:port`` or
    ``ray://host:port`` address (Ray itself would retry for minutes before it gives up)."""
    host, separator, port = address.removeprefix("ray://").rpartition(":")
    if not separator or not port.isdigit():
        return  # "auto", or a form Ray resolves itself
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=seconds).close()
    except OSError as error:
        raise ConfigurationError(f"cannot reach the Ray cluster at {address}: {error.strerror or error}") from None


def worker_environment() -> dict[str, str]:
    """The environment of Ray's workers: mdann's worker settings (values set here win) and this
    process's XLA flags, which :func:`mdann.runtime.configure` has completed."""
    runtime.add_xla_flags()
    environment = {name: os.environ.get(name, value) for name, value in runtime.WORKER_ENVIRONMENT.items()}
    for name in ("XLA_FLAGS", runtime.CACHE_ENVIRONMENT_VARIABLE):
        if name in os.environ:
            environment[name] = os.environ[name]
    return environment


__all__ = ["RETRIES", "STORAGES", "RayCluster", "RayExecutor", "claimed_cores", "pack", "unpack", "worker_environment"]
