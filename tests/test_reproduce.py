"""`mdann reproduce`: the smoke preset end to end, resumption, and its errors."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import mdann
from mdann import paper
from mdann.cli import main
from mdann.reproduce import (
    EXPERIMENTS, MODEL_ORDER, PrepareTask, TrainingTask, prepare_setting, preset, reproduce, training_config,
)
from mdann.workers import TaskQueue
from mdann.rollout import Dopri5, Integrator, RK4
from mdann.report import _code_revisions, pending
from mdann.runs import Layout, median_step_seconds, training_wall_time
from mdann.checkpoint import CHECKPOINT, load_model, read_checkpoint_header
from mdann.models.lagrangian import body_masses

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def smoke_table2(tmp_path_factory):
    """One smoke reproduction of Table 2 through the CLI, shared by the checks below."""
    out = tmp_path_factory.mktemp("reproduce") / "table2"
    return out, main(["reproduce", "table2", "--preset", "smoke", "--out", str(out), "--json"])


def test_smoke_writes_report_results_and_figures(smoke_table2, capsys):
    out, status = smoke_table2
    assert status == 0
    results = json.loads((out / "results.json").read_text())
    assert results["preset"] == "smoke"
    assert set(results["table2"]) == set(MODEL_ORDER)
    for model, entry in results["table2"].items():
        for key in ("mse_q", "mse_e", "mse_q_5s", "mse_e_5s"):
            assert set(entry[key]) == {"mean", "std"}
            assert np.isfinite(entry[key]["mean"]) and entry[key]["mean"] > 0
        assert entry["paper"]["mse_q"]["mean"] == paper.TABLE_2[model]["mse_q"][0]
        assert entry["trained_steps"] == preset("smoke").steps
        assert entry["n_trajectories"] == preset("smoke").n_test
    report = (out / "report.md").read_text()
    assert "Table 2" in report and "7.777e+01" in report  # the paper's NODE MSE_q beside ours
    for name in ("table2_trajectories.png", "table2_accumulated_error.png"):
        assert (out / "figures" / name).read_bytes()[:8] == PNG_MAGIC
        assert f"figures/{name}" in report
    assert results["pending"] == {}  # a complete reproduction waits for nothing
    assert "## The paper's claims, judged" in report and [c["claim"][:7] for c in results["claims"]][:2] == ["Table 2"] * 2
    floor = results["evaluation_floor"]["table2"]  # the exact dynamics through the same evaluation solver
    assert floor["n_trajectories"] == preset("smoke").n_test
    assert floor["mse_q"]["mean"] < min(entry["mse_q"]["mean"] for entry in results["table2"].values())
    assert "| exact dynamics, same solver |" in report
    # the training integrator was chosen once, with the dataset, and each training took it as it was
    record = json.loads((out / "data" / EXPERIMENTS["table2"].settings[0].key / "training_integrator.json").read_text())
    for model in MODEL_ORDER:
        run = out / "runs" / EXPERIMENTS["table2"].settings[0].key / model
        assert "(measured when the data was prepared)" in (run / "train.log").read_text()
        header = read_checkpoint_header(run / CHECKPOINT)
        assert header["integrator"] == record["integrator"] and header["integrator_floor"] == record["floor"]


def test_smoke_second_run_skips_finished_work(smoke_table2):
    out, _ = smoke_table2
    runs = out / "runs" / EXPERIMENTS["table2"].settings[0].key
    before = {model: (runs / model / CHECKPOINT).stat().st_mtime_ns for model in MODEL_ORDER}
    metrics_before = {model: (runs / model / "metrics.json").read_text() for model in MODEL_ORDER}
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out)]) == 0
    assert {model: (runs / model / CHECKPOINT).stat().st_mtime_ns for model in MODEL_ORDER} == before
    assert {model: (runs / model / "metrics.json").read_text() for model in MODEL_ORDER} == metrics_before
    assert len(json.loads((out / "reproduce.json").read_text())["sittings"]) == 2
    assert "over 2 sitting(s) (" in (out / "report.md").read_text()


def test_a_finished_run_without_its_checkpoint_is_not_trained_again(smoke_table2, tmp_path):
    """A fresh clone has a run's metrics and history (committed) but not its checkpoint (ignored)."""
    out = tmp_path / "clone"
    shutil.copytree(smoke_table2[0], out, ignore=shutil.ignore_patterns(CHECKPOINT, ".lock"))
    run = out / "runs" / EXPERIMENTS["table2"].settings[0].key / "node"
    kept = {name: (run / name).read_bytes() for name in ("history.jsonl", "metrics.json", "curves.npz")}
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out)]) == 0
    assert not (run / CHECKPOINT).exists()
    assert {name: (run / name).read_bytes() for name in kept} == kept
    results = json.loads((out / "results.json").read_text())
    assert results["pending"] == {} and set(results["table2"]) == set(MODEL_ORDER)


