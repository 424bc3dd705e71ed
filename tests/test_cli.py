"""`mdann simulate` end to end, and its one-line errors for bad input."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mdann.cli import main
from mdann.data import load_dataset

SMALL = ["--n-train", "2", "--n-test", "2", "--t-train", "0.1", "--t-test", "0.2"]


def run(capsys, *arguments):
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_simulate_writes_a_dataset_and_prints_its_summary(tmp_path, capsys):
    out = tmp_path / "dp"
    code, stdout, _ = run(capsys, "simulate", "double-pendulum", "--out", str(out), "--param", "m2=200", *SMALL)
    assert code == 0
    assert "double-pendulum (m1=1.0, m2=200.0" in stdout and "max rel. energy drift" in stdout
    assert load_dataset(out).system.parameters()["m2"] == 200.0

    code, stdout, _ = run(capsys, "simulate", "double-pendulum", "--out", str(out), "--param", "m2=200", *SMALL, "--json")
    summary = json.loads(stdout)
    assert code == 0 and summary["reused"] is True
    assert summary["summary"]["train"]["trajectories"] == 2

    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", str(out), "--param", "m2=300", *SMALL)
    assert code == 2 and "already holds a different dataset" in stderr
    code, stdout, _ = run(capsys, "simulate", "double-pendulum", "--out", str(out), "--param", "m2=300", *SMALL, "--overwrite")
    assert code == 0 and load_dataset(out).system.parameters()["m2"] == 300.0


def test_paper_tolerances_are_recorded(tmp_path, capsys):
    out = tmp_path / "cp"
    code, stdout, _ = run(capsys, "simulate", "coupled-pendulum", "--out", str(out), "--paper-tolerances", *SMALL, "--json")
    config = json.loads(stdout)["config"]
    assert code == 0 and (config["solver"], config["rtol"], config["atol"]) == ("dopri5", 1e-6, 1e-9)


def test_a_curriculum_with_known_mass_ratios_from_the_command_line(tiny_datasets, tmp_path, capsys):
    """--schedule sets the steps to the stages' sum; `mdann evaluate` prints the learned masses in
    absolute terms, which with mass=ratios keep the true ratios, and the other readings of MSE_E."""
    data, _ = tiny_datasets["coupled"]
    run_dir = tmp_path / "run"
    code, stdout, stderr = run(capsys, "train", "clnn", "--data", str(data), "--out", str(run_dir), "--schedule", "5x8:2,10x4:2",
                               "--option", "width=8", "--option", "mass=ratios", "--log-every", "1")
    assert code == 0 and "after 4 steps" in stdout and "then 8 windows of 10 (4 a step, 2 steps)" in stderr
    history = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    assert [h["window"] for h in history] == [5, 5, 10, 10]
    np.testing.assert_allclose(np.asarray(history[-1]["masses"]) / history[-1]["masses"][0], [1.0, 0.01, 0.01], rtol=1e-5)
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data))
    assert code == 0 and "(true 100, 1, 1;" in stdout and "other readings of MSE_E: median over trajectories" in stdout


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["simulate", "pendulum9", "--out", "x"], "unknown system 'pendulum9'"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "m9=1"], "unknown parameter 'm9'"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "m2"], "malformed --param"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "m2=heavy"], "is not a number"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "m1=-1"], "masses must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--param", "l1=0"], "lengths must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--dt", "0"], "--dt: must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--dt", "-0.01"], "--dt: must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--t-test", "0"], "--t-test: must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--n-train", "0"], "--n-train: must be positive"),
        (["simulate", "double-pendulum", "--out", "x", "--dt", "0.03"], "whole multiple of dt"),
        (["simulate", "double-pendulum"], "--out"),
        (["integrate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, arguments, message):
    monkeypatch.chdir(tmp_path)
    code, stdout, stderr = run(capsys, *arguments)
    assert code == 2 and stdout == ""
    assert stderr.startswith("mdann: error: ") and message in stderr and stderr.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_corrupt_dataset_in_out_is_reported(tmp_path, capsys):
    out = tmp_path / "broken"
    out.mkdir()
    (out / "dataset.json").write_text("{")
    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", str(out), *SMALL)
    assert code == 2 and "not valid JSON" in stderr


def test_installed_entry_point_prints_no_traceback(tmp_path):
    executable = Path(sys.executable).with_name("mdann")
    command = [str(executable)] if executable.exists() else [shutil.which("mdann") or "mdann"]
    result = subprocess.run(command + ["simulate", "nope", "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == "mdann: error: unknown system 'nope'; known systems: chain-pendulum, coupled-pendulum, double-pendulum, or your own as FILE.py:FACTORY"
    assert "Traceback" not in result.stderr


def test_train_and_evaluate_from_the_command_line(tiny_datasets, tmp_path, capsys):
    data, _ = tiny_datasets["double"]
    run_dir = tmp_path / "run"
    code, stdout, stderr = run(capsys, "train", "mdann", "--data", str(data), "--out", str(run_dir), "--steps", "4",
                               "--batch", "8", "--integrator", "rk4", "--substeps", "2", "--option", "width=8", "--log-every", "2")
    assert code == 0 and "mdann on double-pendulum: final loss" in stdout and "integrator floor, rk4 ×2" in stderr
    assert [json.loads(line)["step"] for line in (run_dir / "history.jsonl").read_text().splitlines()] == [2, 4]
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data), "--json")
    metrics = json.loads(stdout)
    assert code == 0
    for key in ("model", "system", "n_trajectories", "mse_q", "mse_e", "max_constraint_violation", "failed_rollouts"):
        assert key in metrics, key
    assert metrics["model"] == "mdann" and metrics["n_trajectories"] == 3 and set(metrics["mse_q"]) == {"mean", "std"}
    assert (run_dir / "metrics.json").exists() and (run_dir / "curves.npz").exists()
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data))
    assert code == 0 and "MSE_q (m²)" in stdout and "first 5 s" in stdout
    standard = (run_dir / "metrics.json").read_text()
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data), "--tight")
    assert code == 0 and "dopri5 rtol 1e-09 atol 1e-12" in stdout
    assert json.loads((run_dir / "metrics_tight.json").read_text())["integrator"] == "dopri5 rtol 1e-09 atol 1e-12"
    assert (run_dir / "metrics.json").read_text() == standard  # SPEC's evaluation is kept beside it


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["train", "hnn", "--data", "DATA", "--out", "RUN"], "unknown model 'hnn'"),
        (["train", "clnn", "--data", "MISSING", "--out", "RUN"], "no dataset directory"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--steps", "0"], "--steps: must be positive"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--option", "depth"], "malformed --option"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--schedule", "5x8"], "write WINDOWxBATCH:STEPS"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--schedule", "5x8:4", "--steps", "6"], "add up to 4 steps, not the 6"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--option", "mass=true"], "unknown mass 'true'"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--rtol", "1e-4"], "--rtol sets the tolerance of --integrator dopri5"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--integrator", "dopri5", "--atol", "0"], "--atol: must be positive"),
        (["train", "clnn", "--data", "DATA", "--out", "RUN", "--resume"], "nothing to resume"),
        (["evaluate", "RUN", "--data", "DATA"], "no run directory or model file at"),
    ],
)
def test_train_and_evaluate_bad_input(tiny_datasets, tmp_path, capsys, arguments, message):
    data, _ = tiny_datasets["double"]
    arguments = [str(data) if a == "DATA" else str(tmp_path / "missing") if a == "MISSING" else str(tmp_path / "run") if a == "RUN" else a for a in arguments]
    code, _, stderr = run(capsys, *arguments)
    assert code == 2 and message in stderr and stderr.count("\n") == 1


def test_several_seeds_train_together_and_evaluate_across_seeds(tiny_datasets, tmp_path, capsys):
    data, _ = tiny_datasets["coupled"]
    run_dir = tmp_path / "seeds"
    code, _, stderr = run(capsys, "train", "node", "--data", str(data), "--out", str(run_dir), "--steps", "2", "--batch", "4",
                          "--integrator", "rk4", "--option", "width=8", "--seeds", "2", "--seed", "5")
    assert code == 0 and "× 2 seeds at once" in stderr
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data), "--json")
    metrics = json.loads(stdout)
    assert code == 0 and metrics["seeds"] == [5, 6] and len(metrics["per_seed"]) == 2
    assert set(metrics["mse_q_across_seeds"]) == {"mean", "std"}


def test_solver_giving_up_names_the_dataset_trajectory(tmp_path, capsys):
    code, _, stderr = run(capsys, "simulate", "double-pendulum", "--out", str(tmp_path / "x"), "--n-train", "3", "--n-test", "2",
                          "--t-train", "0.5", "--t-test", "1", "--max-steps", "5")
    assert code == 2 and stderr.count("\n") == 1
    assert "ground truth failed for trajectory 0 of the split with seed 0 after t = " in stderr and "--max-steps (now 5)" in stderr
    assert not (tmp_path / "x" / "dataset.json").exists()


def test_train_options_default_to_the_training_configuration():
    """`mdann train`'s defaults are TrainConfig's (defined once in mdann.config), so the command line,
    the trainings of `mdann reproduce` and the report's protocol cannot drift apart."""
    from mdann.cli import build_parser
    from mdann.config import TrainConfig, training_defaults

    args = vars(build_parser().parse_args(["train", "clnn", "--data", "D", "--out", "R"]))
    defaults = training_defaults()
    shared = [name for name in defaults if name in args and name != "schedule"]  # --schedule is text, parsed later
    assert len(shared) >= 15
    assert {name: args[name] for name in shared} == {name: defaults[name] for name in shared}
    assert TrainConfig(model="clnn") == TrainConfig(**{"model": "clnn", **{name: args[name] for name in shared}})
