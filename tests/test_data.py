"""Datasets: the protocol's shapes, a faithful round trip, and loud failure on damaged files."""

import dataclasses
import json

import numpy as np
import pytest

import mdann
from mdann import _io
from mdann.data import DatasetConfig, generate_dataset, load_dataset, save_dataset
from mdann.systems import DoublePendulum

SMALL = DatasetConfig(n_train=3, n_test=2, t_train=0.2, t_test=0.5, dt=0.01)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    directory = tmp_path_factory.mktemp("dataset")
    dataset = generate_dataset(DoublePendulum(m1=1.0, m2=100.0), SMALL)
    save_dataset(dataset, directory)
    return dataset, directory


def test_protocol_shapes_and_seeds(saved):
    dataset, _ = saved
    assert dataset.train.q.shape == (3, 21, 2, 2) and dataset.test.q.shape == (2, 51, 2, 2)
    assert dataset.train.position_residual.shape == (3, 21, 2)
    np.testing.assert_allclose(dataset.test.t, np.linspace(0.0, 0.5, 51))
    assert dataset.metadata["seeds"] == {"train": 0, "test": 2}
    assert not np.allclose(dataset.train.q[0, 0], dataset.test.q[0, 0])
    summary = dataset.metadata["summary"]["test"]
    assert summary["max_abs_position_residual"] < 1e-9 and summary["max_relative_energy_drift"] < 1e-9


def test_default_protocol_is_the_paper_protocol():
    config = DatasetConfig()
    assert (config.n_train, config.n_test, config.samples(config.t_train), config.samples(config.t_test)) == (100, 100, 501, 1501)
    assert (config.solver, config.rtol, config.atol) == ("dopri8", 1e-10, 1e-12)
    paper = DatasetConfig.paper_tolerances()
    assert (paper.solver, paper.rtol, paper.atol) == ("dopri5", 1e-6, 1e-9)


def test_round_trip_is_exact_and_fingerprinted(saved):
    dataset, directory = saved
    loaded = load_dataset(directory)
    for split in ("train", "test"):
        for name, array in getattr(dataset, split).arrays().items():
            np.testing.assert_array_equal(getattr(loaded, split).arrays()[name], array)
    assert loaded.system.parameters() == dataset.system.parameters()
    assert loaded.config == SMALL
    assert loaded.fingerprint == load_dataset(directory).fingerprint
    sidecar = json.loads((directory / "dataset.json").read_text())
    assert {"system", "config", "seeds", "summary", "splits", "versions", "precision"} <= set(sidecar)
    assert sidecar["precision"] == "float64" and sidecar["versions"]["jax"]


def test_stored_energy_and_residuals_agree_with_the_system(saved):
    dataset, _ = saved
    energy = np.asarray(dataset.system.energy(dataset.test.q, dataset.test.v))
    np.testing.assert_allclose(dataset.test.energy, energy, rtol=1e-13)
    radius = np.sum(dataset.test.q[:, :, 0] ** 2, axis=-1) - 1.0
    np.testing.assert_allclose(dataset.test.position_residual[:, :, 0], radius, atol=1e-15)


def copy_dataset(source, target):
    target.mkdir()
    for name in ("train.npz", "test.npz", "dataset.json"):
        (target / name).write_bytes((source / name).read_bytes())
    return target


