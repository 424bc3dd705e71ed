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

from mdann._version import __version__
from mdann.errors import ConfigurationError, DatasetError, MdannError, TasksFailedError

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


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be non-negative and finite, got {text}")
    return value


MAST_TRAINING_DEFAULTS = {"adam_steps": 300, "lbfgs_steps": 800, "sampling": "uniform", "seed": 0}
"""`mdann mast`'s defaults for training a control (which a saved control, --control-file, already has)."""


def build_parser() -> argparse.ArgumentParser:
    from mdann.catalog import SOLVER_NAMES, SYSTEM_NAMES

    parser = _Parser(prog="mdann", description="Learn, simulate and control constrained mechanical systems (MDANN).")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks")
    parser.add_argument("--version", action="version", version=f"mdann {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    simulate = commands.add_parser(
        "simulate",
        help="generate a ground-truth dataset (train and test splits) for a benchmark system",
        description="Generate the paper's data protocol for SYSTEM and print its conservation summary.",
    )
    simulate.add_argument(
        "system", metavar="SYSTEM",
        help=f"one of: {', '.join(SYSTEM_NAMES)}; or your own, FILE.py:FACTORY, where FACTORY(**params) returns an mdann.systems.CustomSystem",
    )
    simulate.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    simulate.add_argument("--param", action="append", metavar="NAME=VALUE", help="system parameter, e.g. m2=200 (repeatable)")
    simulate.add_argument("--n-train", type=_positive_int, default=100, help="training trajectories (default 100)")
    simulate.add_argument("--n-test", type=_positive_int, default=100, help="test trajectories (default 100)")
    simulate.add_argument("--t-train", type=_positive_float, default=5.0, help="training horizon in s (default 5)")
    simulate.add_argument("--t-test", type=_positive_float, default=15.0, help="test horizon in s (default 15)")
    simulate.add_argument("--dt", type=_positive_float, default=0.01, help="output step in s (default 0.01)")
    simulate.add_argument("--seed", type=_non_negative_int, default=0, help="train seed; test uses seed + 2 (default 0)")
    simulate.add_argument("--solver", choices=list(SOLVER_NAMES), default=None, help="ODE solver (default dopri8)")
    simulate.add_argument("--rtol", type=_positive_float, default=None, help="relative tolerance (default 1e-10)")
    simulate.add_argument("--atol", type=_positive_float, default=None, help="absolute tolerance (default 1e-12)")
    simulate.add_argument("--max-steps", type=_positive_int, default=1_000_000, help="solver step budget per segment (default 1e6)")
    simulate.add_argument(
        "--paper-tolerances", action="store_true", help="the paper's dopri5 at rtol 1e-6 / atol 1e-9 instead of the tight default"
    )
    simulate.add_argument(
        "--noise", type=_non_negative_float, default=0.0, metavar="SIGMA",
        help="add Gaussian noise of standard deviation SIGMA to the training split's positions (m) and velocities (m/s); "
        "the exact states are kept beside them and the test split stays exact (default 0)",
    )
    simulate.add_argument("--overwrite", action="store_true", help="replace a different dataset already in --out")
    simulate.add_argument(
        "--max-memory", metavar="SIZE",
        help="refuse a dataset whose estimated memory exceeds SIZE (8G, 500M, or off; default: half the memory available)",
    )
    simulate.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    from mdann.config import IMPORT_TOLERANCE

    imports = commands.add_parser(
        "import",
        help="make a dataset of measured (or elsewhere simulated) trajectories of a known system",
        description=(
            "Read trajectories of SYSTEM from FILE (.npz with t, q and optionally v; or .csv with the columns "
            "trajectory,t,q1..qN[,v1..vN]) on one uniform time grid, and write them as a dataset to DIR, with "
            "energies and constraint residuals computed by the system. Velocities absent from the file are estimated."
        ),
    )
    imports.add_argument("file", metavar="FILE", type=Path, help="the trajectories (.npz or .csv)")
    imports.add_argument(
        "--system", required=True, metavar="SYSTEM", help=f"one of: {', '.join(SYSTEM_NAMES)}; or FILE.py:FACTORY"
    )
    imports.add_argument("--param", action="append", metavar="NAME=VALUE", help="system parameter, e.g. m2=200 (repeatable)")
    imports.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    imports.add_argument("--test", type=Path, metavar="FILE", help="the test trajectories, in a file of their own")
    imports.add_argument("--n-test", type=_positive_int, metavar="N", help="without --test: the last N trajectories of FILE are the test split (default a fifth)")
    imports.add_argument(
        "--velocities", choices=["differences", "spline", "smoothing-spline"], default="differences",
        help="how to estimate velocities that FILE lacks: central differences (default), an interpolating cubic spline, "
        "or a smoothing spline for noisy positions",
    )
    imports.add_argument(
        "--tolerance", type=_positive_float, default=IMPORT_TOLERANCE,
        help=f"largest constraint residual |Φ(q)| accepted in the positions (default {IMPORT_TOLERANCE:g}, in the constraints' units)",
    )
    imports.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    imports.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    from mdann.catalog import MODEL_NAMES
    from mdann.config import DTYPE_NAMES, short_number, training_defaults

    train = commands.add_parser(
        "train",
        help="train a model on a dataset's training split",
        description="Train MODEL on the windows of DIR's training trajectories; checkpoints and history go to RUN.",
    )
    D = training_defaults()  # TrainConfig's, defined once
    train.add_argument("model", metavar="MODEL", help=f"one of: {', '.join(MODEL_NAMES)}")
    train.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory (from `mdann simulate`)")
    train.add_argument("--out", required=True, type=Path, metavar="RUN", help="run directory")
    train.add_argument("--steps", type=_positive_int, default=D["steps"], help=f"optimizer steps (default {D['steps']})")
    train.add_argument("--batch", type=_positive_int, default=D["batch"], help=f"windows per step (default {D['batch']})")
    train.add_argument("--seed", type=_non_negative_int, default=D["seed"], help=f"model seed (default {D['seed']})")
    train.add_argument("--seeds", type=_positive_int, default=D["seeds"], help=f"train seeds SEED..SEED+K-1 at once with jax.vmap, in one run (default {D['seeds']}; "
                       "no faster than K runs of one seed each on a CPU)")
    train.add_argument("--lr", type=_positive_float, default=D["lr"], help=f"peak learning rate (default {short_number(D['lr'])})")
    train.add_argument("--weight-decay", type=float, default=D["weight_decay"], help=f"AdamW weight decay (default {short_number(D['weight_decay'])})")
    train.add_argument("--optimizer", choices=["adamw", "adam"], default=D["optimizer"])
    train.add_argument("--clip", type=float, default=D["clip"], help=f"gradient global-norm clip, 0 for none (default {D['clip']:g})")
    train.add_argument("--window", type=_positive_int, default=D["window"], help=f"samples per training window (default {D['window']})")
    train.add_argument(
        "--schedule", metavar="STAGES",
        help="a curriculum over window lengths in one training, WINDOWxBATCH:STEPS stages, e.g. 5x200:2000,50x20:3000 "
        "(one optimizer and learning-rate schedule across the stages; --steps becomes their sum)",
    )
    train.add_argument("--mass-lr-factor", type=_positive_float, default=D["mass_lr_factor"],
                       help=f"learning rate of CLNN's and MDANN's masses as a multiple of --lr (default {D['mass_lr_factor']:g})")
    train.add_argument("--init", metavar="RUN", help="start from RUN's trained model (same method and options), with a fresh optimizer")
    train.add_argument("--loss-scale", choices=["std", "none"], default=D["loss_scale"], help="divide q and v by their std (default) or not")
    train.add_argument("--dtype", choices=list(DTYPE_NAMES), default=D["dtype"])
    train.add_argument("--integrator", choices=["auto", "rk4", "rk4-per-window", "dopri5"], default=D["integrator"],
                       help="training integrator (default: by floor); rk4-per-window gives each window the fewest of 1, 2, 4, ... "
                            "RK4 substeps its true dynamics need")
    train.add_argument("--substeps", type=_positive_int, default=D["substeps"],
                       help="RK4 substeps per sample interval with --integrator rk4; the largest (a power of two, default 32) "
                            "with rk4-per-window")
    train.add_argument("--rtol", type=_positive_float, default=None, help="relative tolerance with --integrator dopri5 (default 1e-6)")
    train.add_argument("--atol", type=_positive_float, default=None, help="absolute tolerance with --integrator dopri5 (default 1e-8)")
    train.add_argument("--option", action="append", metavar="NAME=VALUE", help="model option, e.g. width=128 (repeatable)")
    train.add_argument("--checkpoint-every", type=_positive_int, default=D["checkpoint_every"])
    train.add_argument("--log-every", type=_positive_int, default=D["log_every"])
    train.add_argument("--max-memory", metavar="SIZE", help="memory limit of the model, its optimizer state and one training step's working memory (8G, off; default: half the memory available)")
    train.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")

    evaluate = commands.add_parser(
        "evaluate",
        help="roll a trained model out on a dataset's test split and score it",
        description="Evaluate the run or model file RUN on DIR's test trajectories (dopri5, float64).",
    )
    evaluate.add_argument("run", metavar="RUN", type=Path,
                          help="run directory (from `mdann train`; the metrics are written into it) or model file (from `mdann export`; printed only)")
    evaluate.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory")
    evaluate.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    evaluate.add_argument(
        "--tight", action="store_true",
        help="roll out with dopri5 at rtol 1e-9 / atol 1e-12 instead of the protocol's 1e-6 / 1e-9 (written to metrics_tight.json)",
    )

    export = commands.add_parser(
        "export",
        help="write a run's trained model as a weights-only model file that loads without its dataset, or its training history for TensorBoard",
        description="Write the trained model of RUN (its last checkpoint, without the optimizer state) to FILE: a JSON "
        "header line (method, options, system, steps, SHA-256) and the model's arrays. `mdann evaluate FILE`, "
        "`mdann predict FILE` and `mdann.load_model(FILE)` read it. With --tensorboard, write RUN's history.jsonl "
        "(loss, gradient norm, learning rate, learned masses at each logged step) as a TensorBoard event file.",
    )
    export.add_argument("run", metavar="RUN", type=Path, help="run directory (from `mdann train`)")
    export.add_argument("--out", type=Path, metavar="FILE", help="model file to write, e.g. model.eqx")
    export.add_argument(
        "--tensorboard", type=Path, metavar="DIR",
        help="write the training history as a TensorBoard event file into DIR (pip install 'mdann[tensorboard]'); "
        "the wall time of each point is the training's own seconds since the run began",
    )

    predict = commands.add_parser(
        "predict",
        help="roll a trained model out from a given state and write the trajectory",
        description="Roll the model of MODEL (a model file or a run directory) out from (q0, v0) to --t-end with "
        "the evaluation solver (dopri5 at rtol 1e-6, atol 1e-9, float64) and print the constraint violation; with --out, write t, q, v "
        "to an .npz file. q0 and v0 list the bodies' Cartesian coordinates body by body (x1,y1,x2,y2,...) and must "
        "satisfy the system's constraints (write --q0=-1,0,... when the first number is negative). Of a --seeds run, "
        "the first seed's model.",
    )
    predict.add_argument("model", metavar="MODEL", type=Path, help="model file (from `mdann export`) or run directory")
    predict.add_argument("--q0", required=True, metavar="X1,Y1,...", help="initial positions, comma-separated")
    predict.add_argument("--v0", metavar="VX1,VY1,...", help="initial velocities, comma-separated (default: at rest)")
    predict.add_argument("--t-end", required=True, type=_positive_float, help="end time in s")
    predict.add_argument("--dt", type=_positive_float, default=0.01, help="output step in s (default 0.01)")
    predict.add_argument("--out", type=Path, metavar="FILE", help="write t, q, v (and status) to this .npz file")

    from mdann.experiments import EXPERIMENTS, PRESETS

    reproduce = commands.add_parser(
        "reproduce",
        help="run the paper's experiments: datasets, the four methods, evaluation, the mast, report and figures",
        description=(
            "Reproduce EXPERIMENT (the paper's table1, table2, stiffness, table3, or all four; or coupling, a sweep of the "
            "coupled pendulum's spring constant; noise, CLNN's and MDANN's errors against the noise on the double pendulum's "
            "training data; angular, NODE and MechanicsNN on the systems' angles beside the Cartesian ones; or ablation, MDANN's "
            "potential modular or global, with or without radial scaling, compared by paired tests; none of these is in the "
            "paper) with the budget of --preset into DIR: "
            "report.md, results.json, figures/. Run the same command again to resume an interrupted reproduction."
        ),
    )
    reproduce.add_argument("experiment", metavar="EXPERIMENT", nargs="+", help=f"one or more of: {', '.join((*EXPERIMENTS, 'all'))}; trained in the order named (an experiment's trainings all start before the next one's, its settings in order)")
    reproduce.add_argument(
        "--preset", default="quick", metavar="PRESET",
        help="; ".join(f"{p.name}: {p.description}" for p in PRESETS.values()) + " (default quick)",
    )
    reproduce.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    reproduce.add_argument("--seeds", type=_positive_int, default=1, help="model seeds per method: seeds 0..K-1, each trained as a run of its own (default 1); "
                           "more seeds than OUT holds adds the missing ones")
    reproduce.add_argument(
        "--models", default=None, metavar="M1,M2", help="comma-separated subset of the methods (default: all that the experiments report: the four, and for "
             "`ablation` its arms mdann-single-scale, mdann-global, mdann-global-single-scale)"
    )
    reproduce.add_argument(
        "--workers", type=_positive_int, default=None, metavar="N",
        help="worker processes (default: min(2, CPU cores)); with --executor ray, tasks at a time (default: as many as the cluster's CPUs allow)",
    )
    reproduce.add_argument(
        "--executor", choices=("local", "ray"), default="local",
        help="where the datasets, trainings and deployments run: local worker processes (default) or Ray tasks (pip install 'mdann[ray]')",
    )
    reproduce.add_argument(
        "--address", default=None, metavar="ADDRESS",
        help="with --executor ray: the cluster to join (auto, host:port or ray://host:port); default: start a Ray head node on this machine for the run",
    )
    reproduce.add_argument(
        "--storage", choices=("shared", "driver"), default="shared",
        help="with --executor ray: shared (default): every node sees DIR at the same path, and a retried training resumes from its checkpoint; "
        "driver: tasks get their inputs from this machine and send their files back, to be written here",
    )
    reproduce.add_argument("--cpus-per-task", type=_positive_float, default=1.0, metavar="N", help="with --executor ray: CPUs each task asks for (default 1)")
    reproduce.add_argument("--gpus-per-task", type=_non_negative_float, default=0.0, metavar="N", help="with --executor ray: GPUs each task asks for (default 0)")
    reproduce.add_argument("--json", action="store_true", help="print results.json instead of the tables")
    reproduce.add_argument(
        "--report-only", action="store_true",
        help="rebuild report.md, results.json and figures/ from what DIR holds, training nothing (also while a sitting runs)",
    )
    reproduce.add_argument(
        "--accept-regenerated", action="store_true",
        help="a dataset whose arrays, generated again on this machine, differ from its record by more than 1e-6 is "
             "scored on as it is (its dataset.json records the deviation) instead of refused: a chaotic system's long "
             "trajectories can differ that much between processors",
    )

    mast = commands.add_parser(
        "mast",
        help="deploy the scissor mast at 0.3 m/s: the control force by exact inverse dynamics or learned through the DAE",
        description=(
            "Deploy the scissor mast of --units units from 10° to full extension with its top rising at 0.3 m/s; "
            "print the deployment summary (heights, time, speed error, constraint violations) and, with --out, "
            "write the figures (u(t), heights and speeds per level, violations, the 3D mast, a GIF)."
        ),
    )
    mast.add_argument("--units", type=_positive_int, default=None, help="scissor units n (default 5)")
    mast.add_argument(
        "--control", choices=["exact", "learned"], default=None,
        help="exact: inverse dynamics through the driving constraint (default); learned: train u_θ(t) through the DAE",
    )
    mast.add_argument(
        "--control-file", type=Path, default=None, metavar="FILE",
        help="deploy the learned control saved in FILE (DIR/control.eqx of an earlier --control learned --out DIR, or a "
             "learned.control.eqx of mdann reproduce) without training; the mast's units, mass model and angle come from FILE",
    )
    mast.add_argument("--adam-steps", type=_non_negative_int, default=MAST_TRAINING_DEFAULTS["adam_steps"], help="learned: Adam steps (default 300)")
    mast.add_argument("--lbfgs-steps", type=_non_negative_int, default=MAST_TRAINING_DEFAULTS["lbfgs_steps"],
                      help="learned: L-BFGS steps after Adam (default 800)")
    mast.add_argument("--sampling", choices=("uniform", "chebyshev"), default=MAST_TRAINING_DEFAULTS["sampling"],
                      help="learned: where the speed is scored, uniform or Chebyshev points in time (default uniform)")
    mast.add_argument("--seed", type=_non_negative_int, default=MAST_TRAINING_DEFAULTS["seed"], help="learned: network seed (default 0)")
    mast.add_argument("--consistent-mass", action="store_true", help="consistent bar mass matrix instead of lumped masses")
    mast.add_argument("--theta0", type=_positive_float, default=None, help="initial rod angle to the horizontal, degrees (default 10)")
    mast.add_argument("--dt", type=_positive_float, default=0.1, help="output spacing in s (default 0.1)")
    mast.add_argument("--rtol", type=_positive_float, default=1e-12, help="relative tolerance (default 1e-12)")
    mast.add_argument("--atol", type=_positive_float, default=1e-14, help="absolute tolerance (default 1e-14)")
    mast.add_argument("--baumgarte", type=_positive_float, default=None, metavar="RATE",
                      help="Baumgarte stabilization with alpha = beta = RATE (1/s); default none")
    mast.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="write deployment.json and the figures here; a learned control's training checkpoints to "
                           "DIR/control.checkpoint.eqx and, run again with the same options, resumes from it; the trained "
                           "control is kept in DIR/control.eqx")
    mast.add_argument("--json", action="store_true", help="print the summary, with the sampled t and u, as one JSON object")
    mast.add_argument("--max-memory", metavar="SIZE", help="refuse a deployment whose estimated memory exceeds SIZE (8G, off; default: half the memory available)")
    return parser


