"""Accuracy analysis: how large each run's first gradients are, at its freshly initialized parameters.

`benchmarks/mass_adam_state.py` found that Adam's second moment v̂ still carries MDANN's first, large gradients at
step 100, so its heavy log-mass moves a smaller fraction of the learning rate early on. This script measures those
first gradients for many runs at once, without training: each run's model is built again from its `run.json` (seed
included, so it is the run's own initialization), and over the first K training batches it reports

* the rms of the learned potential's force |∇V| over the first batch's initial positions (what the fresh network
  pushes with; the header prints the true system's over the training trajectories' first samples),
* the mean training loss,
* the rms over the batches of the heaviest body's log-mass gradient, and of the whole gradient's norm,

beside what the run's history logged: the gradient norm at step 10 and the heavy log-mass's travel over steps
10–1000 as a fraction of the summed learning rate (`mass_ratio_history.py --travel`).

    python benchmarks/initial_gradients.py RUN [RUN ...] --data DIR [--batches 10] [--initial-terms-factor F]

RUNs are training-run directories of one system (`results/paper/runs/coupled-pendulum/mdann`), DIR its dataset.
Constrained Lagrangian models (CLNN, MDANN and its ablation arms) with a fixed-step integrator only. Prints a markdown
table and the Spearman rank correlation of the early travel with each measured column (the travel is always the
history's, of the run as it was trained). The fifteen Lagrangian runs of the coupled pendulum took 12 min beside a
two-worker training run on 2 cores.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from initial_force_scale import gentler_start
from mass_adam_state import Batches, frozen_losses_and_gradients
from mass_ratio_history import heavy_log_mass_travel, label
from mdann import runtime
from mdann.config import TrainConfig
from mdann.data import load_dataset
from mdann.models import ConstrainedLagrangian
from mdann.rollout import make_integrator
from mdann.runs import readable_history
from mdann.train import build_model


def potential_force_rms(potential, positions: jax.Array) -> float:
    """Root mean square over states, bodies and axes of the force −∇V of ``potential`` at ``positions``."""
    forces = jax.vmap(jax.grad(potential))(positions)
    return float(jnp.sqrt(jnp.mean(forces**2)))


def logged_gradient_norm(history: Path, step: int) -> float | None:
    for row in readable_history(history) or []:
        if row.get("step") == step and "grad_norm" in row:
            return float(row["grad_norm"])
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="training-run directories of one system")
    parser.add_argument("--data", type=Path, required=True, help="their dataset directory")
    parser.add_argument("--batches", type=int, default=10, help="first training batches to measure over")
    parser.add_argument("--initial-terms-factor", type=float, default=None,
                        help="measure MDANN started as initial_force_scale.py starts it: term weights c_i, c_ij times this")
    args = parser.parse_args()
    runtime.configure()
    dataset = load_dataset(args.data)
    heavy = int(np.argmax(np.asarray(dataset.system.parameters()["masses"]))) if "masses" in dataset.system.parameters() else None
    true_positions = jnp.asarray(dataset.train.q[:, 0])
    true_force = float(jnp.sqrt(jnp.mean(jax.vmap(jax.grad(dataset.system.potential))(true_positions) ** 2)))
    print(f"{args.data}: true potential's force rms over the training trajectories' initial positions {true_force:.3g}; "
          f"first {args.batches} batches" + ("" if args.initial_terms_factor is None else
          f"; term weights ×{args.initial_terms_factor:g} at initialization (the logged columns are the runs' as trained)") + "\n")
    print("| run | force rms at init | loss at init | heavy log-mass gradient rms | gradient norm rms | "
          "logged gradient norm, step 10 | heavy travel / Σlr, steps 10–1000 |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for run in args.runs:
        config = TrainConfig(**json.loads((run / "run.json").read_text())["config"])
        if config.integrator != "rk4" or config.seeds != 1:
            raise SystemExit(f"{run}: this analysis covers one-seed trainings with the fixed-step rk4 integrator")
        model = build_model(config if args.initial_terms_factor is None else gentler_start(config, args.initial_terms_factor), dataset)
        if not isinstance(model, ConstrainedLagrangian):
            raise SystemExit(f"{run}: {config.model} has no learned mass")
        batches = Batches(config, dataset)
        integrator = make_integrator("rk4", substeps=config.substeps)
        force = potential_force_rms(model.potential, batches.at(0)[0][:, 0])
        losses, mass_grads, norms = frozen_losses_and_gradients(model, batches, integrator, 0, args.batches)
        loss = float(losses.mean())
        body = heavy if heavy is not None else int(np.argmax(np.sqrt((mass_grads**2).mean(axis=0))))
        mass_rms = float(np.sqrt(np.mean(mass_grads[:, body] ** 2)))
        norm_rms = float(np.sqrt(np.mean(norms**2)))
        logged = logged_gradient_norm(run / "history.jsonl", 10)
        travel = heavy_log_mass_travel(run / "history.jsonl", [1000])[0]
        rows.append((force, loss, mass_rms, norm_rms, travel))
        cell = lambda x: "—" if x is None else f"{x:.3g}"  # noqa: E731
        print(f"| {label(run)} | {force:.3g} | {loss:.3g} | {mass_rms:.3g} | {norm_rms:.3g} | {cell(logged)} | {cell(travel)} |", flush=True)
    usable = [row for row in rows if row[-1] is not None]
    if len(usable) >= 4:
        travel = [row[-1] for row in usable]
        print()
        for index, name in enumerate(["force rms", "loss", "heavy log-mass gradient rms", "gradient norm rms"]):
            rho, p = stats.spearmanr([row[index] for row in usable], travel)
            print(f"Spearman(early travel, {name}) = {rho:+.2f}, p = {p:.2g} over {len(usable)} runs")


if __name__ == "__main__":
    main()
