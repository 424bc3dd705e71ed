"""Independent tasks on a pool of workers, without knowing what the tasks are.

A task is any object with the few attributes of :class:`Task` (its function and picklable
arguments, a label, a rank and an estimated cost, the kind of compiled programs it builds, and
whether other tasks wait for it). :func:`run_tasks` hands tasks, one per worker slot at a time, to any
``concurrent.futures.Executor``-like backend (anything with ``submit(function, *arguments)``
returning a future), or to one with ``submit_task(task)`` that reads more of the task (its
resources, the files it reads); a finished task may add new ones (a dataset adds its trainings).
The default backend is :func:`worker_pool`, local spawned processes with JAX configured that stop
with their parent; :class:`mdann.ray_executor.RayExecutor` runs the same tasks on a Ray cluster.
"""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os
import signal
from collections.abc import Callable, Hashable, Iterable, Sequence
from typing import Any, Protocol

# Seconds a worker spends tracing and lowering a kind of program the first time it meets it, even
# when XLA's compiled code comes from the persistent cache: at the smoke preset a first training
# takes 6-20 s, the next of its kind in that process 1-3 s (benchmarks/RESULTS.md). Used to keep
# short tasks of one kind on one worker.
TRACE_SECONDS = 15.0


class Task(Protocol):
    """What the scheduler reads of a task."""

    @property
    def label(self) -> str: ...  # for progress lines: "double-pendulum-m2=100 · mdann"

    @property
    def estimated_seconds(self) -> float: ...  # its cost, to run the longest first

    @property
    def rank(self) -> int: ...  # tasks of a lower rank go first, whatever their cost (a result wanted sooner)

    @property
    def program_kind(self) -> Hashable: ...  # tasks of one kind share traced programs in a worker

    @property
    def awaited(self) -> bool: ...  # other tasks wait for it (they are added when it finishes)

    @property
    def work(self) -> tuple[Callable[..., Any], tuple]: ...  # the function to run and its arguments

    # Needed only by mdann.ray_executor: to send a task's inputs where nodes share no files, and to
    # run it under another root (a scratch directory, or the absolute path of a relative one).
    @property
    def reads(self) -> tuple[str, ...]: ...  # the files and directories it reads, under its root

    def moved(self, old_root: str, new_root: str) -> Task: ...  # itself with its paths under new_root


def rebased(path: str, old_root: str, new_root: str) -> str:
    """``path``, which lies under ``old_root``, at the same place under ``new_root``."""
    relative = os.path.relpath(path, old_root)
    if relative == ".." or relative.startswith(".." + os.sep) or os.path.isabs(relative):
        raise ValueError(f"{path} is not under {old_root}")
    return os.path.join(new_root, relative)


class TaskQueue:
    """The tasks not yet started, handed out one at a time to numbered worker slots: a free slot
    takes the longest remaining task of the lowest rank (longest processing time first), counting
    :data:`TRACE_SECONDS` against a kind that another slot has already traced and this one has not,
    and leaving an awaited task of such a kind to that slot while it has anything else. Short tasks
    of one kind thus stay on one worker; long ones still run side by side. While an awaited task runs
    whose rank is below every remaining one (a dataset whose trainings go first), a free slot takes
    only awaited tasks, or waits: a task that can run for hours does not take the place of those."""

    def __init__(self, tasks: Iterable[Task], slots: int):
        self.remaining: list[Task] = []
        self.kinds_of_slot: list[set] = [set() for _ in range(slots)]
        self.awaited_rank_of_slot: dict[int, int] = {}  # the rank of the awaited task each slot runs
        self.add(tasks)

    def add(self, tasks: Iterable[Task]) -> None:
        self.remaining = sorted([*self.remaining, *tasks], key=lambda task: (task.rank, -task.estimated_seconds))

    def take(self, slot: int) -> Task | None:
        """The next task for ``slot`` (None when all have been handed out, or when it is to wait for
        the tasks that a running awaited one will add)."""
        candidates = self.remaining
        if candidates and min(self.awaited_rank_of_slot.values(), default=candidates[0].rank) < candidates[0].rank:
            candidates = [task for task in candidates if task.awaited]
        if not candidates:
            return None
        own = self.kinds_of_slot[slot]
        others = set().union(*(kinds for index, kinds in enumerate(self.kinds_of_slot) if index != slot))

        def priority(task: Task) -> float:
            if task.program_kind not in others or task.program_kind in own:
                return task.estimated_seconds
            return 0.0 if task.awaited else task.estimated_seconds - TRACE_SECONDS

        first_rank = candidates[0].rank
        task = max((t for t in candidates if t.rank == first_rank), key=priority)  # the first of equals: longest first
        self.remaining.remove(task)
        own.add(task.program_kind)
        if task.awaited:
            self.awaited_rank_of_slot[slot] = task.rank
        return task

    def release(self, slot: int) -> None:
        """``slot``'s task has finished."""
        self.awaited_rank_of_slot.pop(slot, None)


