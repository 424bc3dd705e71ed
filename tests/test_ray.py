"""`mdann reproduce --executor ray` on a real local Ray head node: the local pool's results, both
storages, a worker killed mid-training, an interrupted driver."""

from __future__ import annotations

import concurrent.futures
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

# Starting Ray's processes from a process where JAX runs warns of fork(); they are fork+exec, which is safe.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")

ray = pytest.importorskip("ray", reason="the Ray executor's tests need `pip install 'mdann[ray]'` (make test installs it)")

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

from mdann.checkpoint import CHECKPOINT, load_model, read_checkpoint_header  # noqa: E402
from mdann.cli import main  # noqa: E402
from mdann.errors import ConfigurationError  # noqa: E402
from mdann.ray_executor import RayCluster, RayExecutor  # noqa: E402
from mdann.reproduce import EXPERIMENTS, TrainingTask, preset, reproduce  # noqa: E402
from mdann.rollout import Integrator  # noqa: E402
from mdann.runs import Layout  # noqa: E402
from mdann.workers import run_tasks  # noqa: E402

(SETTING,) = EXPERIMENTS["table1"].settings
MODELS = ("clnn",)
# What differs between two reproductions of the same work: the clock, and the sittings' records.
TIMING_KEYS = ("seconds", "sittings", "began", "finished", "command", "created")


def without_timings(value):
    if isinstance(value, dict):
        return {key: without_timings(item) for key, item in value.items() if not any(word in key for word in TIMING_KEYS)}
    if isinstance(value, list):
        return [without_timings(item) for item in value]
    return value


def files_below(directory: Path) -> dict[str, object]:
    """Every file of a reproduction: arrays and checkpoints byte for byte, JSON files without their
    timings and with the reproduction's directory (which metrics.json names) as OUT, and of the
    logs, the report and the figures only that they are there."""
    files: dict[str, object] = {}
    for path in sorted(p for p in directory.rglob("*") if p.is_file() and p.name != ".lock"):
        name = path.relative_to(directory).as_posix()
        if path.suffix == ".json":
            files[name] = without_timings(json.loads(path.read_text().replace(str(directory), "OUT")))
        elif path.suffix in (".npz", ".eqx"):
            files[name] = path.read_bytes()
        else:
            files[name] = "present"
    return files


@pytest.fixture(scope="module")
def local_reproduction(tmp_path_factory) -> Path:
    """Table 1 at the smoke preset (CLNN) on the local pool: the reference."""
    out = tmp_path_factory.mktemp("local") / "table1"
    assert main(["reproduce", "table1", "--preset", "smoke", "--models", ",".join(MODELS), "--out", str(out), "--json"]) == 0
    return out


def test_ray_on_shared_storage_gives_the_local_pools_results_and_a_rerun_skips_them(local_reproduction, tmp_path, capsys):
    out = tmp_path / "table1"
    arguments = ["reproduce", "table1", "--preset", "smoke", "--models", ",".join(MODELS), "--out", str(out), "--executor", "ray"]
    assert main([*arguments, "--json"]) == 0
    err = capsys.readouterr().err
    assert "Ray task(s) at a time on a local Ray head node (shared storage)" in err
    assert all(f"done: {SETTING.key} · {model}" in err for model in MODELS)
    local = json.loads((local_reproduction / "results.json").read_text())
    remote = json.loads((out / "results.json").read_text())
    assert without_timings(remote) == without_timings(local)
    assert files_below(out) == files_below(local_reproduction)  # datasets, checkpoints, metrics, curves: byte for byte

    checkpoints = {model: (Layout(out).run(SETTING, model) / CHECKPOINT).stat().st_mtime_ns for model in MODELS}
    assert main(arguments) == 0  # a second sitting finds everything done
    assert {model: (Layout(out).run(SETTING, model) / CHECKPOINT).stat().st_mtime_ns for model in MODELS} == checkpoints
    assert len(json.loads((out / "reproduce.json").read_text())["sittings"]) == 2
    assert not ray.is_initialized()  # the head node started for the run was stopped


