"""Accuracy analysis: does a gentler initial potential let MDANN's heavy mass learn faster?

`benchmarks/initial_gradients.py` finds MDANN's fresh potential pushing harder than the other arms' and its first
log-mass gradients larger, and `mass_adam_state.py` finds Adam's second moment still carrying those gradients at step
100. This script tests the link by intervention: it trains a run's configuration again (its `run.json`, seed included)
with MDANN's per-body and pairwise term weights c_i, c_ij (Eq. 10, 0.5 at initialization) multiplied by FACTOR at
initialization (the model option `initial_term_weight`), which scales the fresh potential and its force by FACTOR and
changes nothing else. It then prints the heavy body's log-mass travel as a fraction of the summed learning rate
(`mass_ratio_history.py --travel`) and the learned light-to-heavy ratio, beside the original run's.

    python benchmarks/initial_force_scale.py RUN --data DIR --out SCRATCH [--factor 0.1] [--until 1000]

RUN is an MDANN run's directory (modular potential), DIR its dataset, SCRATCH a new directory for the retraining
(given again, the retraining is continued; its `intervention.json` records the factor and its `run.json` the
configuration trained). The retrainings under `results/energy-gap/runs/`, made before the option existed, scaled the
weights after building the model, to the same initial model; their `run.json` holds the original configuration. Steps
0–1000 of the coupled pendulum took about 25 min beside a two-worker training run on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mass_ratio_history import heavy_log_mass_travel, learned_ratios, ratio_at
from mdann import runtime
from mdann._io import atomic_write_json
from mdann.config import TrainConfig
from mdann.data import load_dataset
from mdann.train import CHECKPOINT, train

STOPS = [250, 500, 1000, 2000, 4000, 8000]


def gentler_start(config: TrainConfig, factor: float) -> TrainConfig:
    """``config`` with MDANN's term weights c_i, c_ij starting at ``factor`` times their value: the model option
    ``initial_term_weight`` (0.5 by default), which scales the fresh potential and its force by ``factor``."""
    if config.model != "mdann" or config.options.get("potential", "modular") != "modular":
        raise SystemExit(f"{config.model} has no modular potential whose term weights could be scaled")
    weight = factor * float(config.options.get("initial_term_weight", 0.5))
    return dataclasses.replace(config, options={**config.options, "initial_term_weight": weight})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="the MDANN run whose configuration is trained again (its run.json)")
    parser.add_argument("--data", type=Path, required=True, help="the run's dataset directory")
    parser.add_argument("--out", type=Path, required=True, help="a directory for the retraining (continued if it holds one)")
    parser.add_argument("--factor", type=float, default=0.1, help="multiplies the initial term weights c_i, c_ij")
    parser.add_argument("--until", type=int, default=1000, help="train to this step")
    args = parser.parse_args()
    runtime.configure()
    runtime.interrupt_on_termination()  # a kill checkpoints the retraining before it stops
    config = gentler_start(TrainConfig(**json.loads((args.run / "run.json").read_text())["config"]), args.factor)
    dataset = load_dataset(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out / "intervention.json",
        {"script": "benchmarks/initial_force_scale.py", "original_run": str(args.run), "initial_term_weights_factor": args.factor,
         "note": "run.json's config is the original run's with the option initial_term_weight multiplied by the factor"})
    try:
        train(dataset, config, args.out, resume=(args.out / CHECKPOINT).exists(), until=args.until, report=lambda _: None,
              progress=False)
    except KeyboardInterrupt:
        raise SystemExit(f"stopped; {args.out / CHECKPOINT} holds the retraining, continued when given again") from None
    stops = [stop for stop in STOPS if stop <= args.until]
    print(f"{args.run} again with the initial term weights ×{args.factor:g}, to step {args.until}\n")
    starts = ["start"] + [str(stop) for stop in stops[:-1]]
    print("| run | " + " | ".join(f"travel {a}–{b}" for a, b in zip(starts, stops)) + " | " + " | ".join(f"ratio at {stop}" for stop in stops) + " |")
    print("|---|" + "---|" * (2 * len(stops)))
    for name, directory in ((f"original ({args.run.name})", args.run), (f"term weights ×{args.factor:g}", args.out)):
        travel = heavy_log_mass_travel(directory / "history.jsonl", stops)
        ratios = learned_ratios(directory / "history.jsonl")
        cells = ["—" if x is None else f"{x:.3f}" for x in travel] + ["—" if r is None else f"{r:.4f}" for r in (ratio_at(ratios, s) for s in stops)]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