def _dataset_config(args: argparse.Namespace):
    from mdann.data import DatasetConfig

    common = dict(
        n_train=args.n_train, n_test=args.n_test, t_train=args.t_train, t_test=args.t_test, dt=args.dt, seed=args.seed,
        max_steps=args.max_steps, noise=args.noise,
    )
    config = DatasetConfig.paper_tolerances(**common) if args.paper_tolerances else DatasetConfig(**common)
    overrides = {
        name: value for name, value in (("solver", args.solver), ("rtol", args.rtol), ("atol", args.atol)) if value is not None
    }
    return dataclasses.replace(config, **overrides) if overrides else config


def _print_summary(metadata: dict[str, Any], out: Path, reused: bool, as_json: bool) -> None:
    if as_json:
        from mdann import _io

        keys = ("system", "imported" if "imported" in metadata else "config", "summary")
        print(_io.json_text({"directory": str(out), "reused": reused, **{k: metadata[k] for k in keys}}))
        return
    system = metadata["system"]
    parameters = ", ".join(f"{k}={v}" for k, v in system["parameters"].items())
    if "imported" in metadata:
        from mdann.measured import describe_import

        print(f"{system['name']} ({parameters}) -> {out}: imported in {metadata['wall_seconds']:.1f} s")
        print(describe_import(metadata))
    else:
        config = metadata["config"]
        state = "reused (same system and protocol already on disk)" if reused else f"generated in {metadata['wall_seconds']:.1f} s"
        print(f"{system['name']} ({parameters}) -> {out}: {state}")
        print(
            f"solver {config['solver']} rtol {config['rtol']:g} atol {config['atol']:g}, dt {config['dt']:g} s, "
            f"seeds train {metadata['seeds']['train']} / test {metadata['seeds']['test']}"
            + (f", noise σ = {config['noise']:g} on the training split" if config.get("noise") else "")
        )
    header = f"{'split':<6}{'trajectories':>13}{'samples':>9}{'max rel. energy drift':>23}{'max |Φ|':>11}{'max |Φ̇|':>11}"
    print(header)
    for split, row in metadata["summary"].items():
        print(
            f"{split:<6}{row['trajectories']:>13}{row['samples']:>9}{row['max_relative_energy_drift']:>23.2e}"
            f"{row['max_abs_position_residual']:>11.2e}{row['max_abs_velocity_residual']:>11.2e}"
        )


