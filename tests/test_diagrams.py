"""The diagram script users copy from: builds, renders, simulates."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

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
                  "reference", "log_state"):
        assert f"name={block}" in dot, block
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


def test_bad_output_name(tmp_path):
    proc = _run("--output", str(tmp_path / "loop.jpeg"))
    assert proc.returncode != 0 and "diagram file must end in one of" in proc.stderr
