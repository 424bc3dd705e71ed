"""Shared by the benchmarks: timing, counting a training step's model evaluations, and appending a
table to benchmarks/RESULTS.md with the machine, versions and command."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import statistics
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


def median_seconds(call: Callable[[], object], repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``call``."""
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        samples.append(time.perf_counter() - started)
    return float(statistics.median(samples))


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "absent"


def machine_line() -> str:
    versions = ", ".join(f"{p} {_version(p)}" for p in ("jax", "equinox", "diffrax", "numpy", "scipy"))
    return f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; Python {platform.python_version()}; {versions}"


def append_result(title: str, body: str, argv: Sequence[str]) -> None:
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = "python " + " ".join(shlex.quote(a) for a in ["benchmarks/" + Path(argv[0]).name, *argv[1:]])
    entry = f"\n## {title} ({stamp})\n\nCommand: `{command}`  \nMachine: {machine_line()}\n\n{body}\n"
    with RESULTS.open("a") as stream:
        stream.write(entry)


NEW_STAGES = {"dopri5": 6, "tsit5": 6, "bosh3": 3, "dopri8": 12}  # stage evaluations per step (first-same-as-last)
_counted_steps = None


def forward_evaluations(model, q0, v0, times, integrator, levels=None) -> float:
    """Group-sized evaluations of ``model`` in the forward pass of one training step on the sorted
    batch ``(q0, v0)`` (first samples of its windows): a fixed schedule's 4 stages per substep; an
    adaptive solver's new stages per step (accepted and rejected) over each group's own step
    sequence, plus the first. Each is pulled back once; an adaptive solve's checkpointed backward
    pass evaluates each once more."""
    import dataclasses

    import equinox as eqx
    import numpy as np

    from mdann.rollout import step_counts

    global _counted_steps
    groups = integrator.group_count(q0.shape[0])
    intervals = times.shape[0] - 1
    if not integrator.adaptive:
        substeps = [integrator.substep_choices[int(level)] for level in levels] if levels is not None else [integrator.substeps] * groups
        return float(sum(4 * intervals * k for k in substeps))
    if _counted_steps is None:
        _counted_steps = eqx.filter_jit(lambda m, q, v, ts, chosen: step_counts(m, q, v, ts, chosen, shared=True))
    alone = dataclasses.replace(integrator, groups=1)
    return float(sum(
        NEW_STAGES[integrator.method] * int(_counted_steps(model, q0[rows], v0[rows], times, alone)) + 1
        for rows in np.split(np.arange(q0.shape[0]), groups)
    ))
