"""Accuracy analysis: how the learned light-to-heavy mass ratio moves during training, read from runs' histories.

Each run's `history.jsonl` logs the learned body masses every few steps (models with a mass matrix only).
For each run this prints the ratio of the lightest to the heaviest learned mass at chosen steps, and how much it
still fell over the last steps of the schedule: a ratio still falling when the learning rate reaches zero was
stopped by the step budget, not settled in a minimum. Nothing is trained or evaluated; the histories are enough.

    python benchmarks/mass_ratio_history.py RUN ... [--steps 500 1000 2000 4000 8000] [--last 2000] [--true-ratio 0.01]

RUN is a training run's directory (`mdann train --out RUN`, or `results/paper/runs/SETTING/METHOD[-seedN]`).
Prints a markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mdann.runs import readable_history


def learned_ratios(history: Path) -> list[tuple[int, float, float]]:
    """(step, lightest / heaviest learned mass, learning rate) for each readable row of ``history`` that has masses
    (a running training's half-written last line is skipped, as the report does)."""
    return [(int(row["step"]), min(row["masses"]) / max(row["masses"]), float(row.get("lr", float("nan"))))
            for row in readable_history(history) or [] if "masses" in row]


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
        print(f"| {run.parent.name}/{run.name} | " + " | ".join(cells) + f" | {fall} | {end_lr:.2g} |")


if __name__ == "__main__":
    main()
