"""Accuracy analysis: how much of a table entry is the evaluation solver's, and what a tighter one shows.

SPEC §6.1 rolls trained models out with the paper's dopri5 at rtol 1e-6 / atol 1e-9. On the stiff double
pendulum that solver's own error is as large as a good model's (the exact dynamics through it score
MSE_E ≈ 36 J² at m2 = 100 over 15 s, the `exact dynamics, same solver` row of the report). This script
rolls out the exact dynamics and trained runs of a reproduction again with a tighter dopri5 and prints
both evaluations side by side, so that the model's own error can be read where the SPEC one is at the floor.

    python benchmarks/evaluation_tolerance.py results/paper double-pendulum-m2=100 mdann
    python benchmarks/evaluation_tolerance.py results/paper double-pendulum-m2=200 mdann --rtol 1e-9 --atol 1e-12

Prints one table (no file is written: this backs the discussion in results/paper/notes.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from mdann import _io, runtime
from mdann.data import load_dataset
from mdann.metrics import EVALUATION_INTEGRATOR, FLOOR_DIRECTORY, METRICS_FILE, evaluate
from mdann.models import true_dynamics
from mdann.rollout import Dopri5
from mdann.train import load_run

KEYS = ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s")


def _row(label: str, integrator: str, metrics: dict, seconds: float | None) -> str:
    cells = " | ".join(f"{metrics[key]['mean']:.3g}" for key in KEYS)
    return f"| {label} | {integrator} | {cells} | {metrics['fallback_rollouts']} / {metrics['failed_rollouts']} | {'—' if seconds is None else f'{seconds:.0f}'} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a reproduction directory (holds data/ and runs/)")
    parser.add_argument("setting", help="a setting of it, e.g. double-pendulum-m2=100")
    parser.add_argument("models", nargs="*", help="trained methods of that setting")
    parser.add_argument("--rtol", type=float, default=1e-9)
    parser.add_argument("--atol", type=float, default=1e-12)
    args = parser.parse_args()
    runtime.configure()
    dataset = load_dataset(args.out / "data" / args.setting)
    tight = Dopri5(rtol=args.rtol, atol=args.atol, max_steps=1_000_000)
    print(f"{args.setting}: means over {dataset.test.q.shape[0]} test trajectories of {dataset.test.t[-1]:g} s; "
          "the SPEC rows are read from the reproduction's files, the others computed now\n")
    print("| model | evaluation solver | MSE_q (m²) | MSE_E (J²) | MSE_q first 5 s | MSE_E first 5 s | fallbacks / failed | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    subjects = [("exact dynamics", args.out / "data" / args.setting / FLOOR_DIRECTORY)]
    subjects += [(name, args.out / "runs" / args.setting / name) for name in args.models]
    for name, directory in subjects:
        spec = _io.read_json_or_none(directory / METRICS_FILE)
        if spec is not None:
            print(_row(name, EVALUATION_INTEGRATOR.describe(), spec, None))
        model = true_dynamics(dataset.system) if name == "exact dynamics" else load_run(directory, dataset)[0]
        started = time.perf_counter()
        metrics = evaluate(model, dataset, model_name=name, integrator=tight)[0].to_json()
        print(_row(name, tight.describe(), metrics, time.perf_counter() - started))


if __name__ == "__main__":
    main()
