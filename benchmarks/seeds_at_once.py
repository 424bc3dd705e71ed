"""Benchmark: K seeds trained at once (``mdann train --seeds K``, one program under ``jax.vmap``)
against K single-seed training steps, the choice behind ``mdann reproduce --seeds K`` training each
seed as a run of its own.

Both forms do the same arithmetic on the same batches (seed s draws the batches of seed s). With
``--run`` the model is that run's checkpoint (a trained model; an adaptive integrator's step count
grows as a model learns) stacked K times, and its integrator; without it, an untrained ``--model``
with fixed-step RK4. Median over interleaved rounds of the median of ``--repeats`` steps, one process.

    python benchmarks/seeds_at_once.py --data DIR [--run RUN | --model M] [--seeds 3] [--rounds 3] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _record import append_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset directory")
    parser.add_argument("--run", help="run directory with a checkpoint trained on --data (default: an untrained --model with RK4)")
    parser.add_argument("--model", default="mdann", help="the untrained model without --run (default mdann)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mdann import data
    from mdann.models import cast_floating, trainable_mask
    from mdann.rollout import RK4, Integrator
    from mdann.train import Guard, TrainConfig, batch_indices, build_model, build_optimizer, init_optimizer_state, load_run, make_step
    from mdann.windows import loss_scales, make_windows, order_by_difficulty, window_difficulty

    dataset = data.load_dataset(args.data)
    k = args.seeds
    if args.run:
        model, header = load_run(args.run, dataset)
        config, start, integrator = TrainConfig(**header["config"]), header["step"], Integrator.from_json(header["integrator"])
        what = f"{args.run} at step {start}"
    else:
        config, start, integrator = TrainConfig(model=args.model, integrator="rk4"), 0, RK4(1)
        model = build_model(config, dataset)
        what = f"an untrained {args.model}"
    model = cast_floating(model, jnp.float32)
    mask = trainable_mask(model)
    stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x] * k) if eqx.is_array(x) else x, model)
    optimizer = build_optimizer(config)
    forms = {}
    for seeds, one_model in ((1, model), (k, stacked)):
        params, static = eqx.partition(one_model, mask)
        forms[seeds] = (make_step(optimizer, integrator, seeds=seeds), params, static, init_optimizer_state(optimizer, params, seeds))
    single = forms[1][0]
    single = getattr(single, "whole", single)  # one program, as a pinned reproduce worker runs it
    forms[1] = (single, *forms[1][1:])
    windows = make_windows(dataset.train.q, dataset.train.v, dataset.train.t, config.window)
    difficulty = window_difficulty(dataset, windows, integrator)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    times = f32(windows.times)
    scale_q, scale_v = (f32(s) for s in loss_scales(dataset.train.q, dataset.train.v, config.loss_scale))

    def batch(step: int, seed: int) -> np.ndarray:
        index = batch_indices(config.seed + seed, start + step, windows.count, config.batch)
        return index if difficulty is None else order_by_difficulty(index, difficulty)

    def separate(step: int):
        fn, params, static, state = forms[1]
        for seed in range(k):
            index = batch(step, seed)
            jax.block_until_ready(fn(params, static, state, Guard.fresh(1, jnp.float32), jnp.asarray(step, jnp.int32),
                                     f32(windows.q[index]), f32(windows.v[index]), times, scale_q, scale_v))

    def together(step: int):
        fn, params, static, state = forms[k]
        index = np.stack([batch(step, seed) for seed in range(k)])
        jax.block_until_ready(fn(params, static, state, Guard.fresh(k, jnp.float32), jnp.asarray(step, jnp.int32),
                                 f32(windows.q[index]), f32(windows.v[index]), times, scale_q, scale_v, None))

    variants = {f"{k} single-seed steps": separate, f"one step of {k} seeds at once": together}
    for run in variants.values():
        run(0)  # compile
    samples: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, run in variants.items():
            seconds = []
            for step in range(1, args.repeats + 1):
                started = time.perf_counter()
                run(step)
                seconds.append(time.perf_counter() - started)
            samples[name].append(float(np.median(seconds)))
    medians = {name: float(np.median(s)) for name, s in samples.items()}
    baseline = medians[next(iter(variants))]
    lines = [f"{config.model} on {dataset.system.name}, {what}, {integrator.describe()}, batch {config.batch} per seed; "
             f"median over {args.rounds} interleaved rounds of the median of {args.repeats} steps:", "",
             "| form | ms | relative to separate steps |", "|---|---|---|"]
    lines += [f"| {name} | {1e3 * value:.0f} | {value / baseline:.2f}× |" for name, value in medians.items()]
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Several seeds at once against one seed at a time", text, sys.argv)


if __name__ == "__main__":
    main()
