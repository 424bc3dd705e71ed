"""Accuracy experiment: does a full-batch L-BFGS fine-tune move a trained model's mass ratio to the truth?

Minibatch AdamW on SPEC's 5-sample windows leaves CLNN and MDANN with the coupled pendulum's light
bobs several times too heavy; along that direction the loss is nearly flat, which a quasi-Newton method
on a fixed, deterministic objective should follow better than a noisy first-order one. This script
loads a trained run, minimizes the window loss over a fixed set of training windows (every window of
``--window`` samples of the first ``--trajectories`` training trajectories, one batch) with Optax's
L-BFGS (zoom line search), in float64, and prints the learned mass ratios, the loss and the test
metrics (SPEC's evaluation) before and after.

    python benchmarks/lbfgs_finetune.py --data DIR --run RUN [--window 25] [--trajectories 20] [--iterations 300]

Nothing is written unless ``--out FILE`` names a JSON file for the numbers.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mdann import _io, runtime
from mdann.data import load_dataset
from mdann.metrics import evaluate
from mdann.models import ConstrainedLagrangian, body_masses, cast_floating, trainable_mask
from mdann.rollout import Integrator
from mdann.train import load_run
from mdann.windows import loss_scales, make_windows, window_losses


def summary(model, dataset, loss: float) -> dict:
    metrics = evaluate(model, dataset)[0].to_json()
    masses = body_masses(model, dataset.train.q.shape[-1]) if isinstance(model, ConstrainedLagrangian) else None
    return {
        "loss": loss,
        "masses": None if masses is None else masses.tolist(),
        "ratio": None if masses is None else float(masses.min() / masses.max()),
        "mse_q": metrics["mse_q"]["mean"],
        "mse_e": metrics["mse_e"]["mean"],
        "mse_e_median": metrics["mse_e_readings"]["median"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--window", type=int, default=25, help="samples per window (SPEC trains on 5)")
    parser.add_argument("--trajectories", type=int, default=20, help="training trajectories whose windows form the batch")
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--out", type=Path, help="write the numbers to this JSON file")
    args = parser.parse_args()
    runtime.configure()
    dataset = load_dataset(args.data)
    model, header = load_run(args.run, dataset)
    model = cast_floating(model, jnp.float64)
    train = dataset.train
    windows = make_windows(train.q[: args.trajectories], train.v[: args.trajectories], train.t, args.window)
    scale_q, scale_v = (jnp.asarray(s) for s in loss_scales(train.q, train.v, "std"))  # the training run's scales
    q, v, times = jnp.asarray(windows.q), jnp.asarray(windows.v), jnp.asarray(windows.times)
    integrator = Integrator.from_json(header["integrator"])
    params, static = eqx.partition(model, trainable_mask(model))

    def loss(p):
        return jnp.mean(window_losses(eqx.combine(p, static), q, v, times, integrator, scale_q, scale_v))

    solver = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    @eqx.filter_jit
    def step(p, state):
        value, grad = value_and_grad(p, state=state)
        updates, state = solver.update(grad, state, p, value=value, grad=grad, value_fn=loss)
        return eqx.apply_updates(p, updates), state, value

    before = summary(model, dataset, float(eqx.filter_jit(loss)(params)))
    print(f"{header['config']['model']} at step {header['step']}: {windows.count} windows of {args.window}, {integrator.describe()}, float64")
    print(f"before: loss {before['loss']:.4e}, masses {before['masses']}, MSE_q {before['mse_q']:.3g}, MSE_E {before['mse_e']:.3g}", flush=True)
    state = solver.init(params)
    started = time.perf_counter()
    trace = []
    for iteration in range(args.iterations):
        params, state, value = step(params, state)
        if iteration % 25 == 0 or iteration == args.iterations - 1:
            masses = body_masses(eqx.combine(params, static), dataset.train.q.shape[-1]) if isinstance(model, ConstrainedLagrangian) else None
            ratio = None if masses is None else float(masses.min() / masses.max())
            trace.append({"iteration": iteration, "loss": float(value), "ratio": ratio, "seconds": time.perf_counter() - started})
            print(f"  iteration {iteration}: loss {float(value):.4e}, light/heavy {ratio}, {time.perf_counter() - started:.0f} s", flush=True)
    final = eqx.combine(params, static)
    after = summary(final, dataset, float(eqx.filter_jit(loss)(params)))
    print(f"after:  loss {after['loss']:.4e}, masses {after['masses']}, MSE_q {after['mse_q']:.3g}, MSE_E {after['mse_e']:.3g} "
          f"(median {after['mse_e_median']:.3g})")
    if args.out:
        _io.atomic_write_json(args.out, {"run": str(args.run), "window": args.window, "windows": windows.count,
                                         "iterations": args.iterations, "before": before, "after": after, "trace": trace})


if __name__ == "__main__":
    main()
