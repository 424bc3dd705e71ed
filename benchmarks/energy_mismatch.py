"""Accuracy analysis: a trained Lagrangian model's energy error read off the model itself, with no rollout.

A constrained Lagrangian model conserves its own energy Ê = ½ vᵀM̂v + V̂(q) exactly (the constraints do
no work), so along its rollout ẑ(t) the true energy's error is, for any constant c ≠ 0,

    E(ẑ(t)) − E(z₀) = D(ẑ(t)) − D(z₀),   D(z) = E(z) − Ê(z) / c,

the change of the *energy mismatch* D between the true and the learned energy. With c the learned
masses' overall scale (which a free potential leaves unidentified: least squares of M̂ on M), D splits
into a kinetic part T − T̂/c (zero when the mass ratio is exact) and a potential part V − V̂/c. This
script evaluates D on the *true* test trajectories z(t) (every `--every`-th sample, float64) in place of
the model's own, which the identity needs and a rollout would give, and reports for each run:

- c and the largest error of the learned mass ratio;
- the RMS of the potential part over the test states (its mean removed), against the true potential's
  spread, and the learned accelerations' RMS error per body against the true ones' RMS;
- the predicted MSE_E = mean over t of (D(z(t)) − D(z₀))², its kinetic and potential parts, beside the
  measured MSE_E of the run's evaluation (the tight solver's `metrics_tight.json` where the run has it),
  the median over test trajectories of their ratio, and Spearman's ρ between the two.

    python benchmarks/energy_mismatch.py results/paper double-pendulum-m2=100 mdann mdann-global clnn

Each run is read from its `model.eqx`. Prints markdown tables (no file is written: this backs the
discussion in results/paper/notes.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mdann import runtime
from mdann.checkpoint import load_model
from mdann.data import load_dataset
from mdann.errors import MdannError
from mdann.mechanics import kinetic_energy
from mdann.models import ConstrainedLagrangian, true_dynamics
from mdann.models.base import cast_floating


def _rms(x: np.ndarray, axis=None) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=axis))


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x))


def _on_states(function, *arrays: np.ndarray) -> np.ndarray:
    """``function`` of one state mapped over the leading axes ``(trajectories, times)`` of ``arrays``."""
    lead = arrays[0].shape[:2]
    values = np.asarray(jax.jit(jax.vmap(function))(*(jnp.asarray(a.reshape(-1, *a.shape[2:])) for a in arrays)))
    return values.reshape(lead + values.shape[1:])


def model_against_truth(model: ConstrainedLagrangian, truth: ConstrainedLagrangian, q: np.ndarray, v: np.ndarray) -> dict[str, object]:
    """The mass scale and ratio error, the potential and acceleration errors, and the per-trajectory
    predicted MSE_E (total, kinetic and potential parts) of ``model`` on the true states ``q, v``
    ``(trajectories, times, bodies, dim)``."""
    model = cast_floating(model, jnp.float64)
    mass, true_mass = np.asarray(model.mass(), dtype=float), np.asarray(truth.mass(), dtype=float)
    if mass.ndim != 1 or true_mass.ndim != 1:
        raise SystemExit("the comparison needs per-body masses")
    scale = float(mass @ true_mass / (true_mass @ true_mass))
    ratio_error = float(np.max(np.abs((mass / mass[0]) / (true_mass / true_mass[0]) - 1.0)))
    true_potential = truth.known.value.potential
    kinetic_part = _on_states(lambda v_: kinetic_energy(jnp.asarray(true_mass), v_) - kinetic_energy(jnp.asarray(mass), v_) / scale, v)
    potential_part = _on_states(lambda q_: true_potential(q_) - model.potential(q_) / scale, q)
    t0 = jnp.zeros(())
    a_hat = _on_states(lambda q_, v_: model.vector_field(t0, (q_, v_))[1], q, v)
    a = _on_states(lambda q_, v_: truth.vector_field(t0, (q_, v_))[1], q, v)
    true_potential_values = _on_states(true_potential, q)

    def predicted(part: np.ndarray) -> np.ndarray:
        return np.mean((part[:, 1:] - part[:, :1]) ** 2, axis=1)

    error = np.linalg.norm(a_hat - a, axis=-1).reshape(-1, a.shape[2])
    reference = np.linalg.norm(a, axis=-1).reshape(-1, a.shape[2])
    return {
        "mass scale c": scale,
        "ratio error": ratio_error,
        "potential error / spread": float(_rms(potential_part - potential_part.mean()) / np.std(true_potential_values)),
        **{f"body {i + 1} acceleration error": float(e) for i, e in enumerate(_rms(error, axis=0) / _rms(reference, axis=0))},
        "predicted": predicted(kinetic_part + potential_part),
        "predicted, kinetic": predicted(kinetic_part),
        "predicted, potential": predicted(potential_part),
    }


def measured_mse_e(run: Path) -> tuple[np.ndarray, str]:
    """The run's per-trajectory MSE_E, from the tight solver's evaluation where it has one."""
    for name in ("metrics_tight.json", "metrics.json"):
        if (run / name).exists():
            return np.asarray(json.loads((run / name).read_text())["per_trajectory"]["mse_e"]), name
    raise SystemExit(f"{run}: not evaluated (no metrics_tight.json or metrics.json)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a reproduction directory (holds data/ and runs/)")
    parser.add_argument("setting", help="a setting of it, e.g. double-pendulum-m2=100")
    parser.add_argument("runs", nargs="+", help="trained Lagrangian runs of that setting (MDANN, CLNN, ablation arms)")
    parser.add_argument("--every", type=int, default=10, help="use every N-th sample of each test trajectory")
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every must be a positive integer")
    runtime.configure()
    try:
        dataset = load_dataset(args.out / "data" / args.setting)
    except MdannError as error:
        raise SystemExit(f"{args.setting}: {error} (a sitting of the reproduction regenerates it)") from None
    test = dataset.test
    q, v = (np.asarray(x[:, :: args.every], dtype=float) for x in (test.q, test.v))
    truth = true_dynamics(dataset.system)
    rows = []
    for name in args.runs:
        run = args.out / "runs" / args.setting / name
        if not (run / "model.eqx").exists():
            raise SystemExit(f"{run}: no model.eqx (a finished run of {args.setting} is needed)")
        model, _ = load_model(run / "model.eqx")
        if not isinstance(model, ConstrainedLagrangian):
            raise SystemExit(f"{name}: not a constrained Lagrangian model (MDANN, CLNN or an ablation arm)")
        rows.append((name, model_against_truth(model, truth, q, v), *measured_mse_e(run)))
    print(f"{args.setting}: {q.shape[0]} test trajectories, every {args.every}th sample ({q.shape[1]} states each)\n")
    scalar = [k for k, value in rows[0][1].items() if isinstance(value, float)]
    print("| run | " + " | ".join(scalar) + " |\n|---|" + "---|" * len(scalar))
    for name, values, _, _ in rows:
        print(f"| {name} | " + " | ".join(f"{values[c]:.3g}" for c in scalar) + " |")
    print("\nMSE_E (J², means over test trajectories): predicted from the energy mismatch on the true states, and measured\n")
    print("| run | predicted | kinetic part | potential part | measured | from | median of predicted / measured "
          "| Spearman ρ, predicted vs measured |\n|---|---|---|---|---|---|---|---|")
    for name, values, measured, source in rows:
        rho = float(np.corrcoef(_ranks(values["predicted"]), _ranks(measured))[0, 1])
        print(f"| {name} | {values['predicted'].mean():.3g} | {values['predicted, kinetic'].mean():.3g} | "
              f"{values['predicted, potential'].mean():.3g} | {measured.mean():.3g} | {source} | "
              f"{np.median(values['predicted'] / measured):.3g} | {rho:+.2f} |")


if __name__ == "__main__":
    main()