def run_tasks(
    executor: Any,
    tasks: Sequence[Task],
    slots: int,
    finished: Callable[[Task, concurrent.futures.Future], Iterable[Task]],
    *,
    tick: Callable[[], None] | None = None,
    poll_seconds: float = 2.0,
) -> None:
    """Run ``tasks`` on ``executor``, at most one per slot at a time, so that a freed slot takes the
    next (:class:`TaskQueue`). ``finished(task, future)`` is called as each task ends and returns the
    tasks it makes possible (added to the queue); an exception it raises stops the run. ``tick`` is
    called at least every ``poll_seconds`` while tasks run (a progress display)."""
    queue = TaskQueue(tasks, slots)
    running: dict[concurrent.futures.Future, tuple[Task, int]] = {}

    def submit(task: Task) -> concurrent.futures.Future:
        if hasattr(executor, "submit_task"):
            return executor.submit_task(task)
        function, arguments = task.work
        return executor.submit(function, *arguments)

    def fill_free_slots() -> None:
        busy = {slot for _, slot in running.values()}
        for slot in range(slots):
            if slot not in busy and (task := queue.take(slot)) is not None:
                running[submit(task)] = (task, slot)

    fill_free_slots()
    while running:
        done, _ = concurrent.futures.wait(running, timeout=poll_seconds, return_when=concurrent.futures.FIRST_COMPLETED)
        for future in done:
            task, slot = running.pop(future)
            queue.release(slot)
            queue.add(finished(task, future))
        fill_free_slots()
        if tick is not None:
            tick()


# --------------------------------------------------------------------------------------------------
# The local backend: spawned worker processes


def worker_cores(workers: int) -> tuple[int, ...]:
    """The cores to pin worker processes to, one each in turn: all this process may use when there
    are at least as many workers as cores, else none (a lone worker keeps XLA's threads on every core)."""
    available = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return tuple(available) if len(available) > 1 and workers >= len(available) else ()


def _worker_start(started_workers: Any, cores: tuple[int, ...]) -> None:
    """Configure JAX in a worker process; pinned to one core when ``cores`` are given, so that XLA
    sizes its thread pool to that core and the concurrent trainings do not contend for both
    (two MDANN trainings on 2 cores: 0.39 s per step each pinned, 0.43–0.45 s not)."""
    from mdann import runtime

    if cores:
        with started_workers.get_lock():
            index = started_workers.value
            started_workers.value += 1
        os.sched_setaffinity(0, {cores[index % len(cores)]})
    runtime.configure()
    _thread_lock_for_progress_bars()
    signal.signal(signal.SIGTERM, _stop_worker)
    signal.signal(signal.SIGINT, _stop_worker)


