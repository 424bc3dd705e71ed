"""Accuracy analysis: how far Adam lets a learned mass move, read from the optimizer's own state during training.

AdamW moves each parameter by the fraction m̂ / (√v̂ + ε) of the learning rate per step, where m̂ averages the
parameter's gradient over the last ~10 steps and v̂ its square over the last ~1000. A learned log-mass that travels
much less than the summed learning rate (`benchmarks/mass_ratio_history.py --travel`) does so because the gradients it
is fed change sign from step to step (|mean| small against their rms), or because v̂ still remembers larger gradients
of earlier steps (√v̂ large against the rms of the current ones). This script tells the two apart for one run, and
whether a sign that changes comes from the batches or from the other parameters moving.

It trains the run again from its recorded configuration (`run.json`, seed included), so the masses it logs are the
run's own (printed beside those of its `history.jsonl`), and stops at each of the chosen steps. There it reads m̂ and v̂
of each body's log-mass from the checkpoint and measures that log-mass's gradient two ways over the next K batches:
with the parameters held at the checkpoint (the batches' noise alone), and along the next K real training steps
(what Adam is fed, recovered from its first moment). Nothing in the run is changed.

    python benchmarks/mass_adam_state.py RUN --data DIR --out SCRATCH [--stops 10 100 300 1000 2000] [--batches 20]

RUN is a training run's directory (`results/paper/runs/coupled-pendulum/mdann`), DIR its dataset, SCRATCH a new
directory for the retraining (given again, a retraining there is continued). One-seed CLNN or MDANN trainings with a
fixed-step integrator only. Prints a markdown table; MDANN on the coupled pendulum to step 2000 took 45 min beside a
two-worker training run on 2 cores.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mdann import runtime
from mdann.checkpoint import load_checkpoint, read_checkpoint_header
from mdann.config import TrainConfig
from mdann.data import load_dataset
from mdann.models import ConstrainedLagrangian, trainable_mask
from mdann.rollout import Integrator
from mdann.runs import readable_history
from mdann.train import CHECKPOINT, Guard, batch_indices, build_model, build_optimizer, init_optimizer_state, train, training_step
from mdann.windows import loss_scales, make_windows, window_losses

BETA1, BETA2, ADAM_EPS = 0.9, 0.999, 1e-8  # optax.adamw's defaults, which mdann's optimizer keeps


def adam_moments(opt_state) -> optax.ScaleByAdamState:
    """The Adam moments inside an optax chain's state."""
    found = [node for node in jax.tree_util.tree_leaves(opt_state, is_leaf=lambda n: isinstance(n, optax.ScaleByAdamState))
             if isinstance(node, optax.ScaleByAdamState)]
    if len(found) != 1:
        raise SystemExit(f"expected one Adam state in the optimizer state, found {len(found)}")
    return found[0]


def log_mass_moments(opt_state) -> tuple[np.ndarray, np.ndarray]:
    """Bias-corrected first and second moments (m̂, v̂) of each body's log-mass."""
    state = adam_moments(opt_state)
    count = int(state.count)
    return (np.asarray(state.mu.mass.log_mass) / (1 - BETA1**count), np.asarray(state.nu.mass.log_mass) / (1 - BETA2**count))


class Batches:
    """The training windows and loss scales of ``config`` on ``dataset``, batched as the training batches them."""

    def __init__(self, config: TrainConfig, dataset) -> None:
        self.dtype = jnp.float32 if config.dtype == "float32" else jnp.float64
        self.config = config
        self.windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
        self.times = jnp.asarray(self.windows.times, self.dtype)
        scales = loss_scales(dataset.train.q, dataset.train.v, config.loss_scale)
        self.scale_q, self.scale_v = jnp.asarray(scales[0], self.dtype), jnp.asarray(scales[1], self.dtype)

    def at(self, step: int) -> tuple[jax.Array, jax.Array]:
        """Positions and velocities of training step ``step``'s windows."""
        index = batch_indices(self.config.seed, step, self.windows.count, self.config.batch)
        return jnp.asarray(self.windows.q[index], self.dtype), jnp.asarray(self.windows.v[index], self.dtype)


def frozen_gradients(model, batches: Batches, integrator: Integrator, step: int, count: int) -> np.ndarray:
    """Each body's log-mass gradient of the training loss for the ``count`` batches from ``step`` on, all at
    ``model``'s parameters: the batches' noise alone. Shape (count, bodies)."""
    return frozen_losses_and_gradients(model, batches, integrator, step, count)[1]


