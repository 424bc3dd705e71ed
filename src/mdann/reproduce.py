"""The paper's experiments in one call: datasets, trainings, evaluations, report (docs/reproduction.md).

``reproduce(["table2"], "quick", out)`` lays out ``out`` as::

    out/data/<setting>/             datasets (reused when their sidecar matches)
    out/runs/<setting>/<model>/     one training run each: checkpoint, history, metrics, curves
    out/report.md, results.json, figures/*.png

Independent trainings run in separate worker processes (two processes use both cores at full speed
each; threads do not, see benchmarks/RESULTS.md), or as tasks on a Ray cluster
(:mod:`mdann.ray_executor`). Every stage is skipped when its output is already
on disk and unfinished trainings resume from their checkpoints, so the same command run again
completes an interrupted reproduction.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mdann import _io
from mdann.catalog import METHOD_NAMES, method_model
from mdann.errors import ConfigurationError, MdannError, TasksFailedError
from mdann.experiments import (  # noqa: F401  (re-exported: the runner's public names)
    EXPERIMENTS,
    MODEL_ORDER,
    PRESETS,
    AbstractExperiment,
    MastDeployment,
    Preset,
    Setting,
    preset,
    resolve_experiments,
)
from mdann.provenance import machine, source_revision
from mdann.report import write_outputs
from mdann.runs import CARRIED_FILE, INTEGRATOR_FILE, MODEL_FILE, STATE_FILE, Layout, carried_entry, read_carried
from mdann.rollout import Dopri5, Integrator
from mdann.ray_executor import RayCluster, RayExecutor
from mdann.workers import rebased, run_tasks, worker_pool, worker_task


# Seconds per training step at batch 200: medians over whole trainings of the paper preset's three-seed
# run (results/paper/runs/*/history.jsonl, 2026-12-17/18, two trainings at once on the 2 cores of that run's
# two machines, one about 2x slower per step than the other; see the README's presets table). The double
# pendulum's are at m2 = 100; its adaptive training solver takes more steps as a model stiffens, so they
# are 3.5-7x the first steps timed in benchmarks/RESULTS.md, and MDANN at m2 = 200 took 1.5-1.8x its
# figure here. Used only to order the trainings (longest first) and to estimate the remaining time.
_STEP_SECONDS = {
    ("coupled-pendulum", "node"): 0.037,
    ("coupled-pendulum", "mechanics-nn"): 0.063,
    ("coupled-pendulum", "clnn"): 0.070,
    ("coupled-pendulum", "mdann"): 0.48,
    ("double-pendulum", "node"): 0.49,
    ("double-pendulum", "mechanics-nn"): 0.33,
    ("double-pendulum", "clnn"): 0.86,
    ("double-pendulum", "mdann"): 0.87,
}
_DATASET_SECONDS = 1e9  # a dataset's estimate: it goes before every training, which waits for it


# --------------------------------------------------------------------------------------------------
# Tasks (run in worker processes; arguments and results are plain data)


@dataclasses.dataclass(frozen=True)
class TrainingTask:
    setting: Setting
    model: str  # a method: one of the four models or an ablation arm (mdann.catalog.VARIANTS), which names its run directory
    data: str
    run: str
    steps: int
    batch: int
    seed: int  # the training's seed: a reproduction with --seeds K trains seeds 0 … K−1 as separate tasks
    integrator: Integrator
    rank: int = 0  # its place (experiment and setting, see _rank_of) and seed (_seed_rank): an earlier one's trainings start first
    evaluations: tuple[str, ...] = ("spec",)  # names of metrics.EVALUATIONS
    floor: tuple[tuple[str, Any], ...] = ()  # the integrator's floor (its items), measured when the dataset was prepared
    recorded_run: str | None = None  # the run's path in its metrics when the task was moved (see `moved`)

    @property
    def label(self) -> str:
        return f"{self.setting.key} · {self.model}" + (f" · seed {self.seed}" if self.seed else "")

    @property
    def estimated_seconds(self) -> float:
        return self.steps * self.batch / 200 * _STEP_SECONDS.get((self.setting.system, method_model(self.model)[0]), 0.5)

    @property
    def program_kind(self) -> tuple[str, str, Integrator]:
        """Trainings of one kind share their traced and compiled programs within a process (the
        settings of one system differ only in the data, not in shapes)."""
        return (self.setting.system, self.model, self.integrator)

    awaited = False

    @property
    def work(self) -> tuple[Callable[..., Any], tuple]:
        return train_and_evaluate, (self,)

    @property
    def reads(self) -> tuple[str, ...]:
        return (self.data, self.run)

    def moved(self, old_root: str, new_root: str) -> TrainingTask:
        """The task with its paths under ``new_root``; its metrics still name the run where it was."""
        return dataclasses.replace(
            self, data=rebased(self.data, old_root, new_root), run=rebased(self.run, old_root, new_root),
            recorded_run=self.recorded_run or self.run,
        )


def _dataset_config(preset: Preset, setting: Setting):
    from mdann.data import DatasetConfig

    return DatasetConfig(n_train=preset.n_train, n_test=preset.n_test, t_test=preset.t_test, noise=setting.noise)


@dataclasses.dataclass(frozen=True)
class PrepareTask:
    """Generate (or reuse) one setting's dataset and choose its training integrator; its trainings
    start when it is done, so it goes first."""

    setting: Setting
    preset: Preset
    directory: str
    batch: int
    rank: int = 0  # its first training's (see TrainingTask.rank), before which it goes by its cost
    accept_regenerated: bool = False  # arrays generated again beyond the tolerance are scored on (data.ensure_dataset)

    @property
    def label(self) -> str:
        return f"{self.setting.key} · dataset"

    @property
    def estimated_seconds(self) -> float:
        return _DATASET_SECONDS

    @property
    def program_kind(self) -> tuple[str, str]:
        return ("dataset", self.setting.system)

    awaited = True  # the setting's trainings are added when it is done

    @property
    def work(self) -> tuple[Callable[..., Any], tuple]:
        return prepare_setting, (self.setting, self.preset, self.directory, self.batch, self.accept_regenerated)

    @property
    def reads(self) -> tuple[str, ...]:
        return (self.directory,)

    def moved(self, old_root: str, new_root: str) -> PrepareTask:
        return dataclasses.replace(self, directory=rebased(self.directory, old_root, new_root))


@worker_task
def prepare_setting(setting: Setting, preset: Preset, directory: str, batch: int, accept_regenerated: bool = False) -> dict[str, Any]:
    """Generate (or reuse) the dataset of ``setting``, score the exact dynamics on it as a model is
    scored (the evaluation floor, for the report), and choose its training integrator once, by the
    integrator floor (the same for every model). All three are stored in the dataset's directory."""
    from mdann.data import ensure_dataset
    from mdann.metrics import EVALUATIONS, FLOOR_DIRECTORY, evaluation_floor
    from mdann.systems import make_system
    from mdann.train import TrainConfig
    from mdann.windows import AUTO_CANDIDATES, choose_integrator, loss_scales, make_windows

    started = time.perf_counter()
    system = make_system(setting.system, dict(setting.parameters))
    dataset, reused = ensure_dataset(system, _dataset_config(preset, setting), directory, accept_regenerated=accept_regenerated)
    for name in preset.evaluations:
        evaluation_floor(dataset, Path(directory) / FLOOR_DIRECTORY, integrator=EVALUATIONS[name].integrator)
    record_path = Path(directory) / INTEGRATOR_FILE
    config = TrainConfig(model="clnn", batch=batch)
    candidates = [candidate.describe() for candidate in AUTO_CANDIDATES]
    if record_path.exists():
        record = json.loads(record_path.read_text())
        if (
            record.get("dataset_fingerprint") == dataset.fingerprint
            and record.get("batch") == batch
            and record.get("candidates") == candidates
        ):
            return {**record, "dataset_reused": reused, "reused": True, "seconds": time.perf_counter() - started}
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    scales = loss_scales(dataset.train.q, dataset.train.v, config.loss_scale)
    integrator, floor = choose_integrator(config, dataset, windows, scales, report=lambda line: None)
    record = {
        "setting": setting.key,
        "integrator": integrator.to_json(),
        "floor": floor,
        "batch": batch,
        "candidates": candidates,
        "dataset_fingerprint": dataset.fingerprint,
        "dataset_reused": reused,
    }
    _io.atomic_write_json(record_path, record)
    return {**record, "reused": False, "seconds": time.perf_counter() - started}


