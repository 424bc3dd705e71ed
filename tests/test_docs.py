"""The documentation site builds with `mkdocs build --strict` (every API page from the docstrings, the
command-line page from argparse), and the tutorial notebook runs from top to bottom."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs", reason="the docs need `pip install 'mdann[docs]'` (make test installs it)")
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]


def test_the_site_builds_strictly_with_the_command_line_help(tmp_path):
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    cli_page = (site / "cli" / "index.html").read_text()
    assert "--velocities" in cli_page and "usage: mdann import" in cli_page  # argparse's help, put in by the hook
    api_page = (site / "api" / "index.html").read_text()
    assert "load_system" in api_page and "initial_tolerance" in api_page  # docstrings rendered
    assert (site / "tutorial" / "index.html").exists()


def test_the_tutorial_notebook_runs(tmp_path):
    """Executed in a scratch directory (it writes a system file, a dataset and a run there)."""
    shutil.copy(ROOT / "docs" / "tutorial.ipynb", tmp_path)
    notebook = nbformat.read(tmp_path / "tutorial.ipynb", as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code")  # kept without outputs
    nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "\n".join(output.get("text", "") for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs)
    drifts = [float(x) for x in re.findall(r"'(?:train|test)': '([0-9.e+-]+)'", text)]
    assert len(drifts) == 2 and max(drifts) < 1e-8  # the simulated ground truth conserves energy
    assert re.search(r"final loss [0-9.e+-]+", text)
    learned = float(re.search(r"^MSE_q ([0-9.e+-]+) m², MSE_E", text, re.MULTILINE).group(1))
    at_rest = float(re.search(r"nothing moves: MSE_q ([0-9.e+-]+)", text).group(1))
    assert learned < at_rest / 5  # the trained model predicts the motion, far better than no motion
    images = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs if "image/png" in o.get("data", {})]
    assert len(images) == 1
    assert (tmp_path / "runs" / "cart-pendulum-clnn" / "checkpoint.eqx").exists()
