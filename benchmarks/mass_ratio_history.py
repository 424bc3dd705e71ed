"""Accuracy analysis: how the learned light-to-heavy mass ratio moves during training, read from runs' histories.

Each run's `history.jsonl` logs the learned body masses every few steps (models with a mass matrix only).
For each run this prints the ratio of the lightest to the heaviest learned mass at chosen steps, and how much it
still fell over the last steps of the schedule: a ratio still falling when the learning rate reaches zero was
stopped by the step budget, not settled in a minimum. Nothing is trained or evaluated; the histories are enough.

With `--travel` it prints, for the same step intervals, how far the heaviest body's log-mass moved as a fraction of
the learning rate summed over the interval: AdamW moves a parameter by at most about the learning rate per step,
so a fraction near 1 is a mass moving as fast as the optimizer allows, a small one a mass it holds back
(`benchmarks/mass_adam_state.py` tells why). The learning rate is the logged one, the other parameters'; with
`--mass-lr-factor F` the masses' own is F times it, and the fraction can reach F.

    python benchmarks/mass_ratio_history.py RUN ... [--steps 500 1000 2000 4000 8000] [--last 2000] [--true-ratio 0.01] [--travel]

RUN is a training run's directory (`mdann train --out RUN`, or `results/paper/runs/SETTING/METHOD[-seedN]`).
Prints a markdown table.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from mdann.runs import readable_history


def learned_ratios(history: Path) -> list[tuple[int, float, float]]:
    """(step, lightest / heaviest learned mass, learning rate) for each readable row of ``history`` that has masses
    (a running training's half-written last line is skipped, as the report does)."""
    return [(int(row["step"]), min(row["masses"]) / max(row["masses"]), float(row.get("lr", float("nan"))))
            for row in readable_history(history) or [] if "masses" in row]


def heavy_log_mass_travel(history: Path, steps: list[int]) -> list[float | None]:
    """For each interval between consecutive ``steps`` (the first from the first logged step), the heaviest body's
    net change of log-mass divided by the learning rate summed over the interval; None where the run does not cover it."""
    rows = [row for row in readable_history(history) or [] if "masses" in row]
    heaviest = int(np.argmax(rows[-1]["masses"]))
    points = [(int(row["step"]), math.log(row["masses"][heaviest]), float(row["lr"])) for row in rows]
    fractions, start = [], points[0][0]
    for stop in steps:
        begin = [point for point in points if point[0] <= start]
        inside = [point for point in points if start < point[0] <= stop]
        if not begin or not inside or points[-1][0] < stop:
            fractions.append(None)
        else:
            previous = [begin[-1][0]] + [step for step, _, _ in inside[:-1]]
            summed_lr = sum(lr * (step - before) for (step, _, lr), before in zip(inside, previous))  # lr logged every few steps
            fractions.append((inside[-1][1] - begin[-1][1]) / summed_lr)
        start = max(start, stop)
    return fractions


def label(run: Path) -> str:
    """A run's setting and name (``coupled-pendulum/mdann``), however its directory was given."""
    return "/".join(run.resolve().parts[-2:])


def ratio_at(rows: list[tuple[int, float, float]], step: int) -> float | None:
    """The ratio logged last at or before ``step``; None before the first row or past the run's end."""
    before = [ratio for logged, ratio, _ in rows if logged <= step]
    if not before or rows[-1][0] < step:
        return None
    return before[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="training run directories (each with a history.jsonl)")
    parser.add_argument("--steps", type=int, nargs="+", default=[500, 1000, 2000, 4000, 8000], help="steps at which to read the ratio")
    parser.add_argument("--last", type=int, default=2000, help="report how much the ratio fell over this many final steps")
    parser.add_argument("--travel", action="store_true", help="also print the heaviest log-mass's travel per summed learning rate between the steps")
    parser.add_argument("--true-ratio", type=float, help="the system's true lightest / heaviest mass, to print the learned ratio as a multiple of it")
    args = parser.parse_args()
    histories = {}
    for run in args.runs:
        history = run / "history.jsonl"
        if not history.is_file():
            raise SystemExit(f"{history} does not exist: pass training run directories")
        histories[run] = learned_ratios(history)
        if not histories[run]:
            raise SystemExit(f"{history} logs no masses: its model has no learned mass matrix")
    unit = "" if args.true_ratio is None else " (× true)"
    scale = 1.0 if args.true_ratio is None else args.true_ratio
    print("| run | " + " | ".join(f"step {step}{unit}" for step in args.steps) + f" | fall over the last {args.last} steps | lr at the end |")
    print("|---|" + "---|" * (len(args.steps) + 2))
    for run, rows in histories.items():
        cells = ["—" if (r := ratio_at(rows, step)) is None else f"{r / scale:.4g}" for step in args.steps]
        end_step, end_ratio, end_lr = rows[-1]
        earlier = ratio_at(rows, end_step - args.last)
        fall = "—" if earlier is None else f"{100 * (1 - end_ratio / earlier):.1f} %"
        print(f"| {label(run)} | " + " | ".join(cells) + f" | {fall} | {end_lr:.2g} |")
    if args.travel:
        bounds = [min(rows[0][0] for rows in histories.values())] + args.steps  # the travel starts at the first logged step
        print("\nTravel of the heaviest body's log-mass per summed learning rate:\n")
        print("| run | " + " | ".join(f"steps {a}–{b}" for a, b in zip(bounds, bounds[1:])) + " |")
        print("|---|" + "---|" * len(args.steps))
        for run in histories:
            fractions = heavy_log_mass_travel(run / "history.jsonl", args.steps)
            print(f"| {label(run)} | " + " | ".join("—" if f is None else f"{f:+.3f}" for f in fractions) + " |")


if __name__ == "__main__":
    main()