def command_simulate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mdann.data import ensure_dataset
    from mdann.systems import make_system, parse_assignments

    system = make_system(args.system, parse_assignments(args.param))
    config = _dataset_config(args)
    total = config.n_train + config.n_test
    with tqdm(total=total, desc=f"simulating {system.name}", unit="traj", disable=None, file=sys.stderr, leave=False) as bar:
        dataset, reused = ensure_dataset(system, config, args.out, overwrite=args.overwrite, progress=bar.update, max_memory=args.max_memory)
    _print_summary(dataset.metadata, args.out, reused=reused, as_json=args.json)
    return 0


def command_import(args: argparse.Namespace) -> int:
    from mdann import _io
    from mdann.data import load_dataset, save_dataset
    from mdann.measured import import_trajectories
    from mdann.systems import make_system, parse_assignments

    system = make_system(args.system, parse_assignments(args.param))
    if args.out.exists() and not args.out.is_dir():
        raise ConfigurationError(f"{args.out} exists and is not a directory")
    if (args.out / "dataset.json").exists() and not args.overwrite:
        raise DatasetError(f"{args.out} already holds a dataset; choose another --out or pass --overwrite")
    dataset = import_trajectories(
        system, args.file, test_path=args.test, n_test=args.n_test, velocities=args.velocities, tolerance=args.tolerance
    )
    args.out.mkdir(parents=True, exist_ok=True)
    with _io.DirectoryLock(args.out):
        save_dataset(dataset, args.out)
    _print_summary(load_dataset(args.out).metadata, args.out, reused=False, as_json=args.json)
    return 0