def test_damaged_datasets_are_refused(saved, tmp_path):
    _, directory = saved
    with pytest.raises(mdann.DatasetError, match="no dataset directory"):
        load_dataset(tmp_path / "absent")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(mdann.DatasetError, match="dataset.json is missing"):
        load_dataset(empty)

    truncated = copy_dataset(directory, tmp_path / "truncated")
    data = (truncated / "test.npz").read_bytes()
    (truncated / "test.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(mdann.DatasetError, match="test.npz does not match its sidecar"):
        load_dataset(truncated)

    garbled = copy_dataset(directory, tmp_path / "garbled")
    (garbled / "dataset.json").write_text("{not json")
    with pytest.raises(mdann.DatasetError, match="not valid JSON"):
        load_dataset(garbled)

    other = copy_dataset(directory, tmp_path / "other")
    (other / "dataset.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(mdann.DatasetError, match="not an mdann dataset"):
        load_dataset(other)


def rewrite_split(directory, split, **changes):
    """Replace arrays of a split and re-hash it, so only the content check can catch the change."""
    with np.load(directory / f"{split}.npz") as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays.update(changes)
    payload = _io.npz_bytes(arrays)
    (directory / f"{split}.npz").write_bytes(payload)
    sidecar = json.loads((directory / "dataset.json").read_text())
    sidecar["splits"][split]["sha256"] = _io.sha256_hex(payload)
    (directory / "dataset.json").write_text(json.dumps(sidecar))


def test_non_finite_values_and_sidecar_disagreement_are_refused(saved, tmp_path):
    dataset, directory = saved
    with_nan = copy_dataset(directory, tmp_path / "nan")
    q = dataset.train.q.copy()
    q[1, 5, 0, 0] = np.nan
    rewrite_split(with_nan, "train", q=q)
    with pytest.raises(mdann.DatasetError, match="'q' contains NaN"):
        load_dataset(with_nan)

    reshaped = copy_dataset(directory, tmp_path / "reshaped")
    rewrite_split(reshaped, "train", v=dataset.train.v[:2])
    with pytest.raises(mdann.DatasetError, match="'v' has shape"):
        load_dataset(reshaped)

    miscounted = copy_dataset(directory, tmp_path / "miscounted")
    sidecar = json.loads((miscounted / "dataset.json").read_text())
    sidecar["config"]["n_train"] = 4
    (miscounted / "dataset.json").write_text(json.dumps(sidecar))
    with pytest.raises(mdann.DatasetError, match="holds 3 trajectories, the sidecar's config says n_train = 4"):
        load_dataset(miscounted)

    retimed = copy_dataset(directory, tmp_path / "retimed")
    sidecar = json.loads((retimed / "dataset.json").read_text())
    sidecar["config"]["dt"] = 0.02
    (retimed / "dataset.json").write_text(json.dumps(sidecar))
    with pytest.raises(mdann.DatasetError, match=r"time grid \(21 samples from 0 to 0.2 s\) disagrees .* \(dt 0.02, t_train 0.2: 11 samples\)"):
        load_dataset(retimed)

    forged = copy_dataset(directory, tmp_path / "forged")
    q = dataset.test.q.copy()
    q[1, 7, 1] += 0.3  # the outer bob moved off its rod, the file re-hashed
    rewrite_split(forged, "test", q=q)
    with pytest.raises(mdann.DatasetError, match=r"do not satisfy the constraint residuals .* trajectory 1 at sample 7, constraint 1"):
        load_dataset(forged)

    wrong_system = copy_dataset(directory, tmp_path / "wrong-system")
    sidecar = json.loads((wrong_system / "dataset.json").read_text())
    sidecar["system"] = {"name": "coupled-pendulum", "parameters": {}}
    (wrong_system / "dataset.json").write_text(json.dumps(sidecar))
    with pytest.raises(mdann.DatasetError, match="bodies and dimension"):
        load_dataset(wrong_system)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"dt": 0.0}, "dt must be positive"),
        ({"dt": 0.03}, "whole multiple of dt"),
        ({"t_test": -1.0}, "t-test must be positive"),
        ({"n_train": 0}, "n-train must be a positive integer"),
        ({"solver": "rk45"}, "unknown solver"),
        ({"seed": -3}, "seed must be a non-negative"),
    ],
)
def test_protocol_validation(change, message):
    with pytest.raises(mdann.ConfigurationError, match=message):
        dataclasses.replace(DatasetConfig(), **change)


def test_a_sidecar_without_its_arrays_is_generated_again_bit_for_bit(tmp_path):
    """A reproduction under git keeps dataset.json, not train.npz/test.npz: ensure_dataset generates
    the arrays again, checks them against the recorded SHA-256 and leaves the sidecar as it was."""
    from mdann.data import ensure_dataset

    system, config = DoublePendulum(m1=1.0, m2=100.0), DatasetConfig(n_train=2, n_test=1, t_train=0.1, t_test=0.2, dt=0.01)
    _, reused = ensure_dataset(system, config, tmp_path / "d")
    assert not reused
    arrays = {name: (tmp_path / "d" / name).read_bytes() for name in ("train.npz", "test.npz")}
    sidecar = (tmp_path / "d" / "dataset.json").read_bytes()
    for name in arrays:
        (tmp_path / "d" / name).unlink()
    dataset, reused = ensure_dataset(system, config, tmp_path / "d")
    assert not reused and dataset.train.q.shape[0] == 2
    assert {name: (tmp_path / "d" / name).read_bytes() for name in arrays} == arrays
    assert (tmp_path / "d" / "dataset.json").read_bytes() == sidecar



def _record_from_another_machine(directory, change):
    """Rewrite the sidecar in ``directory`` as if another machine had recorded it (its test arrays
    hash differently; ``change`` edits the record further) and remove the arrays."""
    record = json.loads((directory / "dataset.json").read_text())
    record["splits"]["test"]["sha256"] = "0" * 64
    change(record)
    (directory / "dataset.json").write_text(json.dumps(record))
    for name in ("train.npz", "test.npz"):
        (directory / name).unlink()
    return record


