"""Benchmark: a grouped dopri5 training step in one compiled program against two parts on two threads.

``make_step`` returns a :class:`mdann.train.TwoPartStep` for dopri5 in difficulty groups: the
hardest group and the other groups as two compiled calls, on two threads when the process has two
cores. This loads a run's checkpoint (``--run``, trained with dopri5 on ``--data``) and times the
two-part step against its one-program form (``TwoPartStep.whole``) on the same batches, in one
process and in interleaved rounds; it prints the first loss of each and the largest difference of
the updated parameters.

    python benchmarks/two_part_step.py --data DIR --run RUN [--rounds 3] [--repeats 4] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _record import append_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset directory the run was trained on")
    parser.add_argument("--run", required=True, help="run directory with a checkpoint, trained with dopri5")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data
    from mdann.models import cast_floating, trainable_mask
    from mdann.rollout import Integrator
    from mdann.train import (
        Guard,
        TrainConfig,
        TwoPartStep,
        batch_indices,
        build_optimizer,
        init_optimizer_state,
        load_run,
        make_step,
    )
    from mdann.windows import loss_scales, make_windows, order_by_difficulty, window_difficulty

    dataset = data.load_dataset(args.data)
    model, header = load_run(args.run, dataset)
    config, start, integrator = TrainConfig(**header["config"]), header["step"], Integrator.from_json(header["integrator"])
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    difficulty = window_difficulty(dataset, windows, integrator)
    model = cast_floating(model, jnp.float32)
    params, static = eqx.partition(model, trainable_mask(model))
    optimizer = build_optimizer(config)
    opt_state = init_optimizer_state(optimizer, params, 1)
    two_parts = make_step(optimizer, integrator)
    if not isinstance(two_parts, TwoPartStep):
        parser.error(f"{args.run} was trained with {integrator.describe()}: not a grouped adaptive solve")
    variants = {"one program": two_parts.whole, "two parts": two_parts}
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    times = f32(windows.times)
    scale_q, scale_v = (f32(s) for s in loss_scales(dataset.train.q, dataset.train.v, config.loss_scale))

    def run(step, k):
        index = order_by_difficulty(batch_indices(config.seed, start + k, windows.count, config.batch), difficulty)
        out = step(params, static, opt_state, Guard.fresh(1, jnp.float32), jnp.asarray(k, jnp.int32), f32(windows.q[index]),
                   f32(windows.v[index]), times, scale_q, scale_v)
        return jax.block_until_ready(out)

    first = {name: run(step, 0) for name, step in variants.items()}
    run(two_parts, 0)  # the first call traces the parts one after the other; from the second on, two threads
    difference = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(*(jax.tree_util.tree_leaves(out[0]) for out in first.values())))
    samples: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, step in variants.items():
            seconds = []
            for k in range(1, args.repeats + 1):
                started = time.perf_counter()
                run(step, k)
                seconds.append(time.perf_counter() - started)
            samples[name].append(float(np.median(seconds)))
    medians = {name: float(np.median(s)) for name, s in samples.items()}
    lines = [f"Training step of {args.run} (step {start}, {config.model}, {integrator.describe()}), median over {args.rounds} "
             f"interleaved rounds of the median of {args.repeats} steps, the same batches:", "",
             "| step | ms | speed-up | first loss |", "|---|---|---|---|"]
    for name in variants:
        lines.append(f"| {name} | {1e3 * medians[name]:.0f} | {medians['one program'] / medians[name]:.2f}× | {float(first[name][3]):.7e} |")
        print(lines[-1], flush=True)
    lines += ["", f"Largest difference of the updated parameters: {difference:.1e} (float32 summation order)."]
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Two-part training step", text, sys.argv)


if __name__ == "__main__":
    main()