def test_bad_ray_arguments_are_one_line_errors(tmp_path, capsys):
    """(Before the tests that share one Ray head: a Ray already running in the process is used as it is.)"""
    with pytest.raises(ConfigurationError, match="unknown storage"):
        RayCluster(storage="nfs")
    with pytest.raises(ConfigurationError, match="positive number of CPUs"):
        RayCluster(cpus_per_task=0)
    assert main(["reproduce", "table1", "--preset", "smoke", "--out", str(tmp_path / "o"), "--storage", "driver"]) == 2
    assert "need --executor ray" in capsys.readouterr().err
    status = main(["reproduce", "table1", "--preset", "smoke", "--out", str(tmp_path / "o"), "--executor", "ray", "--cpus-per-task", "64"])
    error = capsys.readouterr().err.strip()
    assert status == 2 and "too few for one task of 64 CPU(s)" in error and "\n" not in error
    import socket

    with socket.socket() as listener:  # a port nothing listens on once closed
        listener.bind(("127.0.0.1", 0))
        port = listener.getsockname()[1]
    status = main(["reproduce", "table1", "--preset", "smoke", "--out", str(tmp_path / "o"), "--executor", "ray", "--address", f"127.0.0.1:{port}"])
    error = capsys.readouterr().err.strip()
    assert status == 2 and error.startswith(f"mdann: error: cannot reach the Ray cluster at 127.0.0.1:{port}") and "\n" not in error


@pytest.fixture(scope="module")
def ray_head():
    """One local Ray head node for the tests below (the executor uses a Ray it finds initialized)."""
    from mdann.ray_executor import worker_environment

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": worker_environment()})
    yield
    ray.shutdown()


def test_ray_without_shared_storage_brings_every_file_back_to_the_driver(local_reproduction, ray_head, tmp_path):
    out = tmp_path / "table1"
    reproduce(["table1"], "smoke", out, models=list(MODELS), say=lambda line: None, cluster=RayCluster(storage="driver"))
    local = json.loads((local_reproduction / "results.json").read_text())
    assert without_timings(json.loads((out / "results.json").read_text())) == without_timings(local)
    assert files_below(out) == files_below(local_reproduction)
    # the tasks ran in scratch directories of their own: what they wrote arrived here, and only here
    assert (Layout(out).run(SETTING, "clnn") / "history.jsonl").read_text().count("\n") == preset("smoke").steps // 10


# --------------------------------------------------------------------------------------------------
# Faults: a worker that dies, a driver that is interrupted


STEPS, BATCH = 600, 10  # a checkpoint every 150 steps (reproduce's rule: a quarter of the steps)


@pytest.fixture(scope="module")
def prepared(local_reproduction):
    """The smoke dataset of Table 1 and the training integrator chosen for it (by the local run)."""
    data = Layout(local_reproduction).data(SETTING)
    record = json.loads(Layout(local_reproduction).integrator_record(SETTING).read_text())
    return data, Integrator.from_json(record["integrator"]), tuple(record["floor"].items())


def training(prepared, run: Path) -> TrainingTask:
    data, integrator, floor = prepared
    return TrainingTask(SETTING, "clnn", str(data), str(run), STEPS, BATCH, 0, integrator, evaluations=(), floor=floor)


def run_on_ray(tasks, *, tick=None) -> list[concurrent.futures.Future]:
    """Run ``tasks`` through the scheduler on the local Ray head node; their futures, in order of finishing."""
    futures = []
    with RayExecutor(RayCluster(), tasks[0].run) as executor:
        run_tasks(executor, tasks, 1, lambda task, future: futures.append(future) or [], tick=tick, poll_seconds=0.05)
    return futures


def weights(run: Path) -> list[np.ndarray]:
    model, _ = load_model(run)
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def checkpointed_step(run: Path) -> int:
    path = run / CHECKPOINT
    return read_checkpoint_header(path)["step"] if path.exists() else 0


