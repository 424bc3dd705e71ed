"""Reliability at the command line: bad input is one line and exit 2, nothing on disk is damaged,
interrupted runs resume bit for bit, the same command gives the same metrics."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pytest

from mdann import _io
from mdann.cli import main
from mdann.errors import MdannError
from mdann.checkpoint import CHECKPOINT, load_run, read_checkpoint_header

NODE = ["--option", "width=8", "--batch", "4", "--integrator", "rk4", "--log-every", "1"]


def run(capsys, *arguments):
    code = main([str(a) for a in arguments])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(code: int, stderr: str, message: str) -> None:
    assert code == 2, stderr
    assert stderr.startswith("mdann: error: ") and stderr.count("\n") == 1 and message in stderr, stderr
    assert "Traceback" not in stderr


def mdann_command() -> list[str]:
    executable = Path(sys.executable).with_name("mdann")
    return [str(executable)] if executable.exists() else [shutil.which("mdann") or "mdann"]


def snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def rehashed_copy(source: Path, target: Path, split: str, **arrays) -> Path:
    """A copy of a dataset with some arrays of ``split`` replaced and its hash updated, so that only
    the content checks can catch the change."""
    shutil.copytree(source, target)
    with np.load(target / f"{split}.npz") as archive:
        content = {name: archive[name] for name in archive.files}
    content.update(arrays)
    payload = _io.npz_bytes(content)
    (target / f"{split}.npz").write_bytes(payload)
    sidecar = json.loads((target / "dataset.json").read_text())
    sidecar["splits"][split]["sha256"] = _io.sha256_hex(payload)
    (target / "dataset.json").write_text(json.dumps(sidecar))
    return target


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["simulate", "coupled-pendulum", "--out", "x", "--param", "k=0"], "must be positive"),
        (["simulate", "coupled-pendulum", "--out", "x", "--param", "k=inf"], "k must be positive and finite, got [inf]"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "m2=nan"], "positive and finite"),
        (["simulate", "double-pendulum", "--out", "x", "--t-train", "-1"], "--t-train: must be positive"),
        (["train", "node", "--data", "x", "--out", "r", "--batch", "0"], "--batch: must be positive"),
        (["train", "node", "--data", "x", "--out", "r", "--lr", "nan"], "--lr"),
        (["reproduce", "table9", "--out", "x"], "unknown experiment"),
        (["reproduce", "table1", "--preset", "huge", "--out", "x"], "unknown preset 'huge'"),
        (["mast", "--units", "0"], "--units: must be"),
        (["mast", "--units", "5", "--dt", "0"], "--dt: must be positive"),
        (["mast", "--units", "5", "--dt", "1e-9"], "the deployment (22,338,344,142 samples of 72 coordinates) would need about"),
        (["mast", "--units", "3000"], "samples of 36012 coordinates) would need about"),
        (["simulate", "double-pendulum", "--out", "x", "--n-train", "100000000"], "the dataset (50,100,150,100 samples) would need"),
    ],
)
def test_bad_values_are_one_line_errors(tmp_path, capsys, monkeypatch, arguments, message):
    monkeypatch.chdir(tmp_path)
    code, stdout, stderr = run(capsys, *arguments)
    assert_one_line_error(code, stderr, message)
    assert stdout == "" and list(tmp_path.iterdir()) == []


def _damage(kind: str, source: Path, target: Path) -> Path:
    if kind == "empty":
        target.mkdir()
    elif kind == "truncated":
        shutil.copytree(source, target)
        data = (target / "train.npz").read_bytes()
        (target / "train.npz").write_bytes(data[: len(data) // 3])
    elif kind == "not-a-dataset":
        target.mkdir()
        (target / "dataset.json").write_text(json.dumps({"results": [1, 2, 3]}))
    elif kind == "a-file":
        target.write_text("q, v\n")
    elif kind == "nan":
        with np.load(source / "train.npz") as archive:
            q = archive["q"].copy()
        q[0, 3, 1, 0] = np.nan
        rehashed_copy(source, target, "train", q=q)
    elif kind == "inf":
        with np.load(source / "test.npz") as archive:
            v = archive["v"].copy()
        v[1, 2, 0, 1] = np.inf
        rehashed_copy(source, target, "test", v=v)
    elif kind == "sidecar-disagrees":
        shutil.copytree(source, target)
        sidecar = json.loads((target / "dataset.json").read_text())
        sidecar["config"]["n_train"] += 1
        (target / "dataset.json").write_text(json.dumps(sidecar))
    return target


@pytest.mark.parametrize(
    "kind, message",
    [
        ("empty", "dataset.json is missing"),
        ("truncated", "train.npz does not match its sidecar"),
        ("not-a-dataset", "not an mdann dataset"),
        ("a-file", "no dataset directory"),
        ("nan", "'q' contains NaN"),
        ("inf", "'v' contains"),
        ("sidecar-disagrees", "the sidecar's config says n_train"),
    ],
)
def test_damaged_datasets_are_refused_by_train_and_evaluate(tiny_datasets, tmp_path, capsys, kind, message):
    source, _ = tiny_datasets["coupled"]
    damaged = _damage(kind, source, tmp_path / "data")
    before = snapshot(damaged) if damaged.is_dir() else damaged.read_bytes()
    code, _, stderr = run(capsys, "train", "node", "--data", damaged, "--out", tmp_path / "run", *NODE, "--steps", "1")
    assert_one_line_error(code, stderr, message)
    assert not (tmp_path / "run").exists()
    code, _, stderr = run(capsys, "evaluate", tmp_path / "run", "--data", damaged)
    assert code == 2
    assert (snapshot(damaged) if damaged.is_dir() else damaged.read_bytes()) == before


@pytest.fixture(scope="module")
def finished_run(tiny_datasets, tmp_path_factory):
    """A finished 3-step NODE run on the double pendulum."""
    data, _ = tiny_datasets["double"]
    out = tmp_path_factory.mktemp("finished") / "run"
    assert main(["train", "node", "--data", str(data), "--out", str(out), *NODE, "--steps", "3"]) == 0
    return out


def test_runs_and_checkpoints_misused_are_refused(tiny_datasets, finished_run, tmp_path, capsys):
    double, _ = tiny_datasets["double"]
    coupled, _ = tiny_datasets["coupled"]
    before = snapshot(finished_run)

    code, _, stderr = run(capsys, "train", "node", "--data", double, "--out", finished_run, *NODE, "--steps", "3", "--resume")
    assert_one_line_error(code, stderr, "already finished (3 of 3 steps)")
    code, _, stderr = run(capsys, "train", "node", "--data", double, "--out", finished_run, *NODE, "--steps", "6")
    assert_one_line_error(code, stderr, "already holds a run; pass --resume")
    code, _, stderr = run(capsys, "train", "node", "--data", double, "--out", finished_run, *NODE, "--steps", "6", "--lr", "1e-4", "--resume")
    assert_one_line_error(code, stderr, "different options")
    code, _, stderr = run(capsys, "train", "node", "--data", coupled, "--out", finished_run, *NODE, "--steps", "3", "--resume")
    assert_one_line_error(code, stderr, "different dataset")
    code, _, stderr = run(capsys, "evaluate", finished_run, "--data", coupled)
    assert_one_line_error(code, stderr, "was trained on double-pendulum")
    assert snapshot(finished_run) == before  # nothing the refusals touched

    copies = {}
    for name in ("truncated", "wrong-version", "wrong-model"):
        copies[name] = tmp_path / name
        shutil.copytree(finished_run, copies[name])
    data = (finished_run / CHECKPOINT).read_bytes()
    (copies["truncated"] / CHECKPOINT).write_bytes(data[: len(data) - 200])
    header, _, leaves = data.partition(b"\n")
    header = json.loads(header)
    (copies["wrong-version"] / CHECKPOINT).write_bytes(json.dumps({**header, "format_version": 99}).encode() + b"\n" + leaves)
    wider = {**header, "config": {**header["config"], "options": {"width": 16}}}
    (copies["wrong-model"] / CHECKPOINT).write_bytes(json.dumps(wider).encode() + b"\n" + leaves)
    for name, message in (("truncated", "is corrupt: its contents do not match the SHA-256"), ("wrong-version", "checkpoint format 99"),
                          ("wrong-model", "does not belong to the run")):
        code, _, stderr = run(capsys, "evaluate", copies[name], "--data", double)
        assert_one_line_error(code, stderr, message)
    (copies["truncated"] / CHECKPOINT).write_bytes(b"")
    code, _, stderr = run(capsys, "evaluate", copies["truncated"], "--data", double)
    assert_one_line_error(code, stderr, "not an mdann checkpoint")


def test_unusable_output_directories_are_refused(tiny_datasets, tmp_path, capsys):
    data, _ = tiny_datasets["coupled"]
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me")
    code, _, stderr = run(capsys, "train", "node", "--data", data, "--out", a_file / "run", *NODE, "--steps", "1")
    assert_one_line_error(code, stderr, "cannot create the run directory")
    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", a_file, "--n-train", "1", "--n-test", "1")
    assert_one_line_error(code, stderr, "exists and is not a directory")
    assert a_file.read_text() == "keep me"
    if _mkdir_refused(Path("/sys/mdann-test")):  # a place even root cannot write (Linux)
        code, _, stderr = run(capsys, "train", "node", "--data", data, "--out", "/sys/mdann-test/run", *NODE, "--steps", "1")
        assert_one_line_error(code, stderr, "cannot create the run directory /sys/mdann-test/run")


def _mkdir_refused(path: Path) -> bool:
    try:
        path.mkdir()
    except OSError:
        return True
    path.rmdir()
    return False


def test_a_directory_in_use_is_refused_and_a_stale_lock_taken_over(tiny_datasets, tmp_path, capsys):
    data, _ = tiny_datasets["coupled"]
    out = tmp_path / "run"
    out.mkdir()
    (out / _io.LOCK_FILE).write_text(str(os.getpid()))  # a live process holds it
    code, _, stderr = run(capsys, "train", "node", "--data", data, "--out", out, *NODE, "--steps", "1")
    assert_one_line_error(code, stderr, f"in use by another mdann process (pid {os.getpid()})")  # a bare pid: an earlier version's lock
    assert not (out / CHECKPOINT).exists()

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / _io.LOCK_FILE).write_text(str(dead.pid))  # its holder is gone
    code, _, _ = run(capsys, "train", "node", "--data", data, "--out", out, *NODE, "--steps", "1")
    assert code == 0 and (out / CHECKPOINT).exists() and not (out / _io.LOCK_FILE).exists()

    other = tmp_path / "other-host"
    other.mkdir()
    (other / _io.LOCK_FILE).write_text(json.dumps({"host": "elsewhere.example", "pid": 4242}))  # a live heartbeat: just written
    code, _, stderr = run(capsys, "train", "node", "--data", data, "--out", other, *NODE, "--steps", "1")
    assert_one_line_error(code, stderr, "is in use by mdann process 4242 on host elsewhere.example (its heartbeat 0 s ago)")
    past = time.time() - 3600
    os.utime(other / _io.LOCK_FILE, (past, past))  # its heartbeat stopped an hour ago
    code, _, stderr = run(capsys, "train", "node", "--data", data, "--out", other, *NODE, "--steps", "1")
    assert code == 0 and (other / CHECKPOINT).exists() and not (other / _io.LOCK_FILE).exists()
    assert "taking over the lock of" in stderr and "from process 4242 on host elsewhere.example: no heartbeat for 3600 s" in stderr

    dataset_dir = tmp_path / "dataset"
    dataset_dir.mkdir()
    (dataset_dir / _io.LOCK_FILE).write_text(str(os.getpid()))
    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", dataset_dir, "--n-train", "1", "--n-test", "1")
    assert_one_line_error(code, stderr, "in use by another mdann process")


def _train_command(data: Path, out: Path, steps: int) -> list[str]:
    return ["train", "node", "--data", str(data), "--out", str(out), "--steps", str(steps), "--batch", "4",
            "--option", "width=16", "--integrator", "rk4", "--checkpoint-every", "10", "--log-every", "1"]


def _wait_for_checkpoint(path: Path, process: subprocess.Popen, at_least: int, timeout: float = 120.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        try:
            step = read_checkpoint_header(path)["step"]
        except Exception:  # not written yet
            step = 0
        if step >= at_least:
            return step
        time.sleep(0.02)
    raise AssertionError(f"no checkpoint at step >= {at_least} (exit code {process.poll()})")


def _leaves(model):
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def test_kill_9_then_resume_ends_bit_identical_and_ctrl_c_checkpoints(tiny_datasets, tmp_path):
    data, dataset = tiny_datasets["coupled"]
    steps = 150
    straight = tmp_path / "straight"
    subprocess.run(mdann_command() + _train_command(data, straight, steps), check=True, capture_output=True)

    killed = tmp_path / "killed"
    process = subprocess.Popen(mdann_command() + _train_command(data, killed, steps), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    reached = _wait_for_checkpoint(killed / CHECKPOINT, process, at_least=10)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert reached < steps and read_checkpoint_header(killed / CHECKPOINT)["step"] < steps
    resumed = subprocess.run(mdann_command() + _train_command(data, killed, steps) + ["--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming node from step" in resumed.stderr

    model_straight, header_straight = load_run(straight, dataset)
    model_killed, header_killed = load_run(killed, dataset)
    assert header_killed["step"] == header_straight["step"] == steps
    for a, b in zip(_leaves(model_straight), _leaves(model_killed)):
        np.testing.assert_array_equal(a, b)
    losses = lambda run: [json.loads(line)["loss"] for line in (run / "history.jsonl").read_text().splitlines()]  # noqa: E731
    assert losses(killed) == losses(straight)

    interrupted = tmp_path / "interrupted"
    process = subprocess.Popen(mdann_command() + _train_command(data, interrupted, steps), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_checkpoint(interrupted / CHECKPOINT, process, at_least=10)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130 and "Traceback" not in stderr
    step = read_checkpoint_header(interrupted / CHECKPOINT)["step"]
    assert f"interrupted: step {step} checkpointed" in stderr and "continue with --resume" in stderr
    assert 10 <= step < steps and not (interrupted / _io.LOCK_FILE).exists()


def test_the_same_command_gives_identical_metrics(tiny_datasets, tmp_path, monkeypatch, capsys):
    """Run twice from two fresh directories (the kill -9 test above shows the same across processes)."""
    data, _ = tiny_datasets["double"]
    outputs = []
    for attempt in ("first", "second"):
        (tmp_path / attempt).mkdir()
        monkeypatch.chdir(tmp_path / attempt)
        assert run(capsys, *_train_command(data, Path("run"), 4))[0] == 0
        assert run(capsys, "evaluate", "run", "--data", data)[0] == 0
        outputs.append((Path("run/metrics.json").read_bytes(), Path("run", CHECKPOINT).read_bytes()))
    assert outputs[0][0] == outputs[1][0]
    assert outputs[0][1] == outputs[1][1]
    assert json.loads(outputs[0][0])["mse_q"]["mean"] > 0


_LONG_REPRODUCTION = """
import sys
from mdann import reproduce
reproduce.PRESETS["long"] = reproduce.Preset("long", "a reproduction that runs until stopped", 10, 5, 1_000_000, batch=20)
from mdann.cli import main
from mdann.errors import MdannError
sys.exit(main(["reproduce", "table1", "--preset", "long", "--out", sys.argv[1], "--models", "node"]))
"""


def _running_workers(parent: int | None = None, among: list[int] | None = None) -> list[int]:
    """Pool worker processes (children of ``parent``, or those of ``among``) that are alive (not zombies)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or (among is not None and int(entry.name) not in among):
            continue
        try:
            state, ppid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:2]
            command = (entry / "cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        if state != "Z" and b"spawn_main" in command and (parent is None or int(ppid) == parent):
            found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigterm_to_a_reproduction_checkpoints_and_stops_every_worker(tmp_path):
    """A stop sent to the main process only (a scheduler's kill) reaches the workers: the running
    training checkpoints and stops, and no worker process is left running."""
    out = tmp_path / "long"
    process = subprocess.Popen([sys.executable, "-c", _LONG_REPRODUCTION, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    try:
        run = out / "runs" / "coupled-pendulum" / "node"
        logged = lambda: (run / "history.jsonl").exists() and (run / "history.jsonl").read_text().count("\n") >= 1  # noqa: E731
        deadline = time.monotonic() + 240
        while not logged() and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.2)
        assert logged(), "no training step was logged"
        workers = _running_workers(parent=process.pid)
        assert workers
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:  # a failed check must not leave a million-step reproduction running
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 130 and "Traceback" not in stderr, stderr[-2000:]
    step = read_checkpoint_header(run / CHECKPOINT)["step"]
    assert 0 < step < 1_000_000
    assert f"interrupted: step {step} checkpointed" in (run / "train.log").read_text()
    time.sleep(1.0)
    assert _running_workers(among=workers) == []
    assert not (out / _io.LOCK_FILE).exists()


def test_a_flipped_byte_or_another_runs_checkpoint_is_refused(tiny_datasets, finished_run, tmp_path, capsys):
    """Checkpoints carry the SHA-256 of their contents; a checkpoint whose method or options differ
    from the run.json beside it (copied in from another run) is not evaluated under this run's name."""
    double, _ = tiny_datasets["double"]
    flipped = tmp_path / "flipped"
    shutil.copytree(finished_run, flipped)
    data = bytearray((flipped / CHECKPOINT).read_bytes())
    middle = data.index(b"\n") + (len(data) - data.index(b"\n")) // 2
    data[middle] ^= 0x01
    (flipped / CHECKPOINT).write_bytes(bytes(data))
    code, _, stderr = run(capsys, "evaluate", flipped, "--data", double)
    assert_one_line_error(code, stderr, "is corrupt")

    other = tmp_path / "other"
    assert main(["train", "clnn", "--data", str(double), "--out", str(other), *NODE, "--steps", "2"]) == 0
    capsys.readouterr()
    swapped = tmp_path / "swapped"
    shutil.copytree(finished_run, swapped)
    shutil.copy(other / CHECKPOINT, swapped / CHECKPOINT)
    code, _, stderr = run(capsys, "evaluate", swapped, "--data", double)
    assert_one_line_error(code, stderr, "does not belong to the run in")
    assert "model 'clnn' against 'node'" in stderr


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--option", "width=-3"], "width=-3 is out of range; choose 1 to 16384"),
        (["--option", "depth=0"], "depth=0 is out of range"),
        (["--option", "foo=1"], "unknown parameter 'foo'"),
        (["--option", "width=abc"], "is not an integer"),
        (["--window", "10000"], "too few for windows of 10000"),
        (["--batch", "100000"], "a batch of 100000 windows is more than the 16 windows of 5 samples"),
        (["--option", "width=16384", "--max-memory", "1M"], "would need about"),
    ],
)
def test_a_refused_training_writes_nothing(tiny_datasets, tmp_path, capsys, arguments, message):
    coupled, _ = tiny_datasets["coupled"]
    code, stdout, stderr = run(capsys, "train", "clnn", "--data", coupled, "--out", tmp_path / "run", "--steps", "2", *arguments)
    assert_one_line_error(code, stderr, message)
    assert stdout == "" and not (tmp_path / "run").exists()


