"""Append a benchmark's table to benchmarks/RESULTS.md with the machine, versions and command."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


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
