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
  their ratio over the test trajectories (median, quartiles, the share within 10 %) and Spearman's ρ between the two.

With `--own-rollouts I ...` it also rolls those test trajectories out with the tight solver and checks the
identity where it holds exactly, along the model's own states, beside the true states' stand-in.

    python benchmarks/energy_mismatch.py results/paper double-pendulum-m2=100 mdann mdann-global clnn
    python benchmarks/energy_mismatch.py results/paper double-pendulum-m2=100 mdann --own-rollouts 0 18 29 55 94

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
from mdann.metrics import TIGHT_EVALUATION_INTEGRATOR, predict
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


def mass_scale(model: ConstrainedLagrangian, truth: ConstrainedLagrangian) -> float:
    """The learned masses' overall scale c: least squares of the learned per-body masses on the true ones."""
    mass, true_mass = np.asarray(model.mass(), dtype=float), np.asarray(truth.mass(), dtype=float)
    if mass.ndim != 1 or true_mass.ndim != 1:
        raise SystemExit("the comparison needs per-body masses")
    return float(mass @ true_mass / (true_mass @ true_mass))


def mismatch_parts(model: ConstrainedLagrangian, truth: ConstrainedLagrangian, scale: float, q: np.ndarray, v: np.ndarray):
    """The kinetic part T − T̂/c and the potential part V − V̂/c of the energy mismatch on the states ``q, v``
    ``(trajectories, times, bodies, dim)``."""
    mass, true_mass = jnp.asarray(model.mass()), jnp.asarray(truth.mass())
    true_potential = truth.known.value.potential
    kinetic = _on_states(lambda v_: kinetic_energy(true_mass, v_) - kinetic_energy(mass, v_) / scale, v)
    potential = _on_states(lambda q_: true_potential(q_) - model.potential(q_) / scale, q)
    return kinetic, potential


def _predicted(part: np.ndarray) -> np.ndarray:
    """Per trajectory, the mean over t > 0 of the squared change of a mismatch (or energy) since t = 0."""
    return np.mean((part[:, 1:] - part[:, :1]) ** 2, axis=1)


def model_against_truth(model: ConstrainedLagrangian, truth: ConstrainedLagrangian, q: np.ndarray, v: np.ndarray) -> dict[str, object]:
    """The mass scale and ratio error, the potential and acceleration errors, and the per-trajectory
    predicted MSE_E (total, kinetic and potential parts) of ``model`` on the true states ``q, v``
    ``(trajectories, times, bodies, dim)``."""
    model = cast_floating(model, jnp.float64)
    scale = mass_scale(model, truth)
    mass, true_mass = np.asarray(model.mass(), dtype=float), np.asarray(truth.mass(), dtype=float)
    ratio_error = float(np.max(np.abs((mass / mass[0]) / (true_mass / true_mass[0]) - 1.0)))
    kinetic_part, potential_part = mismatch_parts(model, truth, scale, q, v)
    t0 = jnp.zeros(())
    a_hat = _on_states(lambda q_, v_: model.vector_field(t0, (q_, v_))[1], q, v)
    a = _on_states(lambda q_, v_: truth.vector_field(t0, (q_, v_))[1], q, v)
    true_potential_values = _on_states(truth.known.value.potential, q)
    error = np.linalg.norm(a_hat - a, axis=-1).reshape(-1, a.shape[2])
    reference = np.linalg.norm(a, axis=-1).reshape(-1, a.shape[2])
    return {
        "mass scale c": scale,
        "ratio error": ratio_error,
        "potential error / spread": float(_rms(potential_part - potential_part.mean()) / np.std(true_potential_values)),
        **{f"body {i + 1} acceleration error": float(e) for i, e in enumerate(_rms(error, axis=0) / _rms(reference, axis=0))},
        "predicted": _predicted(kinetic_part + potential_part),
        "predicted, kinetic": _predicted(kinetic_part),
        "predicted, potential": _predicted(potential_part),
    }


