"""Accuracy analysis: the readings of the paper's Eq. 14 beside SPEC's MSE_E, for trained runs.

The paper does not say how its MSE_E was computed. `mdann evaluate` writes, beside SPEC's reading
(the true energy function on predicted and true states, squared error averaged over time, mean over
the test trajectories), the other readings the text allows (`mse_e_readings` in metrics.json):

- `median`: the median over trajectories instead of the mean;
- `norm_over_k`: ‖Ê − E‖₂ / K per trajectory (a norm over time divided by the step count, the form of
  Finzi's position metric), mean over trajectories;
- `learned_energy`: CLNN's and MDANN's own learned energy on both trajectories, in the model's own
  units (the scale of mass and potential is a gauge the data cannot fix).

This script prints them for each run, with the learned masses and the paper's Table 1 or 2 value:

    python benchmarks/energy_readings.py RUN [RUN ...] [--tight] [--markdown]

Each RUN must have been evaluated (`mdann evaluate RUN --data DIR [--tight]`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mdann.metrics import METRICS_FILE, TIGHT_METRICS_FILE
from mdann.paper import TABLE_1, TABLE_2

PAPER = {"coupled-pendulum": TABLE_1, "double-pendulum": TABLE_2}


def row(run: Path, metrics_file: str) -> dict:
    metrics = json.loads((run / metrics_file).read_text())
    readings = metrics.get("mse_e_readings", {})
    paper = PAPER.get(metrics["system"], {}).get(metrics["model"], {})
    return {
        "run": str(run),
        "model": metrics["model"],
        "masses": metrics.get("masses", {}).get("learned"),
        "mse_q": metrics["mse_q"]["mean"],
        "mse_e": metrics["mse_e"]["mean"],
        "median": readings.get("median"),
        "norm_over_k": readings.get("norm_over_k"),
        "learned_energy": readings.get("learned_energy"),
        "paper_mse_q": paper.get("mse_q", (None,))[0],
        "paper_mse_e": paper.get("mse_e", (None,))[0],
    }


def _cell(value) -> str:
    return "—" if value is None else f"{value:.3g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="evaluated run directories")
    parser.add_argument("--tight", action="store_true", help="read metrics_tight.json (the tight solver's evaluation)")
    args = parser.parse_args()
    rows = [row(run, TIGHT_METRICS_FILE if args.tight else METRICS_FILE) for run in args.runs]
    print("| run | model | learned masses | MSE_q (m²) | paper MSE_q | MSE_E (J²) | median | ‖Ê − E‖₂ / K (J) | own learned energy | paper MSE_E |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        masses = "—" if r["masses"] is None else " : ".join(f"{m:.3g}" for m in r["masses"])
        print(f"| {Path(r['run']).name} | {r['model']} | {masses} | {_cell(r['mse_q'])} | {_cell(r['paper_mse_q'])} | {_cell(r['mse_e'])} | "
              f"{_cell(r['median'])} | {_cell(r['norm_over_k'])} | {_cell(r['learned_energy'])} | {_cell(r['paper_mse_e'])} |")


if __name__ == "__main__":
    main()