def _thread_lock_for_progress_bars() -> None:
    """Give tqdm a thread lock in this worker instead of the process lock it makes by default:
    that lock is a named semaphore, and a worker stopped by :func:`_stop_worker` leaves without
    releasing it, so the parent's resource tracker warned of "leaked semaphore objects" at
    every interrupt. A worker's progress bars are off (its parent shows one), so no other
    process needs to share the lock."""
    import threading

    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


_worker_state = {"task_running": False, "stopping": False}


def _stop_worker(signum, frame) -> None:
    """SIGTERM / SIGINT in a worker: interrupt the running task (a training checkpoints and stops,
    then the worker leaves: see :func:`worker_task`), and leave at once when idle (nothing to save).
    A later signal is ignored: when another worker leaves first, the process pool counts itself broken
    and sends SIGTERM to every worker again, which would interrupt a checkpoint being written (the
    parent still ends a worker that has not left within its wait, :meth:`WorkerPool._leave`)."""
    if _worker_state["stopping"]:
        return
    _worker_state["stopping"] = True
    if _worker_state["task_running"]:
        raise KeyboardInterrupt
    os._exit(130)


def worker_task(function: Callable[..., Any]) -> Callable[..., Any]:
    """Mark ``function`` as a task of :func:`worker_pool`'s workers: a stop signal interrupts it
    (``KeyboardInterrupt``, so that a training checkpoints) and the worker leaves when it returns."""

    @functools.wraps(function)
    def task(*args: Any) -> Any:
        if _worker_state["stopping"]:
            raise KeyboardInterrupt
        _worker_state["task_running"] = True
        try:
            return function(*args)
        finally:
            _worker_state["task_running"] = False
            if _worker_state["stopping"]:
                # The parent is leaving the pool and waits for this process to end, not for a result:
                # an interrupted worker that went back to the task queue would keep it waiting forever.
                os._exit(130)

    return task


class WorkerPool(concurrent.futures.ProcessPoolExecutor):
    """Worker processes that stop with their parent: when the block is left by an exception
    (Ctrl-C, SIGTERM), queued tasks are cancelled and every worker gets SIGTERM, so running
    trainings write their checkpoints and stop instead of the pool waiting for all of them.
    Workers started inside the block get :data:`mdann.runtime.WORKER_ENVIRONMENT` (values the user
    has set win); the parent's environment is restored when the block is left."""

    def __enter__(self):
        from mdann import runtime

        self._saved_environment = {name: os.environ.get(name) for name in runtime.WORKER_ENVIRONMENT}
        for name, value in runtime.WORKER_ENVIRONMENT.items():
            os.environ.setdefault(name, value)
        return super().__enter__()

    def __exit__(self, kind, value, traceback):
        try:
            return self._leave(kind, value, traceback)
        finally:
            for name, saved in getattr(self, "_saved_environment", {}).items():
                if saved is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = saved

    def _leave(self, kind, value, traceback):
        if kind is None:
            return super().__exit__(kind, value, traceback)
        workers = list((getattr(self, "_processes", None) or {}).values())  # no public list; shutdown clears it
        self.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            if worker.is_alive():
                worker.terminate()
        for worker in workers:
            worker.join(timeout=120)  # a training writes its checkpoint first
        for worker in workers:
            if worker.is_alive():
                worker.kill()  # never left waiting: a worker that did not stop in time is ended
                worker.join()
        return False


def worker_pool(workers: int) -> WorkerPool:
    """``workers`` spawned processes (JAX is not fork-safe) with JAX configured, each pinned to its
    own core when there is one per worker (:func:`worker_cores`)."""
    context = multiprocessing.get_context("spawn")
    pinning = (context.Value("i", 0), worker_cores(workers))
    return WorkerPool(workers, mp_context=context, initializer=_worker_start, initargs=pinning)


__all__ = ["TRACE_SECONDS", "Task", "TaskQueue", "WorkerPool", "rebased", "run_tasks", "worker_cores", "worker_pool", "worker_task"]