def test_arrays_generated_again_on_another_machine_keep_the_recorded_fingerprint_within_the_tolerance(tmp_path):
    """A processor whose floating point differs in the last bits gives other hashes: arrays whose end
    states agree within REGENERATION_TOLERANCE are the recorded dataset (same fingerprint, so its
    runs and checkpoints stay valid), and the sidecar notes their own hashes and deviation."""
    from mdann.data import REGENERATION_TOLERANCE, ensure_dataset, load_dataset

    system, config = DoublePendulum(m1=1.0, m2=100.0), DatasetConfig(n_train=2, n_test=2, t_train=0.1, t_test=0.2, dt=0.01)
    original, _ = ensure_dataset(system, config, tmp_path / "d")
    test_hash = original.metadata["splits"]["test"]["sha256"]

    def rounding(record):  # the other machine's end states differ in the 12th digit
        record["splits"]["test"]["end_states"]["q"][1][0][0] *= 1 + 1e-12

    record = _record_from_another_machine(tmp_path / "d", rounding)
    dataset, reused = ensure_dataset(system, config, tmp_path / "d")
    assert not reused
    regenerated = dataset.metadata["splits"]["test"]["regenerated"]
    assert regenerated["sha256"] == test_hash and regenerated["compared"] == "end states"
    assert 0 < regenerated["deviation"] < 1e-11
    assert "regenerated" not in dataset.metadata["splits"]["train"]  # the same bits: nothing to note
    assert dataset.metadata["splits"]["test"]["sha256"] == "0" * 64  # the record is kept, so is its fingerprint
    assert dataset.fingerprint != original.fingerprint and load_dataset(tmp_path / "d").fingerprint == dataset.fingerprint
    assert np.array_equal(dataset.test.q, original.test.q)

    def beyond(record):
        record["splits"]["test"]["end_states"]["v"][0][1][1] += 100 * REGENERATION_TOLERANCE

    (tmp_path / "d" / "dataset.json").write_text(json.dumps(record))  # start again from the other machine's record
    record = _record_from_another_machine(tmp_path / "d", beyond)
    refused = (tmp_path / "d" / "dataset.json").read_bytes()
    with pytest.raises(mdann.DatasetError, match=r"test arrays generated again in .* differ from those its sidecar recorded by 2\.\d+e-05 \(compared: end states"):
        ensure_dataset(system, config, tmp_path / "d")
    assert (tmp_path / "d" / "dataset.json").read_bytes() == refused  # kept as recorded
    assert not (tmp_path / "d" / "test.npz").exists()
    # asked to, the arrays are scored on, and the sidecar says by how much they are beyond the tolerance
    accepted, _ = ensure_dataset(system, config, tmp_path / "d", accept_regenerated=True)
    regenerated = accepted.metadata["splits"]["test"]["regenerated"]
    assert regenerated["beyond_tolerance"] == REGENERATION_TOLERANCE and 1e-5 < regenerated["deviation"] < 1e-4
    assert accepted.metadata["splits"]["test"]["sha256"] == "0" * 64 and np.array_equal(accepted.test.q, original.test.q)
    assert load_dataset(tmp_path / "d").metadata["splits"]["test"]["regenerated"] == regenerated


def test_a_sidecar_without_end_states_is_compared_by_its_summary(tmp_path):
    """Sidecars written before end states were recorded are compared by their summary: the largest
    speed (relative) and the energy drift and residual maxima (absolute)."""
    from mdann.data import ensure_dataset

    system, config = DoublePendulum(m1=1.0, m2=100.0), DatasetConfig(n_train=2, n_test=1, t_train=0.1, t_test=0.2, dt=0.01)
    ensure_dataset(system, config, tmp_path / "d")

    def legacy(record):
        for split in record["splits"].values():
            split.pop("end_states", None)

    _record_from_another_machine(tmp_path / "d", legacy)
    dataset, _ = ensure_dataset(system, config, tmp_path / "d")
    assert dataset.metadata["splits"]["test"]["regenerated"]["compared"].startswith("summary")
    assert dataset.metadata["splits"]["test"]["regenerated"]["deviation"] == 0.0

    def faster(record):
        legacy(record)
        record["summary"]["test"]["max_speed"] *= 1.001

    _record_from_another_machine(tmp_path / "d", faster)
    with pytest.raises(mdann.DatasetError, match=r"differ from those its sidecar recorded by 0\.000999 \(compared: summary"):
        ensure_dataset(system, config, tmp_path / "d")


def test_a_sidecar_records_the_processor_and_its_vector_instruction_sets(tmp_path):
    """The instruction sets decide how XLA's CPU code rounds, so the sidecar says which generated the data."""
    from pathlib import Path

    from mdann.provenance import SIMD_FEATURES

    system, config = DoublePendulum(m1=1.0, m2=100.0), DatasetConfig(n_train=1, n_test=1, t_train=0.1, t_test=0.1, dt=0.01)
    recorded = generate_dataset(system, config).metadata["machine"]
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        assert recorded["simd"] is None
        return
    flags = set(next(line for line in cpuinfo.read_text().splitlines() if line.startswith(("flags", "Features"))).split(":", 1)[1].split())
    assert recorded["simd"] == [feature for feature in SIMD_FEATURES if feature in flags]
    assert recorded["jax_backend"] == "cpu" and recorded["platform"]
