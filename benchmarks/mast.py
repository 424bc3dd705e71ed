"""Benchmark: the scissor mast's exact inverse dynamics for n = 5, 10, 15 units.

For each n, in one process: the first call of ``mdann.control.exact_inverse_dynamics(ScissorMast(n))``
(compilation included), then the median of ``--repeats`` further calls (compiled), with the KKT
solver it chose, the solver steps, the worst constraint violation over the deployment and the error
of the pull against the lumped-mass closed form (MAST.md). Target (issue 6): n = 15 in ≤ 1 s
after compilation.

    python benchmarks/mast.py [--units 5 10 15] [--repeats 3] [--no-record]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _record import append_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--units", nargs="+", type=int, default=[5, 10, 15])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    from mdann import runtime

    runtime.configure()
    from mdann.control import exact_inverse_dynamics
    from mdann.systems.mast import ScissorMast

    lines = [
        "| n | coordinates | KKT solver | solver steps | first call s | compiled s (median) | max abs Φ | max abs u − closed form (N) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for units in args.units:
        mast = ScissorMast(units)
        started = time.perf_counter()
        deployment = exact_inverse_dynamics(mast)
        first = time.perf_counter() - started
        samples = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            deployment = exact_inverse_dynamics(mast)
            samples.append(time.perf_counter() - started)
        details = deployment.details
        error = details.get("max_abs_u_error_closed_form")
        lines.append(
            f"| {units} | {deployment.q.shape[1] * deployment.q.shape[2]} | {details['kkt']} | {details['solver_steps']} | "
            f"{first:.1f} | {float(np.median(samples)):.2f} | {float(np.max(deployment.position_violation)):.1e} | "
            f"{'—' if error is None else f'{error:.1e}'} |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Scissor mast, exact inverse dynamics", text, sys.argv)


if __name__ == "__main__":
    main()
