"""The ``mdann`` command line: a thin layer over the public functions.

Errors a user can fix (:class:`~mdann.errors.MdannError`) print as one line, ``mdann: error: ...``,
with exit status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mdann.errors import ConfigurationError, DatasetError, MdannError

EXIT_USER_ERROR = 2


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors become :class:`ConfigurationError` (one line, exit 2, like the rest)."""

    def error(self, message: str):  # type: ignore[override]
        raise ConfigurationError(f"{message} (see `{self.prog} --help`)")


def _integer_at_least(minimum: int):
    """An argparse type: an integer ``>= minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {'positive' if minimum == 1 else 'non-negative'}, got {value}")
        return value

    return parse


_positive_int = _integer_at_least(1)
_non_negative_int = _integer_at_least(0)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from mdann.simulate import SOLVERS
    from mdann.systems import SYSTEMS

    parser = _Parser(prog="mdann", description="Learn, simulate and control constrained mechanical systems (MDANN).")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    simulate = commands.add_parser(
        "simulate",
        help="generate a ground-truth dataset (train and test splits) for a benchmark system",
        description="Generate the paper's data protocol for SYSTEM and print its conservation summary.",
    )
    simulate.add_argument("system", metavar="SYSTEM", help=f"one of: {', '.join(SYSTEMS)}")
    simulate.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    simulate.add_argument("--param", action="append", metavar="NAME=VALUE", help="system parameter, e.g. m2=200 (repeatable)")
    simulate.add_argument("--n-train", type=_positive_int, default=100, help="training trajectories (default 100)")
    simulate.add_argument("--n-test", type=_positive_int, default=100, help="test trajectories (default 100)")
    simulate.add_argument("--t-train", type=_positive_float, default=5.0, help="training horizon in s (default 5)")
    simulate.add_argument("--t-test", type=_positive_float, default=15.0, help="test horizon in s (default 15)")
    simulate.add_argument("--dt", type=_positive_float, default=0.01, help="output step in s (default 0.01)")
    simulate.add_argument("--seed", type=_non_negative_int, default=0, help="train seed; test uses seed + 2 (default 0)")
    simulate.add_argument("--solver", choices=list(SOLVERS), default=None, help="ODE solver (default dopri8)")
    simulate.add_argument("--rtol", type=_positive_float, default=None, help="relative tolerance (default 1e-10)")
    simulate.add_argument("--atol", type=_positive_float, default=None, help="absolute tolerance (default 1e-12)")
    simulate.add_argument("--max-steps", type=_positive_int, default=1_000_000, help="solver step budget per segment (default 1e6)")
    simulate.add_argument(
        "--paper-tolerances", action="store_true", help="the paper's dopri5 at rtol 1e-6 / atol 1e-9 instead of the tight default"
    )
    simulate.add_argument("--overwrite", action="store_true", help="replace a different dataset already in --out")
    simulate.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    from mdann.models import MODELS

    train = commands.add_parser(
        "train",
        help="train a model on a dataset's training split",
        description="Train MODEL on the windows of DIR's training trajectories; checkpoints and history go to RUN.",
    )
    train.add_argument("model", metavar="MODEL", help=f"one of: {', '.join(MODELS)}")
    train.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory (from `mdann simulate`)")
    train.add_argument("--out", required=True, type=Path, metavar="RUN", help="run directory")
    train.add_argument("--steps", type=_positive_int, default=8000, help="optimizer steps (default 8000)")
    train.add_argument("--batch", type=_positive_int, default=200, help="windows per step (default 200)")
    train.add_argument("--seed", type=_non_negative_int, default=0, help="model seed (default 0)")
    train.add_argument("--seeds", type=_positive_int, default=1, help="train seeds SEED..SEED+K-1 at once with jax.vmap (default 1)")
    train.add_argument("--lr", type=_positive_float, default=3e-3, help="peak learning rate (default 3e-3)")
    train.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay (default 1e-4)")
    train.add_argument("--optimizer", choices=["adamw", "adam"], default="adamw")
    train.add_argument("--clip", type=float, default=1.0, help="gradient global-norm clip, 0 for none (default 1)")
    train.add_argument("--window", type=_positive_int, default=5, help="samples per training window (default 5)")
    train.add_argument("--loss-scale", choices=["std", "none"], default="std", help="divide q and v by their std (default) or not")
    train.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    train.add_argument("--integrator", choices=["auto", "rk4", "dopri5"], default="auto", help="training integrator (default: by floor)")
    train.add_argument("--substeps", type=_positive_int, default=1, help="RK4 substeps per sample interval with --integrator rk4")
    train.add_argument("--option", action="append", metavar="NAME=VALUE", help="model option, e.g. width=128 (repeatable)")
    train.add_argument("--checkpoint-every", type=_positive_int, default=500)
    train.add_argument("--log-every", type=_positive_int, default=10)
    train.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")

    evaluate = commands.add_parser(
        "evaluate",
        help="roll a trained model out on a dataset's test split and score it",
        description="Evaluate the run RUN on DIR's test trajectories (dopri5, float64).",
    )
    evaluate.add_argument("run", metavar="RUN", type=Path, help="run directory (from `mdann train`)")
    evaluate.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory")
    evaluate.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    return parser


def _dataset_config(args: argparse.Namespace):
    from mdann.data import DatasetConfig

    common = dict(
        n_train=args.n_train, n_test=args.n_test, t_train=args.t_train, t_test=args.t_test, dt=args.dt, seed=args.seed,
        max_steps=args.max_steps,
    )
    config = DatasetConfig.paper_tolerances(**common) if args.paper_tolerances else DatasetConfig(**common)
    overrides = {
        name: value for name, value in (("solver", args.solver), ("rtol", args.rtol), ("atol", args.atol)) if value is not None
    }
    return dataclasses.replace(config, **overrides) if overrides else config


def _print_summary(metadata: dict[str, Any], out: Path, reused: bool, as_json: bool) -> None:
    if as_json:
        from mdann import _io

        print(_io.json_text({"directory": str(out), "reused": reused, **{k: metadata[k] for k in ("system", "config", "summary")}}))
        return
    system = metadata["system"]
    config = metadata["config"]
    parameters = ", ".join(f"{k}={v}" for k, v in system["parameters"].items())
    state = "reused (same system and protocol already on disk)" if reused else f"generated in {metadata['wall_seconds']:.1f} s"
    print(f"{system['name']} ({parameters}) -> {out}: {state}")
    print(
        f"solver {config['solver']} rtol {config['rtol']:g} atol {config['atol']:g}, dt {config['dt']:g} s, "
        f"seeds train {metadata['seeds']['train']} / test {metadata['seeds']['test']}"
    )
    header = f"{'split':<6}{'trajectories':>13}{'samples':>9}{'max rel. energy drift':>23}{'max |Φ|':>11}{'max |Φ̇|':>11}"
    print(header)
    for split, row in metadata["summary"].items():
        print(
            f"{split:<6}{row['trajectories']:>13}{row['samples']:>9}{row['max_relative_energy_drift']:>23.2e}"
            f"{row['max_abs_position_residual']:>11.2e}{row['max_abs_velocity_residual']:>11.2e}"
        )


def command_simulate(args: argparse.Namespace) -> int:
    from mdann.data import generate_dataset, load_dataset, read_sidecar, save_dataset
    from mdann.systems import make_system, parse_assignments

    system = make_system(args.system, parse_assignments(args.param))
    config = _dataset_config(args)
    out: Path = args.out
    if (out / "dataset.json").exists():
        existing = read_sidecar(out)
        same = existing.get("system") == {"name": system.name, "parameters": system.parameters()} and existing.get(
            "config"
        ) == config.to_json()
        if same:
            dataset = load_dataset(out)
            _print_summary(dataset.metadata, out, reused=True, as_json=args.json)
            return 0
        if not args.overwrite:
            raise DatasetError(f"{out} already holds a different dataset; choose another --out or pass --overwrite")
    if out.exists() and not out.is_dir():
        raise ConfigurationError(f"--out {out} exists and is not a directory")

    from tqdm import tqdm

    total = config.n_train + config.n_test
    with tqdm(total=total, desc=f"simulating {system.name}", unit="traj", disable=None, file=sys.stderr) as bar:
        dataset = generate_dataset(system, config, progress=bar.update)
    save_dataset(dataset, out)
    _print_summary(dataset.metadata, out, reused=False, as_json=args.json)
    return 0


def command_train(args: argparse.Namespace) -> int:
    from mdann import _params
    from mdann.data import load_dataset
    from mdann.models import model_options
    from mdann.train import TrainConfig, train

    model_options(args.model)  # unknown model names fail before the dataset is read
    dataset = load_dataset(args.data)
    given = {field.name: getattr(args, field.name) for field in dataclasses.fields(TrainConfig) if hasattr(args, field.name)}
    config = TrainConfig(**{**given, "options": _params.parse_assignments(args.option, "--option")})
    report = lambda line: print(line, file=sys.stderr)  # noqa: E731
    result = train(dataset, config, args.out, resume=args.resume, report=report)
    summary = result.summary
    print(
        f"{config.model} on {dataset.system.name}: final loss {summary['final_loss']:.3e} after {config.steps} steps "
        f"({summary['seconds_per_step'] * 1e3:.0f} ms/step) -> {args.out}"
    )
    return 0


def command_evaluate(args: argparse.Namespace) -> int:
    from mdann import _io
    from mdann.data import load_dataset
    from mdann.metrics import across_seeds, evaluate
    from mdann.train import load_run, unstack_models

    dataset = load_dataset(args.data)
    model, header = load_run(args.run, dataset)
    seeds = header["config"].get("seeds", 1)
    per_seed = [evaluate(one, dataset, model_name=header["config"]["model"]) for one in unstack_models(model, seeds)]
    metrics, curves = per_seed[0]
    if seeds > 1:
        metrics = {**metrics, **across_seeds([m for m, _ in per_seed], header["config"]["seed"])}
    metrics["run"] = str(args.run)
    metrics["trained_steps"] = header["step"]
    _io.atomic_write_json(args.run / "metrics.json", metrics)
    _io.atomic_write_bytes(args.run / "curves.npz", _io.npz_bytes(curves))
    if args.json:
        printable = {k: v for k, v in metrics.items() if k != "per_trajectory"}
        print(_io.json_text(printable))
        return 0
    print(f"{metrics['model']} on {metrics['system']} ({metrics['n_trajectories']} test trajectories, {metrics['integrator']})")
    print(f"{'metric':<28}{'full horizon':>28}{'first 5 s':>28}")
    for label, full, short in (("MSE_q (m²)", "mse_q", "mse_q_5s"), ("MSE_E (J²)", "mse_e", "mse_e_5s")):
        print(
            f"{label:<28}{metrics[full]['mean']:>15.3e} ± {metrics[full]['std']:<10.2e}"
            f"{metrics[short]['mean']:>15.3e} ± {metrics[short]['std']:<10.2e}"
        )
    print(f"max constraint violation    {metrics['max_constraint_violation']:.3e}")
    print(f"rollouts: {metrics['fallback_rollouts']} fell back to RK4, {metrics['failed_rollouts']} failed")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in arguments
    try:
        args = build_parser().parse_args(arguments)
        from mdann import runtime

        runtime.configure()
        handlers = {"simulate": command_simulate, "train": command_train, "evaluate": command_evaluate}
        return handlers[args.command](args)
    except MdannError as error:
        if debug:
            raise
        print(f"mdann: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("mdann: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