def own_rollout_check(model: ConstrainedLagrangian, truth: ConstrainedLagrangian, test, trajectories: list[int]) -> list[tuple[int, float, float, float, float]]:
    """For each test trajectory given: (index, MSE_E of the model's tight-solver rollout, the same from the change of
    the mismatch along that rollout, the prediction from the true states, the largest drift of Ê / c along the
    rollout) — the identity checked where it holds exactly, beside the stand-in the tables use."""
    model = cast_floating(model, jnp.float64)
    scale = mass_scale(model, truth)
    q_true, v_true = (np.asarray(x[trajectories], dtype=float) for x in (test.q, test.v))
    q_hat, v_hat, _ = predict(model, q_true[:, 0], v_true[:, 0], np.asarray(test.t), integrator=TIGHT_EVALUATION_INTEGRATOR)
    q_hat, v_hat = np.asarray(q_hat), np.asarray(v_hat)
    true_energy = lambda q_, v_: _on_states(lambda a, b: truth.known.value.energy(a, b), q_, v_)  # noqa: E731
    energy_error = true_energy(q_hat, v_hat) - true_energy(q_true, v_true)
    along_rollout = sum(mismatch_parts(model, truth, scale, q_hat, v_hat))
    on_true_states = sum(mismatch_parts(model, truth, scale, q_true, v_true))
    learned_energy = _on_states(lambda a, b: model.mechanical_system().energy(a, b), q_hat, v_hat) / scale
    drift = np.max(np.abs(learned_energy - learned_energy[:, :1]), axis=1)
    measured = np.mean(energy_error[:, 1:] ** 2, axis=1)
    return [(i, float(m), float(r), float(t), float(d))
            for i, m, r, t, d in zip(trajectories, measured, _predicted(along_rollout), _predicted(on_true_states), drift)]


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
    parser.add_argument("--own-rollouts", type=int, nargs="+", default=[], metavar="I",
                        help="also roll these test trajectories out (tight solver) and check the identity along them")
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
    if any(not 0 <= i < test.q.shape[0] for i in args.own_rollouts):
        raise SystemExit(f"--own-rollouts: the test set has trajectories 0 to {test.q.shape[0] - 1}")
    rows, checks = [], []
    for name in args.runs:
        run = args.out / "runs" / args.setting / name
        if not (run / "model.eqx").exists():
            raise SystemExit(f"{run}: no model.eqx (a finished run of {args.setting} is needed)")
        model, _ = load_model(run / "model.eqx")
        if not isinstance(model, ConstrainedLagrangian):
            raise SystemExit(f"{name}: not a constrained Lagrangian model (MDANN, CLNN or an ablation arm)")
        rows.append((name, model_against_truth(model, truth, q, v), *measured_mse_e(run)))
        if args.own_rollouts:
            checks.append((name, own_rollout_check(model, truth, test, args.own_rollouts)))
    print(f"{args.setting}: {q.shape[0]} test trajectories, every {args.every}th sample ({q.shape[1]} states each)\n")
    scalar = [k for k, value in rows[0][1].items() if isinstance(value, float)]
    print("| run | " + " | ".join(scalar) + " |\n|---|" + "---|" * len(scalar))
    for name, values, _, _ in rows:
        print(f"| {name} | " + " | ".join(f"{values[c]:.3g}" for c in scalar) + " |")
    print("\nMSE_E (J², means over test trajectories): predicted from the energy mismatch on the true states, and measured\n")
    print("| run | predicted | kinetic part | potential part | measured | from | predicted / measured: median (quartiles) "
          "| within 10 % | Spearman ρ, predicted vs measured |\n|---|---|---|---|---|---|---|---|---|")
    for name, values, measured, source in rows:
        rho = float(np.corrcoef(_ranks(values["predicted"]), _ranks(measured))[0, 1])
        ratio = values["predicted"] / measured
        low, median, high = np.percentile(ratio, [25, 50, 75])
        print(f"| {name} | {values['predicted'].mean():.3g} | {values['predicted, kinetic'].mean():.3g} | "
              f"{values['predicted, potential'].mean():.3g} | {measured.mean():.3g} | {source} | "
              f"{median:.3g} ({low:.3g}–{high:.3g}) | {np.mean(np.abs(ratio - 1) <= 0.1):.0%} | {rho:+.2f} |")

    for name, check in checks:
        print(f"\n{name}, the model's own rollouts (tight solver, every sample): MSE_E (J²) measured, from the mismatch along"
              " the rollout, from the mismatch on the true states; the largest drift of Ê / c (J)\n")
        print("| trajectory | measured | along the rollout | on the true states | drift of Ê / c |\n|---|---|---|---|---|")
        for i, measured, along, on_true, drift in check:
            print(f"| {i} | {measured:.4g} | {along:.4g} | {on_true:.4g} | {drift:.2g} |")


if __name__ == "__main__":
    main()
