"""The suite runs in float64 with the persistent compilation cache, as the CLI does
(mdann itself never changes JAX's settings on import). Small datasets are shared between tests."""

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
