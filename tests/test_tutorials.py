"""Every tutorial runs top to bottom as plain Python and asserts its answers."""

import os
import subprocess
import sys
from pathlib import Path

import jupytext
import pytest

TUTORIALS = sorted((Path(__file__).resolve().parents[1] / "tutorials").glob("[0-9][0-9]_*.py"))


def test_tutorials_exist():
    names = {p.name for p in TUTORIALS}
    assert {"01_modeling.py", "02_linearization.py", "03_discretization.py"} <= names


@pytest.mark.parametrize("path", TUTORIALS, ids=lambda p: p.name)
def test_tutorial_runs(path, tmp_path):
    text = path.read_text()
    assert "# %%" in text and "jupytext" in text  # a percent-format notebook
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]


@pytest.mark.parametrize("path", TUTORIALS[:1], ids=lambda p: p.name)
def test_tutorial_opens_as_notebook(path):
    notebook = jupytext.read(path)
    assert sum(cell.cell_type == "markdown" for cell in notebook.cells) >= 2
    assert sum(cell.cell_type == "code" for cell in notebook.cells) >= 2