def command_train(args: argparse.Namespace) -> int:
    from mdann import _params
    from mdann.data import load_dataset
    from mdann.models import model_options
    from mdann.config import TrainConfig, parse_schedule
    from mdann.train import train

    model_options(args.model)  # unknown model names fail before the dataset is read
    dataset = load_dataset(args.data)
    given = {field.name: getattr(args, field.name) for field in dataclasses.fields(TrainConfig) if hasattr(args, field.name)}
    if args.schedule is not None:
        given["schedule"] = parse_schedule(args.schedule)
        if args.steps == TrainConfig.__dataclass_fields__["steps"].default:
            given["steps"] = sum(steps for _, _, steps in given["schedule"])
    config = TrainConfig(**{**given, "options": _params.parse_assignments(args.option, "--option")})
    report = lambda line: print(line, file=sys.stderr)  # noqa: E731
    result = train(dataset, config, args.out, resume=args.resume, report=report, max_memory=args.max_memory)
    summary = result.summary
    print(
        f"{config.model} on {dataset.system.name}: final loss {_number(summary['final_loss'])} after {config.steps} steps "
        f"({summary['seconds_per_step'] * 1e3:.0f} ms/step) -> {args.out}"
    )
    return 0


def _number(value: float | None) -> str:
    return "non-finite" if value is None else f"{value:.3e}"