def test_a_dataset_larger_than_the_memory_limit_is_refused_before_it_starts(tmp_path, capsys, monkeypatch):
    """The estimate (mdann.data.dataset_bytes) is checked before anything is solved or written: a
    billion-sample request and a modest one under a 1 KiB limit are refused, and nothing is left."""
    from mdann.data import DatasetConfig, dataset_bytes
    from mdann.systems import DoublePendulum

    monkeypatch.delenv("MDANN_MAX_MEMORY", raising=False)
    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", tmp_path / "x", "--dt", "1e-9", "--n-train", "1", "--n-test", "1", "--t-test", "1")
    assert_one_line_error(code, stderr, "the dataset (6,000,000,002 samples) would need about")
    assert "half the memory available now" in stderr and not (tmp_path / "x").exists()
    small = ["simulate", "double-pendulum", "--out", tmp_path / "y", "--n-train", "2", "--n-test", "2", "--t-train", "0.1", "--t-test", "0.1"]
    code, _, stderr = run(capsys, *small, "--max-memory", "1K")
    assert_one_line_error(code, stderr, "more than the 1.0 KiB allowed (--max-memory)")
    assert not (tmp_path / "y").exists()
    estimate = dataset_bytes(DoublePendulum(), DatasetConfig(n_train=2, n_test=2, t_train=0.1, t_test=0.1))
    arrays = 4 * 11 * 8 * (2 * 2 * 2 + 1 + 2 * 2)  # 4 trajectories of 11 samples: q, v, energy, two residuals
    assert arrays <= estimate <= 10 * arrays
    monkeypatch.setenv("MDANN_MAX_MEMORY", "1K")
    code, _, stderr = run(capsys, *small)
    assert_one_line_error(code, stderr, "($MDANN_MAX_MEMORY)")
    code, _, _ = run(capsys, *small, "--max-memory", "64M")
    assert code == 0 and (tmp_path / "y" / "dataset.json").exists()