def test_more_seeds_are_trained_as_runs_of_their_own_beside_the_first(smoke_table2, tmp_path):
    """``--seeds 2`` on a one-seed reproduction trains seed 1 of each method as a run of its own and
    leaves seed 0 as it was; the table entry summarizes both seeds' metrics files, and every run keeps
    its trained model, from which a run without its checkpoint is evaluated again."""
    out = tmp_path / "seeds"
    shutil.copytree(smoke_table2[0], out, ignore=shutil.ignore_patterns(".lock"))
    key = EXPERIMENTS["table2"].settings[0].key
    layout = Layout(out)
    seed_zero = {name: (layout.run(EXPERIMENTS["table2"].settings[0], "node") / name).read_bytes() for name in ("history.jsonl", "metrics.json")}
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out), "--seeds", "2", "--models", "node,clnn"]) == 0
    setting = EXPERIMENTS["table2"].settings[0]
    assert {name: (layout.run(setting, "node") / name).read_bytes() for name in seed_zero} == seed_zero
    assert [seed for seed, _ in layout.seed_runs(setting, "node")] == [0, 1]
    assert layout.run(setting, "node", 1) == out / "runs" / key / "node-seed1"
    second = read_checkpoint_header(layout.run(setting, "node", 1) / CHECKPOINT)
    assert second["config"]["seed"] == 1 and second["config"]["seeds"] == 1 and second["step"] == preset("smoke").steps
    results = json.loads((out / "results.json").read_text())
    for model in ("node", "clnn"):
        per_seed = [json.loads((layout.run(setting, model, seed) / "metrics.json").read_text()) for seed in (0, 1)]
        entry = results["table2"][model]
        assert entry["seeds"] == [0, 1]
        for metric in ("mse_q", "mse_e"):
            means = np.array([m[metric]["mean"] for m in per_seed])
            assert entry[f"{metric}_across_seeds"]["mean"] == pytest.approx(means.mean(), rel=1e-12)
            assert entry[f"{metric}_across_seeds"]["std"] == pytest.approx(means.std(), rel=1e-12)
            assert entry[metric] == per_seed[0][metric]  # the per-trajectory statistics shown are seed 0's
        assert per_seed[0][metric] != per_seed[1][metric]
    assert "mse_q_across_seeds" not in results["table2"]["mdann"]  # a method given one seed keeps one
    assert json.loads((out / "reproduce.json").read_text())["seeds"] == 2
    report = (out / "report.md").read_text()
    assert "Across seeds" in report
    # each seed's learned mass ratios, in results.json and in the report, are those of its own model file
    learned = results["table2"]["clnn"]["mass_ratios_per_seed"]
    row = next(line for line in report.splitlines() if line.startswith("| CLNN | 1 : 100 | "))
    shown = dict(re.findall(r"seed (\d): 1\.000 : ([0-9.e+-]+)", row))
    assert sorted(shown) == ["0", "1"]
    for seed in (0, 1):
        model, _ = load_model(layout.run(setting, "clnn", seed) / "model.eqx")
        masses = body_masses(model, 2)
        assert learned[seed] == pytest.approx((masses / masses[0]).tolist(), rel=1e-6)
        assert float(shown[str(seed)]) == pytest.approx(masses[1] / masses[0], rel=1e-3)
    assert "mass_ratios_per_seed" not in results["table2"]["node"]  # NODE learns no mass matrix
    # the model file of a run without its checkpoint (a fresh clone) scores it again, untrained
    run = layout.run(setting, "node", 1)
    metrics = json.loads((run / "metrics.json").read_text())
    history = (run / "history.jsonl").read_bytes()
    (run / CHECKPOINT).unlink()
    (run / "metrics.json").unlink()
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out), "--seeds", "2", "--models", "node"]) == 0
    assert (run / "history.jsonl").read_bytes() == history and not (run / CHECKPOINT).exists()
    again = json.loads((run / "metrics.json").read_text())
    assert {k: again[k] for k in ("mse_q", "mse_e", "trained_steps")} == {k: metrics[k] for k in ("mse_q", "mse_e", "trained_steps")}
    # fewer seeds than the directory holds is refused
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out)]) == 2


def test_a_sitting_records_the_commit_of_its_source(smoke_table2):
    out, _ = smoke_table2
    package = Path(mdann.__file__).resolve().parent
    head = subprocess.run(["git", "-C", str(package), "rev-parse", "HEAD"], capture_output=True, text=True)
    commit = json.loads((out / "reproduce.json").read_text())["sittings"][0]["mdann_commit"]
    if head.returncode != 0:  # mdann installed from a copy, not a checkout
        assert commit is None
    else:
        assert commit.removesuffix("+modified") == head.stdout.strip()[:12]
    assert f"Code: mdann commit {commit or 'unknown'} (sitting" in (out / "report.md").read_text()


def test_code_revisions_group_consecutive_sittings():
    sittings = [{"mdann_commit": "a"}, {"mdann_commit": "a"}, {}, {"mdann_commit": "b+modified"}]
    assert _code_revisions(sittings) == "mdann commit a (sittings 1–2), unknown (sitting 3), b+modified (sitting 4)"


@pytest.mark.parametrize("stop, failures", [(KeyboardInterrupt(), []), (OSError("disk full"), ["sitting ended by OSError: disk full"])])
def test_an_interrupted_sitting_is_recorded(tmp_path, stop, failures):
    """Ctrl-C, SIGTERM or a crash ends a sitting early; its wall time still counts towards the reproduction's."""

    def interrupt_once_training_starts(line: str) -> None:
        if line.startswith("training and evaluating"):
            raise stop

    with pytest.raises(type(stop)):
        reproduce(["table2"], "smoke", tmp_path, models=["node"], workers=1, say=interrupt_once_training_starts)
    (sitting,) = json.loads((tmp_path / "reproduce.json").read_text())["sittings"]
    assert sitting["interrupted"] is True and sitting["experiments"] == ["table2"] and sitting["failures"] == failures
    assert sitting["wall_seconds"] >= 0 and sitting["began"] <= sitting["finished"]
    assert not (tmp_path / ".lock").exists()  # the directory is free for the sitting that resumes it


def test_report_only_rebuilds_the_report_from_disk_beside_a_running_sitting(smoke_table2, capsys):
    out, _ = smoke_table2
    results_before = json.loads((out / "results.json").read_text())
    sittings_before = json.loads((out / "reproduce.json").read_text())["sittings"]
    (out / "report.md").unlink()
    for figure in (out / "figures").iterdir():
        figure.unlink()
    (out / ".lock").write_text(str(os.getpid()))  # as if a sitting were running: report-only takes no lock
    try:
        capsys.readouterr()
        assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(out), "--report-only", "--json"]) == 0
    finally:
        (out / ".lock").unlink()
    printed = json.loads(capsys.readouterr().out)
    assert printed["table2"] == results_before["table2"]  # the same metrics, read back from the runs
    assert json.loads((out / "reproduce.json").read_text())["sittings"] == sittings_before  # no sitting added
    report = (out / "report.md").read_text()
    assert "7.777e+01" in report and "--report-only" not in report
    assert (out / "figures" / "table2_trajectories.png").read_bytes()[:8] == PNG_MAGIC


def test_report_only_needs_a_reproduction(tmp_path, capsys):
    assert main(["reproduce", "table2", "--preset", "smoke", "--out", str(tmp_path), "--report-only"]) == 2
    error = capsys.readouterr().err.strip()
    assert "holds no reproduction" in error and "\n" not in error