def _checkpoint_step(run: Path) -> int | None:
    from mdann.checkpoint import CHECKPOINT, read_checkpoint_header

    path = run / CHECKPOINT
    return read_checkpoint_header(path)["step"] if path.exists() else None


def training_config(task: TrainingTask):
    """The :class:`~mdann.train.TrainConfig` of a task: the protocol's defaults with the preset's budget."""
    from mdann.train import TrainConfig

    model, options = method_model(task.model)
    return TrainConfig(
        model=model,
        options=options,
        steps=task.steps,
        batch=task.batch,
        seed=task.seed,
        integrator=task.integrator.method,
        substeps=getattr(task.integrator, "substeps", 1),
        rtol=task.integrator.rtol if isinstance(task.integrator, Dopri5) else None,
        atol=task.integrator.atol if isinstance(task.integrator, Dopri5) else None,
        log_every=10,
        checkpoint_every=max(10, min(500, task.steps // 4)),
    )


@worker_task
def train_and_evaluate(task: TrainingTask) -> dict[str, Any]:
    """Train ``task.model`` (resuming a checkpoint, skipping a finished run), export the trained model
    into the run directory (``model.eqx``: weights only, kept under git), then evaluate it (with
    each of ``task.evaluations``) unless the metrics on disk already score this training. A run
    whose checkpoint is missing (a fresh clone: checkpoints are not committed) but whose model file
    holds the full training is not trained again: what its metrics lack is evaluated from that file."""
    from mdann.checkpoint import export_model, read_model_header
    from mdann.data import load_dataset
    from mdann.metrics import EVALUATIONS, Evaluation, evaluate_run
    from mdann.train import train

    run = Path(task.run)
    dataset = load_dataset(task.data)
    evaluations = [EVALUATIONS[name] for name in task.evaluations]
    model_file = run / MODEL_FILE

    def scored(evaluation: Evaluation) -> bool:
        return evaluation.is_current(_io.read_json_or_none(run / evaluation.metrics_file), dataset, task.steps)

    def finished_model_file() -> bool:
        header = read_model_header(model_file)
        return header is not None and header.get("trained_steps") == task.steps and header.get("dataset_fingerprint") == dataset.fingerprint

    step = _checkpoint_step(run)
    if step is None and evaluations and all(scored(evaluation) for evaluation in evaluations):
        # A finished run whose checkpoint is gone (checkpoints are not kept under git): its metrics
        # score all task.steps on this dataset, so there is nothing to train or evaluate again.
        return {"label": task.label, "evaluated": False, "trained": False}
    from_file = step is None and finished_model_file()
    run.mkdir(parents=True, exist_ok=True)
    log = (run / "train.log").open("a")
    trained = False
    try:
        if not from_file and (step is None or step < task.steps):
            train(dataset, training_config(task), run, resume=step is not None, report=lambda line: print(line, file=log, flush=True),
                  progress=False, integrator=(task.integrator, dict(task.floor)) if task.floor else None)
            trained = True
    finally:
        log.close()
    if not from_file and (trained or not finished_model_file()):
        export_model(run, model_file)
    evaluated = False
    for evaluation in evaluations:
        if trained or not scored(evaluation):
            evaluate_run(run, dataset, integrator=evaluation.integrator, recorded_as=task.recorded_run, source=model_file)
            evaluated = True
    return {"label": task.label, "evaluated": evaluated, "trained": trained}


@dataclasses.dataclass(frozen=True)
class MastTask:
    units: int
    control: str  # "exact" or "learned"
    control_steps: tuple[int, int]
    path: str  # the deployment summary (JSON)
    figures: str  # the directory of the report's figures
    rank: int = 0  # the place of the first experiment named that deploys the mast (see _mast_rank, _seed_rank)

    @property
    def label(self) -> str:
        return f"mast n={self.units} · {self.control}"

    @property
    def config(self) -> dict[str, Any]:
        if self.control == "learned":  # deployed with our solver and again with the paper's (an older summary lacks it: redone)
            return {"units": self.units, "control": self.control, "control_steps": list(self.control_steps),
                    "also_deployed_with": PAPER_DEPLOYMENT_SOLVER}
        return {"units": self.units, "control": self.control, "control_steps": None}

    @property
    def estimated_seconds(self) -> float:
        """From benchmarks/RESULTS.md: ≈ 0.1 s per Adam and 0.12 s per L-BFGS step of the n = 5 learned
        control; an exact deployment takes seconds."""
        if self.control == "learned":
            return 0.1 * self.control_steps[0] + 0.12 * self.control_steps[1]
        return 0.1 * self.units

    @property
    def program_kind(self) -> tuple[str, str]:
        return ("mast", self.control)

    awaited = False

    @property
    def work(self) -> tuple[Callable[..., Any], tuple]:
        return run_mast_task, (self,)

    @property
    def reads(self) -> tuple[str, ...]:
        if self.control == "exact":
            return (self.path,)
        summary = Path(self.path)
        return (self.path, str(control_file(summary)), str(control_checkpoint(summary)))

    def moved(self, old_root: str, new_root: str) -> MastTask:
        return dataclasses.replace(self, path=rebased(self.path, old_root, new_root), figures=rebased(self.figures, old_root, new_root))


PAPER_DEPLOYMENT_SOLVER = {"solver": "dopri5", "rtol": 1e-6, "atol": 1e-9}
"""The paper's solver, with which Table 3's learned control is also deployed (its columns like for like)."""


def control_file(summary: Path) -> Path:
    """The weights-only file of the learned control whose deployment summary is ``summary``."""
    return summary.with_suffix(".control.eqx")


def control_checkpoint(summary: Path) -> Path:
    """The checkpoint of the learned control's training, removed once :func:`control_file` is written."""
    return summary.with_suffix(".checkpoint.eqx")


def _mast_task_done(task: MastTask, path: Path) -> bool:
    """Whether ``path`` holds the summary of ``task``'s configuration and, for a learned control, the
    control's weights are kept beside it (a summary without them is deployed again, its training
    resumed from the checkpoint when there is one)."""
    try:
        done = path.exists() and json.loads(path.read_text()).get("task") == task.config
    except json.JSONDecodeError:
        return False
    return done and (task.control == "exact" or control_file(path).exists())


@worker_task
def run_mast_task(task: MastTask) -> dict[str, Any]:
    """Deploy the mast with the exact or a learned control; write its summary and figure (skipped
    when the summary of the same configuration is on disk). A learned control's training resumes
    from its checkpoint beside the summary; the trained network is kept as a weights-only file there
    (:func:`control_file`), which replaces the checkpoint."""
    from mdann import figures
    from mdann.control import deploy, exact_inverse_dynamics, learn_control, save_control
    from mdann.systems.mast import ScissorMast

    path = Path(task.path)
    if _mast_task_done(task, path):
        return {"label": task.label, "skipped": True}
    mast = ScissorMast(task.units)
    if task.control == "exact":
        deployment = exact_inverse_dynamics(mast)
    else:
        adam, lbfgs = task.control_steps
        training = learn_control(mast, adam_steps=adam, lbfgs_steps=lbfgs, checkpoint=control_checkpoint(path))
        save_control(control_file(path), training)
        deployment = deploy(mast, training.network)
        exact = exact_inverse_dynamics(mast)
        paper = deploy(mast, training.network, **PAPER_DEPLOYMENT_SOLVER).summary()
        deployment.details.update({
            "paper_solver": {key: paper[key] for key in (
                "solver", "max_height", "deployment_time", "max_speed_error", "max_constraint_error", "max_velocity_constraint_error",
                "max_acceleration_constraint_error")},
            "max_abs_u_difference_to_exact": float(np.abs(deployment.u - np.interp(deployment.t, exact.t, exact.u)).max()),
            "training_seconds": training.seconds,
            "final_loss": training.history[-1]["loss"] if training.history else None,
        })
    figures.mast_deployment_figure(deployment, Path(task.figures) / f"table3_n{task.units}_{task.control}.png")
    if task.units == 5 and task.control == "exact":
        figures.mast_shape_figure(deployment, Path(task.figures) / "table3_mast_3d.png")
    _io.atomic_write_json(path, {"task": task.config, **deployment.summary()})
    control_checkpoint(path).unlink(missing_ok=True)  # the control file holds the trained network and its history
    return {"label": task.label, "skipped": False}


# --------------------------------------------------------------------------------------------------
# The driver


def _read_state(out: Path, preset: Preset, seeds: int, *, add_seeds: bool = False) -> dict[str, Any]:
    """``reproduce.json`` of ``out`` (a fresh record without one). It must hold ``preset`` with
    ``seeds`` seeds or, with ``add_seeds`` (a sitting that trains), fewer: the sitting then adds the
    missing seeds' trainings and the record counts ``seeds``."""
    path = out / STATE_FILE
    if not path.exists():
        return {"preset": preset.name, "seeds": seeds, "sittings": []}
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise MdannError(f"{path} is not valid JSON; remove it (the runs are kept) and run again") from None
    held = state.get("seeds")
    if state.get("preset") != preset.name:
        raise MdannError(
            f"{out} holds a reproduction with preset {state.get('preset')!r} and {held} seed(s); "
            f"choose another --out for preset {preset.name!r} with {seeds} seed(s)"
        )
    if held != seeds and not (add_seeds and isinstance(held, int) and held < seeds):
        raise MdannError(f"{out} holds a reproduction with {held} seed(s); give --seeds {held}"
                         + (" (or more, to train more seeds)" if add_seeds else ""))
    return {**state, "seeds": seeds}


def _progress_of(task: TrainingTask) -> int:
    """Steps done by ``task``'s training, from the last line of its history."""
    path = Path(task.run) / "history.jsonl"
    try:
        with path.open("rb") as stream:
            stream.seek(0, os.SEEK_END)
            stream.seek(max(0, stream.tell() - 512))
            last = stream.read().splitlines()[-1]
        return min(int(json.loads(last)["step"]), task.steps)
    except (OSError, IndexError, ValueError, KeyError, TypeError):
        return 0


def _format_seconds(seconds: float) -> str:
    seconds = max(0, int(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


def _record_outcome(future: concurrent.futures.Future, label: str, failures: list[str], say: Callable[[str], None]) -> None:
    """Say how a finished task ended; a failure is kept (one line) and the other tasks go on."""
    error = future.exception()
    if error is None:
        say(f"done: {label}")
        return
    message = str(error) if isinstance(error, MdannError) else f"{type(error).__name__}: {error}"
    failures.append(f"{label}: {message}")
    say(f"failed: {label}: {message}")


Task = PrepareTask | TrainingTask | MastTask


def _run_tasks(
    executor: Any,
    tasks: Sequence[PrepareTask | MastTask],
    trainings_of: Callable[[Setting, dict[str, Any]], list[TrainingTask]],
    workers: int,
    say: Callable[[str], None],
    show_bar: bool,
    failures: list[str],
) -> dict[Setting, dict[str, Any]]:
    """Run the datasets and mast deployments in ``tasks`` and each setting's trainings as soon as its
    dataset is ready (``trainings_of``) on ``executor`` with ``workers`` slots
    (:func:`mdann.workers.run_tasks`), showing the trainings' progress. Returns the prepared
    settings' records; each failure message is appended to ``failures`` as it happens (so that a
    sitting interrupted later still records it). A dataset that cannot be made is a failure of its
    setting, whose trainings are not started, and the other tasks go on."""
    from tqdm import tqdm

    prepared: dict[Setting, dict[str, Any]] = {}
    trainings: list[TrainingTask] = []
    initial: dict[TrainingTask, int] = {}
    finished: set[TrainingTask] = set()

    def on_finish(task: Task, future: concurrent.futures.Future) -> list[TrainingTask]:
        if isinstance(task, PrepareTask):
            if future.exception() is not None:
                _record_outcome(future, task.label, failures, say)
                return []
            record = prepared[task.setting] = future.result()
            say(
                f"  {task.setting.key}: {'reused' if record['dataset_reused'] else 'generated'}, training integrator "
                f"{record['floor']['integrator']} (floor: mean {record['floor']['mean']:.1e}, max {record['floor']['max']:.1e})"
            )
            new = trainings_of(task.setting, record)
            trainings.extend(new)
            initial.update({training: _progress_of(training) for training in new})
            return new
        if isinstance(task, TrainingTask):
            finished.add(task)
        _record_outcome(future, task.label, failures, say)
        return []

    started = time.perf_counter()
    bar_format = "{desc} {percentage:3.0f}%|{bar}| {elapsed}{postfix}"
    with tqdm(total=1000, desc="reproduce", bar_format=bar_format, disable=not show_bar, file=sys.stderr) as bar:

        def show_progress() -> None:
            progress = {t: (t.steps if t in finished else _progress_of(t)) for t in trainings}
            total_cost = sum(t.estimated_seconds for t in trainings) or 1.0
            cost_done = sum(t.estimated_seconds * progress[t] / t.steps for t in trainings)
            cost_new = cost_done - sum(t.estimated_seconds * initial[t] / t.steps for t in trainings)
            elapsed = time.perf_counter() - started
            active = [t for t in trainings if t not in finished and 0 < progress[t] < t.steps]
            eta = elapsed / cost_new * (total_cost - cost_done) if cost_new > 0 else None
            status = ", ".join(f"{t.label} {progress[t]}/{t.steps}" for t in active[:3]) or "starting"
            bar.n = int(1000 * cost_done / total_cost)
            bar.set_postfix_str(f"{status}; ETA {_format_seconds(eta) if eta is not None else '…'}", refresh=True)

        run_tasks(executor, tasks, workers, on_finish, tick=show_progress)
    return prepared


def _mast_tasks(chosen: Preset, out: Path, rank: int) -> list[MastTask]:
    return [
        MastTask(n, control, chosen.control_steps, str(Layout(out).mast(n, control)), str(Layout(out).figures), rank)
        for control, n in MastDeployment.deployments(chosen)
    ]


def _places(names: list[str]) -> list[tuple[str, Setting | None]]:
    """Each experiment of ``names`` with each of its settings, in the order they are completed: the
    experiments as named, each one's settings as it lists them (one place for the mast, which has none)."""
    return [(name, setting) for name in names for setting in (EXPERIMENTS[name].settings or (None,))]


def _rank_of(setting: Setting, method: str, names: list[str]) -> int:
    """The index in :func:`_places` of the first experiment and setting that train ``method`` on
    ``setting``: the experiments named first are completed first, and within one its settings in order,
    so that each table, and each row of a sweep or the ablation, is whole as early as it can be (a
    reproduction spans many sittings, and its report is read after each)."""
    return next(index for index, (name, place) in enumerate(_places(names))
                if place == setting and method in EXPERIMENTS[name].trained_methods())


def _seed_rank(place: int, seed: int, seeds: int) -> int:
    """A task's rank from its place (:func:`_rank_of`) and seed: within a place every method's seed 0
    goes before any seed 1, so that each row is whole at one seed before a second seed is trained."""
    return place * seeds + seed


def _mast_rank(names: list[str]) -> int:
    """The index in :func:`_places` of the first experiment that deploys the mast."""
    return next(index for index, (name, _) in enumerate(_places(names)) if EXPERIMENTS[name].deploys_mast)


def carried_models(carried: dict[str, Any], out: Path, setting: Setting, models: Sequence[str]) -> list[str]:
    """Those of ``models`` whose cell of ``setting`` is ``carried`` (``out/carried.json``, see
    :func:`mdann.runs.read_carried`) and has no run directory: they are reported from the record,
    not trained again. A run directory (a training started again) takes over from the record."""
    return [m for m in models if carried_entry(carried, setting, m) is not None and not Layout(out).run(setting, m).exists()]


@contextlib.contextmanager
def _executor(cluster: RayCluster | None, workers: int, out: Path) -> Iterator[tuple[Any, int, str]]:
    """The local pool of ``workers`` processes, or the Ray ``cluster`` (``workers`` tasks at a time,
    or as many as its CPUs allow when 0); with the number of tasks run at once and its name."""
    if cluster is None:
        with worker_pool(workers) as pool:
            yield pool, workers, f"{workers} worker process(es)"
        return
    with RayExecutor(cluster, out) as executor:
        slots = workers or executor.slots
        where = "a local Ray head node" if cluster.address is None else f"the Ray cluster at {cluster.address}"
        yield executor, slots, f"{slots} Ray task(s) at a time on {where} ({cluster.storage} storage)"


def _methods_of(setting: Setting, names: list[str], models: Sequence[str]) -> list[str]:
    """The methods ``setting`` trains: those that the experiments ``names`` that hold it train, of
    ``models`` (what ``--models`` asked for)."""
    trained = {m for name in names if setting in EXPERIMENTS[name].settings for m in EXPERIMENTS[name].trained_methods()}
    return [method for method in METHOD_NAMES if method in models and method in trained]


def _run_sitting(
    names: list[str],
    chosen: Preset,
    settings: list[Setting],
    trained_models: dict[Setting, list[str]],
    seeds: int,
    out: Path,
    workers: int,
    say: Callable[[str], None],
    show_bar: bool,
    carried: dict[str, Any],
    cluster: RayCluster | None = None,
    accept_regenerated: bool = False,
    *,
    failures: list[str],
) -> tuple[dict[Setting, dict[str, Any]], int]:
    """One sitting: prepare the datasets, then train, evaluate and deploy on the local pool of
    ``workers`` or on the Ray ``cluster`` (all but the ``carried`` cells); ``trained_models`` are the
    methods each setting trains. Returns the prepared settings' records and the number of tasks run
    at once; the failures are appended to ``failures`` as they happen."""
    # a carried entry summarizes one seed's training: a reproduction with several seeds trains every one
    kept = {setting: carried_models(carried, out, setting, trained_models[setting]) if seeds == 1 else [] for setting in settings}
    for setting, models in kept.items():
        if models:
            say(f"  {setting.key}: kept from {out / CARRIED_FILE}, not trained: {', '.join(models)}")
    with _executor(cluster, workers, out) as (executor, slots, described):

        def trainings_of(setting: Setting, record: dict[str, Any]) -> list[TrainingTask]:
            return [
                TrainingTask(
                    setting=setting,
                    model=model,
                    data=str(Layout(out).data(setting)),
                    run=str(Layout(out).run(setting, model, seed)),
                    steps=chosen.steps,
                    batch=chosen.batch,
                    seed=seed,
                    integrator=Integrator.from_json(record["integrator"]),
                    evaluations=chosen.evaluations,
                    floor=tuple(record["floor"].items()),
                    rank=_seed_rank(_rank_of(setting, model, names), seed, seeds),
                )
                for model in trained_models[setting]
                if model not in kept[setting]
                for seed in range(seeds)
            ]

        say(f"preparing {len(settings)} dataset(s) in {out / 'data'}")
        prepares = [PrepareTask(s, chosen, str(Layout(out).data(s)), chosen.batch,
                                _seed_rank(min((_rank_of(s, model, names) for model in trained_models[s]), default=0), 0, seeds),
                                accept_regenerated)
                    for s in settings]
        trained = sum(len(trained_models[s]) - len(kept[s]) for s in settings) * seeds
        if trained:
            each_seed = f" ({seeds} seeds each)" if seeds > 1 else ""
            say(f"training and evaluating {trained} model(s){each_seed} with {described}, each once its dataset is ready")
        masts = _mast_tasks(chosen, out, _seed_rank(_mast_rank(names), 0, seeds)) if any(EXPERIMENTS[name].deploys_mast for name in names) else []
        if masts:
            say(f"deploying the scissor mast: {', '.join(task.label for task in masts)}")
        return _run_tasks(executor, [*prepares, *masts], trainings_of, slots, say, show_bar, failures), slots


def _record_sitting(
    out: Path, state: dict[str, Any], names: list[str], workers: int, began: str, wall: float, *, failures: list[str], interrupted: bool
) -> None:
    """Append this sitting to ``reproduce.json`` (also when interrupted, so that the wall time of a
    reproduction done in several sittings adds up)."""
    state["sittings"].append({
        "experiments": names, "wall_seconds": round(wall, 1), "workers": workers, "failures": failures,
        "began": began, "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "interrupted": interrupted,
        "mdann_commit": source_revision(), "machine": machine(),
    })
    _io.atomic_write_json(out / STATE_FILE, state)


def _report_context(
    chosen: Preset, seeds: int, command: str | None, state: dict[str, Any], integrators: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """What the report says about the reproduction itself: protocol, sittings, machine."""
    return {
        "preset": dataclasses.asdict(chosen),
        "seeds": seeds,
        "command": command,
        "sittings": state["sittings"],
        "wall_seconds": sum(s["wall_seconds"] for s in state["sittings"]),
        "machine": {**machine(), "cpus": os.cpu_count()},
        "integrators": integrators,
    }


def rebuild_report(experiments: Sequence[str], preset_name: str, out: str | Path, *, seeds: int = 1, command: str | None = None) -> dict[str, Any]:
    """Rewrite the report, ``results.json`` and the figures of the reproduction in ``out`` from what
    is on disk, training nothing: the finished runs' metrics, the sittings so far. Takes no lock, so
    it can show a long reproduction's finished cells while a sitting runs (files are replaced
    atomically; the sitting rewrites them when it ends). Returns the results."""

    names = resolve_experiments(experiments)
    chosen = preset(preset_name)
    out = Path(out)
    if not (out / STATE_FILE).exists():
        raise MdannError(f"{out} holds no reproduction ({STATE_FILE} is missing); run `mdann reproduce` into it first")
    state = _read_state(out, chosen, seeds)
    integrators = {}
    for setting in dict.fromkeys(s for name in names for s in EXPERIMENTS[name].settings):
        record = _io.read_json_or_none(Layout(out).integrator_record(setting))
        if record is not None:
            integrators[setting.key] = record
    return write_outputs(out, names, _report_context(chosen, seeds, command, state, integrators))


def reproduce(
    experiments: Sequence[str],
    preset_name: str,
    out: str | Path,
    *,
    seeds: int = 1,
    models: Sequence[str] | None = None,
    workers: int | None = None,
    say: Callable[[str], None] = print,
    show_bar: bool | None = None,
    command: str | None = None,
    cluster: RayCluster | None = None,
    accept_regenerated: bool = False,
) -> dict[str, Any]:
    """Run (or complete) the experiments with the budget of ``preset_name`` into ``out``; write the
    report, ``results.json`` and the figures; return the results (when some tasks failed, raise
    :class:`TasksFailedError` with them, after writing the rest). The tasks run in ``workers`` local
    processes (default: min(2, CPU cores)), or on the Ray ``cluster`` when one is given (``workers``
    at a time, default: as many as its CPUs allow)."""

    names = resolve_experiments(experiments)
    chosen = preset(preset_name)
    models = tuple(models or METHOD_NAMES)
    unknown = [m for m in models if m not in METHOD_NAMES]
    if unknown:
        raise ConfigurationError(f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(METHOD_NAMES)}")
    if not isinstance(seeds, int) or seeds < 1:
        raise ConfigurationError(f"seeds must be a positive integer, got {seeds!r}")
    if workers is not None and workers < 1:
        raise ConfigurationError(f"workers must be positive, got {workers}")
    workers = workers or (0 if cluster is not None else min(2, os.cpu_count() or 1))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigurationError(f"--out {out} exists and is not a directory")
    if show_bar is None:
        show_bar = sys.stderr.isatty()
    settings = list(dict.fromkeys(s for name in names for s in EXPERIMENTS[name].settings))
    started = time.perf_counter()
    carried = read_carried(Layout(out))
    with _io.DirectoryLock(out):
        state = _read_state(out, chosen, seeds, add_seeds=True)
        trained_models = {setting: _methods_of(setting, names, models) for setting in settings}
        began = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
        failures: list[str] = []
        try:
            prepared, workers = _run_sitting(
                names, chosen, settings, trained_models, seeds, out, workers, say, show_bar, carried, cluster, accept_regenerated, failures=failures
            )
        except BaseException as error:  # Ctrl-C, SIGTERM or a crash: the time spent and the failures so far still count
            if not isinstance(error, KeyboardInterrupt):
                failures.append(f"sitting ended by {type(error).__name__}: {error}")
            _record_sitting(out, state, names, workers, began, time.perf_counter() - started, failures=failures, interrupted=True)
            raise
        _record_sitting(out, state, names, workers, began, time.perf_counter() - started, failures=failures, interrupted=False)
        results = write_outputs(out, names, _report_context(chosen, seeds, command, state, {s.key: prepared[s] for s in settings if s in prepared}))
    if failures:
        raise TasksFailedError(f"{len(failures)} task(s) failed (report written without them): " + "; ".join(failures), results)
    return results


__all__ = ["EXPERIMENTS", "PRESETS", "AbstractExperiment", "Preset", "Setting", "rebuild_report", "reproduce", "resolve_experiments"]
