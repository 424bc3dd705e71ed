"""Accuracy analysis: the double pendulum's energy floor — what the exact dynamics score under each reading.

The paper reports MSE_E = 0.51 J² for MDANN on the double pendulum (m1 = 1, m2 = 100), but the exact
dynamics rolled out through SPEC's evaluation solver (dopri5, rtol 1e-6 / atol 1e-9) already score
tens of J² on our data: no model can beat that floor. This script generates the 100 test trajectories
of 15 s under several readings of the paper's setup and scores the exact dynamics (true masses and
potential through the KKT core) on them, exactly as a trained model is scored, with SPEC's solver and
with the tight one (rtol 1e-9 / atol 1e-12):

- `spec`: SPEC's reading (m1 = 1 at the pivot, m2 = 100 outside; Finzi's sampler; Dopri8 ground truth);
- `heavy-at-pivot`: the masses the other way round (m1 = 100, m2 = 1);
- `gentle`: SPEC's masses, initial angles and rates 0.3·N(0, 1) with no jitter or velocity remix
  (the coupled pendulum's amplitude);
- `paper-tolerances`: SPEC's setup, ground truth by dopri5 at the paper's rtol 1e-6 / atol 1e-9 — the
  same solver as the evaluation's;
- `heavy-at-pivot, paper-tolerances`: both.

    python benchmarks/double_pendulum_floor.py [--json-out FILE] [--n-test 100]

Prints one markdown table (a minute or two on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jaxtyping import Array, PRNGKeyArray

from mdann import _io, runtime
from mdann.data import DatasetConfig, generate_dataset
from mdann.metrics import EVALUATION_INTEGRATOR, TIGHT_EVALUATION_INTEGRATOR, evaluate
from mdann.models import true_dynamics
from mdann.systems import DoublePendulum

PAPER_MDANN_MSE_E = 0.5091


class GentleDoublePendulum(DoublePendulum):
    """The double pendulum with small initial angles and rates, ``0.3·N(0, 1)`` each, velocities by
    the chain rule (no position jitter, no velocity remix): consistent before any projection."""

    def raw_initial_state(self, key: PRNGKeyArray) -> tuple[Array, Array]:
        angle_key, rate_key = jax.random.split(key)
        dtype = self.lengths.dtype
        angles = 0.3 * jax.random.normal(angle_key, (2,), dtype)
        rates = 0.3 * jax.random.normal(rate_key, (2,), dtype)
        link_vectors = self.lengths[:, None] * jnp.stack([jnp.sin(angles), -jnp.cos(angles)], axis=-1)
        link_velocities = (self.lengths * rates)[:, None] * jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)
        return jnp.cumsum(link_vectors, axis=0), jnp.cumsum(link_velocities, axis=0)


def readings(n_test: int) -> dict[str, tuple[DoublePendulum, DatasetConfig]]:
    spec = DatasetConfig(n_train=1, n_test=n_test, t_train=5.0, t_test=15.0)
    paper = dataclasses.replace(spec, solver="dopri5", rtol=1e-6, atol=1e-9)
    return {
        "spec": (DoublePendulum(m1=1.0, m2=100.0), spec),
        "heavy-at-pivot": (DoublePendulum(m1=100.0, m2=1.0), spec),
        "gentle": (GentleDoublePendulum(m1=1.0, m2=100.0), spec),
        "paper-tolerances": (DoublePendulum(m1=1.0, m2=100.0), paper),
        "heavy-at-pivot, paper-tolerances": (DoublePendulum(m1=100.0, m2=1.0), paper),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-test", type=int, default=100, help="test trajectories (SPEC: 100)")
    parser.add_argument("--json-out", type=Path, help="also write every number to this JSON file")
    args = parser.parse_args()
    runtime.configure()
    rows = []
    print("| reading | ground truth | max rel. energy drift of the truth | evaluation solver | MSE_q (m²) | MSE_E (J²) | MSE_E first 5 s (J²) | ≤ paper's MDANN 0.51 J²? |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (system, config) in readings(args.n_test).items():
        started = time.perf_counter()
        dataset = generate_dataset(system, config)
        drift = dataset.metadata["summary"]["test"]["max_relative_energy_drift"]
        for label, integrator in (("SPEC", EVALUATION_INTEGRATOR), ("tight", TIGHT_EVALUATION_INTEGRATOR)):
            metrics = evaluate(true_dynamics(system), dataset, integrator=integrator)[0].to_json()
            row = {
                "reading": name, "system": system.parameters(), "ground_truth": f"{config.solver} rtol {config.rtol:g} atol {config.atol:g}",
                "truth_energy_drift": drift, "evaluation": integrator.describe(), "mse_q": metrics["mse_q"]["mean"],
                "mse_e": metrics["mse_e"]["mean"], "mse_e_5s": metrics["mse_e_5s"]["mean"], "mse_e_readings": metrics["mse_e_readings"],
                "failed_rollouts": metrics["failed_rollouts"],
            }
            rows.append(row)
            verdict = "yes" if row["mse_e"] <= PAPER_MDANN_MSE_E else "no"
            print(f"| {name} | {row['ground_truth']} | {drift:.1e} | {label} | {row['mse_q']:.2e} | {row['mse_e']:.3g} | {row['mse_e_5s']:.3g} | {verdict} |",
                  flush=True)
        print(f"<!-- {name}: {time.perf_counter() - started:.0f} s -->", flush=True)
    if args.json_out:
        _io.atomic_write_json(args.json_out, {"paper_mdann_mse_e": PAPER_MDANN_MSE_E, "rows": rows})


if __name__ == "__main__":
    main()