def history(run: Path) -> tuple[list[int], int]:
    """The steps of a run's history and how many sittings (starts of a training) it records."""
    records = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()]
    return [record["step"] for record in records], sum(bool(record.get("sitting_start")) for record in records)


@pytest.fixture(scope="module")
def uninterrupted(prepared, ray_head, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("ray-runs") / "uninterrupted"
    (future,) = run_on_ray([training(prepared, run)])
    assert future.result()["trained"]
    return run


def worker_of(label: str) -> int:
    """The pid of the Ray worker running the task named ``label`` (Ray titles it ``ray::<name>``)."""
    lines = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True, check=True).stdout.splitlines()
    (pid,) = [int(line.split(maxsplit=1)[0]) for line in lines if line.split(maxsplit=1)[1:] == [f"ray::{label}"]]
    return pid


def test_a_training_whose_worker_dies_is_retried_and_resumes_from_its_checkpoint(prepared, uninterrupted, tmp_path):
    run = tmp_path / "killed"
    task = training(prepared, run)
    killed: list[int] = []

    def kill_after_the_first_checkpoint() -> None:
        while not killed:
            step = checkpointed_step(run)
            if 0 < step < STEPS:
                killed.append(step)
                os.kill(worker_of(task.label), signal.SIGKILL)
            time.sleep(0.01)

    killer = threading.Thread(target=kill_after_the_first_checkpoint, daemon=True)
    killer.start()
    (future,) = run_on_ray([task])
    assert future.result()["trained"] and killed, "the worker was not killed mid-training"
    steps, sittings = history(run)
    assert steps == list(range(10, STEPS + 1, 10)) and sittings == 2  # the retry went on from the checkpoint ...
    assert all(np.array_equal(a, b) for a, b in zip(weights(run), weights(uninterrupted), strict=True))  # ... to the same weights


def test_an_interrupted_driver_checkpoints_its_trainings_and_a_restart_resumes_them(prepared, uninterrupted, tmp_path):
    run = tmp_path / "interrupted"
    task = training(prepared, run)

    def interrupt_after_the_first_checkpoint() -> None:
        if checkpointed_step(run) > 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_on_ray([task], tick=interrupt_after_the_first_checkpoint)
    stopped = checkpointed_step(run)
    assert 0 < stopped < STEPS
    assert f"interrupted: step {stopped} checkpointed" in (run / "train.log").read_text()  # the cancelled task saved itself
    (future,) = run_on_ray([task])
    assert future.result()["trained"]
    steps, sittings = history(run)
    assert steps == list(range(10, STEPS + 1, 10)) and sittings == 2  # continued, not restarted
    assert all(np.array_equal(a, b) for a, b in zip(weights(run), weights(uninterrupted), strict=True))


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_tasks_of_one_node_are_pinned_to_cores_no_other_task_holds():
    """claimed_cores in two processes: each gets a core of its own, and gives the process's cores back."""
    import sys

    from mdann.ray_executor import claimed_cores

    everything = os.sched_getaffinity(0)
    child = (  # another worker of the node: all its cores to start with (not the affinity it inherits from here)
        f"import os; os.sched_setaffinity(0, {sorted(everything)}); from mdann.ray_executor import claimed_cores\n"
        "with claimed_cores({}) as c: print(list(c), sorted(os.sched_getaffinity(0)))"
    )
    with claimed_cores(1) as mine:
        assert len(mine) == 1 and os.sched_getaffinity(0) == set(mine)
        other = subprocess.run([sys.executable, "-c", child.format(1)], capture_output=True, text=True, check=True).stdout.split("] ")
        theirs = json.loads(other[0] + "]")
        assert len(theirs) == 1 and theirs != list(mine) and json.loads(other[1]) == theirs
        whole = subprocess.run([sys.executable, "-c", child.format(len(everything))], capture_output=True, text=True, check=True).stdout
        assert whole.startswith("[] ")  # a task asking for every core is not pinned
    assert os.sched_getaffinity(0) == everything
