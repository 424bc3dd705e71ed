"""`mdann import`: measured trajectories as a dataset. A simulated dataset survives a round trip
through CSV and trains; velocities estimated from positions converge to the exact ones; bad files
get one-line errors and leave nothing behind."""

import csv
import json

import numpy as np
import pytest

from mdann.cli import main
from mdann.data import DatasetConfig, generate_dataset, load_dataset
from mdann.measured import estimate_velocities
from mdann.systems import CoupledPendulum


def run(capsys, *arguments):
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def write_csv(path, t, q, v=None, labels=None):
    """The CSV layout mdann reads: trajectory,t,q1..qN[,v1..vN], a row per sample, exact floats."""
    n = q.shape[0]
    flat_q = q.reshape(n, q.shape[1], -1)
    coordinates = flat_q.shape[-1]
    header = ["trajectory", "t", *[f"q{i}" for i in range(1, coordinates + 1)]]
    if v is not None:
        header += [f"v{i}" for i in range(1, coordinates + 1)]
        flat_v = v.reshape(flat_q.shape)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for j in range(n):
            for k in range(q.shape[1]):
                values = [*flat_q[j, k]] + ([*flat_v[j, k]] if v is not None else [])
                writer.writerow([labels[j] if labels else f"run-{j}", repr(float(t[k])), *[repr(float(x)) for x in values]])


def test_a_simulated_dataset_survives_a_csv_round_trip_and_trains(tiny_datasets, tmp_path, capsys):
    _, original = tiny_datasets["double"]
    write_csv(tmp_path / "train.csv", original.train.t, original.train.q, original.train.v)
    write_csv(tmp_path / "test.csv", original.test.t, original.test.q, original.test.v)
    out = tmp_path / "imported"
    code, stdout, _ = run(capsys, "import", str(tmp_path / "train.csv"), "--test", str(tmp_path / "test.csv"), "--system",
                          "double-pendulum", "--param", "m2=100", "--out", str(out))
    assert code == 0 and "imported: train from train.csv (velocities given); test from test.csv" in stdout
    imported = load_dataset(out)
    assert imported.config is None and imported.metadata["system"] == original.metadata["system"]
    for split in ("train", "test"):
        ours, theirs = getattr(imported, split), getattr(original, split)
        for name in ("t", "q", "v"):
            np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name))
        for name in ("energy", "position_residual", "velocity_residual"):  # recomputed by the system
            np.testing.assert_allclose(getattr(ours, name), getattr(theirs, name), rtol=0, atol=1e-12)
    assert imported.metadata["imported"]["test"]["trajectories"] == ["run-0", "run-1", "run-2"]

    run_dir = tmp_path / "run"
    code, stdout, _ = run(capsys, "train", "clnn", "--data", str(out), "--out", str(run_dir), "--steps", "3", "--batch", "4",
                          "--option", "width=8")
    assert code == 0 and "after 3 steps" in stdout
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(out), "--json")
    assert code == 0 and json.loads(stdout)["n_trajectories"] == 3

    code, _, stderr = run(capsys, "import", str(tmp_path / "train.csv"), "--system", "double-pendulum", "--out", str(out))
    assert code == 2 and "already holds a dataset" in stderr
    code, _, _ = run(capsys, "import", str(tmp_path / "train.csv"), "--system", "double-pendulum", "--param", "m2=100",
                     "--out", str(out), "--n-test", "1", "--overwrite")
    assert code == 0 and [load_dataset(out).train.q.shape[0], load_dataset(out).test.q.shape[0]] == [3, 1]


@pytest.fixture(scope="module")
def coupled_trajectories():
    """Exact coupled-pendulum trajectories at two output steps, 1 s each."""
    system = CoupledPendulum()
    return {dt: generate_dataset(system, DatasetConfig(n_train=1, n_test=3, t_train=dt, t_test=1.0, dt=dt)).test for dt in (0.01, 0.005)}


def test_estimated_velocities_converge_to_the_exact_ones(coupled_trajectories):
    """Central differences are second order (halving dt divides the error by about 4), the
    interpolating spline is far more accurate on clean data, and on positions with 1 mm noise the
    smoothing spline is the most accurate of the three."""
    def rms_error(split, method, noise=0.0):
        q = split.q + noise * np.random.default_rng(0).standard_normal(split.q.shape)
        return np.sqrt(np.mean((estimate_velocities(split.t, q, method) - split.v) ** 2))

    coarse, fine = coupled_trajectories[0.01], coupled_trajectories[0.005]
    assert 3.0 < rms_error(coarse, "differences") / rms_error(fine, "differences") < 5.0
    assert rms_error(coarse, "spline") < rms_error(coarse, "differences") / 20
    noisy = {method: rms_error(coarse, method, noise=1e-3) for method in ("differences", "spline", "smoothing-spline")}
    assert noisy["smoothing-spline"] < 0.5 * min(noisy["differences"], noisy["spline"])


