"""The package as a user installs it: a wheel built from the source tree into a fresh virtual
environment, its metadata, ``mdann --version``, ``python -m mdann``, and help without JAX."""

import re
import subprocess
import sys
import venv
from pathlib import Path

import pytest

import mdann
from mdann import catalog

ROOT = Path(__file__).resolve().parents[1]


def test_the_catalog_names_what_the_registries_hold():
    from mdann.models import MODELS
    from mdann.simulate import SOLVERS
    from mdann.systems import SYSTEMS

    assert tuple(SYSTEMS) == catalog.SYSTEM_NAMES
    assert tuple(MODELS) == catalog.MODEL_NAMES
    assert tuple(SOLVERS) == catalog.SOLVER_NAMES
    with pytest.raises(RuntimeError, match="mdann.catalog lists models"):
        catalog.require_same_names("models", [*MODELS, "extra"], catalog.MODEL_NAMES)


def test_the_public_api_is_reachable_from_the_package_face():
    for name in mdann.__all__:
        assert getattr(mdann, name) is not None
    assert set(mdann.__all__) <= set(dir(mdann))
    with pytest.raises(AttributeError, match="no attribute 'Nonexistent'"):
        mdann.Nonexistent  # noqa: B018


def test_a_function_named_like_its_module_stays_the_function():
    """``mdann.simulate`` is the function, also after something imported the module ``mdann.simulate``."""
    code = "import mdann.simulate, mdann, inspect; print(inspect.isfunction(mdann.simulate), mdann.simulate.__module__)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["True", "mdann.simulate"]


def test_help_and_version_do_not_import_jax():
    code = (
        "import sys, contextlib, io\n"
        "from mdann.cli import main\n"
        "for arguments in (['--help'], ['train', '--help'], ['reproduce', '--help'], ['--version']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try: main(arguments)\n"
        "        except SystemExit as stop: assert stop.code == 0, arguments\n"
        "print(sorted(m for m in ('jax', 'equinox', 'diffrax', 'optax', 'numpy', 'matplotlib') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_the_citation_file_states_the_package_version():
    citation = (ROOT / "CITATION.cff").read_text()
    assert re.search(r'^version: "([^"]+)"$', citation, re.MULTILINE).group(1) == mdann.__version__
    assert 'doi: "10.1002/msd2.12102"' in citation


def test_a_wheel_builds_without_warnings_and_installs_into_a_fresh_environment(tmp_path):
    """pip builds the wheel in its own isolated environment, with the setuptools that pyproject.toml
    asks for; the wheel is then installed without its dependencies into a new virtual environment,
    where the command line must answer --version and --help (neither needs JAX)."""
    wheels = tmp_path / "wheels"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--disable-pip-version-check", "-v", "-w", str(wheels), str(ROOT)],
        capture_output=True, text=True,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    log = build.stdout + build.stderr
    assert "SetuptoolsDeprecationWarning" not in log and "License classifiers are deprecated" not in log
    (wheel,) = wheels.glob("mdann-*.whl")
    assert wheel.name == f"mdann-{mdann.__version__}-py3-none-any.whl"

    environment = tmp_path / "venv"
    venv.create(environment, with_pip=True)
    python = environment / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--disable-pip-version-check", str(wheel)], check=True)

    version = subprocess.run([str(environment / "bin" / "mdann"), "--version"], capture_output=True, text=True, check=True)
    assert version.stdout.strip() == f"mdann {mdann.__version__}"
    helped = subprocess.run([str(python), "-m", "mdann", "--help"], capture_output=True, text=True, check=True)
    assert "usage: mdann" in helped.stdout and "reproduce" in helped.stdout
    installed = subprocess.run(
        [str(python), "-c", "import importlib.metadata as m, mdann, pathlib; d = m.distribution('mdann');"
         "print(d.metadata['License-Expression']); print((pathlib.Path(mdann.__file__).parent / 'py.typed').exists());"
         "print(any(f.name == 'LICENSE' for f in d.files))"],
        capture_output=True, text=True, check=True,
    )
    assert installed.stdout.split() == ["MIT", "True", "True"]
