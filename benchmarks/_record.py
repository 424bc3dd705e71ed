"""Shared by the benchmarks: timing, and appending a table to benchmarks/RESULTS.md with the machine,
versions and command."""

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