def command_evaluate(args: argparse.Namespace) -> int:
    from mdann import _io
    from mdann.data import load_dataset
    from mdann.metrics import EVALUATIONS, evaluate_model, evaluate_run

    integrator = EVALUATIONS["tight" if args.tight else "spec"].integrator
    if args.run.is_dir():
        metrics = evaluate_run(args.run, load_dataset(args.data), integrator=integrator)
    else:
        metrics, _ = evaluate_model(args.run, load_dataset(args.data), integrator=integrator)
    if args.json:
        printable = {k: v for k, v in metrics.to_json().items() if k != "per_trajectory"}
        print(_io.json_text(printable))
        return 0
    print(f"{metrics.model} on {metrics.system} ({metrics.n_trajectories} test trajectories, {metrics.integrator})")
    print(f"{'metric':<28}{'full horizon':>28}{'first 5 s':>28}")
    for label, full, short in (("MSE_q (m²)", metrics.mse_q, metrics.mse_q_5s), ("MSE_E (J²)", metrics.mse_e, metrics.mse_e_5s)):
        print(f"{label:<28}{full.mean:>15.3e} ± {full.std:<10.2e}{short.mean:>15.3e} ± {short.std:<10.2e}")
    print(f"max constraint violation    {metrics.max_constraint_violation:.3e}")
    readings = metrics.details["mse_e_readings"]
    other = [f"median over trajectories {readings['median']:.3e}", f"‖Ê − E‖₂ / K {readings['norm_over_k']:.3e}"]
    if "learned_energy" in readings:
        other.append(f"with the model's own energy {readings['learned_energy']:.3e}")
    print("other readings of MSE_E: " + ", ".join(other))
    if "masses" in metrics.details:
        learned = ", ".join(f"{m:.4g}" for m in metrics.details["masses"]["learned"])
        true = ", ".join(f"{m:g}" for m in metrics.details["masses"]["true"])
        print(f"masses: learned {learned} (true {true}; only their ratios are identifiable)")
    print(f"rollouts: {metrics.fallback_rollouts} fell back to RK4, {metrics.failed_rollouts} failed")
    return 0


