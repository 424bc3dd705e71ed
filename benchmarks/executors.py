"""Benchmark: one reproduction on the local pool and on a local Ray head node, rounds interleaved.

Each round runs ``mdann reproduce EXPERIMENT --preset PRESET`` into a fresh directory, first with the
local pool (the default) and then with ``--executor ray`` (a head node started on this machine for
the run), and times the whole command. Printed: the wall times, their ratio per round and its median,
and whether the two runs' ``results.json`` agree apart from timings (they should, to every digit).
Needs ``pip install -e '.[ray]'``; the compilation cache is warmed by a first, untimed run.

    python benchmarks/executors.py [--experiment table2] [--preset quick] [--rounds 2] [--no-record]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import append_result

TIMING_WORDS = ("seconds", "sittings", "began", "finished", "command")
MDANN = Path(sys.executable).with_name("mdann")


def without_timings(value):
    if isinstance(value, dict):
        return {key: without_timings(item) for key, item in value.items() if not any(word in key for word in TIMING_WORDS)}
    if isinstance(value, list):
        return [without_timings(item) for item in value]
    return value


def timed_reproduction(experiment: str, preset: str, out: Path, executor: str) -> tuple[float, dict]:
    """Wall seconds of one ``mdann reproduce`` into the fresh ``out``, and its results."""
    shutil.rmtree(out, ignore_errors=True)
    command = [str(MDANN), "reproduce", experiment, "--preset", preset, "--out", str(out), "--executor", executor]
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seconds = time.perf_counter() - started
    return seconds, json.loads((out / "results.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="table2")
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--no-record", action="store_true", help="print only; do not append to RESULTS.md")
    args = parser.parse_args()

    rows, ratios = [], []
    with tempfile.TemporaryDirectory() as scratch:
        timed_reproduction(args.experiment, args.preset, Path(scratch) / "warm-up", "local")  # fills the compilation cache
        for index in range(1, args.rounds + 1):
            local, local_results = timed_reproduction(args.experiment, args.preset, Path(scratch) / f"local-{index}", "local")
            ray, ray_results = timed_reproduction(args.experiment, args.preset, Path(scratch) / f"ray-{index}", "ray")
            same = without_timings(local_results) == without_timings(ray_results)
            ratios.append(ray / local)
            rows.append(f"| {index} | {local:.1f} | {ray:.1f} | {ray / local:.3f} | {'yes' if same else 'NO'} |")
            print(rows[-1], flush=True)
    body = "\n".join([
        f"`mdann reproduce {args.experiment} --preset {args.preset}` into a fresh directory, the whole command timed; local pool "
        f"(2 workers pinned one per core) and `--executor ray` (a local head node, tasks pinned to claimed cores) interleaved, "
        f"after an untimed warm-up run.",
        "",
        "| round | local pool s | Ray s | Ray / local | results.json equal apart from timings |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Median Ray / local: {statistics.median(ratios):.3f}.",
    ])
    print(body)
    if not args.no_record:
        append_result("Reproduction on the local pool and on a local Ray head node", body, sys.argv)


if __name__ == "__main__":
    main()
