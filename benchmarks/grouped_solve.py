"""Benchmark: dopri5 training solves with the batch in difficulty-sorted groups against one shared
step sequence.

Part 1 (always): for the double pendulum (paper-protocol dataset generated in a temporary
directory, or ``--data DIR``), the solver work of training batches of 200 windows — the sum over
groups of (steps × windows in the group) — when each batch, sorted by the true dynamics' per-window
step count, is solved in 1, 2, 4, 5 or 8 groups. The true dynamics stand in for a well-trained model.

Part 2 (with ``--run RUN``, a run directory trained with dopri5 on ``--data``): the training-step
time of that run's model with one shared step sequence and with the batch in 5 groups, alternated
in one process, median of ``--repeats`` steps.

    python benchmarks/grouped_solve.py [--data DIR --run RUN] [--m2 100] [--batches 10] [--repeats 8] [--no-record]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time

import numpy as np

from _record import append_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="dataset directory (default: generate the paper dataset of the double pendulum)")
    parser.add_argument("--run", help="a run directory trained with dopri5 on --data: also time its training step")
    parser.add_argument("--m2", type=float, default=100.0, help="outer mass of the generated double pendulum (default 100)")
    parser.add_argument("--batches", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    if args.run and not args.data:
        parser.error("--run needs the --data it was trained on")

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data, systems
    from mdann.models import trainable_mask, true_dynamics
    from mdann.rollout import Integrator, step_counts
    from mdann.train import (
        Guard,
        TrainConfig,
        batch_indices,
        build_optimizer,
        init_optimizer_state,
        load_run,
        make_step,
    )
    from mdann.windows import AUTO_CANDIDATES, loss_scales, make_windows, order_by_difficulty, window_difficulty

    if args.data:
        dataset = data.load_dataset(args.data)
    else:
        with tempfile.TemporaryDirectory() as scratch:
            system = systems.make_system("double-pendulum", {"m2": args.m2})
            data.save_dataset(data.generate_dataset(system, data.DatasetConfig()), scratch)
            dataset = data.load_dataset(scratch)
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5)
    grouped = next(c for c in AUTO_CANDIDATES if c.method == "dopri5")
    difficulty = window_difficulty(dataset, windows, grouped)
    truth, times = true_dynamics(dataset.system), jnp.asarray(windows.times)
    shared_count = eqx.filter_jit(lambda q, v: step_counts(truth, q, v, times, grouped, shared=True))

    lines = [f"Solver work per training batch of 200 windows, true dynamics, {grouped.describe()} "
             f"(per-window steps: median {np.median(difficulty):.0f}, p90 {np.percentile(difficulty, 90):.0f}, "
             f"max {difficulty.max()}), mean of {args.batches} batches:", "",
             "| groups | window-steps per batch | equivalent shared steps | work vs 1 group |", "|---|---|---|---|"]
    work = {}
    for groups in (1, 2, 4, 5, 8):
        totals = []
        for k in range(args.batches):
            index = order_by_difficulty(batch_indices(0, k, windows.count, 200), difficulty)
            total = 0
            for rows in np.split(index, groups):
                total += len(rows) * int(shared_count(jnp.asarray(windows.q[rows, 0]), jnp.asarray(windows.v[rows, 0])))
            totals.append(total)
        work[groups] = float(np.mean(totals))
        lines.append(f"| {groups} | {work[groups]:.0f} | {work[groups] / 200:.1f} | {work[groups] / work[1]:.2f} |")
        print(lines[-1], flush=True)

    if args.run:
        model, header = load_run(args.run, dataset)
        config = TrainConfig(**header["config"])
        recorded = Integrator.from_json(header["integrator"])
        if recorded.method != "dopri5":
            parser.error(f"{args.run} was trained with {recorded.describe()}, not dopri5")
        params, static = eqx.partition(model, trainable_mask(model))
        optimizer = build_optimizer(config)
        opt_state = init_optimizer_state(optimizer, params, 1)
        scale_q, scale_v = (jnp.asarray(s, jnp.float32) for s in loss_scales(dataset.train.q, dataset.train.v, config.loss_scale))
        window_q, window_v, times32 = jnp.asarray(windows.q, jnp.float32), jnp.asarray(windows.v, jnp.float32), jnp.asarray(windows.times, jnp.float32)
        variants = {1: dataclasses.replace(recorded, groups=1), 5: dataclasses.replace(recorded, groups=5)}
        steps = {g: make_step(optimizer, integrator) for g, integrator in variants.items()}

        def run(groups: int, k: int) -> float:
            index = batch_indices(config.seed, header["step"] + k, windows.count, config.batch)
            if groups > 1:
                index = order_by_difficulty(index, difficulty)
            index = jnp.asarray(index)
            started = time.perf_counter()
            out = steps[groups](params, static, opt_state, Guard.fresh(1, jnp.float32), jnp.asarray(k, jnp.int32),
                                window_q[index], window_v[index], times32, scale_q, scale_v)
            jax.block_until_ready(out)
            return time.perf_counter() - started

        compile_seconds = {g: run(g, 0) for g in steps}
        samples = {g: [] for g in steps}
        for k in range(1, args.repeats + 1):
            for g in steps:
                samples[g].append(run(g, k))
        medians = {g: float(np.median(s)) for g, s in samples.items()}
        lines += ["", f"Training step of {args.run} (step {header['step']}, {config.model}), median of {args.repeats}, alternated:", "",
                  "| groups | compile s | step s | speed-up |", "|---|---|---|---|"]
        for g in steps:
            lines.append(f"| {g} | {compile_seconds[g]:.1f} | {medians[g]:.3f} | {medians[1] / medians[g]:.2f}× |")
            print(lines[-1], flush=True)

    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Grouped dopri5 training solves", text, sys.argv)


if __name__ == "__main__":
    main()
