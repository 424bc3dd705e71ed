"""Benchmark: the training step of a trained model under each candidate training integrator.

A double-pendulum training step costs (stage evaluations of the model per step) × (the cost of one
evaluation with its gradient). Adaptive dopri5 needs more steps as a model learns the stiff mass
ratio, rejects some, and its checkpointed adjoint evaluates each stage again in the backward pass;
a per-window RK4 schedule (each window the fewest substeps its *true* dynamics need, each group of
the sorted batch those of its hardest window) costs the same at every stage of training and stores
its stages. This script loads a run's checkpoint (``--run``, trained on ``--data``) and times, in
one process and in interleaved rounds, the step of that model under each integrator on the same
batches; it prints each integrator's floor (the true dynamics through it, on every window),
stage evaluations per step and the median step time.

    python benchmarks/training_integrators.py --data DIR --run RUN [--candidates dopri5/1e-4/5 tsit5/1e-4/5 ...]
        [--rounds 3] [--repeats 4] [--no-record]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from _record import append_result, forward_evaluations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset directory the run was trained on")
    parser.add_argument("--run", required=True, help="run directory with a checkpoint")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    parser.add_argument("--repeats", type=int, default=4, help="steps per integrator and round (default 4)")
    parser.add_argument(
        "--candidates", nargs="+", default=["dopri5/1e-4/5", "rk4-per-window/5", "dopri5/1e-4/10", "rk4-per-window/10"],
        help="integrators as METHOD/RTOL/GROUPS (adaptive: dopri5, tsit5, bosh3, dopri8; atol = rtol / 100) or "
             "rk4-per-window/GROUPS; the first is the reference (default: dopri5/1e-4/5 rk4-per-window/5 dopri5/1e-4/10 "
             "rk4-per-window/10)",
    )
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from mdann import data
    from mdann.models import trainable_mask
    from mdann.rollout import make_integrator
    from mdann.train import (
        Guard,
        TrainConfig,
        batch_indices,
        build_optimizer,
        init_optimizer_state,
        load_run,
        make_step,
    )
    from mdann.windows import (
        PER_WINDOW_DEFAULT,
        group_levels,
        integrator_floor,
        loss_scales,
        make_windows,
        order_by_difficulty,
        window_difficulty,
    )

    dataset = data.load_dataset(args.data)
    model, header = load_run(args.run, dataset)
    config = TrainConfig(**header["config"])
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    scales = loss_scales(dataset.train.q, dataset.train.v, config.loss_scale)
    candidates = {}
    for spec in args.candidates:
        parts = spec.split("/")
        if parts[0] == "rk4-per-window" and len(parts) == 2:
            candidates[f"rk4 per window, {parts[1]} groups"] = dataclasses.replace(PER_WINDOW_DEFAULT, groups=int(parts[1]))
        elif len(parts) == 3:
            rtol = float(parts[1])
            candidates[f"{parts[0]} rtol {rtol:g}, {parts[2]} groups"] = make_integrator(parts[0], rtol=rtol, atol=rtol / 100, groups=int(parts[2]))
        else:
            parser.error(f"malformed candidate {spec!r}; write METHOD/RTOL/GROUPS or rk4-per-window/GROUPS")

    params, static = eqx.partition(model, trainable_mask(model))
    optimizer = build_optimizer(config)
    opt_state = init_optimizer_state(optimizer, params, 1)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    scale_q, scale_v = f32(scales[0]), f32(scales[1])
    window_q, window_v, times = f32(windows.q), f32(windows.v), f32(windows.times)
    prepared = {}
    for name, integrator in candidates.items():
        floor = integrator_floor(dataset, windows, integrator, scales, chunk=config.batch)
        difficulty = window_difficulty(dataset, windows, integrator)
        prepared[name] = (integrator, make_step(optimizer, integrator), difficulty, floor)
        print(f"{name}: floor mean {floor['mean']:.2e}, max {floor['max']:.2e}", flush=True)

    def run(name: str, k: int) -> tuple[float, float]:
        integrator, step, difficulty, _ = prepared[name]
        index = order_by_difficulty(batch_indices(config.seed, header["step"] + k, windows.count, config.batch), difficulty)
        levels = group_levels(index, difficulty, integrator)
        started = time.perf_counter()
        out = step(params, static, opt_state, Guard.fresh(1, jnp.float32), jnp.asarray(k, jnp.int32), window_q[index], window_v[index],
                   times, scale_q, scale_v, None if levels is None else jnp.asarray(levels))
        jax.block_until_ready(out)
        return time.perf_counter() - started, float(out[3])

    model32 = eqx.combine(params, static)

    def stage_evaluations(name: str, k: int) -> float:
        integrator, _, difficulty, _ = prepared[name]
        index = order_by_difficulty(batch_indices(config.seed, header["step"] + k, windows.count, config.batch), difficulty)
        return forward_evaluations(model32, window_q[index, 0], window_v[index, 0], times, integrator, group_levels(index, difficulty, integrator))

    compile_seconds = {name: run(name, 0)[0] for name in prepared}
    samples: dict[str, list[float]] = {name: [] for name in prepared}
    losses: dict[str, list[float]] = {name: [] for name in prepared}
    for _ in range(args.rounds):
        for name in prepared:
            round_samples = []
            for k in range(1, args.repeats + 1):
                seconds, loss = run(name, k)
                round_samples.append(seconds)
                losses[name].append(loss)
            samples[name].append(float(np.median(round_samples)))
    medians = {name: float(np.median(s)) for name, s in samples.items()}
    reference = medians[next(iter(prepared))]
    lines = [f"Training step of {args.run} (step {header['step']}, {config.model}, batch {config.batch}), median over {args.rounds} "
             f"interleaved rounds of the median of {args.repeats} steps (the same batches for every integrator):", "",
             "| integrator | floor mean | floor max | group-evaluations per step (forward) | compile s | step s | speed-up | first-batch loss |",
             "|---|---|---|---|---|---|---|---|"]
    for name, (integrator, _, _, floor) in prepared.items():
        evaluations = np.mean([stage_evaluations(name, k) for k in range(1, args.repeats + 1)])
        lines.append(f"| {name} | {floor['mean']:.1e} | {floor['max']:.1e} | {evaluations:.0f} | {compile_seconds[name]:.1f} | "
                     f"{medians[name]:.3f} | {reference / medians[name]:.2f}× | {losses[name][0]:.6e} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Training integrators on a trained model", text, sys.argv)


if __name__ == "__main__":
    main()
