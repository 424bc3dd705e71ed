"""`mdann export RUN --tensorboard DIR`: a run's history read back from the event files."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("tensorboard", reason="needs `pip install 'mdann[tensorboard]'` (make test installs it)")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from mdann.cli import main  # noqa: E402
from mdann.config import TrainConfig  # noqa: E402
from mdann.train import train  # noqa: E402


@pytest.fixture(scope="module")
def two_sitting_run(tiny_datasets, tmp_path_factory):
    """A CLNN run trained in two sittings (10 steps, then 10 more after a resume), logged every 5 steps."""
    _, dataset = tiny_datasets["coupled"]
    run = tmp_path_factory.mktemp("tensorboard") / "clnn"
    config = TrainConfig(model="clnn", options={"width": 8}, steps=20, batch=8, integrator="rk4", log_every=5, checkpoint_every=5)
    train(dataset, config, run, until=10, report=lambda line: None, progress=False)
    train(dataset, config, run, resume=True, report=lambda line: None, progress=False)
    return run


def test_every_logged_value_reads_back_at_its_step(two_sitting_run, tmp_path, capsys):
    records = [json.loads(line) for line in (two_sitting_run / "history.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [5, 10, 15, 20] and [bool(r.get("sitting_start")) for r in records] == [True, False, True, False]
    assert main(["export", str(two_sitting_run), "--tensorboard", str(tmp_path / "tb")]) == 0
    assert "(4 records)" in capsys.readouterr().out
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    masses = len(records[0]["masses"])
    assert sorted(events.Tags()["scalars"]) == sorted(["loss", "grad_norm", "lr", *(f"masses/{i}" for i in range(masses))])
    for tag, pick in (("loss", lambda r: r["loss"]), ("lr", lambda r: r["lr"]), ("masses/1", lambda r: r["masses"][1])):
        scalars = events.Scalars(tag)
        assert [s.step for s in scalars] == [5, 10, 15, 20]
        assert [s.value for s in scalars] == pytest.approx([pick(r) for r in records], rel=1e-6)  # stored as float32
    # the wall time is training time: the second sitting continues after the first one's 10 steps
    times = [s.wall_time for s in events.Scalars("loss")]
    assert times == pytest.approx([records[0]["seconds"], records[1]["seconds"], records[1]["seconds"] + records[2]["seconds"],
                                   records[1]["seconds"] + records[3]["seconds"]])
    assert times == sorted(times)


def test_a_second_export_or_a_run_without_history_is_refused(two_sitting_run, tmp_path, capsys):
    assert main(["export", str(two_sitting_run), "--tensorboard", str(tmp_path / "tb")]) == 0
    capsys.readouterr()
    assert main(["export", str(two_sitting_run), "--tensorboard", str(tmp_path / "tb")]) == 2
    assert "already holds TensorBoard event files" in capsys.readouterr().err
    assert len(list((tmp_path / "tb").iterdir())) == 1  # no leftover staging directory
    (tmp_path / "empty").mkdir()
    assert main(["export", str(tmp_path / "empty"), "--tensorboard", str(tmp_path / "tb2")]) == 2
    assert "no training history" in capsys.readouterr().err
    assert main(["export", str(two_sitting_run)]) == 2
    assert "needs --out FILE" in capsys.readouterr().err
