"""The 3-D view: a standalone HTML animation rendered by headless Chromium, and live Meshcat.

Chromium is Debian's ``chromium`` package (``.ci/run`` installs it). Meshcat
picks a free port in these tests (fixed ones collide when two test runs share a machine).
"""

import math
import re
import shutil
import subprocess
import urllib.request

import numpy as np
from matplotlib.image import imread
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from conftest import run_cli
from twabr_drake.reporting.animation import StatePose, floor_tiles, live_visualizer, start_meshcat
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop

# Chromium renders with SwiftShader (software GL): its time goes with the window's
# pixels, so the test takes a quarter of the README screenshot's 1200 x 800.
WINDOW = "600,400"
EARLY, LATE = 1000, 6000  # virtual-time budgets, ms (page load and playback)
# Blue body, rgba (0.15, 0.45, 0.8): lit, its blue still exceeds its red by far more than
# the grey floor's (0.07) or the sky's.
BODY_BLUE_MINUS_RED = 0.25


def screenshot_command(html, png, budget, profile):
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is not installed (apt-get install chromium; .ci/run does it)"
    return [chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--hide-scrollbars",
            f"--window-size={WINDOW}", f"--virtual-time-budget={budget}", f"--screenshot={png}", "--disable-gpu",
            "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", html.as_uri()]


def body_mask(image):
    rgb = image[..., :3]
    return (rgb[..., 2] - rgb[..., 0]) > BODY_BLUE_MINUS_RED


def test_animation_is_standalone_and_the_robot_moves(tmp_path):
    html = tmp_path / "run.html"
    proc = run_cli("simulate", "--controller", "observer", "--ref-x", "1", "--ref-alpha", "1.5708", "--animate",
                   html, check=True)
    assert f"animation: {html}" in proc.stdout
    text = html.read_text()
    assert len(text) > 100_000 and "<script" in text
    # nothing to fetch: no script, style, image or frame from the network
    assert not re.search(r"<(script|img|iframe|link|source)\b[^>]*\b(src|href)\s*=\s*[\"']?(https?:)?//", text, re.I)
    assert not re.search(r"url\(\s*[\"']?https?:", text, re.I)

    shots = {budget: tmp_path / f"shot_{budget}.png" for budget in (EARLY, LATE)}
    procs = [subprocess.Popen(screenshot_command(html, png, budget, tmp_path / f"profile_{budget}"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for budget, png in shots.items()]
    for p in procs:
        assert p.wait(timeout=240) == 0
    early, late = imread(shots[EARLY]), imread(shots[LATE])
    assert early.shape[:2] == (400, 600)
    assert early[..., :3].std() > 0.05  # not blank
    masks = body_mask(early), body_mask(late)
    assert masks[0].sum() > 300 and masks[1].sum() > 300  # the body is drawn in both
    rows, cols = np.nonzero(masks[0] | masks[1])
    region = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    # the robot moved: its pixels differ, by more than a tenth of the body's area
    changed = masks[0][region] != masks[1][region]
    assert changed.sum() > 0.1 * max(masks[0].sum(), masks[1].sum())
    assert np.abs(early[region][..., :3] - late[region][..., :3]).mean() > 0.02


def test_live_meshcat_shows_the_model(params):
    meshcat = start_meshcat()
    simulate_closed_loop(params, LoopOptions("pole"), 0.1, duration=0.2,
                         visualize=live_visualizer(meshcat, params, params.sample_time))
    assert meshcat.HasPath("/drake/twabr/twabr/body") and meshcat.HasPath("/drake/twabr/twabr/wheel_r")
    with urllib.request.urlopen(meshcat.web_url(), timeout=10) as page:
        assert page.status == 200 and b"meshcat" in page.read()


def test_live_meshcat_from_an_estimate(params):
    """As for the robot: no pose output, the view follows the observer's estimate."""
    meshcat = start_meshcat()
    visualize = live_visualizer(meshcat, params, params.sample_time)
    result = simulate_closed_loop(params, LoopOptions("observer"), 0.1, duration=0.2,
                                  visualize=lambda builder, pose, state: visualize(builder, None, state))
    assert "estimated_pose" in [s.get_name() for s in result.loop.system.GetSystems()]
    assert meshcat.HasPath("/drake/twabr/twabr/body")


def test_cli_meshcat_port_is_checked():
    proc = run_cli("simulate", "--meshcat", "--meshcat-port", "80", "--duration", "0.1")
    assert proc.returncode == 2 and "--meshcat-port must be in [1024, 65535]" in proc.stderr


def test_dead_reckoning_follows_an_arc(params):
    """x = v t, alpha = w t is a circle of radius v / w: X = R sin(w t), Y = R (1 - cos(w t))."""
    v, w, T, Ts = 0.5, 1.0, 3.0, params.sample_time
    t = np.arange(0, T + Ts / 2, Ts)
    states = np.zeros((6, t.size))
    states[0], states[1], states[2], states[3] = v * t, v, w * t, w
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, states)))
    pose = builder.AddSystem(StatePose(params, Ts))
    builder.Connect(source.get_output_port(), pose.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(T + Ts / 2)  # past the update at T
    X, Y = pose.get_output_port().Eval(pose.GetMyContextFromRoot(simulator.get_context()))[:2]
    R = v / w
    # chord error per step R (w Ts)^3 / 24, T / Ts steps: about 1e-6 m here
    assert math.hypot(X - R * math.sin(w * T), Y - R * (1 - math.cos(w * T))) < 1e-5


def test_floor_covers_the_path():
    tiles = floor_tiles((0.5, 0.5), 1.1)
    xs = [x for x, _, _, _ in tiles]
    size = tiles[0][2]
    assert min(xs) - size / 2 <= 0.5 - 1.1 and max(xs) + size / 2 >= 0.5 + 1.1
    assert any(dark for *_, dark in tiles) and not all(dark for *_, dark in tiles)