def frozen_losses_and_gradients(model, batches: Batches, integrator: Integrator, step: int,
                                count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the ``count`` batches from ``step`` on, all at ``model``'s parameters: each batch's training loss
    ``(count,)``, each body's log-mass gradient ``(count, bodies)`` and the whole gradient's norm ``(count,)``."""
    params, static = eqx.partition(model, trainable_mask(model))

    @eqx.filter_jit
    def value_and_gradient(params, q, v):
        def loss(p):
            model = eqx.combine(p, static)
            return jnp.mean(window_losses(model, q, v, batches.times, integrator, batches.scale_q, batches.scale_v))
        value, grad = eqx.filter_value_and_grad(loss)(params)
        norm = jnp.sqrt(sum(jnp.sum(leaf**2) for leaf in jax.tree_util.tree_leaves(grad)))
        return value, grad.mass.log_mass, norm

    results = [value_and_gradient(params, *batches.at(step + offset)) for offset in range(count)]
    return tuple(np.stack([np.asarray(result[part]) for result in results]) for part in range(3))


def trajectory_gradients(model, opt_state, guard: Guard, config: TrainConfig, batches: Batches, integrator: Integrator,
                         step: int, count: int) -> np.ndarray:
    """Each body's log-mass gradient as Adam is fed it over the ``count`` real training steps from ``step`` on,
    recovered from its first moment (m_t = β1 m_{t−1} + (1 − β1) g_t). Shape (count, bodies)."""
    params, static = eqx.partition(model, trainable_mask(model))
    step_fn = training_step(config, integrator)
    first = np.asarray(adam_moments(opt_state).mu.mass.log_mass)
    rows = []
    for offset in range(count):
        params, opt_state, guard, _, _ = step_fn(params, static, opt_state, guard, jnp.asarray(step + offset, jnp.int32),
                                                 *batches.at(step + offset), batches.times, batches.scale_q, batches.scale_v, None)
        after = np.asarray(adam_moments(opt_state).mu.mass.log_mass)
        rows.append((after - BETA1 * first) / (1 - BETA1))
        first = after
    return np.stack(rows)


def logged_masses(history: Path) -> dict[int, list[float]]:
    return {int(row["step"]): row["masses"] for row in readable_history(history) or [] if "masses" in row}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="the training run whose configuration is trained again (its run.json)")
    parser.add_argument("--data", type=Path, required=True, help="the run's dataset directory")
    parser.add_argument("--out", type=Path, required=True, help="a directory for the retraining (continued if it holds one)")
    parser.add_argument("--stops", type=int, nargs="+", default=[10, 100, 300, 1000, 2000], help="steps at which to read the optimizer state")
    parser.add_argument("--batches", type=int, default=20, help="batches (and training steps) over which to measure the gradients")
    args = parser.parse_args()
    runtime.configure()
    config = TrainConfig(**json.loads((args.run / "run.json").read_text())["config"])
    if config.model not in ("clnn", "mdann") or config.integrator != "rk4" or config.schedule or config.seeds != 1:
        raise SystemExit("this analysis covers one-seed CLNN or MDANN trainings with the fixed-step rk4 integrator and no schedule")
    dataset = load_dataset(args.data)
    recorded = logged_masses(args.run / "history.jsonl")
    batches = Batches(config, dataset)
    template = build_model(config, dataset)
    template_state = init_optimizer_state(build_optimizer(config), eqx.partition(template, trainable_mask(template))[0], 1)
    checkpoint = args.out / CHECKPOINT
    done = read_checkpoint_header(checkpoint)["step"] if checkpoint.exists() else 0
    print(f"{args.run}: {config.model}, lr {config.lr:g}, mass learning-rate factor {config.mass_lr_factor:g}; "
          f"gradients over {args.batches} batches (frozen: parameters held; training: along the training steps)\n")
    print("| step | body | learned mass (in RUN's history) | step fraction m̂/(√v̂+ε) | frozen: mean / rms | "
          "training: mean / rms | training: rms | √v̂ / training rms |")
    print("|---|---|---|---|---|---|---|---|")
    for stop in sorted(s for s in args.stops if s >= done):
        if stop > done:
            train(dataset, config, args.out, resume=checkpoint.exists(), until=stop, report=lambda _: None, progress=False)
            done = stop
        header, model, opt_state = load_checkpoint(checkpoint, template, template_state)
        if not isinstance(model, ConstrainedLagrangian):
            raise SystemExit(f"{config.model} has no learned mass")
        integrator = Integrator.from_json(header["integrator"])
        guard = Guard.from_json(header.get("guard"), 1, batches.dtype)
        first, second = log_mass_moments(opt_state)
        frozen = frozen_gradients(model, batches, integrator, stop, args.batches)
        fed = trajectory_gradients(model, opt_state, guard, config, batches, integrator, stop, args.batches)
        frozen_ratio = frozen.mean(axis=0) / np.sqrt((frozen**2).mean(axis=0))
        fed_rms = np.sqrt((fed**2).mean(axis=0))
        masses = np.exp(np.asarray(model.mass.log_mass))
        logged = recorded.get(stop)
        for body in range(masses.size):
            logged_cell = "" if logged is None else f" ({logged[body]:.6g})"
            print(f"| {stop} | {body} | {masses[body]:.6g}{logged_cell} | {first[body] / (np.sqrt(second[body]) + ADAM_EPS):+.3f} | "
                  f"{frozen_ratio[body]:+.2f} | {fed.mean(axis=0)[body] / fed_rms[body]:+.2f} | {fed_rms[body]:.3g} | "
                  f"{np.sqrt(second[body]) / fed_rms[body]:.2f} |")


if __name__ == "__main__":
    main()