def test_positions_only_npz_import_estimates_velocities(coupled_trajectories, tmp_path, capsys):
    split = coupled_trajectories[0.01]
    np.savez(tmp_path / "positions.npz", t=split.t, q=split.q.reshape(3, split.t.size, -1))
    out = tmp_path / "data"
    code, stdout, _ = run(capsys, "import", str(tmp_path / "positions.npz"), "--system", "coupled-pendulum", "--out", str(out),
                          "--velocities", "spline")
    assert code == 0 and "velocities by spline" in stdout
    dataset = load_dataset(out)
    assert dataset.train.q.shape == (2, 101, 3, 3) and dataset.test.q.shape == (1, 101, 3, 3)
    np.testing.assert_allclose(np.concatenate([dataset.train.v, dataset.test.v]), split.v, rtol=0, atol=2e-3)
    assert "cubic spline" in dataset.metadata["imported"]["velocity_methods"]["spline"]


def _bad_files(split):
    """(file name, writer, expected message) for each kind of bad input."""
    t, q, v = split.t, split.q, split.v
    shifted = q.copy()
    shifted[1, 40, 0, 0] += 0.1
    nan = q.copy()
    nan[2, 7, 1, 2] = np.nan
    backwards = t.copy()
    backwards[[10, 11]] = backwards[[11, 10]]
    uneven = t.copy()
    uneven[50:] += 0.003

    def ragged(path):
        write_csv(path, t, q)
        lines = path.read_text().splitlines()
        path.write_text("\n".join(lines[:-1]) + "\n")

    def not_a_number(path):
        write_csv(path, t, q)
        lines = path.read_text().splitlines()
        lines[5] = lines[5].rsplit(",", 1)[0] + ",abc"
        path.write_text("\n".join(lines) + "\n")

    return {
        "ragged": ("ragged.csv", ragged, "ragged trajectories: 'run-2' has 100 samples, 'run-0' has 101"),
        "non-monotone": ("back.csv", lambda p: write_csv(p, backwards, q), "the times of trajectory 0 are not increasing (sample 11"),
        "uneven": ("uneven.npz", lambda p: np.savez(p, t=uneven, q=q), "the times are not evenly spaced"),
        "nan": ("nan.csv", lambda p: write_csv(p, t, nan, v), "q of trajectory 'run-2' holds NaN or infinity at t = 0.07"),
        "shape": ("shape.npz", lambda p: np.savez(p, t=t, q=q[:, :, :2]), "(2, 3) per sample; coupled-pendulum needs 3 bodies × 3 = 9"),
        "off the constraints": (
            "shifted.csv", lambda p: write_csv(p, t, shifted, v),
            "the positions of trajectory 'run-1' violate coupled-pendulum's constraints by",
        ),
        "columns": ("columns.csv", lambda p: p.write_text("run,time,x\n0,0,1\n"), "the header must begin with the columns trajectory,t"),
        "not a number": ("word.csv", not_a_number, "line 6: 'abc' in column q9 is not a number"),
        "suffix": ("data.txt", lambda p: p.write_text("1 2 3\n"), "trajectories are read from .npz or .csv files, not .txt"),
        "missing q": ("no_q.npz", lambda p: np.savez(p, t=t), "lacks the array 'q'"),
    }


def test_bad_trajectory_files_get_one_line_errors(coupled_trajectories, tmp_path, capsys):
    for case, (name, write, message) in _bad_files(coupled_trajectories[0.01]).items():
        path = tmp_path / name
        write(path)
        out = tmp_path / f"out-{name}"
        code, _, stderr = run(capsys, "import", str(path), "--system", "coupled-pendulum", "--out", str(out))
        assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1, (case, stderr)
        assert not out.exists(), case
    code, _, stderr = run(capsys, "import", str(tmp_path / "absent.csv"), "--system", "coupled-pendulum", "--out", str(tmp_path / "o"))
    assert code == 2 and "no trajectory file at" in stderr
