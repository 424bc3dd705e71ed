"""Benchmark: wall time and peak memory of `mdann reproduce` end to end, per preset.

Runs ``mdann reproduce EXPERIMENTS --preset P --out DIR`` in a fresh process (a temporary directory
unless ``--out`` is given; the compilation cache is whatever the machine has) and prints the wall
time and the peak resident memory of the largest process (a training worker).

    python benchmarks/end_to_end.py [--presets smoke quick] [--experiments all] [--out DIR] [--no-record]

The paper preset takes many hours on two cores; give it ``--out`` so that an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import append_result


def run_preset(preset: str, experiments: list[str], out: Path) -> dict:
    command = [shutil.which("mdann") or "mdann", "reproduce", *experiments, "--preset", preset, "--out", str(out)]
    started = time.perf_counter()
    completed = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if completed.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{completed.stderr[-2000:]}")
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the largest process waited for, in KiB
    results = json.loads((out / "results.json").read_text())
    return {"wall": wall, "peak_mib": peak_kib / 1024, "results": results}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["smoke", "quick"])
    parser.add_argument("--experiments", nargs="+", default=["all"])
    parser.add_argument("--out", type=Path, help="keep the reproductions in OUT/<preset> (resumable)")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    lines = ["| preset | experiments | wall | peak memory of one process |", "|---|---|---|---|"]
    for preset in args.presets:
        with tempfile.TemporaryDirectory() as scratch:
            out = (args.out / preset) if args.out else Path(scratch) / preset
            outcome = run_preset(preset, args.experiments, out)
        minutes, seconds = divmod(outcome["wall"], 60)
        lines.append(f"| {preset} | {' '.join(args.experiments)} | {int(minutes)} min {seconds:.0f} s | {outcome['peak_mib']:.0f} MiB |")
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("mdann reproduce end to end", text, sys.argv)


if __name__ == "__main__":
    main()