def command_export(args: argparse.Namespace) -> int:
    if args.out is None and args.tensorboard is None:
        raise ConfigurationError("export needs --out FILE (the model), --tensorboard DIR (the training history), or both")
    if args.tensorboard is not None:
        from mdann.tensorboard_export import export_tensorboard

        written, records = export_tensorboard(args.run, args.tensorboard)
        print(f"training history of {args.run} ({records} records) -> {written}")
    if args.out is not None:
        from mdann.checkpoint import export_model

        header = export_model(args.run, args.out)
        config = header["config"]
        print(
            f"{config['model']} ({header['system']['name']}, {header['trained_steps']} steps, {config['seeds']} seed(s)) -> {args.out} "
            f"({args.out.stat().st_size / 1e6:.2f} MB, sha256 {header['payload_sha256'][:12]})"
        )
    return 0


def _state_argument(text: str | None, shape: tuple[int, int], name: str):
    """``--q0``/``--v0``: comma-separated numbers, body by body, as an array of ``shape``."""
    import numpy as np

    if text is None:
        return np.zeros(shape)
    try:
        values = np.array([float(item) for item in text.replace(" ", "").split(",") if item], dtype=np.float64)
    except ValueError:
        raise ConfigurationError(f"--{name} {text!r}: give comma-separated numbers") from None
    if values.size != shape[0] * shape[1]:
        raise ConfigurationError(f"--{name} has {values.size} numbers; this system needs {shape[0] * shape[1]} ({shape[0]} bodies × {shape[1]} coordinates)")
    if not np.all(np.isfinite(values)):
        raise ConfigurationError(f"--{name} holds a non-finite number: {text}")
    return values.reshape(shape)