def test_compiled_memory_counts_the_residuals_a_reverse_pass_keeps():
    """XLA's count, the instrument of the training-step check, against an analytic one: the gradient
    of a 200-step scan keeps each step's two (B, 256) activations, 200 × B × 256 × 4 × 2 bytes."""
    import equinox as eqx
    import jax.numpy as jnp

    from mdann.train import compiled_memory

    def loss(w, x):
        def body(x, _):
            return jnp.tanh(jnp.tanh(x @ w) @ w.T) + x, None

        return jnp.sum(jax.lax.scan(body, x, None, length=200)[0] ** 2)

    gradient = eqx.filter_jit(jax.grad(loss))
    w = jnp.full((64, 256), 0.01, jnp.float32)
    for rows in (100, 400):
        residuals = 200 * rows * 256 * 4 * 2
        assert residuals <= compiled_memory(gradient, w, jnp.ones((rows, 64), jnp.float32)) <= 1.5 * residuals


def test_a_training_step_beyond_the_memory_limit_is_refused_before_it_writes_anything(tiny_datasets, tmp_path, capsys, monkeypatch):
    """The step's working memory (XLA's buffers for the batch's solve and its reverse pass) is checked
    once its integrator is known and before anything is written: it grows with the batch, and a
    limit above the parameters' memory but below the step's is refused in one line, leaving no
    directory."""
    from mdann import train as training
    from mdann.config import TrainConfig

    coupled, dataset = tiny_datasets["coupled"]
    estimates = []
    measure = training.step_working_memory
    monkeypatch.setattr(training, "step_working_memory", lambda step, args: estimates.append(measure(step, args)) or estimates[-1])
    for batch in (4, 8, 16):
        config = TrainConfig(model="clnn", steps=1, batch=batch, integrator="rk4", substeps=32)
        training.train(dataset, config, tmp_path / f"batch-{batch}", report=lambda line: None, progress=False)
    growth = np.diff(estimates)
    assert growth[0] > 0 and abs(growth[1] / growth[0] - 2) < 0.2  # linear in the batch

    parameters = 5 * 4 * 134_412  # OPTIMIZER_COPIES float32 copies of clnn's parameters: 2.6 MiB
    assert parameters < 3.5 * 2**20 < estimates[-1]
    code, stdout, stderr = run(capsys, "train", "clnn", "--data", coupled, "--out", tmp_path / "run", "--steps", "2", "--batch", "16",
                               "--integrator", "rk4", "--substeps", "32", "--max-memory", "3.5M")
    *printed, error = stderr.splitlines()  # the integrator's floor is measured (and printed) first: the step depends on it
    assert code == 2 and "Traceback" not in stderr and printed[0].startswith("integrator floor") and len(printed) == 2
    assert error.startswith("mdann: error: a training step of clnn (16 windows of 5 samples, rk4 ×32 substeps) would need about")
    assert not (tmp_path / "run").exists()