def test_unfinished_training_is_resumed_from_its_checkpoint(tmp_path, capsys):
    chosen = preset("smoke")
    (setting,) = EXPERIMENTS["table1"].settings
    data = tmp_path / "data" / setting.key
    record = prepare_setting(setting, chosen, str(data), chosen.batch)
    task = TrainingTask(setting, "node", str(data), str(tmp_path / "runs" / setting.key / "node"), chosen.steps, chosen.batch, 0,
                        Integrator.from_json(record["integrator"]))
    from mdann.data import load_dataset
    from mdann.train import train

    half = chosen.steps // 2
    train(load_dataset(data), training_config(task), task.run, until=half, report=lambda line: None, progress=False)
    assert read_checkpoint_header(tmp_path / "runs" / setting.key / "node" / CHECKPOINT)["step"] == half
    waiting = pending(Layout(tmp_path), ["table1"], dataclasses.asdict(chosen), [f"{setting.key} · clnn: training diverged"])
    assert waiting == {"table1": {
        "node": f"unfinished: step {half} of {chosen.steps}", "mechanics-nn": "not started",
        "clnn": "failed in the last sitting: training diverged", "mdann": "not started",
    }}
    checkpoint = tmp_path / "runs" / setting.key / "node" / CHECKPOINT
    checkpoint.rename(tmp_path / "aside.eqx")  # a history without its checkpoint cannot resume: it will start again
    assert pending(Layout(tmp_path), ["table1"], dataclasses.asdict(chosen), [])["table1"]["node"] == (
        f"to be trained again: its history reached step {half} of {chosen.steps}, but it has no checkpoint to resume from")
    (tmp_path / "aside.eqx").rename(checkpoint)

    reproduce(["table1"], "smoke", tmp_path, models=["node"], workers=1, say=lambda line: None)
    run = tmp_path / "runs" / setting.key / "node"
    assert read_checkpoint_header(run / CHECKPOINT)["step"] == chosen.steps
    steps = [json.loads(line)["step"] for line in (run / "history.jsonl").read_text().splitlines()]
    assert steps == list(range(10, chosen.steps + 1, 10))  # continued, not restarted
    assert training_wall_time(run / "history.jsonl")[1] == 2  # two sittings
    marks = [json.loads(line).get("sitting_start", False) for line in (run / "history.jsonl").read_text().splitlines()]
    assert marks == [step in (10, half + 10) for step in steps]  # each sitting's first record
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results["table1"]) == ["node"]
    assert results["pending"]["table1"] == {model: "not started" for model in ("mechanics-nn", "clnn", "mdann")}
    # a second seed half trained beside the evaluated seed 0: the cell has a result, and the report says
    # which of its seeds the across-seed summaries still lack and why
    second = dataclasses.replace(task, run=str(tmp_path / "runs" / setting.key / "node-seed1"), seed=1)
    train(load_dataset(data), training_config(second), second.run, until=half, report=lambda line: None, progress=False)
    from mdann.report import unevaluated_trainings

    failures = [f"{setting.key} · node · seed 2: the worker was killed"]
    unevaluated = unevaluated_trainings(Layout(tmp_path), ["table1"], 3, chosen.steps, failures)
    assert unevaluated == {setting.key: {
        "node-seed1": f"unfinished: step {half} of {chosen.steps}", "node-seed2": "failed in the last sitting: the worker was killed"}}
    from mdann.cli import _print_results

    capsys.readouterr()
    _print_results({"unevaluated_trainings": unevaluated, "failed_trainings": {}}, [])  # the console says it too
    (said,) = capsys.readouterr().out.strip().splitlines()
    assert said.startswith("Seeds not yet evaluated") and f"{setting.key} node-seed1 (unfinished: step {half} of" in said
    assert unevaluated_trainings(Layout(tmp_path), ["table1"], 1, chosen.steps, failures) == {}  # seed 0 is all it asked for


def test_a_preset_with_tight_evaluation_scores_each_run_and_the_floor_twice(tmp_path, monkeypatch, capsys):
    """The paper preset evaluates with SPEC's solver and the tight one; a second sitting redoes neither."""
    from mdann import reproduce as reproduce_module
    from mdann.cli import _print_results

    assert preset("paper").evaluations == ("spec", "tight") and preset("quick").evaluations == ("spec",)
    monkeypatch.setitem(reproduce_module.PRESETS, "smoke", dataclasses.replace(preset("smoke"), evaluations=("spec", "tight")))
    results = reproduce(["table1"], "smoke", tmp_path, models=["node"], workers=1, say=lambda line: None)
    tight = "dopri5 rtol 1e-09 atol 1e-12"
    entry, floor = results["table1"]["node"], results["evaluation_floor"]["table1"]
    assert entry["tight"]["integrator"] == tight and np.isfinite(entry["tight"]["mse_q"]["mean"])
    assert floor["tight"]["integrator"] == tight
    assert floor["tight"]["mse_q"]["mean"] < floor["mse_q"]["mean"]  # the tight solver's own error is smaller
    assert f"Evaluated again with {tight}" in (tmp_path / "report.md").read_text()
    capsys.readouterr()
    _print_results(results, ["table1"])
    header, node, floor_row = [line for line in capsys.readouterr().out.splitlines() if line.startswith(("method", "NODE", "exact"))]
    assert header.endswith("MSE_E tight solver") and node.endswith(f"{entry['tight']['mse_e']['mean']:.2e} ± {entry['tight']['mse_e']['std']:.1e}")
    assert floor_row.endswith(f"{floor['tight']['mse_e']['mean']:.2e} ± {floor['tight']['mse_e']['std']:.1e}")
    written = (tmp_path / "runs" / "coupled-pendulum" / "node" / "metrics_tight.json").stat().st_mtime_ns
    reproduce(["table1"], "smoke", tmp_path, models=["node"], workers=1, say=lambda line: None)
    assert (tmp_path / "runs" / "coupled-pendulum" / "node" / "metrics_tight.json").stat().st_mtime_ns == written