def command_predict(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    from mdann import _io
    from mdann.checkpoint import load_model, unstack_models
    from mdann.mechanics import body_count, check_consistent_state
    from mdann.metrics import EVALUATION_INTEGRATOR, RolloutStatus, predict
    from mdann.systems import system_from_record

    model, header = load_model(args.model)
    model = unstack_models(model, header["config"].get("seeds", 1))[0]
    system = system_from_record(header["system"])
    q0 = _state_argument(args.q0, (body_count(system.mass, system.dim), system.dim), "q0")
    v0 = _state_argument(args.v0, q0.shape, "v0")
    check_consistent_state(system, q0, v0)
    samples = int(round(args.t_end / args.dt)) + 1
    if samples > 10_000_000:
        raise ConfigurationError(f"--t-end {args.t_end:g} at --dt {args.dt:g} is {samples} samples; at most 10,000,000")
    t = np.linspace(0.0, (samples - 1) * args.dt, samples)
    q, v, status = predict(model, q0[None], v0[None], t, integrator=EVALUATION_INTEGRATOR)
    ended = RolloutStatus(int(status[0]))
    outcome = EVALUATION_INTEGRATOR.method if ended == RolloutStatus.SOLVED else ended.describe()
    violation = float(np.max(np.abs(np.asarray(jax.vmap(system.constraints)(q[0], t))))) if np.all(np.isfinite(q)) else float("nan")
    print(f"{header['config']['model']} on {header['system']['name']}: {samples} samples to {t[-1]:g} s ({outcome}); "
          f"max constraint violation {violation:.3e}")
    if args.out is not None:
        _io.atomic_write_bytes(args.out, _io.npz_bytes({"t": t, "q": q[0], "v": v[0], "status": status}))
        print(f"trajectory: {args.out} (t: {t.shape}, q and v: {q[0].shape})")
    return 0


def _print_results(results: dict[str, Any], names: list[str]) -> None:
    from mdann.experiments import EXPERIMENTS
    from mdann.report import incomplete_trainings_lines
    from mdann.runs import CARRIED_FILE

    for name in names:
        print(f"\n{EXPERIMENTS[name].title}")
        for line in EXPERIMENTS[name].console(results):
            print(line)
    if results.get("carried_from"):
        print(f"\n†: carried ({CARRIED_FILE}) from {results['carried_from']}")
    for line in incomplete_trainings_lines(results):
        print("\n" + line.removeprefix("- "))


def _report_command(command: str | None) -> str | None:
    """The reproduction's own command for the report: this one without ``--report-only``."""
    return command.replace(" --report-only", "") if command else None


def command_reproduce(args: argparse.Namespace) -> int:
    import shlex

    from mdann.reproduce import rebuild_report, reproduce, resolve_experiments

    names = resolve_experiments(args.experiment)
    command = "mdann " + " ".join(shlex.quote(part) for part in sys.argv[1:]) if sys.argv[1:] else None
    if args.report_only:
        results = rebuild_report(names, args.preset, args.out, seeds=args.seeds, command=_report_command(command))
    else:
        say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
        models = [m.strip() for m in args.models.split(",") if m.strip()] if args.models else None
        cluster = None
        if args.executor == "ray":
            from mdann.ray_executor import RayCluster

            cluster = RayCluster(args.address, args.cpus_per_task, args.gpus_per_task, args.storage)
        elif args.address is not None or args.storage != "shared" or args.cpus_per_task != 1.0 or args.gpus_per_task != 0.0:
            raise ConfigurationError("--address, --storage, --cpus-per-task and --gpus-per-task need --executor ray")
        try:
            results = reproduce(
                names, args.preset, args.out, seeds=args.seeds, models=models, workers=args.workers, say=say, command=command, cluster=cluster,
                accept_regenerated=args.accept_regenerated,
            )
        except TasksFailedError as error:  # the finished cells are shown before the failures are reported
            _show_reproduction(error.results, names, args)
            raise
    _show_reproduction(results, names, args)
    return 0


def _show_reproduction(results: dict[str, Any], names: list[str], args: argparse.Namespace) -> None:
    """Print a reproduction's results: as JSON with ``--json``, otherwise its tables and where its files are."""
    from mdann import _io

    if args.json:
        print(_io.json_text(results))
        return
    _print_results(results, names)
    print(f"\nreport: {args.out / 'report.md'}; results: {args.out / 'results.json'}; figures: {args.out / 'figures'}")


def _mast_and_saved_control(args: argparse.Namespace):
    """The mast that ``mdann mast`` deploys and, with ``--control-file``, the learned control saved
    there (``None`` otherwise). The mast of a saved control is the one it was trained for; options
    that would describe another mast or another training are refused rather than ignored. Fills in
    ``args.control`` (learned for a saved control, exact by default)."""
    from mdann.systems.mast import ScissorMast

    if args.control_file is None:
        args.control = args.control or "exact"
        units = 5 if args.units is None else args.units
        return ScissorMast(units, consistent_mass=args.consistent_mass, theta0_degrees=10.0 if args.theta0 is None else args.theta0), None
    from mdann.control import load_control

    if args.control == "exact":
        raise ConfigurationError("--control-file deploys a learned control; leave out --control exact")
    conflicting = [name for name, given in (("--units", args.units is not None), ("--theta0", args.theta0 is not None),
                                             ("--consistent-mass", args.consistent_mass)) if given]
    conflicting += [f"--{name.replace('_', '-')}" for name, default in MAST_TRAINING_DEFAULTS.items() if getattr(args, name) != default]
    if conflicting:
        raise ConfigurationError(f"--control-file {args.control_file} sets the mast and its training; leave out {', '.join(conflicting)}")
    saved = load_control(args.control_file)
    args.control = "learned"
    return saved.mast, saved


def command_mast(args: argparse.Namespace) -> int:
    import numpy as np

    from mdann import _io
    from mdann.control import deploy, exact_inverse_dynamics, learn_control, save_control
    from mdann.mechanics import Baumgarte

    mast, saved = _mast_and_saved_control(args)
    stabilization = None if args.baumgarte is None else Baumgarte(args.baumgarte, args.baumgarte)
    exact = exact_inverse_dynamics(mast, dt=args.dt, rtol=args.rtol, atol=args.atol, stabilization=stabilization, max_memory=args.max_memory)
    deployment = exact
    if saved is not None:
        training = saved
    elif args.control == "learned":
        from tqdm import tqdm

        total = args.adam_steps + args.lbfgs_steps
        checkpoint = None
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            checkpoint = args.out / "control.checkpoint.eqx"
            if checkpoint.exists():
                print(f"resuming the control training from {checkpoint}", file=sys.stderr)
        with tqdm(total=total, desc="training u_θ(t)", unit="step", disable=None, file=sys.stderr) as bar:
            def progress(record: dict[str, Any]) -> None:
                bar.n = record["step"] + (args.adam_steps if record["phase"] == "lbfgs" else 0)
                bar.set_postfix(phase=record["phase"], loss=f"{record['loss']:.2e}", refresh=True)

            training = learn_control(
                mast, adam_steps=args.adam_steps, lbfgs_steps=args.lbfgs_steps, sampling=args.sampling, seed=args.seed, report=progress,
                checkpoint=checkpoint,
            )
        if args.out is not None:
            save_control(args.out / "control.eqx", training)
    if args.control == "learned":
        deployment = deploy(mast, training.network, dt=args.dt, max_memory=args.max_memory)
        exact_u = np.interp(deployment.t, exact.t, exact.u)
        deployment.details.update({
            "max_abs_u_difference_to_exact": float(np.abs(deployment.u - exact_u).max()),
            "training_seconds": training.seconds,
            "final_loss": training.history[-1]["loss"] if training.history else None,
            **{name: training.settings[name] for name in ("adam_steps", "lbfgs_steps", "sampling", "seed")},
        })
        if saved is not None:
            deployment.details["control_file"] = str(args.control_file)
    summary = deployment.summary()
    if args.out is not None:
        from mdann import figures

        args.out.mkdir(parents=True, exist_ok=True)
        _io.atomic_write_json(args.out / "deployment.json", summary)
        figures.mast_deployment_figure(deployment, args.out / "deployment.png")
        figures.mast_shape_figure(deployment, args.out / "mast_3d.png")
        figures.mast_animation(deployment, args.out / "deployment.gif")
    if args.json:
        print(_io.json_text(summary))
        return 0
    print(
        f"scissor mast, {mast.units} units ({summary['coordinates']} coordinates, {summary['constraint_rows']} constraint rows, "
        f"{summary['mass_model']} mass): {args.control} control, {summary['solver']}, {summary['kkt']} "
        f"({summary['independent_rows']} rows)"
    )
    rows = [
        ("extended height (m)", summary["max_height"], summary["extended_height_analytic"]),
        ("deployment time (s)", summary["deployment_time"], summary["deployment_time_analytic"]),
        ("u(0), u(T) (N)", f"{deployment.u[0]:.3f}, {deployment.u[-1]:.3f}", ""),
        ("max speed error (m/s)", summary["max_speed_error"], ""),
        ("max |Φ| (all rows)", summary["max_constraint_error"], ""),
        ("max |Φ̇| (all rows)", summary["max_velocity_constraint_error"], ""),
        ("max |Φ̈| (all rows)", summary["max_acceleration_constraint_error"], ""),
    ]
    if "max_abs_u_error_closed_form" in summary:
        rows.append(("max |u − closed form| (N)", summary["max_abs_u_error_closed_form"], ""))
    if "max_abs_u_difference_to_exact" in summary:
        rows.append(("max |u_θ − exact u| (N)", summary["max_abs_u_difference_to_exact"], ""))
    print(f"{'':<28}{'mdann':>20}{'analytic':>20}")
    for label, ours, analytic in rows:
        def text(value):
            return f"{value:.10g}" if isinstance(value, float) and abs(value) >= 1e-3 else (f"{value:.2e}" if isinstance(value, float) else str(value))
        print(f"{label:<28}{text(ours):>20}{text(analytic):>20}")
    print(f"wall time {summary['wall_seconds']:.2f} s" + (f"; figures in {args.out}" if args.out else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in arguments
    try:
        args = build_parser().parse_args(arguments)
        from mdann import runtime

        runtime.configure()
        runtime.interrupt_on_termination()
        handlers = {
            "simulate": command_simulate,
            "import": command_import,
            "train": command_train,
            "evaluate": command_evaluate,
            "export": command_export,
            "predict": command_predict,
            "reproduce": command_reproduce,
            "mast": command_mast,
        }
        return handlers[args.command](args)
    except MdannError as error:
        if debug:
            raise
        print(f"mdann: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as error:  # the file system refused: permissions, a full disk, a path that is a file
        if debug:
            raise
        where = f": {error.filename}" if error.filename else ""
        print(f"mdann: error: {error.strerror or error}{where}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("mdann: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
