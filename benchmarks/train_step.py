"""Benchmark: training-step time of each model, and evaluation time of 100 test rollouts.

For each system (coupled pendulum 3D, double pendulum m2 = 100; paper protocol data generated in a
temporary directory) and each model: compile time of the training step, then the median of
``--repeats`` steps (batch 200, windows of C = 5, float32, the training integrator chosen by the
floor). Then the evaluation of 100 test rollouts of 15 s (dopri5 1e-6 / 1e-9, float64) of the true
dynamics run through the CLNN model class (what a well-trained CLNN costs).

    python benchmarks/train_step.py [--systems coupled-pendulum double-pendulum] [--repeats 10] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from _record import append_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", nargs="+", default=["coupled-pendulum", "double-pendulum"])
    parser.add_argument("--models", nargs="+", default=["node", "mechanics-nn", "clnn", "mdann"])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data, systems
    from mdann.metrics import evaluate
    from mdann.models import parameter_count, trainable_mask, true_dynamics
    from mdann.train import Guard, TrainConfig, batch_indices, build_model, build_optimizer, make_step
    from mdann.windows import choose_integrator, loss_scales, make_windows, order_by_difficulty, window_difficulty

    lines = ["| system | model | parameters | integrator | compile s | step ms (median) | steps/s |", "|---|---|---|---|---|---|---|"]
    evaluation_lines = []
    for system_name in args.systems:
        with tempfile.TemporaryDirectory() as scratch:
            dataset = data.generate_dataset(systems.make_system(system_name), data.DatasetConfig())
            data.save_dataset(dataset, scratch)
            dataset = data.load_dataset(scratch)
        windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5)
        scales = loss_scales(dataset.train.q, dataset.train.v, "std")
        integrator, _ = choose_integrator(TrainConfig(model="clnn"), dataset, windows, scales, report=lambda _: None)
        difficulty = window_difficulty(dataset, windows, integrator)  # batches ordered as in training
        times = jnp.asarray(windows.times, jnp.float32)
        scale_q, scale_v = jnp.asarray(scales[0], jnp.float32), jnp.asarray(scales[1], jnp.float32)
        for model_name in args.models:
            config = TrainConfig(model=model_name)
            model = build_model(config, dataset)
            params, static = eqx.partition(model, trainable_mask(model))
            optimizer = build_optimizer(config)
            opt_state = optimizer.init(params)
            step = make_step(optimizer, integrator)

            def batch(k):
                index = order_by_difficulty(batch_indices(0, k, windows.count, config.batch), difficulty)
                return jnp.asarray(windows.q[index], jnp.float32), jnp.asarray(windows.v[index], jnp.float32)

            started = time.perf_counter()
            out = step(params, static, opt_state, Guard.fresh(1, jnp.float32), jnp.asarray(0, jnp.int32), *batch(0), times, scale_q, scale_v)
            jax.block_until_ready(out)
            compile_seconds = time.perf_counter() - started
            samples = []
            for k in range(1, args.repeats + 1):
                q, v = batch(k)
                started = time.perf_counter()
                out = step(out[0], static, out[1], out[2], jnp.asarray(k, jnp.int32), q, v, times, scale_q, scale_v)
                jax.block_until_ready(out)
                samples.append(time.perf_counter() - started)
            median = float(np.median(samples))
            lines.append(
                f"| {system_name} | {model_name} | {parameter_count(model)} | {integrator.describe()} | "
                f"{compile_seconds:.1f} | {1e3 * median:.0f} | {1 / median:.1f} |"
            )
            print(lines[-1], flush=True)
        started = time.perf_counter()
        metrics = evaluate(true_dynamics(dataset.system), dataset)[0].to_json()
        first = time.perf_counter() - started
        started = time.perf_counter()
        evaluate(true_dynamics(dataset.system), dataset)
        second = time.perf_counter() - started
        evaluation_lines.append(
            f"| {system_name} | {first:.1f} | {second:.1f} | {metrics['mse_q']['mean']:.1e} | {metrics['failed_rollouts']} |"
        )
        print(evaluation_lines[-1], flush=True)

    text = "\n".join(
        ["Training step: batch 200 windows of C = 5, float32, AdamW + clipping; median of "
         f"{args.repeats} steps after compilation.", "", *lines, "",
         "Evaluation: 100 test rollouts of 15 s, dopri5 rtol 1e-6 / atol 1e-9, float64, true dynamics "
         "through the CLNN model class.", "",
         "| system | first call s (with compilation) | second call s | MSE_q of the truth | failed |", "|---|---|---|---|---|",
         *evaluation_lines]
    )
    print(text)
    if not args.no_record:
        append_result("Training step and evaluation", text, sys.argv)


if __name__ == "__main__":
    main()
