"""Accuracy analysis: how strongly the coupled pendulum's training windows pin the heavy-to-light mass ratio.

A constrained Lagrangian model with a free potential can absorb each bob's gravity m_i g z_i into its
potential, so of the masses only their ratios through the spring coupling are identifiable. This script
takes the *true* coupled pendulum with the two light bobs (and, to keep their own motion exact, the
springs) made r times heavier — CoupledPendulum(masses=(100, r, r), k=10 r): the light bobs move exactly
as before for the same spring extension, but the 100 kg bob feels r times the spring force — and reports

- the training loss of SPEC §5 (scaled MSE of (q, v) over every 5-sample window of the training data,
  through the training integrator, float64): how much the training objective penalizes the wrong ratio;
- MSE_q and MSE_E over the 15 s test rollouts (as `mdann evaluate`): what that ratio costs at test time;

for several r, beside the same window loss of trained runs of the reproduction (their learned ratio
m_light / m_heavy is printed by `mdann evaluate`; the true one is 0.01, i.e. r = 1).

    python benchmarks/mass_ratio.py results/paper clnn mdann [--window 25]

Prints one table (no file is written: this backs the discussion in results/paper/notes.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from mdann import runtime
from mdann.data import load_dataset
from mdann.metrics import evaluate
from mdann.models import ConstrainedLagrangian, true_dynamics
from mdann.models.base import cast_floating
from mdann.rollout import Integrator
from mdann.systems import CoupledPendulum
from mdann.train import _compiled_window_losses, load_run, loss_scales, make_windows

SETTING = "coupled-pendulum"
RATIOS = (1.0, 2.0, 4.0, 5.8, 7.0, 10.0)


def mean_window_loss(model, dataset, integrator: Integrator, window: int, *, chunk: int = 1000) -> float:
    """SPEC §5's training loss of ``model`` averaged over every window of ``window`` samples of the
    training split (float64; SPEC's window is 5 samples)."""
    train = dataset.train
    windows = make_windows(train.q, train.v, train.t, window)
    scale_q, scale_v = (jnp.asarray(s) for s in loss_scales(train.q, train.v, "std"))
    model = cast_floating(model, jnp.float64)
    losses = [
        np.asarray(_compiled_window_losses(model, jnp.asarray(windows.q[i : i + chunk]), jnp.asarray(windows.v[i : i + chunk]),
                                           jnp.asarray(windows.times), integrator, scale_q, scale_v))
        for i in range(0, windows.count, chunk)
    ]
    return float(np.concatenate(losses).mean())


def test_errors(model, dataset) -> tuple[float, float, float]:
    """(MSE_q, MSE_E, MSE_E over the first 5 s), means over the test trajectories, as `mdann evaluate`."""
    metrics, _ = evaluate(model, dataset)
    return metrics["mse_q"]["mean"], metrics["mse_e"]["mean"], metrics["mse_e_5s"]["mean"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a reproduction directory holding data/coupled-pendulum")
    parser.add_argument("models", nargs="*", help="trained methods of runs/coupled-pendulum to score the same way")
    parser.add_argument("--window", type=int, default=5, help="samples per training window (SPEC: 5); longer ones weigh the ratio more")
    args = parser.parse_args()
    runtime.configure()
    dataset = load_dataset(args.out / "data" / SETTING)
    truth = dataset.system
    heavy, light, k = float(truth.mass[0]), float(truth.mass[1]), float(truth.stiffness)
    integrator = Integrator("rk4", substeps=1)
    print(f"coupled pendulum, true masses {np.asarray(truth.mass).tolist()}, k = {k:g}; window loss through {integrator.describe()}, windows of {args.window} samples\n")
    print("| model | m_light / m_heavy | mean window loss | MSE_q (m²) | MSE_E (J²) | MSE_E first 5 s (J²) |")
    print("|---|---|---|---|---|---|")
    for r in RATIOS:
        system = CoupledPendulum(masses=(heavy, light * r, light * r), k=k * r)
        model = true_dynamics(system)
        print(f"| true structure, light bobs ×{r:g} | {light * r / heavy:.3g} | {mean_window_loss(model, dataset, integrator, args.window):.2e} | "
              + " | ".join(f"{x:.3g}" for x in test_errors(model, dataset)) + " |")
    for name in args.models:
        model, _ = load_run(args.out / "runs" / SETTING / name, dataset)
        masses = np.asarray(model.mass()) if isinstance(model, ConstrainedLagrangian) else None
        ratio = f"{float(masses[1] / masses[0]):.3g}" if masses is not None and masses.ndim == 1 else "—"
        print(f"| trained {name} | {ratio} | {mean_window_loss(model, dataset, integrator, args.window):.2e} | "
              + " | ".join(f"{x:.3g}" for x in test_errors(model, dataset)) + " |")


if __name__ == "__main__":
    main()
