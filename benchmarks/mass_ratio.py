"""Accuracy analysis: how strongly the coupled pendulum's training windows pin the light-to-heavy mass ratio.

A constrained Lagrangian model with a free potential can absorb each bob's gravity m_i g z_i into its
potential, so of the masses only their ratios through the spring coupling are identifiable. This script
takes the *true* coupled pendulum with the two light bobs (and, to keep their own motion exact, the
springs) made ρ times heavier — CoupledPendulum(masses=(100, ρ, ρ), k=10 ρ): the light bobs move exactly
as before for the same spring extension, but the 100 kg bob feels ρ times the spring force. For each ρ
it reports, with nothing trained:

- the training loss of SPEC §5 (scaled MSE of (q, v), RK4 at the sample step, float64) averaged over
  every window of W samples of the training data, for several W, and its excess over the truth's;
- MSE_q and MSE_E over the 15 s test rollouts (as `mdann evaluate`): what that ratio costs at test time;
- the ratio error at which MSE_E crosses given targets (the paper's Table 1 values), interpolated
  log-log between the two ratios that bracket each.

Trained runs (`--runs`) are scored the same way: their window loss at each W is the level the excess
must exceed for the loss to see the ratio.

    python benchmarks/mass_ratio.py --data DIR [--runs RUN ...] [--relative-ratios RHO ...] [--json-out FILE] [--losses-only]

DIR is a coupled-pendulum dataset (`mdann simulate coupled-pendulum`, add `--param planar=true` for the
planar variant). Prints markdown tables; `--json-out` also writes every number.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from mdann import _io, runtime
from mdann.data import Dataset, load_dataset
from mdann.metrics import evaluate
from mdann.models import ConstrainedLagrangian, true_dynamics
from mdann.models.base import cast_floating
from mdann.rollout import RK4
from mdann.systems import CoupledPendulum
from mdann.train import load_run
from mdann.windows import _compiled_window_losses, loss_scales, make_windows

RELATIVE_RATIOS = (1.0, 1.001, 1.003, 1.01, 1.03, 1.1, 1.25, 1.5, 2.0, 5.8)
WINDOWS = (5, 25, 100, 500)
PAPER_TARGETS = {"paper CLNN": 2.49, "paper MDANN": 2.59e-2}
TRAINING_INTEGRATOR = RK4(1)


def mean_window_loss(model, dataset: Dataset, window: int, *, samples_per_chunk: int = 50_000) -> float:
    """SPEC §5's training loss of ``model`` averaged over every window of ``window`` samples of the
    training split (float64; SPEC's window is 5 samples)."""
    train = dataset.train
    windows = make_windows(train.q, train.v, train.t, window)
    scale_q, scale_v = (jnp.asarray(s) for s in loss_scales(train.q, train.v, "std"))
    model = cast_floating(model, jnp.float64)
    chunk = max(1, samples_per_chunk // window)
    losses = [
        np.asarray(_compiled_window_losses(model, jnp.asarray(windows.q[i : i + chunk]), jnp.asarray(windows.v[i : i + chunk]),
                                           jnp.asarray(windows.times), TRAINING_INTEGRATOR, scale_q, scale_v))
        for i in range(0, windows.count, chunk)
    ]
    return float(np.concatenate(losses).mean())


def light_to_heavy(model) -> float | None:
    """The lightest learned per-body mass over the heaviest (None for a model without masses)."""
    if not isinstance(model, ConstrainedLagrangian) or np.ndim(model.mass()) != 1:
        return None
    masses = np.asarray(model.mass())
    return float(masses.min() / masses.max())


def ratio_family(dataset: Dataset, relative: float) -> CoupledPendulum:
    """The true coupled pendulum with every light bob ``relative`` times heavier and the springs as
    much stiffer (the light bobs' motion unchanged, the heavy bob's spring force scaled)."""
    parameters = dict(dataset.system.parameters())
    masses = np.asarray(parameters.pop("masses"))
    heavy = int(np.argmax(masses))
    scaled = np.where(np.arange(masses.size) == heavy, masses, masses * relative)
    parameters["k"] = parameters["k"] * relative
    return CoupledPendulum(masses=tuple(scaled.tolist()), **parameters)


def score(model, dataset: Dataset, windows: tuple[int, ...]) -> dict:
    metrics = evaluate(model, dataset)[0].to_json()
    return {
        "window_loss": {str(w): mean_window_loss(model, dataset, w) for w in windows},
        "mse_q": metrics["mse_q"]["mean"],
        "mse_e": metrics["mse_e"]["mean"],
        "mse_e_median": float(np.median(metrics["per_trajectory"]["mse_e"])),
        "mse_e_5s": metrics["mse_e_5s"]["mean"],
    }


def crossing(relative: list[float], mse_e: list[float], target: float) -> float | None:
    """The ratio error ρ − 1 at which MSE_E reaches ``target`` (log-log interpolation between the two
    tabulated ratios that bracket it); 0 when even the smallest tabulated error exceeds it, None when
    none reaches it."""
    points = [(r - 1.0, m) for r, m in zip(relative, mse_e) if r > 1.0]
    if points[0][1] >= target:
        return 0.0
    for (e0, m0), (e1, m1) in zip(points, points[1:]):
        if m0 < target <= m1:
            fraction = (math.log(target) - math.log(m0)) / (math.log(m1) - math.log(m0))
            return math.exp(math.log(e0) + fraction * (math.log(e1) - math.log(e0)))
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a coupled-pendulum dataset directory")
    parser.add_argument("--runs", type=Path, nargs="*", default=[], help="trained run directories on that dataset")
    parser.add_argument("--windows", type=int, nargs="+", default=list(WINDOWS), help="window lengths in samples (SPEC: 5)")
    parser.add_argument("--relative-ratios", type=float, nargs="+", default=list(RELATIVE_RATIOS), metavar="RHO",
                        help="the factors ρ of the ratio family (the truth, ρ = 1, is always scored first)")
    parser.add_argument("--json-out", type=Path, help="also write every number to this JSON file")
    parser.add_argument("--losses-only", action="store_true", help="only the window losses of --runs (no ratio family, no test rollouts)")
    args = parser.parse_args()
    runtime.configure()
    dataset = load_dataset(args.data)
    windows = tuple(args.windows)
    truth = dataset.system
    masses = np.asarray(truth.mass)
    true_ratio = float(np.min(masses) / np.max(masses))
    print(f"coupled pendulum {truth.parameters()}; window loss through {TRAINING_INTEGRATOR.describe()}, float64\n")

    if args.losses_only:
        print("| run | model | step | m_light / m_heavy | " + " | ".join(f"loss W={w}" for w in windows) + " |")
        print("|---|---|---|---|" + "---|" * len(windows))
        for run in args.runs:
            model, header = load_run(run, dataset)
            ratio = "—" if light_to_heavy(model) is None else f"{light_to_heavy(model):.4g}"
            losses = " | ".join(f"{mean_window_loss(model, dataset, w):.2e}" for w in windows)
            print(f"| {run.name} | {header['config']['model']} | {header['step']} | {ratio} | {losses} |", flush=True)
        return
    rows = []
    for relative in [1.0, *sorted(r for r in set(args.relative_ratios) if r != 1.0)]:
        rows.append({"relative_ratio": relative, "ratio": true_ratio * relative, **score(true_dynamics(ratio_family(dataset, relative)), dataset, windows)})
    trained = []
    for run in args.runs:
        model, header = load_run(run, dataset)
        trained.append({"run": str(run), "model": header["config"]["model"], "step": header["step"], "ratio": light_to_heavy(model),
                        **score(model, dataset, windows)})

    truth_loss = rows[0]["window_loss"]
    header_cells = " | ".join(f"loss W={w}" for w in windows) + " | " + " | ".join(f"excess W={w}" for w in windows)
    print(f"| model | m_light / m_heavy | {header_cells} | MSE_q (m²) | MSE_E (J²) | median MSE_E (J²) |")
    print("|---|---|" + "---|" * (2 * len(windows) + 3))
    for row in rows + trained:
        name = f"truth, light bobs ×{row['relative_ratio']:g}" if "relative_ratio" in row else f"trained {row['model']} (step {row['step']})"
        ratio = f"{row['ratio']:.4g}" if row["ratio"] is not None else "—"
        losses = " | ".join(f"{row['window_loss'][str(w)]:.2e}" for w in windows)
        excess = " | ".join(f"{row['window_loss'][str(w)] - truth_loss[str(w)]:.2e}" for w in windows)
        print(f"| {name} | {ratio} | {losses} | {excess} | {row['mse_q']:.3g} | {row['mse_e']:.3g} | {row['mse_e_median']:.3g} |")

    relative = [row["relative_ratio"] for row in rows]
    mse_e = [row["mse_e"] for row in rows]
    thresholds = {}
    print()
    for label, target in PAPER_TARGETS.items():
        error = crossing(relative, mse_e, target)
        thresholds[label] = {"mse_e": target, "ratio_error": error}
        smallest = 100 * (min(r for r in relative if r > 1.0) - 1.0)
        if error is None:
            print(f"MSE_E stays below {label}'s {target:g} J² at every tabulated ratio")
        elif error == 0.0:
            print(f"MSE_E exceeds {label}'s {target:g} J² already at the smallest tabulated ratio error, {smallest:g} %")
        else:
            print(f"MSE_E reaches {label}'s {target:g} J² at a ratio error of {100 * error:.3g} %")
    if args.json_out:
        _io.atomic_write_json(args.json_out, {
            "system": truth.parameters(), "integrator": TRAINING_INTEGRATOR.describe(), "windows": list(windows),
            "true_ratio": true_ratio, "family": rows, "trained": trained, "thresholds": thresholds,
        })


if __name__ == "__main__":
    main()
