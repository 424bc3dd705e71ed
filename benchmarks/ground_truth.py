"""Benchmark: ground-truth dataset generation, mdann (JAX + Diffrax) against a plain SciPy loop.

Generates the paper protocol (100 train trajectories of 5 s, 100 test of 15 s, dt 0.01) for the
double pendulum (m1 = 1, m2 = 400 by default) at rtol 1e-10 / atol 1e-12, in a fresh process so that
compilation is included, and times the same initial states through ``scipy.integrate.solve_ivp``
(DOP853, same tolerances) with a hand-written NumPy right-hand side of the same Cartesian DAE
(Schur complement). The SciPy loop runs on ``--baseline-trajectories`` of each split and is scaled to
the full count (it is linear in the count); ``--baseline-trajectories 100`` runs it all.

    python benchmarks/ground_truth.py [--m2 400] [--baseline-trajectories 10] [--no-record]

Prints a table and appends it to benchmarks/RESULTS.md with the machine, versions and command.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from _record import append_result

GENERATE = """
import json, time, sys
t_start = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import mdann
from mdann.data import DatasetConfig, generate_dataset
t_import = time.perf_counter()
system = mdann.systems.DoublePendulum(m1=1.0, m2={m2})
t0 = time.perf_counter()
dataset = generate_dataset(system, DatasetConfig())
t1 = time.perf_counter()
dataset = generate_dataset(system, DatasetConfig())
t2 = time.perf_counter()
np.savez(sys.argv[1], train_q0=dataset.train.q[:, 0], train_v0=dataset.train.v[:, 0],
         test_q0=dataset.test.q[:, 0], test_v0=dataset.test.v[:, 0],
         test_q_end=dataset.test.q[:, -1])
print(json.dumps({{"import": t_import - t_start, "first": t1 - t0, "second": t2 - t1,
                   "summary": dataset.metadata["summary"]}}))
"""


def scipy_double_pendulum_rhs(m1: float, m2: float, g: float = 9.81):
    """NumPy right-hand side of the Cartesian double pendulum DAE, Schur-complement form."""
    inverse_mass = 1.0 / np.array([m1, m1, m2, m2])
    gravity = np.array([0.0, -m1 * g, 0.0, -m2 * g])

    def rhs(_, y):
        x, v = y[:4], y[4:]
        d1, d2 = x[:2], x[2:] - x[:2]
        w1, w2 = v[:2], v[2:] - v[:2]
        jacobian = np.zeros((2, 4))
        jacobian[0, :2] = 2 * d1
        jacobian[1, :2] = -2 * d2
        jacobian[1, 2:] = 2 * d2
        curvature = np.array([2 * w1 @ w1, 2 * w2 @ w2])
        free = inverse_mass * gravity
        weighted = jacobian * inverse_mass
        multipliers = np.linalg.solve(weighted @ jacobian.T, jacobian @ free + curvature)
        return np.concatenate([v, free - weighted.T @ multipliers])

    return rhs


def run_scipy(q0: np.ndarray, v0: np.ndarray, t_end: float, m2: float) -> tuple[float, np.ndarray]:
    from scipy.integrate import solve_ivp

    rhs = scipy_double_pendulum_rhs(1.0, m2)
    grid = np.linspace(0.0, t_end, round(t_end / 0.01) + 1)
    started = time.perf_counter()
    ends = []
    for q, v in zip(q0, v0):
        sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([q.reshape(-1), v.reshape(-1)]), method="DOP853",
                        t_eval=grid, rtol=1e-10, atol=1e-12)
        ends.append(sol.y[:4, -1].reshape(2, 2))
    return time.perf_counter() - started, np.array(ends)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--m2", type=float, default=400.0)
    parser.add_argument("--baseline-trajectories", type=int, default=10)
    parser.add_argument("--no-record", action="store_true", help="do not append to RESULTS.md")
    args = parser.parse_args()

    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        states_file = f"{scratch}/states.npz"
        started = time.perf_counter()
        output = subprocess.run(
            [sys.executable, "-c", GENERATE.format(m2=args.m2), states_file], capture_output=True, text=True, check=True
        ).stdout
        process_wall = time.perf_counter() - started
        ours = json.loads(output.strip().splitlines()[-1])
        states = dict(np.load(states_file))

    k = args.baseline_trajectories
    train_time, _ = run_scipy(states["train_q0"][:k], states["train_v0"][:k], 5.0, args.m2)
    test_time, test_end = run_scipy(states["test_q0"][:k], states["test_v0"][:k], 15.0, args.m2)
    scipy_total = (train_time + test_time) * 100 / k
    deviation = np.abs(test_end - states["test_q_end"][:k]).max()

    rows = [
        ("mdann generate_dataset, first call (compilation included)", ours["first"]),
        ("mdann generate_dataset, second call (compiled)", ours["second"]),
        ("mdann whole process (import, two generations)", process_wall),
        (f"SciPy DOP853 loop ({k} + {k} trajectories, scaled to 100 + 100)", scipy_total),
    ]
    lines = [
        f"Ground truth: double pendulum m1 = 1, m2 = {args.m2:g}; 100 x 5 s + 100 x 15 s at dt 0.01; rtol 1e-10, atol 1e-12",
        "",
        "| what | seconds |",
        "|---|---|",
        *[f"| {label} | {seconds:.2f} |" for label, seconds in rows],
        "",
        f"Ratio SciPy / mdann: {scipy_total / ours['first']:.1f}x against the first call, "
        f"{scipy_total / ours['second']:.1f}x against the compiled call.",
        f"Max |q_mdann - q_scipy| at t = 15 s over the {k} compared test trajectories: {deviation:.1e} m "
        "(chaotic motion amplifies the tolerance-level differences of two solvers).",
        f"Test split: max relative energy drift {ours['summary']['test']['max_relative_energy_drift']:.1e}, "
        f"max |Φ| {ours['summary']['test']['max_abs_position_residual']:.1e}.",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Ground-truth dataset generation", text, sys.argv)


if __name__ == "__main__":
    main()
