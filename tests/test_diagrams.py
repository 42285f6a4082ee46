"""The diagram script users copy from: builds, renders, simulates."""

import shutil
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.image import imread

from conftest import REPO


def _run(*args):
    return subprocess.run([sys.executable, str(REPO / "diagrams" / "closed_loop.py"), *args], capture_output=True,
                          text=True, timeout=300, cwd=REPO)


def test_dot_source_has_every_block(tmp_path):
    out = tmp_path / "loop.dot"
    proc = _run("--controller", "observer", "--noise", "--delay", "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    dot = out.read_text()
    # the observer is the loop's "estimator" block (the wiring names blocks by their role)
    for block in ("plant", "controller", "estimator", "torque_limit", "actuation_delay", "sensors", "sensor_noise",
                  "reference"):
        assert f"name={block}" in dot, block
    # the picture is the loop as wired: no loggers, no exported outputs
    assert "VectorLogSink" not in dot and "name=log_" not in dot
    assert "output ports" not in dot
    # it balanced the robot after the 1 m / pi/2 step started from 0.1 rad
    state = np.array(proc.stdout.split("]:")[-1].strip(" []\n").split(), dtype=float)
    assert abs(state[4]) < 0.02 and abs(state[0] - 1) < 0.05


@pytest.mark.parametrize("suffix, magic", [(".svg", b"<?xml"), (".png", b"\x89PNG")])
def test_rendered_image(tmp_path, suffix, magic):
    out = tmp_path / f"loop{suffix}"
    proc = _run("--controller", "mpc", "--output", str(out))
    if shutil.which("dot") is None:  # no Graphviz: a clear error, not a crash deep inside
        assert proc.returncode != 0 and "Graphviz's 'dot' is not installed" in proc.stderr
    else:
        assert proc.returncode == 0, proc.stderr
        assert out.read_bytes()[:len(magic)] == magic and out.stat().st_size > 5000


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz's dot renders the PNG")
@pytest.mark.parametrize("controller", ["observer", "mpc"])
def test_png_is_readable_at_1600_px(tmp_path, controller):
    """Issue 22: the old picture was 3,628 px wide (a left-to-right chain of nested
    diagrams with a logger per signal). The PNG is at most 1600 px wide, and not
    shrunk to get there: its text keeps Graphviz's 14 pt at 96 dpi, about 19 px a line,
    so the image is at least as tall as the seven blocks' title lines."""
    out = tmp_path / "loop.png"
    proc = _run("--controller", controller, "--noise", "--delay", "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    height, width = imread(out).shape[:2]
    assert 400 < width <= 1600
    assert height > 7 * 2 * 19


def test_bad_output_name(tmp_path):
    proc = _run("--output", str(tmp_path / "loop.jpeg"))
    assert proc.returncode != 0 and "diagram file must end in one of" in proc.stderr
