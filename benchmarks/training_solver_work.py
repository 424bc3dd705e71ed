"""Diagnostic: how many solver steps the adaptive training solve of a run's model takes, per
difficulty group of a training batch, against the true dynamics on the same windows.

A double-pendulum training step with dopri5 solves its batch of windows in difficulty groups, each
group with one shared step sequence; the step's time follows the steps of its groups (the hardest
group runs on a thread of its own, :class:`mdann.train.TwoPartStep`). A training that slows down as
it learns, or runs slower at one mass than at another, shows here whether its model takes more solver
steps, and whether the true dynamics of that mass do too. Counts only, no timing: it may run beside a
training.

    python benchmarks/training_solver_work.py DATA:RUN [DATA:RUN ...] [--batches 10] [--no-record]

Each ``DATA:RUN`` is a dataset directory and a run directory trained on it (its model file, else its
last checkpoint), e.g.
``results/paper/data/double-pendulum-m2=100:results/paper/runs/double-pendulum-m2=100/mdann``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _record import append_result


def _pair(text: str) -> tuple[Path, Path]:
    data, separator, run = text.partition(":")
    if not separator:
        raise argparse.ArgumentTypeError(f"{text!r} is not DATA:RUN")
    return Path(data), Path(run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pairs", nargs="+", type=_pair, metavar="DATA:RUN")
    parser.add_argument("--batches", type=int, default=10, help="training batches counted per pair (default 10)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax.numpy as jnp

    from mdann import data
    from mdann.checkpoint import load_model, require_same_system
    from mdann.models import true_dynamics
    from mdann.rollout import Integrator, step_counts
    from mdann.train import batch_indices
    from mdann.windows import make_windows, order_by_difficulty, window_difficulty

    lines = ["Shared solver steps (accepted and rejected) of each difficulty group of a training batch, mean over "
             f"{args.batches} batches of the run's own seed and steps; groups from easiest to hardest:", "",
             "| run | trained steps | integrator | model: steps per group | Σ | true dynamics: steps per group | Σ | model / true |",
             "|---|---|---|---|---|---|---|---|"]
    for data_dir, run in args.pairs:
        dataset = data.load_dataset(data_dir)
        source = run / "model.eqx" if (run / "model.eqx").is_file() else run  # a finished run's model, else its checkpoint
        model, header = load_model(source)
        require_same_system(header, dataset, str(run))
        summary = run / "run.json"  # a model file keeps the method, not the training's window and batch
        config = json.loads(summary.read_text())["config"] if summary.is_file() else header["config"]
        integrator = Integrator.from_json(_integrator_record(run, data_dir))
        if not (integrator.adaptive and integrator.groups > 1):
            parser.error(f"{run} was trained with {integrator.describe()}, not an adaptive solver in groups")
        windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config["window"])
        difficulty = window_difficulty(dataset, windows, integrator)
        truth = true_dynamics(dataset.system)
        times64, times32 = jnp.asarray(windows.times), jnp.asarray(windows.times, jnp.float32)
        count_model = eqx.filter_jit(lambda q, v: step_counts(model, q, v, times32, integrator, shared=True))
        count_truth = eqx.filter_jit(lambda q, v: step_counts(truth, q, v, times64, integrator, shared=True))
        trained = header.get("trained_steps", header.get("step"))
        per_group_model, per_group_truth = [], []
        for k in range(args.batches):
            index = order_by_difficulty(batch_indices(config["seed"], int(trained) - 1 - k, windows.count, config["batch"]), difficulty)
            groups = np.split(index, integrator.groups)
            per_group_model.append([int(count_model(jnp.asarray(windows.q[g, 0], jnp.float32), jnp.asarray(windows.v[g, 0], jnp.float32)))
                                    for g in groups])
            per_group_truth.append([int(count_truth(jnp.asarray(windows.q[g, 0]), jnp.asarray(windows.v[g, 0]))) for g in groups])
        model_means, truth_means = np.mean(per_group_model, axis=0), np.mean(per_group_truth, axis=0)
        lines.append(
            f"| {source} | {trained} | {integrator.describe()} | {' '.join(f'{x:.1f}' for x in model_means)} | {model_means.sum():.1f} "
            f"| {' '.join(f'{x:.1f}' for x in truth_means)} | {truth_means.sum():.1f} | {model_means.sum() / truth_means.sum():.2f} |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Solver steps of the adaptive training solve, per difficulty group", text, sys.argv)


def _integrator_record(run: Path, data_dir: Path) -> dict:
    """The training integrator of ``run``: its checkpoint's, else the one chosen for its dataset."""
    from mdann.checkpoint import read_checkpoint_header

    if (run / "checkpoint.eqx").exists():
        return read_checkpoint_header(run / "checkpoint.eqx")["integrator"]
    return json.loads((data_dir / "training_integrator.json").read_text())["integrator"]


if __name__ == "__main__":
    main()
