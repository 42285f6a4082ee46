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
    figures = tmp_path / "figures"
    # one hash seed: sympy's term order (and so the time of its factor/solve) follows it; a run that
    # took 600 s once in a suite is then the same run everywhere
    env = dict(os.environ, MPLBACKEND="Agg", TWABR_FIGURES_DIR=str(figures), PYTHONHASHSEED="0")
    proc = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    # headless, every figure is saved as <tutorial>_<name>.png instead of being discarded
    saved = sorted(p.name for p in figures.glob("*.png")) if figures.exists() else []
    assert len(saved) == text.count("show(") - text.count("def show("), saved
    assert all(name.startswith(path.stem + "_") for name in saved)
    # and each tutorial ends with a "try it" cell
    last_markdown = text[text.rindex("# %% [markdown]"):]
    assert "## Try it" in last_markdown and "# %%\n" in last_markdown


@pytest.mark.parametrize("path", TUTORIALS[:1], ids=lambda p: p.name)
def test_tutorial_opens_as_notebook(path):
    notebook = jupytext.read(path)
    assert sum(cell.cell_type == "markdown" for cell in notebook.cells) >= 2
    assert sum(cell.cell_type == "code" for cell in notebook.cells) >= 2
