"""Benchmark: a roofline of one training step, for each model and system of the paper.

A training step integrates a batch of windows and pulls the loss back through every stage the solver
evaluated, so its time is (model evaluations) × (their cost) + (the solver's and optimizer's own
work). For each system (paper-protocol data, generated in a temporary directory or given with
``--data``) and model (untrained, or the model of ``--run``), with the training integrator the floor
search picks, this prints:

- model evaluations per step, at the size of one group of the batch: in the forward pass, evaluated
  again in the backward pass (an adaptive solver's checkpointed loop recomputes each step; the
  fixed-step scan keeps its stages), and pulled back (VJP);
- XLA's count of the floating-point work of one evaluation, and of one evaluation with its VJP;
- the time of one evaluation and of one evaluation with its VJP, in a compiled loop;
- the compute those imply, the measured compiled step, and the rest (solver and optimizer work);
- the achieved GFLOP/s of the step against the matrix-multiply peak measured in the same process;
- with ``--loop``, the time outside the compiled step: ``mdann.train`` on the same data for
  ``--loop-steps`` steps (its per-step time, batches, logging and progress bar included) against the
  same steps of the same compiled step in a bare loop (same seed, so the same batches and parameters).

    python benchmarks/roofline.py [--systems coupled-pendulum double-pendulum] [--models clnn mdann]
        [--data DIR ...] [--run RUN] [--repeats 5] [--loop] [--no-record]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _record import append_result, forward_evaluations, median_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", nargs="+", default=["coupled-pendulum", "double-pendulum"])
    parser.add_argument("--data", nargs="+", help="dataset directories instead of generating --systems")
    parser.add_argument("--models", nargs="+", default=["node", "mechanics-nn", "clnn", "mdann"])
    parser.add_argument("--run", help="a run directory on the (one) --data: roofline of its trained model instead")
    parser.add_argument("--repeats", type=int, default=5, help="training steps timed per model (default 5)")
    parser.add_argument("--evaluations", type=int, default=100, help="evaluations per compiled timing loop (default 100)")
    parser.add_argument("--loop", action="store_true", help="also time mdann.train end to end (the loop around the step)")
    parser.add_argument("--loop-steps", type=int, default=60, help="steps of each loop timing (default 60; the final checkpoint is among them)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    if args.run and (not args.data or len(args.data) != 1):
        parser.error("--run needs the one --data it was trained on")

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data, systems
    from mdann.models import cast_floating, trainable_mask
    from mdann.rollout import _BatchedModel
    from mdann.train import (
        Guard,
        TrainConfig,
        batch_indices,
        build_model,
        build_optimizer,
        init_optimizer_state,
        load_run,
        make_step,
        train,
        training_step,
    )
    from mdann.windows import (
        choose_integrator,
        group_levels,
        loss_scales,
        make_windows,
        order_by_difficulty,
        window_difficulty,
    )

    def flops(function, *operands) -> float:
        analysis = eqx.filter_jit(function).lower(*operands).compile().compiled.cost_analysis()
        return float((analysis[0] if isinstance(analysis, (list, tuple)) else analysis)["flops"])

    def timed_loop(evaluate, model, q, v) -> float:
        """Seconds per call of ``evaluate(model, q, v)`` inside one compiled loop (each call depends
        on the last, so none is skipped)."""
        body = eqx.filter_jit(lambda m, q, v: jax.lax.fori_loop(
            0, args.evaluations, lambda i, acc: acc + evaluate(m, q + 1e-6 * acc, v), jnp.zeros_like(q)))
        jax.block_until_ready(body(model, q, v))
        return median_seconds(lambda: jax.block_until_ready(body(model, q, v)), 5) / args.evaluations

    def forward(model, q, v):
        return model(0.0, (q, v))[1]

    def with_vjp(model, q, v):
        out, pull = eqx.filter_vjp(lambda m, q, v: m(0.0, (q, v))[1], model, q, v)
        return pull(out)[1]

    def loop_overhead(config, dataset, windows, integrator, difficulty) -> str:
        """``mdann.train`` for ``--loop-steps`` steps against the same steps (same seed, batches and
        so the same parameters at every step) of its compiled step in a bare loop over batches
        gathered beforehand, alternated twice; both exclude the first step (compilation)."""
        loop_config = dataclasses.replace(config, steps=args.loop_steps, log_every=10, checkpoint_every=10**6)
        step = training_step(loop_config, integrator)
        model = build_model(loop_config, dataset)
        params, static = eqx.partition(model, trainable_mask(model))
        opt_state = init_optimizer_state(build_optimizer(loop_config), params, 1)
        batches = []
        for k in range(loop_config.steps):
            index = order_by_difficulty(batch_indices(loop_config.seed, k, windows.count, loop_config.batch), difficulty)
            levels = group_levels(index, difficulty, integrator)
            batches.append((jnp.asarray(windows.q[index], jnp.float32), jnp.asarray(windows.v[index], jnp.float32),
                            None if levels is None else jnp.asarray(levels)))
        times32 = jnp.asarray(windows.times, jnp.float32)
        scale_q, scale_v = (jnp.asarray(x, jnp.float32) for x in loss_scales(dataset.train.q, dataset.train.v, loop_config.loss_scale))

        def bare() -> float:
            state = (params, opt_state, Guard.fresh(1, jnp.float32))
            for k, (q, v, levels) in enumerate(batches):
                if k == 1:
                    jax.block_until_ready(state)
                    started = time.perf_counter()
                out = step(*state[:1], static, *state[1:], jnp.asarray(k, jnp.int32), q, v, times32, scale_q, scale_v, levels)
                state = out[:3]
            jax.block_until_ready(state)
            return (time.perf_counter() - started) / (len(batches) - 1)

        def through_train() -> float:
            with tempfile.TemporaryDirectory() as run_dir:
                return train(dataset, loop_config, run_dir, report=lambda _: None, progress=True).summary["seconds_per_step"]

        pairs = [(bare(), through_train()) for _ in range(2)]
        inner, outer = float(np.median([a for a, _ in pairs])), float(np.median([b for _, b in pairs]))
        return f"{1e3 * outer:.0f} vs {1e3 * inner:.0f} ms ({100 * (outer / inner - 1):+.1f} %)"

    square = jnp.ones((2048, 2048), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    jax.block_until_ready(matmul(square))
    peak = 2 * 2048**3 / median_seconds(lambda: jax.block_until_ready(matmul(square)), 5) / 1e9

    datasets = []
    with tempfile.TemporaryDirectory() as scratch:
        if args.data:
            datasets = [data.load_dataset(path) for path in args.data]
        else:
            for name in args.systems:
                directory = Path(scratch) / name
                data.save_dataset(data.generate_dataset(systems.make_system(name), data.DatasetConfig()), directory)
                datasets.append(data.load_dataset(directory))

        lines = [
            "| system | model | integrator | group | evaluations fwd / again / pulled back | GFLOP eval / eval+VJP | "
            "µs eval / eval+VJP | compute ms | step ms | rest ms | step GFLOP/s (% of peak) | mdann.train vs bare loop, per step |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for dataset in datasets:
            system_name = dataset.metadata["system"]["name"]
            windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5)
            scales = loss_scales(dataset.train.q, dataset.train.v, "std")
            integrator, _ = choose_integrator(TrainConfig(model="clnn"), dataset, windows, scales, report=lambda _: None)
            difficulty = window_difficulty(dataset, windows, integrator)
            f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
            window_q, window_v, times = f32(windows.q), f32(windows.v), f32(windows.times)
            scale_q, scale_v = f32(scales[0]), f32(scales[1])
            for model_name in args.models if not args.run else ["(run)"]:
                if args.run:
                    model, header = load_run(args.run, dataset)
                    config, start = TrainConfig(**header["config"]), header["step"]
                    model_name = f"{config.model} (step {start})"
                else:
                    config, start = TrainConfig(model=model_name), 0
                    model = build_model(config, dataset)
                model = cast_floating(model, jnp.float32)
                params, static = eqx.partition(model, trainable_mask(model))
                optimizer = build_optimizer(config)
                opt_state = init_optimizer_state(optimizer, params, 1)
                step = make_step(optimizer, integrator)
                groups = integrator.group_count(config.batch)
                group = config.batch // groups

                def batch(k):
                    index = order_by_difficulty(batch_indices(config.seed, start + k, windows.count, config.batch), difficulty)
                    levels = group_levels(index, difficulty, integrator)
                    return index, None if levels is None else jnp.asarray(levels)

                def run_step(k):
                    index, levels = batch(k)
                    out = step(params, static, opt_state, Guard.fresh(1, jnp.float32), jnp.asarray(k, jnp.int32), window_q[index],
                               window_v[index], times, scale_q, scale_v, levels)
                    jax.block_until_ready(out)

                run_step(0)
                samples = []
                for k in range(1, args.repeats + 1):
                    started = time.perf_counter()
                    run_step(k)
                    samples.append(time.perf_counter() - started)
                step_seconds = float(np.median(samples))

                forward_counts = []
                for k in range(1, args.repeats + 1):
                    index, levels = batch(k)
                    forward_counts.append(forward_evaluations(model, window_q[index, 0], window_v[index, 0], times, integrator, levels))
                evaluations = float(np.mean(forward_counts))
                again = evaluations if integrator.adaptive else 0.0

                batched = _BatchedModel(model)
                q_group, v_group = window_q[:group, 0], window_v[:group, 0]
                flops_eval, flops_vjp = flops(forward, batched, q_group, v_group), flops(with_vjp, batched, q_group, v_group)
                seconds_eval, seconds_vjp = timed_loop(forward, batched, q_group, v_group), timed_loop(with_vjp, batched, q_group, v_group)
                compute = (evaluations + again) * seconds_eval + evaluations * (seconds_vjp - seconds_eval)
                work = (evaluations + again) * flops_eval + evaluations * (flops_vjp - flops_eval)
                rate = work / step_seconds / 1e9

                outside = ""
                if args.loop and not args.run:
                    outside = loop_overhead(config, dataset, windows, integrator, difficulty)

                lines.append(
                    f"| {system_name} | {model_name} | {integrator.describe()} | {group} | {evaluations:.0f} / {again:.0f} / {evaluations:.0f} | "
                    f"{flops_eval / 1e9:.4f} / {flops_vjp / 1e9:.4f} | {1e6 * seconds_eval:.0f} / {1e6 * seconds_vjp:.0f} | "
                    f"{1e3 * compute:.0f} | {1e3 * step_seconds:.0f} | {1e3 * (step_seconds - compute):.0f} | "
                    f"{rate:.0f} ({100 * rate / peak:.0f} %) | {outside or '—'} |"
                )
                print(lines[-1], flush=True)

    text = "\n".join([
        f"Training step: batch 200 windows of C = 5, float32, AdamW + clipping; the integrator the floor search picks; median of "
        f"{args.repeats} steps. Evaluations are of one group of the batch; 'again' counts the stages an adaptive solver's "
        f"checkpointed backward pass evaluates once more. Compute = evaluations × their measured cost; rest = step − compute.",
        "", *lines, "", f"Matrix-multiply peak (f32, 2048², this process): {peak:.0f} GFLOP/s.",
    ])
    print(text)
    if not args.no_record:
        append_result("Roofline of one training step", text, sys.argv)


if __name__ == "__main__":
    main()
