"""Trained models without their dataset: `mdann export` (weights-only model files), `mdann.load_model`,
`mdann evaluate MODEL_FILE` and `mdann predict`, checked against the run they came from."""

import json

import equinox as eqx
import jax
import numpy as np
import pytest

import mdann
from mdann.checkpoint import CHECKPOINT, load_run
from mdann.cli import main
from mdann.metrics import predict


def run(capsys, *arguments):
    code = main([str(argument) for argument in arguments])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def arrays(model):
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


@pytest.fixture(scope="module")
def trained(tiny_datasets, tmp_path_factory):
    """A two-seed MDANN run on the double pendulum (a few steps: only the arrays matter here)."""
    data, dataset = tiny_datasets["double"]
    run_dir = tmp_path_factory.mktemp("runs") / "mdann"
    code = main(["train", "mdann", "--data", str(data), "--out", str(run_dir), "--steps", "3", "--batch", "8", "--seeds", "2",
                 "--integrator", "rk4", "--option", "width=8"])
    assert code == 0
    return data, dataset, run_dir


def test_an_exported_model_holds_the_runs_arrays_and_loads_without_the_dataset(trained, tmp_path, capsys):
    data, dataset, run_dir = trained
    model_file = tmp_path / "model.eqx"
    code, stdout, _ = run(capsys, "export", run_dir, "--out", model_file)
    assert code == 0 and "mdann (double-pendulum, 3 steps, 2 seed(s))" in stdout
    assert model_file.stat().st_size < (run_dir / CHECKPOINT).stat().st_size / 2  # no optimizer state (Adam: 2 copies)

    from_run, _ = load_run(run_dir, dataset)
    from_file, header = mdann.load_model(model_file)
    from_directory, _ = mdann.load_model(run_dir)
    assert header["config"]["model"] == "mdann" and header["config"]["seeds"] == 2 and header["trained_steps"] == 3
    assert header["system"] == dataset.metadata["system"]
    for loaded in (from_file, from_directory):
        assert eqx.tree_equal(jax.tree_util.tree_structure(loaded), jax.tree_util.tree_structure(from_run))
        assert all(np.array_equal(a, b) for a, b in zip(arrays(loaded), arrays(from_run), strict=True))

    # the same metrics from the file as from the run (which writes them into the run directory)
    code, stdout, _ = run(capsys, "evaluate", run_dir, "--data", data, "--json")
    from_run_metrics = json.loads(stdout)
    code, stdout, _ = run(capsys, "evaluate", model_file, "--data", data, "--json")
    from_file_metrics = json.loads(stdout)
    assert code == 0
    for key in ("mse_q", "mse_e", "mse_q_across_seeds", "max_constraint_violation"):
        assert from_file_metrics[key] == from_run_metrics[key], key


def test_predict_rolls_the_model_out_as_the_evaluation_does(trained, tmp_path, capsys):
    data, dataset, run_dir = trained
    model_file = tmp_path / "model.eqx"
    assert main(["export", str(run_dir), "--out", str(model_file)]) == 0
    q0, v0 = dataset.test.q[1, 0], dataset.test.v[1, 0]
    out = tmp_path / "trajectory.npz"
    code, stdout, stderr = run(capsys, "predict", model_file, "--q0=" + ",".join(map(repr, q0.ravel().tolist())),
                          "--v0=" + ",".join(map(repr, v0.ravel().tolist())), "--t-end", "0.3", "--dt", "0.01", "--out", out)
    assert code == 0 and "31 samples to 0.3 s (dopri5)" in stdout, stderr
    written = np.load(out)
    model, _ = mdann.load_model(model_file)
    first_seed = jax.tree_util.tree_map(lambda leaf: leaf[0] if eqx.is_array(leaf) else leaf, model)
    expected_q, expected_v, status = predict(first_seed, q0[None], v0[None], written["t"])
    assert status[0] == 0 and written["q"].shape == (31, 2, 2)
    np.testing.assert_allclose(written["q"], expected_q[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(written["v"], expected_v[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(written["q"][0], q0)


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["predict", "MODEL", "--q0", "1,2,3", "--t-end", "1"], "--q0 has 3 numbers; this system needs 4 (2 bodies × 2 coordinates)"),
        (["predict", "MODEL", "--q0=0,-1,a,-2", "--t-end", "1"], "give comma-separated numbers"),
        (["predict", "MODEL", "--q0", "0,-1,0,nan", "--t-end", "1"], "non-finite"),
        (["predict", "MODEL", "--q0", "0,-1,0,-3", "--t-end", "1"], "violates the position constraints"),
        (["predict", "MODEL", "--q0", "0,-1,0,-2", "--v0", "0,1,0,0", "--t-end", "1"], "violates the velocity constraints"),
        (["predict", "CHECKPOINT", "--q0", "0,-1,0,-2", "--t-end", "1"], "is a training checkpoint; give its run directory"),
        (["evaluate", "MISSING", "--data", "DATA"], "no run directory or model file at"),
        (["predict", "DATA", "--q0", "0,-1,0,-2", "--t-end", "1"], "no checkpoint at"),
        (["export", "RUN", "--out", "RUN"], "is a directory"),
        (["predict", "CORRUPT", "--q0", "0,-1,0,-2", "--t-end", "1"], "is corrupt"),
        (["evaluate", "MODEL", "--data", "COUPLED"], "was trained on double-pendulum"),
    ],
)
def test_bad_model_files_and_states_are_one_line_errors(trained, tiny_datasets, tmp_path, capsys, arguments, message):
    data, _, run_dir = trained
    model_file = tmp_path / "model.eqx"
    assert main(["export", str(run_dir), "--out", str(model_file)]) == 0
    corrupt = tmp_path / "corrupt.eqx"
    content = bytearray(model_file.read_bytes())
    content[-10] ^= 0xFF
    corrupt.write_bytes(bytes(content))
    places = {"MODEL": model_file, "CHECKPOINT": run_dir / CHECKPOINT, "RUN": run_dir, "DATA": data, "MISSING": tmp_path / "none",
              "CORRUPT": corrupt, "COUPLED": tiny_datasets["coupled"][0]}
    code, stdout, stderr = run(capsys, *[places.get(argument, argument) for argument in arguments])
    assert code == 2 and message in stderr and "Traceback" not in stderr, stderr
