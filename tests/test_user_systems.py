"""Systems from users' own files (`mdann simulate FILE.py:FACTORY`): the slider-crank example against
an independent reduced-coordinate formulation, the CLI from simulation to prediction, and the
one-line refusals of files mdann cannot use."""

import json
import shutil
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mdann
from mdann.cli import main
from mdann.data import load_dataset
from mdann.errors import ConfigurationError
from mdann.systems import load_system, system_from_record

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "slider_crank.py"
PARAMETERS = {"crank": 0.4, "rod": 1.0, "crank_mass": 1.5, "slider_mass": 3.0, "stiffness": 30.0, "g": 9.81}


def run(capsys, *arguments):
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def reduced_positions(angle, p=PARAMETERS):
    """Crank pin and slider as functions of the crank angle, written out for this test."""
    pin_x, pin_y = p["crank"] * jnp.cos(angle), p["crank"] * jnp.sin(angle)
    slider_x = pin_x + jnp.sqrt(p["rod"] ** 2 - pin_y**2)
    return jnp.array([[pin_x, pin_y], [slider_x, 0.0]])


def reduced_rhs(t, state, args):
    """Lagrange's equation in the crank angle θ alone: m(θ) θ̈ + ½ m'(θ) θ̇² + V'(θ) = 0, with
    m(θ) = Σ mᵢ |∂xᵢ/∂θ|² — one coordinate, no constraints, no multipliers."""
    p = PARAMETERS
    masses = jnp.array([p["crank_mass"], p["slider_mass"]])
    angle, rate = state

    def generalized_mass(a):
        return jnp.sum(masses[:, None] * jax.jacfwd(reduced_positions)(a) ** 2)

    def potential(a):
        x = reduced_positions(a)
        return p["crank_mass"] * p["g"] * x[0, 1] + 0.5 * p["stiffness"] * (x[1, 0] - p["rod"]) ** 2

    acceleration = -(0.5 * jax.grad(generalized_mass)(angle) * rate**2 + jax.grad(potential)(angle)) / generalized_mass(angle)
    return jnp.stack([rate, acceleration])


def test_the_slider_crank_matches_its_reduced_coordinate_dynamics():
    """mdann's Cartesian DAE (three constraints closing one loop, multipliers from the KKT system)
    against the one-coordinate Lagrangian: the same positions over 3 s to 1e-8, energy conserved."""
    system = load_system(f"{EXAMPLE}:slider_crank", PARAMETERS)
    ts = np.linspace(0.0, 3.0, 301)
    for angle, rate in ((0.3, 2.0), (-2.5, -4.0)):
        q0, v0 = jax.jvp(reduced_positions, (jnp.asarray(angle),), (jnp.asarray(rate),))
        solution = mdann.simulate(system, q0, v0, ts)
        reference = diffrax.diffeqsolve(
            diffrax.ODETerm(reduced_rhs), diffrax.Dopri8(), 0.0, 3.0, 1e-3, jnp.array([angle, rate]),
            saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-12), max_steps=100_000,
        )
        expected = jax.vmap(reduced_positions)(reference.ys[:, 0])
        np.testing.assert_allclose(solution.q, expected, rtol=0, atol=1e-8)
        energy = system.energy(solution.q, solution.v)
        assert np.ptp(energy) < 1e-8 * abs(energy[0]) + 1e-9
        assert np.ptp(expected[:, 1, 0]) > 0.3  # the slider moved


def test_a_record_rebuilds_the_system_and_a_changed_file_is_refused(tmp_path):
    copy = tmp_path / "crank.py"
    shutil.copy(EXAMPLE, copy)
    system = load_system(f"{copy}:slider_crank", {"stiffness": "40"})
    record = json.loads(json.dumps(system.record()))
    assert record["name"] == "crank.py:slider_crank" and record["file"] == str(copy.resolve())
    assert record["parameters"] == {"crank": 0.5, "rod": 1.2, "crank_mass": 1.0, "slider_mass": 2.0, "stiffness": 40.0, "g": 9.81}
    assert system_from_record(record).record() == record
    copy.write_text(copy.read_text() + "\n# edited\n")
    with pytest.raises(ConfigurationError, match="has changed since it was recorded"):
        system_from_record(record)


def test_own_system_through_the_command_line(tmp_path, capsys):
    """simulate → train → evaluate → export → predict on the example, every command on the file's system."""
    data, run_dir, model = tmp_path / "data", tmp_path / "run", tmp_path / "model.eqx"
    code, stdout, _ = run(capsys, "simulate", f"{EXAMPLE}:slider_crank", "--out", str(data), "--param", "stiffness=40",
                          "--n-train", "3", "--n-test", "2", "--t-train", "0.2", "--t-test", "0.3")
    assert code == 0 and "slider_crank.py:slider_crank (crank=0.5" in stdout
    sidecar = json.loads((data / "dataset.json").read_text())
    assert sidecar["system"]["file"] == str(EXAMPLE) and sidecar["system"]["parameters"]["stiffness"] == 40.0
    code, stdout, _ = run(capsys, "train", "clnn", "--data", str(data), "--out", str(run_dir), "--steps", "3", "--batch", "4",
                          "--option", "width=8")
    assert code == 0 and "clnn on slider_crank.py:slider_crank" in stdout
    code, stdout, _ = run(capsys, "evaluate", str(run_dir), "--data", str(data))
    assert code == 0 and "MSE_q" in stdout
    assert run(capsys, "export", str(run_dir), "--out", str(model))[0] == 0
    code, stdout, _ = run(capsys, "predict", str(model), "--q0", "0.5,0,1.7,0", "--v0", "0,1,0,0", "--t-end", "0.1")
    assert code == 0 and "clnn on slider_crank.py:slider_crank: 11 samples" in stdout