def test_a_dataset_that_cannot_be_made_fails_its_setting_and_the_others_go_on(tmp_path, capsys):
    """One setting's dataset refused (here a directory that holds another dataset) stops only its own
    trainings: the other setting is trained and scored, the report says why the first waits, and the
    command prints the finished cells before it reports the failure."""
    setting = EXPERIMENTS["table2"].settings[0]
    data = tmp_path / "data" / setting.key
    data.mkdir(parents=True)
    (data / "dataset.json").write_text("{not json")
    with pytest.raises(mdann.TasksFailedError, match=rf"1 task\(s\) failed .*{setting.key} · dataset: ") as failed:
        reproduce(["table1", "table2"], "smoke", tmp_path, models=["node"], workers=1, say=lambda line: None)
    assert (tmp_path / "runs" / "coupled-pendulum" / "node" / "metrics.json").exists()
    results = json.loads((tmp_path / "results.json").read_text())
    assert "table2" not in results or "node" not in results["table2"]
    assert results["pending"]["table2"]["node"].startswith("failed in the last sitting: ") and "dataset.json" in results["pending"]["table2"]["node"]
    assert failed.value.results["pending"] == results["pending"]  # the error carries what was written
    assert failed.value.results["table1"]["node"]["mse_q"]["mean"] == results["table1"]["node"]["mse_q"]["mean"]

    capsys.readouterr()
    assert main(["reproduce", "table1", "table2", "--preset", "smoke", "--out", str(tmp_path), "--models", "node", "--workers", "1"]) == 2
    said = capsys.readouterr()
    table1 = EXPERIMENTS["table1"].title
    assert table1 in said.out and f"report: {tmp_path / 'report.md'}" in said.out  # the finished cell is shown
    assert f"{results['table1']['node']['mse_q']['mean']:.2e}" in said.out
    assert said.err.strip().splitlines()[-1].startswith("mdann: error: 1 task(s) failed")
    assert main(["reproduce", "table1", "table2", "--preset", "smoke", "--out", str(tmp_path), "--models", "node", "--workers", "1", "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["pending"] == results["pending"]  # --json: the results, then the error


def test_a_sitting_interrupted_after_a_failure_still_records_it(tmp_path):
    """A task that failed before Ctrl-C (or SIGTERM) is still the sitting's failure, so that the
    report says why its cell waits instead of "not started"."""
    from mdann.reproduce import rebuild_report

    setting = EXPERIMENTS["table2"].settings[0]
    data = tmp_path / "data" / setting.key
    data.mkdir(parents=True)
    (data / "dataset.json").write_text("{not json")

    def interrupt_after_the_failure(line: str) -> None:
        if line.startswith("failed: "):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reproduce(["table2", "table1"], "smoke", tmp_path, models=["node"], workers=1, say=interrupt_after_the_failure)
    (sitting,) = json.loads((tmp_path / "reproduce.json").read_text())["sittings"]
    assert sitting["interrupted"] is True
    assert len(sitting["failures"]) == 1 and sitting["failures"][0].startswith(f"{setting.key} · dataset: ")
    results = rebuild_report(["table1", "table2"], "smoke", tmp_path)
    assert results["pending"]["table2"]["node"].startswith("failed in the last sitting: ")


def test_the_report_says_which_datasets_were_generated_again_and_how_far_they_lie(tmp_path):
    from mdann.report import _regeneration_line, regenerated_datasets

    setting = EXPERIMENTS["table2"].settings[0]
    directory = Layout(tmp_path).data(setting)
    directory.mkdir(parents=True)
    (directory / "dataset.json").write_text(json.dumps({"splits": {
        "train": {"sha256": "a"}, "test": {"sha256": "b", "regenerated": {"sha256": "c", "deviation": 1.2e-5, "beyond_tolerance": 1e-6}}}}))
    found = regenerated_datasets(Layout(tmp_path), ["table1", "table2"])
    assert found == {setting.key: {"test": {"deviation": 1.2e-5, "beyond_tolerance": True}}}  # table1's dataset is absent
    assert f"{setting.key} test 1.2e-05 (beyond the 1e-6 tolerance, accepted)" in _regeneration_line(found)[0]
    assert _regeneration_line({}) == []


def test_pending_mast_deployments_say_why(tmp_path):
    chosen = dataclasses.asdict(preset("quick"))
    (tmp_path / "mast" / "n=5").mkdir(parents=True)
    (tmp_path / "mast" / "n=5" / "exact.json").write_text(json.dumps({"units": 5, "control": "exact"}))
    waiting = pending(Layout(tmp_path), ["table3"], chosen, ["mast n=5 · learned: the control training diverged"])
    assert waiting == {"table3": {
        "5": {"learned": "failed in the last sitting: the control training diverged"},
        "10": {"exact": "not yet deployed"}, "15": {"exact": "not yet deployed"},
    }}


def test_table3_sets_the_papers_values_beside_the_learned_control_only():
    """The exact inverse dynamics are ours alone; the paper's (learned-control) values stand beside the
    learned rows, of which one is deployed again with the paper's solver."""
    from mdann.experiments import EXPERIMENTS

    def row(solver, speed):
        return {"solver": solver, "max_height": 5.656854, "deployment_time": 14.2256, "max_speed_error": speed,
                "max_constraint_error": 1e-9, "max_velocity_constraint_error": 1e-10, "max_acceleration_constraint_error": 1e-15}

    table = {"5": {
        "exact": {**row("dopri8 rtol 1e-12 atol 1e-14", 2e-16), "wall_seconds": 1.0, "max_abs_u_error_closed_form": 4e-9},
        "learned": {**row("dopri8 rtol 1e-10 atol 1e-12", 3e-6), "wall_seconds": 2.0, "training_seconds": 100.0,
                    "max_abs_u_difference_to_exact": 0.3, "paper_solver": row("dopri5 rtol 1e-06 atol 1e-09", 5e-6)},
        "paper": {"max_height": 5.65, "speed_error": 1e-5, "constraint_error": 8.5e-8},
    }}
    lines = EXPERIMENTS["table3"].markdown(table, [], 1, {}, None, None)
    exact, learned, again = [line for line in lines if line.startswith("| 5 |")]
    assert "| exact (ours: inverse dynamics) | dopri8 rtol 1e-12 atol 1e-14 | 5.656854 | — |" in exact and "8.5e-08" not in exact
    assert "| learned | dopri8 rtol 1e-10 atol 1e-12 | 5.656854 | 5.65 |" in learned and "| 3.00e-06 | 1e-05 |" in learned
    assert "| learned, deployed again | dopri5 rtol 1e-06 atol 1e-09 |" in again and "| 5.00e-06 | 1e-05 | 1.00e-09 | 8.5e-08 |" in again


def test_training_wall_time_adds_the_sittings(tmp_path):
    """Each sitting's ``seconds`` restart from zero; a damaged line is skipped."""
    history = tmp_path / "history.jsonl"
    records = [{"step": 10, "seconds": 10.0}, {"step": 20, "seconds": 20.0}, {"step": 30, "seconds": 5.0}]
    history.write_text("\n".join(json.dumps(r) for r in records) + '\n{"step": 40, "seco\n' + json.dumps({"step": 40, "seconds": 15.0}) + "\n")
    assert training_wall_time(history) == (35.0, 2)
    assert training_wall_time(tmp_path / "missing.jsonl") is None
    assert median_step_seconds(history) == 1.0  # 10 s per 10 steps in each sitting; the resume is no interval


def test_a_marked_sitting_start_counts_even_when_seconds_do_not_decrease(tmp_path):
    """A resumed sitting on a crowded machine can take longer to its first record than the whole
    sitting before it; the record's mark, not a decrease, says where it began."""
    history = tmp_path / "history.jsonl"
    records = [{"step": 10, "seconds": 1.0, "sitting_start": True}, {"step": 20, "seconds": 2.0},
               {"step": 30, "seconds": 25.0, "sitting_start": True}, {"step": 40, "seconds": 26.0}]
    history.write_text("".join(json.dumps(r) + "\n" for r in records))
    assert training_wall_time(history) == (28.0, 2)
    assert median_step_seconds(history) == pytest.approx(0.1)  # the resume (2 s -> 25 s) is no interval


def test_median_step_time_ignores_a_pause(tmp_path):
    history = tmp_path / "history.jsonl"
    seconds = [8.0, 9.0, 10.0, 511.0, 512.0, 513.0]  # compilation before the first record, a pause of 500 s
    history.write_text("".join(json.dumps({"step": 10 * (i + 1), "seconds": s}) + "\n" for i, s in enumerate(seconds)))
    assert median_step_seconds(history) == pytest.approx(0.1)
    assert training_wall_time(history) == (513.0, 1)
    assert median_step_seconds(tmp_path / "missing.jsonl") is None


def _sweep_tasks(preset_name: str) -> list[TrainingTask]:
    chosen = preset(preset_name)
    integrator = Dopri5(rtol=1e-4, atol=1e-6, groups=5)
    return [
        TrainingTask(setting, model, "", "", chosen.steps, chosen.batch, 0, integrator)
        for setting in EXPERIMENTS["stiffness"].settings
        for model in MODEL_ORDER
    ]


def test_short_trainings_of_one_kind_stay_on_one_worker():
    queue = TaskQueue(_sweep_tasks("smoke"), slots=2)
    first, second = queue.take(0), queue.take(1)
    assert (first.model, second.model) == ("mdann", "clnn")  # the longest, then the longest of another kind
    handed = [(slot, queue.take(slot)) for _ in range(6) for slot in (0, 1)]
    assert len(queue.remaining) == 2
    for slot, task in handed[:6]:
        assert task.model == (first.model if slot == 0 else second.model)  # each worker's own kind first


def test_datasets_go_first_but_not_to_a_second_worker_of_their_kind():
    chosen = preset("smoke")
    settings = [setting for name in ("table1", "stiffness") for setting in EXPERIMENTS[name].settings]
    queue = TaskQueue([PrepareTask(setting, chosen, "", chosen.batch) for setting in settings], slots=2)
    coupled, first_double = queue.take(0), queue.take(1)
    assert (coupled.setting.system, first_double.setting.system) == ("coupled-pendulum", "double-pendulum")
    queue.add([TrainingTask(coupled.setting, "mdann", "", "", chosen.steps, chosen.batch, 0, RK4(1))])
    assert isinstance(queue.take(0), TrainingTask)  # the double pendulum's datasets stay with slot 1
    assert all(isinstance(queue.take(1), PrepareTask) for _ in range(3))


def test_a_long_training_does_not_take_a_slot_while_a_dataset_whose_trainings_go_first_is_prepared():
    """The m2 = 400 dataset (its trainings ranked first) is being prepared on one slot when the m2 = 200
    one, prepared beside it, is done: the free slot waits rather than start an m2 = 200 training that
    would hold it for hours, and takes m2 = 400's trainings once they exist."""
    chosen = preset("paper")
    m2_200, m2_400 = (setting for setting in EXPERIMENTS["stiffness"].settings if setting.key.endswith(("=200", "=400")))
    queue = TaskQueue([PrepareTask(m2_200, chosen, "", chosen.batch, rank=27), PrepareTask(m2_400, chosen, "", chosen.batch, rank=15)], slots=2)
    assert queue.take(0).setting == m2_400 and queue.take(1).setting == m2_200  # datasets may run side by side
    queue.release(1)
    queue.add([TrainingTask(m2_200, model, "", "", chosen.steps, chosen.batch, 0, RK4(1), rank=27) for model in MODEL_ORDER])
    assert queue.take(1) is None  # m2 = 400's trainings are still to come
    queue.release(0)
    queue.add([TrainingTask(m2_400, model, "", "", chosen.steps, chosen.batch, 0, RK4(1), rank=15) for model in ("mdann", "clnn")])
    assert [queue.take(1).setting, queue.take(0).setting, queue.take(1).setting] == [m2_400, m2_400, m2_200]


def test_the_experiments_named_first_are_completed_first_whatever_their_cost():
    """Table 1's trainings (rank 0) all go before the sweep's, the longer MDANN runs on the double
    pendulum included, and the sweep's masses go in order; within a rank the longest goes first. The
    ranks come from the order named, then each experiment's order of settings."""
    from mdann.reproduce import _mast_rank, _rank_of

    chosen = preset("paper")
    names = ["table1", "stiffness", "ablation"]
    table1 = EXPERIMENTS["table1"].settings[0]
    tasks = [TrainingTask(table1, model, "", "", chosen.steps, chosen.batch, 0, RK4(1), rank=_rank_of(table1, model, names))
             for model in MODEL_ORDER]
    tasks += [dataclasses.replace(task, rank=_rank_of(task.setting, task.model, names)) for task in _sweep_tasks("paper")]
    assert {task.rank for task in tasks} == {0, 1, 2, 3, 4}
    queue = TaskQueue(tasks, slots=2)
    handed = [queue.take(slot) for _ in range(len(tasks) // 2) for slot in (0, 1)]
    masses = EXPERIMENTS["stiffness"].settings
    assert [task.setting for task in handed] == [table1] * 4 + [mass for mass in masses for _ in MODEL_ORDER]
    assert all(handed[index].model == "mdann" for index in range(0, len(handed), 4))  # the longest of each rank first
    m2_100 = EXPERIMENTS["table2"].settings[0]
    assert _rank_of(m2_100, "mdann", names) == 1 and _rank_of(m2_100, "mdann-single-scale", names) == 1 + len(masses) + 1
    assert _rank_of(m2_100, "mdann", ["ablation", "table2"]) == 1  # the ablation's second setting
    assert _mast_rank(["table1", "table3", "stiffness"]) == 1 and _mast_rank(["stiffness", "table3"]) == len(masses)


def test_with_several_seeds_each_row_is_whole_at_seed_0_first_and_the_ablation_trains_the_clnn_it_compares(tmp_path, monkeypatch):
    """A sitting of the ablation and the sweep with two seeds, its trainings taken from a real
    ``_run_sitting`` (datasets and workers replaced) and handed out by the queue: within each place every
    method's seed 0 goes before any seed 1, and one place's seed 1 before the next place; CLNN, which the
    ablation sets MDANN beside, trains in the ablation's m2 = 400 row rather than with the sweep's last mass."""
    import contextlib

    import mdann.reproduce as reproduce

    names, chosen = ["ablation", "stiffness"], preset("paper")
    settings = list(dict.fromkeys(s for name in names for s in EXPERIMENTS[name].settings))
    trainings: list[TrainingTask] = []

    def run_tasks(executor, tasks, trainings_of, slots, say, show_bar, failures):
        record = {"integrator": RK4(1).to_json(), "floor": {}}
        trainings.extend(t for task in tasks if isinstance(task, PrepareTask) for t in trainings_of(task.setting, record))
        return {}

    monkeypatch.setattr(reproduce, "_run_tasks", run_tasks)
    monkeypatch.setattr(reproduce, "_executor", lambda cluster, workers, out: contextlib.nullcontext((None, 2, "no workers")))
    trained_models = {s: reproduce._methods_of(s, names, reproduce.METHOD_NAMES) for s in settings}
    reproduce._run_sitting(names, chosen, settings, trained_models, 2, tmp_path, 2, lambda line: None, False, {}, failures=[])
    queue = TaskQueue(trainings, slots=2)
    handed = [(task.setting, task.model, task.seed) for _ in range(len(trainings) // 2) for slot in (0, 1) if (task := queue.take(slot))]
    assert len(handed) == len(trainings) == len(set(handed))
    places = reproduce._places(names)
    place_of = {(s, m, seed): reproduce._rank_of(s, m, names) for s, m, seed in handed}
    assert [(place_of[h], h[2]) for h in handed] == sorted((place_of[h], h[2]) for h in handed)
    m2_400 = EXPERIMENTS["stiffness"].settings[-1]
    ablation_row = places.index(("ablation", m2_400))
    assert place_of[m2_400, "clnn", 0] == place_of[m2_400, "mdann-global", 1] == ablation_row
    assert place_of[m2_400, "node", 0] == places.index(("stiffness", m2_400))
    row = [h for h in handed if place_of[h] == ablation_row]
    assert [seed for _, _, seed in row] == [0] * 5 + [1] * 5 and {m for _, m, _ in row[:5]} == {*EXPERIMENTS["ablation"].reported_methods(), "clnn"}


def test_long_trainings_run_side_by_side():
    queue = TaskQueue(_sweep_tasks("paper"), slots=2)
    first, second = queue.take(0), queue.take(1)
    assert first.model == second.model == "mdann" and first.setting != second.setting
    assert queue.take(1).model == queue.take(0).model == "mdann"
    assert queue.take(0).model == "clnn"


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["table9", "--preset", "smoke"], "unknown experiment 'table9'"),
        (["table1", "--preset", "huge"], "unknown preset 'huge'"),
        (["table1", "--preset", "smoke", "--models", "node,lstm"], "unknown model(s) lstm"),
        (["table1", "--preset", "smoke", "--seeds", "0"], "--seeds"),
    ],
)
def test_bad_reproduce_arguments_are_one_line_errors(tmp_path, capsys, arguments, message):
    assert main(["reproduce", *arguments, "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("mdann: error:") and message in error and "\n" not in error
    assert not (tmp_path / "out").exists()


def test_a_locked_or_different_reproduction_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".lock").write_text(str(os.getpid()))  # held by a live process: this one
    assert main(["reproduce", "table1", "--preset", "smoke", "--out", str(out)]) == 2
    assert "in use by another mdann process" in capsys.readouterr().err
    (out / ".lock").unlink()
    (out / "reproduce.json").write_text(json.dumps({"preset": "paper", "seeds": 1, "sittings": []}))
    assert main(["reproduce", "table1", "--preset", "smoke", "--out", str(out)]) == 2
    assert "holds a reproduction with preset 'paper'" in capsys.readouterr().err


def test_box_statistics_on_a_log_axis_are_those_of_the_log_values():
    """Errors spread over decades: quartiles and whiskers of log10, so a value 10⁶× the rest is an
    outlier and the lower whisker does not reach an order of magnitude below the box."""
    from mdann.figures import _log_box_statistics

    values = np.array([1e-3, 1e-2, 1e-2, 1e-1, 1e-1, 1e-1, 1.0, 1.0, 10.0, 1e6])
    stats = _log_box_statistics(values)
    assert stats["med"] == pytest.approx(1e-1)
    assert stats["q1"] == pytest.approx(10 ** np.quantile(np.log10(values), 0.25))
    assert stats["q3"] == pytest.approx(10 ** np.quantile(np.log10(values), 0.75))
    assert stats["whislo"] == pytest.approx(1e-3) and stats["whishi"] == pytest.approx(10.0)
    assert list(stats["fliers"]) == pytest.approx([1e6])


def test_figure_7_gains_a_panel_for_the_tight_evaluation(tmp_path):
    import struct

    from mdann.figures import stiffness_figure

    rng = np.random.default_rng(0)
    errors = {"mse_e": rng.lognormal(size=20).tolist(), "mse_q": rng.lognormal(size=20).tolist()}

    def width(path) -> int:  # the PNG header's image width
        return struct.unpack(">I", path.read_bytes()[16:20])[0]

    stiffness_figure({"mdann": {100.0: errors, 200.0: errors}}, tmp_path / "two.png", title="sweep")
    tight = {**errors, "mse_e_tight": rng.lognormal(size=20).tolist()}
    stiffness_figure({"mdann": {100.0: tight, 200.0: errors}}, tmp_path / "three.png", title="sweep")
    assert width(tmp_path / "three.png") / width(tmp_path / "two.png") == pytest.approx(1.5, rel=0.05)


def _carry(out: Path, setting_key: str, entries: dict, source: str = "results.json of an earlier machine") -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "carried.json").write_text(json.dumps({"source": source, "cells": {setting_key: entries}}))


def test_a_carried_cell_is_reported_from_its_record_and_not_trained(smoke_table2, tmp_path, capsys):
    """A finished run whose directory was lost, kept in carried.json: the sitting trains the other
    methods only, the report takes the carried entry (marked †) and keeps the figures on disk."""
    source, _ = smoke_table2
    recorded = json.loads((source / "results.json").read_text())["table2"]
    carried_entry = {key: value for key, value in recorded["node"].items() if key != "paper"}
    (setting,) = EXPERIMENTS["table2"].settings
    out = tmp_path / "out"
    _carry(out, setting.key, {"node": carried_entry, "clnn": {**recorded["clnn"], "mse_q": {"mean": 1.0, "std": 0.0}}})
    (out / "figures").mkdir()
    drawn = (source / "figures" / "table2_trajectories.png").read_bytes()
    (out / "figures" / "table2_trajectories.png").write_bytes(drawn)
    (out / "runs" / setting.key / "clnn").mkdir(parents=True)  # clnn's training was started again: its run wins
    lines: list[str] = []
    results = reproduce(["table2"], "smoke", out, models=["node", "clnn"], workers=1, say=lines.append)
    assert f"  {setting.key}: kept from {out / 'carried.json'}, not trained: node" in lines
    assert not (out / "runs" / setting.key / "node").exists()
    assert results["table2"]["node"] == {**carried_entry, "carried": True, "paper": recorded["node"]["paper"]}
    assert "carried" not in results["table2"]["clnn"] and results["table2"]["clnn"]["mse_q"]["mean"] != 1.0
    assert results["carried_from"] == "results.json of an earlier machine"
    assert results["pending"]["table2"] == {"mechanics-nn": "not started", "mdann": "not started"}
    report = (out / "report.md").read_text()
    assert "| NODE † |" in report and "| CLNN |" in report
    assert "† Carried (carried.json) from results.json of an earlier machine" in report
    assert (out / "figures" / "table2_trajectories.png").read_bytes() == drawn  # not redrawn without NODE's curves
    assert "figures/table2_trajectories.png" in report and "figures/table2_accumulated_error.png" not in report
    from mdann.cli import _print_results

    capsys.readouterr()
    _print_results(results, ["table2"])
    printed = capsys.readouterr().out.splitlines()
    assert any(line.startswith("NODE †") for line in printed) and any(line.startswith("CLNN  ") for line in printed)
    assert printed[-1] == "†: carried (carried.json) from results.json of an earlier machine"
    # once every carried cell has a run directory of its own, nothing is carried and no † is explained
    _carry(out, setting.key, {"clnn": recorded["clnn"]})
    from mdann.reproduce import rebuild_report

    rebuilt = rebuild_report(["table2"], "smoke", out)
    assert "carried_from" not in rebuilt and "carried" not in rebuilt["table2"]["clnn"]
    assert "†" not in (out / "report.md").read_text()


def test_a_carried_record_that_is_not_one_is_refused(tmp_path, capsys):
    (tmp_path / "carried.json").write_text(json.dumps({"cells": {"coupled-pendulum": {"node": {"mse_q": 1.0}}}}))
    assert main(["reproduce", "table1", "--preset", "smoke", "--out", str(tmp_path)]) == 2
    error = capsys.readouterr().err.strip()
    assert "carried.json is not a record of carried results" in error and "\n" not in error
    assert not (tmp_path / "reproduce.json").exists()  # refused before any sitting


def test_a_sweep_figure_with_a_carried_cell_shows_means_and_intervals_for_every_cell(tmp_path, monkeypatch):
    """One statistic per panel: a cell known only by its summary turns every cell of the panel into
    a mean with its 95 % interval (1.96 std / √n), no box beside them; without one, boxes only."""
    from mdann import figures

    captured = []
    monkeypatch.setattr(figures, "_save", lambda figure, path: captured.append(figure))
    values = {"mse_e": [1.0, 2.0, 4.0, 8.0], "mse_q": [0.1, 0.2, 0.3, 0.4]}
    carried = {"means": {"mse_e": 123.0, "mse_q": 0.5}, "stds": {"mse_e": 50.0, "mse_q": 0.2}, "count": 100}
    figures.stiffness_figure({"clnn": {100.0: values, 200.0: carried}}, tmp_path / "f.png", title="t")
    (figure,) = captured
    energy, position = figure.axes
    assert not energy.patches and len(energy.containers) == 1  # error bars, no box
    (points,) = [line for line in energy.lines if line.get_marker() == "o"]
    np.testing.assert_allclose(np.column_stack([np.asarray(points.get_xdata(), float), np.asarray(points.get_ydata(), float)]), [[0.0, 3.75], [1.0, 123.0]])
    (bars,) = energy.collections
    segments = [np.asarray(segment) for segment in bars.get_segments()]
    np.testing.assert_allclose(segments[1][:, 1], [123.0 - 1.96 * 5.0, 123.0 + 1.96 * 5.0])
    spread = 1.96 * np.std(values["mse_e"]) / 2.0
    np.testing.assert_allclose(segments[0][:, 1], [max(3.75 - spread, 0.001 * 3.75), 3.75 + spread])
    assert "95 % interval" in energy.get_title()
    (legend,) = figure.legends
    assert [text.get_text() for text in legend.get_texts()] == ["CLNN"]

    captured.clear()
    figures.stiffness_figure({"clnn": {100.0: values, 200.0: values}}, tmp_path / "g.png", title="t")
    energy = captured[0].axes[0]
    assert len(energy.patches) == 2 and not energy.containers  # two boxes, no error bars


def test_a_training_loss_curve_without_its_model_file_is_marked_unfinished(tmp_path, monkeypatch):
    """A sweep's loss panels read every run's history; a run that has not written its model file yet
    (training, or stopped before its last step) is labelled unfinished with its last logged step, a
    finished one by its name alone."""
    from mdann import figures
    from mdann.experiments import EXPERIMENTS
    from mdann.runs import MODEL_FILE

    captured = []
    monkeypatch.setattr(figures, "_save", lambda figure, path: captured.append(figure))
    layout, sweep = Layout(tmp_path), EXPERIMENTS["stiffness"]
    first, second = sweep.settings[:2]
    for setting, model, steps in ((first, "mdann", 8000), (first, "clnn", 3860), (second, "mdann", 5610)):
        run = layout.run(setting, model)
        run.mkdir(parents=True)
        (run / "history.jsonl").write_text("".join(json.dumps({"step": k, "loss": 1.0 / k}) + "\n" for k in range(10, steps + 1, 10)))
    (layout.run(first, "mdann") / MODEL_FILE).write_bytes(b"")
    assert sweep._draw_training_losses(layout, {"first": first, "second": second}) == ["stiffness_training_loss.png"]
    (figure,) = captured
    legends = [[text.get_text() for text in axis.get_legend().get_texts()] for axis in figure.axes]
    assert legends == [["CLNN (unfinished, to step 3860)", "MDANN"], ["MDANN (unfinished, to step 5610)"]]
    assert figure._suptitle.get_text() == f"{sweep.title}: training loss, seed 0"


def test_the_scheduler_runs_tasks_it_knows_nothing_about_on_any_executor():
    """workers.run_tasks on a thread pool with tasks of its own kind: every task runs once, never more
    than one per slot at a time, and a finished task's follow-ups are run too."""
    import concurrent.futures
    import dataclasses
    import threading
    import time

    from mdann.workers import run_tasks

    lock, running, most, ran = threading.Lock(), [0], [0], []

    def work(name: str) -> str:
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.02)
        with lock:
            running[0] -= 1
            ran.append(name)
        return name

    @dataclasses.dataclass(frozen=True)
    class Job:
        label: str
        estimated_seconds: float = 1.0
        program_kind: str = "job"
        awaited: bool = False
        rank: int = 0

        @property
        def work(self):
            return work, (self.label,)

    def finished(job: Job, future: concurrent.futures.Future) -> list[Job]:
        assert future.result() == job.label
        return [Job(f"{job.label}/after")] if job.awaited else []

    jobs = [Job("prepare", 100.0, "prepare", True), *(Job(f"job {i}", float(i)) for i in range(5))]
    with concurrent.futures.ThreadPoolExecutor(4) as executor:
        run_tasks(executor, jobs, 2, finished, poll_seconds=0.01)
    assert sorted(ran) == sorted([job.label for job in jobs] + ["prepare/after"])
    assert ran[0] == "prepare" or ran[1] == "prepare"  # the costliest goes first
    assert most[0] == 2  # two slots: the thread pool's two other threads stay idle

    # a quick dataset of a later rank is done first: its training (of its rank) waits for the slow one's
    started: dict[str, float] = {}

    def start(name: str) -> str:
        started[name] = time.monotonic()
        time.sleep(0.3 if name == "slow dataset" else 0.0)
        return name

    def followed(job: Job, future: concurrent.futures.Future) -> list[Job]:
        return [dataclasses.replace(job, label=f"{job.label}/after", awaited=False, program_kind="job")] if job.awaited else []

    Job.work = property(lambda self: (start, (self.label,)))
    datasets = [Job("slow dataset", 100.0, "prepare", True), Job("quick dataset", 100.0, "prepare", True, rank=1)]
    with concurrent.futures.ThreadPoolExecutor(2) as executor:
        run_tasks(executor, datasets, 2, followed, poll_seconds=0.01)
    assert len(started) == 4 and started["quick dataset/after"] >= started["slow dataset"] + 0.3  # not before the slow one ended


def test_a_sweep_of_several_seeds_reports_each_cells_spread_across_its_seeds():
    sweep = EXPERIMENTS["stiffness"]
    one = {"mse_e": {"mean": 2.0, "std": 1.0}, "mse_q": {"mean": 0.1, "std": 0.05}}
    table = {
        "clnn": {"100": {**one, "seeds": [0, 1, 2], "mse_e_across_seeds": {"mean": 3.0, "std": 0.5},
                         "tight": {**one, "seeds": [0, 2], "mse_e_across_seeds": {"mean": 1.5, "std": 0.25}}}},
        "mdann": {"100": dict(one)},
    }
    text = "\n".join(sweep.markdown(table, [], 3, {}, {}, None))
    assert "mean ± std across the seeds evaluated (of 3" in text
    assert "| 100 | 3.000e+00 ± 5.00e-01 (3) | 2.000e+00 (1) | |" in text  # one seed: its mean, no spread
    assert "The same by the tight solver:" in text and "| 100 | 1.500e+00 ± 2.50e-01 (2) | — | |" in text  # its own seeds
    table["mdann"]["100"]["carried"] = True
    assert "| 100 | 3.000e+00 ± 5.00e-01 (3) | 2.000e+00 (1) † |" in "\n".join(sweep.markdown(table, [], 3, {}, {}, "a run"))
    assert "across the seeds" not in "\n".join(sweep.markdown(table, [], 1, {}, {}, None))
