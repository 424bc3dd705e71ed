"""Accuracy analysis: where a trained model's energy error MSE_E comes from.

For each run given, the test trajectories are rolled out as in `mdann evaluate` and the squared error of
the true energy is split into its kinetic and potential parts (which can cancel: a model that drifts in
phase along the true energy surface has large parts and a small sum) and, per body, into the errors of
its kinetic energy and of its gravitational energy m g z. The same MSE_E is also computed with every
mass set to 1 — a check of one reading of the paper's Eq. 14, whose E is not specified further.

    python benchmarks/energy_breakdown.py results/paper coupled-pendulum clnn mechanics-nn node
    python benchmarks/energy_breakdown.py results/paper double-pendulum-m2=100 mdann

Prints one table per run (no file is written: this backs the discussion in results/paper/notes.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from mdann import runtime
from mdann.data import load_dataset
from mdann.metrics import SHORT_HORIZON, predict
from mdann.train import load_run


def _mse_over_time(error: np.ndarray, last: int | None = None) -> np.ndarray:
    """Per-trajectory mean over t_1..t_last of a squared error ``(trajectories, times)``."""
    return np.mean(error[:, 1:last] ** 2, axis=1)


def _kinetic(mass: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Per-body kinetic energy ``(trajectories, times, bodies)`` for per-body masses."""
    return 0.5 * mass * np.sum(v**2, axis=-1)


def breakdown(out: Path, setting: str, model: str) -> list[tuple[str, float, float]]:
    """(label, mean, std over test trajectories) of each part of the model's MSE_E on ``setting``."""
    dataset = load_dataset(out / "data" / setting)
    system, test = dataset.system, dataset.test
    trained, _ = load_run(out / "runs" / setting / model, dataset)
    q_hat, v_hat, _ = predict(trained, test.q[:, 0], test.v[:, 0], test.t)
    mass = np.asarray(system.mass, dtype=float)
    if mass.ndim != 1:
        raise SystemExit(f"{setting}: the breakdown needs per-body masses")
    short = int(round(SHORT_HORIZON / float(test.t[1] - test.t[0]))) + 1

    def energy(of_system, q, v) -> np.ndarray:
        return np.asarray(of_system.energy(jnp.asarray(q), jnp.asarray(v)))

    energy_error = energy(system, q_hat, v_hat) - energy(system, test.q, test.v)
    kinetic_hat, kinetic = _kinetic(mass, v_hat), _kinetic(mass, test.v)
    kinetic_error = (kinetic_hat - kinetic).sum(-1)
    unit = eqx.tree_at(lambda s: s.mass, system, np.ones_like(mass))
    unit_error = energy(unit, q_hat, v_hat) - energy(unit, test.q, test.v)
    parts = {
        "MSE_E": _mse_over_time(energy_error),
        f"MSE_E, first {SHORT_HORIZON:g} s": _mse_over_time(energy_error, short),
        "  kinetic part": _mse_over_time(kinetic_error),
        "  potential part": _mse_over_time(energy_error - kinetic_error),
    }
    vertical = test.q.shape[-1] - 1
    for body, m in enumerate(mass):
        parts[f"  body {body + 1} ({m:g} kg): kinetic"] = _mse_over_time(kinetic_hat[..., body] - kinetic[..., body])
        parts[f"  body {body + 1} ({m:g} kg): m g z"] = _mse_over_time(
            m * system.g * (q_hat[..., body, vertical] - test.q[..., body, vertical]))
    parts["MSE_E with unit masses"] = _mse_over_time(unit_error)
    parts[f"MSE_E with unit masses, first {SHORT_HORIZON:g} s"] = _mse_over_time(unit_error, short)
    return [(label, float(values.mean()), float(values.std())) for label, values in parts.items()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a reproduction directory (holds data/ and runs/)")
    parser.add_argument("setting", help="a setting of it, e.g. coupled-pendulum or double-pendulum-m2=100")
    parser.add_argument("models", nargs="+", help="trained methods of that setting")
    args = parser.parse_args()
    runtime.configure()
    for model in args.models:
        print(f"\n{args.setting} · {model} (J², mean ± std over test trajectories)\n")
        print("| part | mean | std |\n|---|---|---|")
        for label, mean, std in breakdown(args.out, args.setting, model):
            print(f"| {label} | {mean:.3e} | {std:.2e} |")


if __name__ == "__main__":
    main()