FULL_MASS_PENDULUM = """
import jax, jax.numpy as jnp, mdann

def pendulum(mass: float = 2.0):
    def initial_state(key):
        angle = jax.random.uniform(key, (), jnp.result_type(float), -1.0, 1.0)
        return jax.jvp(lambda a: jnp.stack([jnp.sin(a), -jnp.cos(a)])[None], (angle,), (jnp.ones_like(angle),))
    return mdann.systems.CustomSystem(mass=mass * jnp.eye(2), dim=2, potential=lambda q: mass * 9.81 * q[0, 1],
                                      constraints=lambda q, t: jnp.stack([q[0] @ q[0] - 1.0]), initial_state=initial_state)
"""


def test_a_system_with_a_full_mass_matrix_counts_its_bodies(tmp_path, capsys):
    """A full (bodies·dim)² mass matrix is one body of two coordinates here, not two bodies: the dataset's
    arrays, the memory estimate and prediction all take the body count from the matrix and dim."""
    (tmp_path / "pendulum.py").write_text(FULL_MASS_PENDULUM)
    data = tmp_path / "data"
    code, stdout, stderr = run(capsys, "simulate", f"{tmp_path / 'pendulum.py'}:pendulum", "--out", str(data),
                               "--n-train", "2", "--n-test", "1", "--t-train", "0.2", "--t-test", "0.2")
    assert code == 0, stderr
    dataset = load_dataset(data)
    assert dataset.train.q.shape == (2, 21, 1, 2)
    energy = dataset.test.energy[0]
    assert np.ptp(energy) < 1e-9 * abs(energy).max()


BAD_FILES = {
    "syntax": ("def slider_crank(:\n", "cannot be imported: SyntaxError"),
    "raises": ("def slider_crank():\n    raise ValueError('no crank')\n", "slider_crank raised ValueError: no crank"),
    "wrong type": ("def slider_crank():\n    return 3\n", "returned int; it must return an mdann.systems.CustomSystem"),
    "mass": (
        "import mdann\ndef slider_crank():\n    return mdann.systems.CustomSystem(mass=[1.0, -2.0], dim=2, "
        "potential=lambda q: 0.0, initial_state=lambda k: (None, None))\n",
        "masses must be positive and finite",
    ),
    "potential shape": (
        "import jax.numpy as jnp, mdann\ndef slider_crank():\n    return mdann.systems.CustomSystem(mass=[1.0], dim=2, "
        "potential=lambda q: q[0], initial_state=lambda k: (jnp.ones((1, 2)), jnp.zeros((1, 2))))\n",
        "potential returned shape (2,)",
    ),
    "sampler shape": (
        "import jax.numpy as jnp, mdann\ndef slider_crank():\n    return mdann.systems.CustomSystem(mass=[1.0], dim=2, "
        "potential=lambda q: q[0, 1], initial_state=lambda k: (jnp.ones((2, 2)), jnp.zeros((2, 2))))\n",
        "the initial-state sampler must return (q, v), each of shape (1, 2)",
    ),
    "unreachable constraints": (
        "import jax.numpy as jnp, mdann\ndef slider_crank():\n    return mdann.systems.CustomSystem(mass=[1.0], dim=2, "
        "potential=lambda q: q[0, 1], constraints=lambda q, t: jnp.stack([q[0] @ q[0] + 1.0]), "
        "initial_state=lambda k: (jnp.ones((1, 2)), jnp.zeros((1, 2))))\n",
        "could not project",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_system_files_get_one_line_errors(case, tmp_path, capsys):
    source, message = BAD_FILES[case]
    path = tmp_path / f"{case.replace(' ', '_')}.py"
    path.write_text(source)
    code, _, stderr = run(capsys, "simulate", f"{path}:slider_crank", "--out", str(tmp_path / "out"), "--n-train", "1", "--n-test", "1")
    assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert not (tmp_path / "out").exists()


def test_bad_references_get_one_line_errors(tmp_path, capsys):
    for reference, message in (
        (f"{tmp_path}/absent.py:factory", "no system file at"),
        (f"{EXAMPLE}:four_bar", "defines no function 'four_bar'"),
        ("slider-crank", "or your own as FILE.py:FACTORY"),
    ):
        code, _, stderr = run(capsys, "simulate", reference, "--out", str(tmp_path / "out"))
        assert code == 2 and message in stderr, stderr
    code, _, stderr = run(capsys, "simulate", f"{EXAMPLE}:slider_crank", "--out", str(tmp_path / "out"), "--param", "crank=2")
    assert code == 2 and "the rod must be longer than the crank" in stderr
    code, _, stderr = run(capsys, "simulate", f"{EXAMPLE}:slider_crank", "--out", str(tmp_path / "out"), "--param", "teeth=3")
    assert code == 2 and "unknown parameter 'teeth'" in stderr
