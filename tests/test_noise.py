"""`mdann simulate --noise SIGMA`: Gaussian noise on the training split, the exact states kept beside
it, the test split exact; the integrator floor measures the integrator, not the noise."""

import json

import numpy as np

from mdann.cli import main
from mdann.data import load_dataset
from mdann.rollout import RK4
from mdann.windows import integrator_floor, loss_scales, make_windows

SMALL = ["--param", "m2=100", "--n-train", "6", "--n-test", "2", "--t-train", "0.5", "--t-test", "0.5"]


def simulate(capsys, out, *extra):
    code = main(["simulate", "double-pendulum", "--out", str(out), *SMALL, *extra])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return captured.out


def test_noise_on_the_training_split_with_the_exact_states_kept(tmp_path, capsys):
    simulate(capsys, tmp_path / "exact")
    stdout = simulate(capsys, tmp_path / "noisy", "--noise", "0.01")
    assert "noise σ = 0.01 on the training split" in stdout
    exact, noisy = load_dataset(tmp_path / "exact"), load_dataset(tmp_path / "noisy")
    assert noisy.config.noise == 0.01 and "noise" not in exact.metadata["config"]  # noise-free sidecars as before

    np.testing.assert_array_equal(noisy.train.q_exact, exact.train.q)  # the same ground truth underneath
    np.testing.assert_array_equal(noisy.train.v_exact, exact.train.v)
    for name in ("q", "v"):
        added = getattr(noisy.train, name) - getattr(noisy.train, f"{name}_exact")
        assert abs(added.std() - 0.01) < 0.0005 and abs(added.mean()) < 0.0005  # 3000+ draws: std within 5 %
    for name in ("q", "v", "energy"):
        np.testing.assert_array_equal(getattr(noisy.test, name), getattr(exact.test, name))  # scored on exact data
    assert noisy.test.q_exact is None
    # the residuals stored with the noisy states are theirs: the off-manifold distance the noise made
    assert 1e-3 < np.abs(noisy.train.position_residual).max() < 0.2

    simulate(capsys, tmp_path / "again", "--noise", "0.01")  # the same noise bits from the same seed
    hashes = [json.loads((tmp_path / d / "dataset.json").read_text())["splits"]["train"]["sha256"] for d in ("noisy", "again")]
    assert hashes[0] == hashes[1]


def test_the_integrator_floor_of_noisy_data_is_that_of_the_exact_data(tmp_path, capsys):
    simulate(capsys, tmp_path / "exact")
    simulate(capsys, tmp_path / "noisy", "--noise", "0.03")
    exact, noisy = load_dataset(tmp_path / "exact"), load_dataset(tmp_path / "noisy")
    scales = loss_scales(exact.train.q, exact.train.v, "std")
    floors = [
        integrator_floor(dataset, make_windows(dataset.train.q, dataset.train.v, dataset.train.t, 5), RK4(1), scales)
        for dataset in (exact, noisy)
    ]
    assert floors[0] == floors[1]


def test_negative_noise_is_refused(tmp_path, capsys):
    code = main(["simulate", "double-pendulum", "--out", str(tmp_path / "x"), *SMALL, "--noise", "-0.1"])
    assert code == 2 and "must be non-negative" in capsys.readouterr().err