def test_a_held_lock_records_its_host_and_pid_and_keeps_its_heartbeat(tmp_path):
    """While held, the lock names this host and process and its modification time is refreshed (here
    every 0.05 s); a second holder in the same process is refused; leaving removes it."""
    import socket

    lock = _io.DirectoryLock(tmp_path, heartbeat=0.05)
    with lock:
        path = tmp_path / _io.LOCK_FILE
        assert json.loads(path.read_text()) == {"host": socket.gethostname(), "pid": os.getpid()}
        past = time.time() - 3600
        os.utime(path, (past, past))
        time.sleep(0.3)
        assert time.time() - path.stat().st_mtime < 5
        with pytest.raises(MdannError, match=rf"in use by another mdann process \(pid {os.getpid()}\)"):
            with _io.DirectoryLock(tmp_path):
                pass
    assert not path.exists()


def test_a_lock_whose_holder_was_killed_but_not_yet_collected_is_taken_over(tmp_path):
    """A holder killed with SIGKILL is a zombie until its parent waits for it (a Ray worker, killed,
    and its task retried at once); its lock holds nothing and the next process takes it."""
    import signal
    import socket
    import subprocess

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / _io.LOCK_FILE).write_text(json.dumps({"host": socket.gethostname(), "pid": child.pid}))
        with pytest.raises(MdannError, match=rf"in use by another mdann process \(pid {child.pid}\)"):
            with _io.DirectoryLock(tmp_path):
                pass
        os.kill(child.pid, signal.SIGKILL)
        deadline = time.time() + 10
        while Path(f"/proc/{child.pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z" and time.time() < deadline:
            time.sleep(0.01)
        os.kill(child.pid, 0)  # not collected yet: the pid still answers
        with _io.DirectoryLock(tmp_path):
            assert json.loads((tmp_path / _io.LOCK_FILE).read_text())["pid"] == os.getpid()
    finally:
        child.kill()
        child.wait()
