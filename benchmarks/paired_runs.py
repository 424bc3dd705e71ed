"""Accuracy analysis: two sets of evaluated runs compared trajectory by trajectory, as the report compares arms.

Reads the per-trajectory errors that `mdann evaluate` (`--tight` for `metrics_tight.json`) stored in each run's
directory; nothing is rolled out again. The i-th run of FIRST is paired with the i-th of SECOND (give them in seed
order), trajectory i with trajectory i, and the pairs of all seeds are pooled into the report's statistic
(`mdann.experiments.paired_comparison`: the median ratio first / second, the share of pairs where the first is lower
and the Wilcoxon signed-rank p-value of the log ratios).

    python benchmarks/paired_runs.py --first RUN ... --second RUN ... [--names A B]

Prints a markdown table: each run's mean and median MSE_E (tight solver) and MSE_q (protocol solver), then the
pooled comparison of each metric. Both runs of a pair must have been evaluated on the same test trajectories.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mdann.experiments import paired_comparison

METRICS = (("MSE_E, tight solver", "metrics_tight.json", "mse_e"), ("MSE_q", "metrics.json", "mse_q"))


def per_trajectory(run: Path, metrics_file: str, metric: str) -> list[float]:
    """The run's per-trajectory ``metric`` from ``metrics_file``, with a clear error where it was not evaluated."""
    path = run / metrics_file
    if not path.exists():
        hint = " --tight" if metrics_file == "metrics_tight.json" else ""
        raise SystemExit(f"{path}: not found (run `mdann evaluate {run} --data DIR{hint}` first)")
    metrics = json.loads(path.read_text())
    return [float(x) for x in metrics["per_trajectory"][metric]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--first", type=Path, nargs="+", required=True, help="runs of the first arm, in seed order")
    parser.add_argument("--second", type=Path, nargs="+", required=True, help="runs of the second arm, paired in order")
    parser.add_argument("--names", nargs=2, default=("first", "second"), help="the two arms' names in the table")
    args = parser.parse_args()
    if len(args.first) != len(args.second):
        raise SystemExit(f"--first has {len(args.first)} runs and --second {len(args.second)}: they are paired one to one")
    errors = {(run, label): per_trajectory(run, metrics_file, metric)
              for run in (*args.first, *args.second) for label, metrics_file, metric in METRICS}
    print(f"| run | {' | '.join(f'{label}: mean | median' for label, _, _ in METRICS)} |")
    print("|---|" + "---|---|" * len(METRICS))
    for name, runs in zip(args.names, (args.first, args.second)):
        for run in runs:
            cells = []
            for label, _, _ in METRICS:
                values = np.asarray(errors[run, label])
                cells += [f"{values.mean():.3g}", f"{np.median(values):.3g}"]
            print(f"| {name} (`{run}`) | " + " | ".join(cells) + " |")
    print()
    for label, _, _ in METRICS:
        first = [errors[run, label] for run in args.first]
        second = [errors[run, label] for run in args.second]
        comparison = paired_comparison(first, second)
        if comparison is None:
            raise SystemExit(f"{label}: the paired runs hold different numbers of test trajectories")
        print(f"{label}, {args.names[0]} / {args.names[1]}: median ratio {comparison['median_ratio']:.3g}, "
              f"{args.names[0]} lower in {comparison['share_lower']:.0%} of {comparison['pairs']} pairs, "
              f"Wilcoxon p = {comparison['p_value']:.2g} ({len(first)} seed(s) pooled)")


if __name__ == "__main__":
    main()
