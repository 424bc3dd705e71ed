"""The suite runs in float64 with the persistent compilation cache, as the CLI does
(mdann itself never changes JAX's settings on import). Small datasets are shared between tests."""

import json

import numpy as np
import pytest

from mdann import runtime

runtime.configure()


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory):
    """Small double- and coupled-pendulum datasets on disk: 4 train trajectories of 0.2 s, 3 test of 0.5 s."""
    from mdann.data import DatasetConfig, generate_dataset, load_dataset, save_dataset
    from mdann.systems import CoupledPendulum, DoublePendulum

    config = DatasetConfig(n_train=4, n_test=3, t_train=0.2, t_test=0.5, dt=0.01)
    paths = {}
    for name, system in (("double", DoublePendulum(m1=1.0, m2=100.0)), ("coupled", CoupledPendulum())):
        directory = tmp_path_factory.mktemp(name)
        save_dataset(generate_dataset(system, config), directory)
        paths[name] = directory
    return {name: (path, load_dataset(path)) for name, path in paths.items()}


@pytest.fixture
def write_metrics():
    """A writer of a run directory's ``metrics.json`` with given per-trajectory errors, as ``mdann evaluate``
    leaves it, for the report's collection of paired comparisons."""

    def _write_metrics(run, mse_e: list[float], mse_q: list[float] | None = None, file: str = "metrics.json") -> list[float]:
        """A run directory evaluated with these per-trajectory errors (``mse_q`` defaults to ``mse_e``),
        by the protocol's evaluation or, with ``file``, another one (``metrics_tight.json``)."""
        mse_q = mse_e if mse_q is None else mse_q
        run.mkdir(parents=True, exist_ok=True)

        def stat(errors):
            return {"mean": float(np.mean(errors)), "std": float(np.std(errors))}

        metrics = {"model": "mdann", "system": "double-pendulum", "integrator": "dopri5", "n_trajectories": len(mse_e),
                   "mse_q": stat(mse_q), "mse_e": stat(mse_e), "mse_q_5s": stat(mse_q), "mse_e_5s": stat(mse_e),
                   "max_constraint_violation": 0.0, "fallback_rollouts": 0, "failed_rollouts": 0,
                   "per_trajectory": {"mse_q": mse_q, "mse_e": mse_e}}
        run.joinpath(file).write_text(json.dumps(metrics))
        return mse_e

    return _write_metrics
