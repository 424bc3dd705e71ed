"""Accuracy analysis: how a trained model's MSE_E spreads over the test trajectories, and which ones carry it.

Reads the per-trajectory errors that `mdann evaluate` (or `mdann reproduce`) stored in a run's metrics file —
nothing is rolled out again — and prints, per setting: the mean, the median and the quartiles of MSE_E and
MSE_q, the three worst trajectories with their initial true energy, and the rank (Spearman) correlation of
MSE_E with the initial energy and with the largest body speed along the true trajectory, and how many
training samples are as fast as a typical test trajectory gets.

    python benchmarks/per_trajectory.py results/paper mdann double-pendulum-m2=100 double-pendulum-m2=300 --tight

Prints one table per setting (no file is written: this backs the discussion in results/paper/notes.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's ρ: the Pearson correlation of the ranks (the values here have no ties)."""
    return float(np.corrcoef(np.argsort(np.argsort(x)), np.argsort(np.argsort(y)))[0, 1])


def spread(out: Path, setting: str, model: str, metrics_file: str) -> list[tuple[str, str]]:
    """(label, value) rows describing the per-trajectory errors of ``model`` on ``setting``."""
    metrics_path = out / "runs" / setting / model / metrics_file
    if not metrics_path.exists():
        raise SystemExit(f"{metrics_path}: not found (train and evaluate the run first)")
    if not (out / "data" / setting / "test.npz").exists():
        raise SystemExit(f"{out / 'data' / setting}: no dataset (a sitting of the reproduction regenerates it)")
    per_trajectory = json.loads(metrics_path.read_text())["per_trajectory"]
    mse_e, mse_q = np.asarray(per_trajectory["mse_e"]), np.asarray(per_trajectory["mse_q"])
    with np.load(out / "data" / setting / "test.npz") as test:
        initial_energy = test["energy"][:, 0]
        largest_speed = np.linalg.norm(test["v"], axis=-1).max(axis=(1, 2))
    with np.load(out / "data" / setting / "train.npz") as train:
        training_speed = np.linalg.norm(train["v"], axis=-1).max(axis=-1)  # fastest body, per sample
    rows = []
    for name, values in (("MSE_E (J²)", mse_e), ("MSE_q (m²)", mse_q)):
        quartiles = np.percentile(values, [25, 50, 75])
        rows.append((f"{name}: mean / median", f"{values.mean():.3g} / {quartiles[1]:.3g}"))
        rows.append((f"{name}: quartiles, max", f"{quartiles[0]:.3g} – {quartiles[2]:.3g}, {values.max():.3g}"))
    for index in np.argsort(mse_e)[::-1][:3]:
        rows.append((f"trajectory {index}", f"MSE_E {mse_e[index]:.3g} J², initial energy {initial_energy[index]:.4g} J, "
                                            f"largest speed {largest_speed[index]:.3g} m/s"))
    rows.append(("ρ(MSE_E, initial energy)", f"{rank_correlation(mse_e, initial_energy):.2f}"))
    rows.append(("ρ(MSE_E, largest speed)", f"{rank_correlation(mse_e, largest_speed):.2f}"))
    typical = np.median(largest_speed)
    rows.append(("median largest speed (m/s)", f"{typical:.3g}"))
    rows.append(("training samples faster than that", f"{100 * np.mean(training_speed > typical):.3g} %"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a reproduction directory (holds data/ and runs/)")
    parser.add_argument("model", help="a trained method, e.g. mdann")
    parser.add_argument("settings", nargs="+", help="settings of the reproduction, e.g. double-pendulum-m2=100")
    parser.add_argument("--tight", action="store_true", help="read metrics_tight.json (the tight evaluation solver)")
    args = parser.parse_args()
    metrics_file = "metrics_tight.json" if args.tight else "metrics.json"
    for setting in args.settings:
        rows = spread(args.out, setting, args.model, metrics_file)  # before the header: a missing run fails cleanly
        print(f"\n{setting} · {args.model} ({metrics_file}, over the test trajectories)\n")
        print("| quantity | value |\n|---|---|")
        for label, value in rows:
            print(f"| {label} | {value} |")


if __name__ == "__main__":
    main()
