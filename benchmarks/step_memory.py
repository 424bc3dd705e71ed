"""Benchmark: a training step's estimated working memory against the memory it really takes.

``mdann train`` refuses a step whose working memory, as XLA's buffer assignment counts it
(:func:`mdann.train.step_working_memory`), exceeds the memory limit. This checks that count against
the process: each configuration trains a few steps in a fresh process, and the growth of its peak
resident memory (``ru_maxrss``) from the moment the step is compiled to the end of the training is
printed beside the estimate. The datasets (100 trajectories of 5 s) are generated in a temporary
directory first.

    python benchmarks/step_memory.py [--steps 3] [--no-record]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _record import append_result

# (system, model, integrator, window, batch, substeps, cores)
CONFIGURATIONS = (
    ("coupled-pendulum", "clnn", "rk4", 50, 800, 4, 1),
    ("coupled-pendulum", "node", "rk4", 50, 800, 8, 1),
    ("coupled-pendulum", "mdann", "rk4", 50, 400, 2, 1),
    ("double-pendulum", "clnn", "dopri5", 50, 1000, 1, 1),
    ("double-pendulum", "clnn", "dopri5", 50, 1000, 1, 2),
    ("double-pendulum", "mdann", "dopri5", 20, 400, 1, 2),
)

CHILD = """
import json, os, resource, sys
from mdann import runtime, train as training
from mdann.config import TrainConfig
from mdann.data import load_dataset
runtime.configure()
data, out, model, integrator, window, batch, substeps, cores, steps = sys.argv[1:]
if cores == "1":
    training._usable_cores = lambda: 1  # the two-part step's parts one after the other
peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
marks = {}
measure = training.step_working_memory
def spy(step, args):
    marks["estimate"] = measure(step, args)
    marks["compiled"] = peak()
    return marks["estimate"]
training.step_working_memory = spy
config = TrainConfig(model=model, steps=int(steps), batch=int(batch), integrator=integrator, window=int(window), substeps=int(substeps))
training.train(load_dataset(data), config, out, report=lambda line: None, progress=False)
print(json.dumps({"estimate": marks["estimate"], "growth": peak() - marks["compiled"]}))
"""


def measure(data: Path, out: Path, configuration: tuple, steps: int) -> dict:
    """Estimate and measured growth of one configuration, trained in a fresh process."""
    _, model, integrator, window, batch, substeps, cores = configuration
    command = [sys.executable, "-c", CHILD, str(data), str(out), model, integrator, str(window), str(batch), str(substeps), str(cores), str(steps)]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3, help="training steps per configuration")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    lines = ["Estimated working memory of one training step (XLA's buffers) against the growth of the training "
             "process's peak resident memory from the step's compilation to the end of "
             f"{args.steps} steps; fresh process each; 100 training trajectories of 5 s.", "",
             "| system | model | integrator | window × batch | threads | estimate MiB | growth MiB | growth / estimate |",
             "|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        for system in sorted({configuration[0] for configuration in CONFIGURATIONS}):
            subprocess.run([sys.executable, "-m", "mdann", "simulate", system, "--out", str(Path(scratch) / system), "--n-train", "100",
                            "--n-test", "2", "--t-train", "5", "--t-test", "0.5"], check=True, capture_output=True)
        for index, configuration in enumerate(CONFIGURATIONS):
            system, model, integrator, window, batch, substeps, cores = configuration
            figures = measure(Path(scratch) / system, Path(scratch) / f"run-{index}", configuration, args.steps)
            estimate, growth = figures["estimate"] / 2**20, figures["growth"] / 2**20
            described = f"{integrator} ×{substeps}" if integrator == "rk4" else integrator
            lines.append(f"| {system} | {model} | {described} | {window} × {batch} | {cores} | {estimate:.0f} | {growth:.0f} | {growth / estimate:.2f} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if not args.no_record:
        append_result("Training-step memory estimate", text, sys.argv)


if __name__ == "__main__":
    main()
