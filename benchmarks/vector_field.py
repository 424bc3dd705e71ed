"""Benchmark: the cost of one right-hand side of each model, where a training step spends its time.

A dopri5 training step evaluates the model's accelerations at every stage of every solver step and
then pulls the loss gradient back through each of them, so its cost is (solver stages) × (the cost
of one evaluation and of its vector-Jacobian product). This measures that cost inside one compiled
loop of ``--evaluations`` evaluations (no Python dispatch in the figure), for each model on the
double pendulum (m2 = 100; untrained networks of the paper's sizes, float32), at the batch sizes of
one difficulty group (40 windows) and of a whole batch (200); with XLA's count of the floating-point
work and the achieved GFLOP/s against a measured matrix-multiply peak.

    python benchmarks/vector_field.py [--batches 40 200] [--models clnn mdann] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

from _record import append_result, median_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", nargs="+", type=int, default=[40, 200])
    parser.add_argument("--models", nargs="+", default=["node", "mechanics-nn", "clnn", "mdann"])
    parser.add_argument("--evaluations", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data, systems
    from mdann.models import cast_floating
    from mdann.rollout import _BatchedModel
    from mdann.train import TrainConfig, build_model

    with tempfile.TemporaryDirectory() as scratch:
        dataset = data.generate_dataset(systems.make_system("double-pendulum", {"m2": 100.0}), data.DatasetConfig(n_train=10, n_test=2))
        data.save_dataset(dataset, scratch)
        dataset = data.load_dataset(scratch)

    a = jnp.ones((2048, 2048), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    jax.block_until_ready(matmul(a))
    peak = 2 * 2048**3 / median_seconds(lambda: jax.block_until_ready(matmul(a)), 5) / 1e9

    def loop(evaluate):
        """``evaluate(model, q, v) -> array like q`` repeated in one compiled loop, each evaluation
        depending on the last so that none is skipped."""
        body = lambda model, q, v: jax.lax.fori_loop(  # noqa: E731
            0, args.evaluations, lambda i, acc: acc + evaluate(model, q + 1e-6 * acc, v), jnp.zeros_like(q)
        )
        return eqx.filter_jit(body)

    def accelerations(model, q, v):
        return model(0.0, (q, v))[1]

    def accelerations_vjp(model, q, v):
        out, pull = eqx.filter_vjp(lambda model, q: model(0.0, (q, v))[1], model, q)
        return pull(out)[1]

    lines = [
        "| model | batch | accelerations µs | with their VJP µs | VJP / forward | GFLOP per evaluation + VJP | GFLOP/s |",
        "|---|---|---|---|---|---|---|",
    ]
    states_q = dataset.train.q.reshape((-1,) + dataset.train.q.shape[2:])
    states_v = dataset.train.v.reshape((-1,) + dataset.train.v.shape[2:])
    for model_name in args.models:
        model = _BatchedModel(cast_floating(build_model(TrainConfig(model=model_name), dataset), jnp.float32))
        for batch in args.batches:
            chosen = np.linspace(0, states_q.shape[0] - 1, batch).astype(int)  # states spread over the trajectories
            q, v = jnp.asarray(states_q[chosen], jnp.float32), jnp.asarray(states_v[chosen], jnp.float32)
            timings = {}
            for name, evaluate in (("forward", accelerations), ("vjp", accelerations_vjp)):
                compiled = loop(evaluate)
                jax.block_until_ready(compiled(model, q, v))
                timings[name] = median_seconds(lambda: jax.block_until_ready(compiled(model, q, v)), args.repeats) / args.evaluations
            one = eqx.filter_jit(accelerations_vjp).lower(model, q, v).compile().compiled.cost_analysis()
            flops = float((one[0] if isinstance(one, (list, tuple)) else one)["flops"])
            lines.append(
                f"| {model_name} | {batch} | {1e6 * timings['forward']:.0f} | {1e6 * timings['vjp']:.0f} | "
                f"{timings['vjp'] / timings['forward']:.1f} | {flops / 1e9:.4f} | {flops / timings['vjp'] / 1e9:.0f} |"
            )
            print(lines[-1], flush=True)
    lines += ["", f"Matrix-multiply peak (f32, 2048², this process): {peak:.0f} GFLOP/s. "
              f"Each figure: median of {args.repeats} loops of {args.evaluations} evaluations."]
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("One right-hand side of each model", text, sys.argv)


if __name__ == "__main__":
    main()
