"""The 3-D view: a standalone HTML animation rendered by headless Chromium, and live Meshcat.

Chromium is Debian's ``chromium`` package (``.ci/run`` installs it). Meshcat
picks a free port in these tests (fixed ones collide when two test runs share a machine).
"""

import itertools
import math
import re
import shutil
import subprocess
import urllib.request

import numpy as np
import pytest
from matplotlib.image import imread
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from conftest import run_cli
from twabr_drake.model.params import load_params
from twabr_drake.reporting.animation import (CAMERA_FOV, MAP_PX, StatePose, floor_tiles, frame_run, live_visualizer,
                                            map_svg, path_ribbon, reference_marker, robot_extent, start_meshcat)
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop

# Chromium renders with SwiftShader (software GL): its time goes with the window's
# pixels, so the test takes a quarter of the README screenshot's 1200 x 800.
WINDOW = "600,400"
EARLY, LATE = 1000, 6000  # virtual-time budgets, ms (page load and playback)
# Blue body, rgba (0.15, 0.45, 0.8): lit, its blue still exceeds its red by far more than
# the grey floor's (0.07) or the sky's.
BODY_BLUE_MINUS_RED = 0.25


def screenshot_command(html, png, budget, profile, at=None):
    """Chromium's screenshot of ``html`` after ``budget`` ms of virtual time; ``at``: of the run's
    time ``at`` s (``run.html#t=AT``: paused there), so the picture does not follow the renderer's
    speed (a busy machine's playback got less far in the same budget)."""
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is not installed (apt-get install chromium; .ci/run does it)"
    return [chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--hide-scrollbars",
            f"--window-size={WINDOW}", f"--virtual-time-budget={budget}", f"--screenshot={png}", "--disable-gpu",
            "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", html.as_uri() + ("" if at is None else f"#t={at}")]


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
    procs = [subprocess.Popen(screenshot_command(html, png, budget, tmp_path / f"profile_{budget}",
                                                 at=0.0 if budget == EARLY else 10.0),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for budget, png in shots.items()]
    for p in procs:
        assert p.wait(timeout=240) == 0
    early, late = imread(shots[EARLY]), imread(shots[LATE])
    assert early.shape[:2] == (400, 600)
    assert early[..., :3].std() > 0.05  # not blank
    masks = body_mask(early), body_mask(late)
    assert masks[0].sum() > 300 and masks[1].sum() > 300  # the body is drawn in both
    # the robot moved over the floor. The BalanceBug's 1 m is over three of its sizes, so the
    # camera follows it (issue 22: it stays large in the frame) and the floor slides under it:
    # the picture below the legend changes, and the body turned (its pixels differ)
    scene = (slice(early.shape[0] // 4, None), slice(None))  # the shots are of t = 0 and 10 s (#t=)
    assert np.abs(early[scene][..., :3] - late[scene][..., :3]).mean() > 0.02
    assert (masks[0] != masks[1]).sum() > 0.03 * max(masks[0].sum(), masks[1].sum())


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


# ---------------------------------------------------------------- framing by the robot's size (issue 22)

# Two robots unlike the BalanceBug, as their owners would write them: a body box
# (depth, width, height, m) of mass M gives Jxx, Jyy, Jzz = M (w^2 + h^2, d^2 + h^2, d^2 + w^2) / 12.
ROBOTS = {
    # hoverboard-sized: an 18 kg body 0.8 m tall on 6.5" hub-motor wheels, 15 N m each
    "heavy": dict(M=18.0, box=(0.2, 0.4, 0.8), m=1.5, r=0.0825, b=0.25, l=0.45, gamma=1.0, Jra=0.0,
                  c=0.01, torque_limit=15.0),
    # geared mini: a 0.3 kg body 8 cm tall on 40 mm wheels behind 30:1 gears
    "light": dict(M=0.3, box=(0.03, 0.06, 0.08), m=0.01, r=0.02, b=0.045, l=0.045, gamma=30.0, Jra=1e-8,
                  c=0.0005, torque_limit=0.15),
}
ROBOT_HEIGHT = {name: spec["r"] + spec["l"] + spec["box"][2] / 2 for name, spec in ROBOTS.items()}  # m, floor to top
# The robot's share of the frame's height, as the issue asks: reasonable, neither a speck nor cut off
MIN_HEIGHT_SHARE, MAX_HEIGHT_SHARE = 0.10, 0.90
TYRE_DARK = 0.25  # the tyres are rgba 0.12 grey; the floor's darkest tile, lit, stays above 0.4


def robot_file(path, name):
    s = ROBOTS[name]
    d, w, h = s["box"]
    M, m, r = s["M"], s["m"], s["r"]
    values = dict(M=M, m=m, r=r, b=s["b"], l=s["l"], g=9.81, Jxx=M * (w**2 + h**2) / 12,
                  Jyy=M * (d**2 + h**2) / 12, Jzz=M * (d**2 + w**2) / 12, Jwa=m * r**2 / 2, Jwd=m * r**2 / 4,
                  Jra=s["Jra"], Jrd=0.0, gamma=s["gamma"], c_r=s["c"], c_l=s["c"], torque_limit=s["torque_limit"],
                  sample_time=0.01)
    path.write_text("".join(f"{key}: {value!r}\n" for key, value in values.items()))
    return path


def robot_mask(image):
    """The robot's pixels: the blue body, and the dark tyres near it (not the legend's black text)."""
    body = body_mask(image)
    rows, cols = np.nonzero(body)
    tyres = np.all(image[..., :3] < TYRE_DARK, axis=-1)
    near = np.zeros_like(body)
    pad = max(rows.max() - rows.min(), cols.max() - cols.min()) // 2
    # the tyres are below the body's top (the legend's text, top left, may be above it)
    near[rows.min():rows.max() + pad + 1, max(cols.min() - pad, 0):cols.max() + pad + 1] = True
    return body | (tyres & near)


def test_robot_extent_is_read_from_the_robot_file(tmp_path):
    for name, spec in ROBOTS.items():
        extent = robot_extent(load_params(robot_file(tmp_path / f"{name}.yaml", name)))
        tyre = min(spec["r"] / 2, spec["b"] / 2)
        assert np.allclose(extent, [max(spec["box"][0], 2 * spec["r"]), 2 * spec["b"] + tyre, ROBOT_HEIGHT[name]])


@pytest.mark.parametrize("name, follow", [("heavy", False), ("light", True)])
def test_the_camera_sees_the_whole_robot_at_every_sample(tmp_path, name, follow):
    """Pinhole geometry, independent of the code's sphere: every corner of the robot's
    bounding box, at every sample of a 1 m drive with a quarter turn, lies within the
    camera's half field of view of its line of sight (in the follow mode, relative to
    the robot, since the scene moves under the camera)."""
    params = load_params(robot_file(tmp_path / f"{name}.yaml", name))
    s = np.linspace(0, 1, 200)
    X_, Y_, alpha = s, 0.3 * s**2, np.pi / 2 * s
    framing = frame_run(X_, Y_, params)
    assert framing.follow is follow
    depth, width, height = robot_extent(params)
    sight = (framing.target - framing.camera) / np.linalg.norm(framing.target - framing.camera)
    worst = 0.0
    for x, y, a in zip(X_, Y_, alpha):
        origin = np.zeros(2) if follow else np.array([x, y])
        c, s_ = np.cos(a), np.sin(a)
        for dx, dy, z in itertools.product((-depth / 2, depth / 2), (-width / 2, width / 2), (0.0, height)):
            corner = np.array([*(origin + [c * dx - s_ * dy, s_ * dx + c * dy]), z])
            ray = (corner - framing.camera) / np.linalg.norm(corner - framing.camera)
            worst = max(worst, math.degrees(math.acos(np.clip(ray @ sight, -1, 1))))
    assert worst < CAMERA_FOV / 2
    # and the robot is not a speck: its height spans at least a tenth of the field of view
    robot_angle = 2 * math.degrees(math.atan(height / 2 / framing.distance))
    assert robot_angle > MIN_HEIGHT_SHARE * CAMERA_FOV


def test_reference_marker_closed_form():
    pose = np.zeros((6, 3))
    pose[0, -1], pose[1, -1], pose[2, -1] = 2.0, 1.0, np.pi / 2  # at (2, 1), heading +Y
    state = np.zeros((6, 3))
    state[0, -1] = 0.75  # x = 0.75 m of x_r = 1 m: 0.25 m to go along +Y
    X_r, Y_r, alpha_r = reference_marker(np.arange(3), pose, state, (1.0, 0.5))
    assert (X_r, Y_r, alpha_r) == pytest.approx((2.0, 1.25, 0.5))


def test_path_ribbon_has_the_width_asked():
    X_, Y_ = np.linspace(0, 1, 50), np.zeros(50)
    vertices, faces = path_ribbon(X_, Y_, 0.02, 0.001)
    assert np.allclose(np.ptp(vertices[1]), 0.02) and np.allclose(vertices[2], 0.001)
    assert faces.shape[0] == 3 and faces.max() < vertices.shape[1]
    assert path_ribbon(np.zeros(5), np.zeros(5), 0.02, 0.001) is None  # turning on the spot: no path


def test_heavy_and_light_robots_fill_the_frame(tmp_path):
    """Issue 22: the hoverboard's body left the frame, the mini robot was a speck.
    Screenshots of both robots' animations (1 m and a quarter turn) early and at the
    end: the robot's pixels span 10-90 % of the frame's height and stay inside it;
    the time in the corner changes; the path driven and the reference are drawn."""
    shots, procs = {}, []
    for name in ROBOTS:
        html = tmp_path / f"{name}.html"
        run_cli("simulate", "--params", robot_file(tmp_path / f"{name}.yaml", name), "--controller", "lqr",
                "--ref-x", "1", "--ref-alpha", "1.5708", "--duration", "8", "--animate", html, check=True)
        text = html.read_text()
        assert 'id="twabr-time"' in text and "of 8.00 s" in text and "x_r = 1 m, alpha_r = 90 deg" in text
        # the light robot's path is over three of its sizes: the camera follows it, and a map shows the path
        assert ('id="twabr-map"' in text) is (name == "light")
        for budget in (EARLY, LATE):
            shots[name, budget] = tmp_path / f"{name}_{budget}.png"
            procs.append(subprocess.Popen(screenshot_command(html, shots[name, budget], budget,
                                                             tmp_path / f"profile_{name}_{budget}",
                                                             at=0.0 if budget == EARLY else 8.0),
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    for p in procs:
        assert p.wait(timeout=240) == 0
    for name in ROBOTS:
        early, late = imread(shots[name, EARLY]), imread(shots[name, LATE])
        height, width = early.shape[:2]
        for image in (early, late):
            rows, cols = np.nonzero(robot_mask(image))
            assert rows.size > 300, name
            share = (rows.max() - rows.min() + 1) / height
            print(f"{name} robot: {share:.0%} of the frame's height, rows {rows.min()}-{rows.max()} of {height}")
            assert MIN_HEIGHT_SHARE <= share <= MAX_HEIGHT_SHARE, (name, share)
            # fully inside: no robot pixel on the frame's border
            assert rows.min() > 0 and rows.max() < height - 1 and cols.min() > 0 and cols.max() < width - 1, name
        # the time in the top left corner moved on (the legend's first line)
        corner = (slice(0, height // 12), slice(0, width // 3))
        assert np.abs(early[corner][..., :3] - late[corner][..., :3]).max() > 0.3, name
        rgb = late[..., :3]
        path = (rgb[..., 0] - rgb[..., 1] > 0.45) & (rgb[..., 0] - rgb[..., 2] > 0.55)  # orange-red (0.85, 0.25, 0.1)
        reference = (rgb[..., 1] - rgb[..., 0] > 0.25) & (rgb[..., 1] - rgb[..., 2] > 0.2)  # green (0.1, 0.7, 0.25)
        assert path.sum() > 100 and reference.sum() > 100, (name, path.sum(), reference.sum())
        if name == "light":  # the map, bottom left: the whole path, and the robot's dot moved along it
            corner = (slice(height - 150, height), slice(0, 130))
            assert path[corner].sum() > 50
            assert np.abs(early[corner][..., :3] - late[corner][..., :3]).max() > 0.5


def test_map_keeps_the_floor_square():
    """An L: 1 m along X, then 0.5 m along Y. On the map the legs keep that 2:1 ratio
    (one scale for both axes), Y points up, and every point is inside the map."""
    t = np.arange(151.0)
    X_ = np.concatenate([np.linspace(0, 1, 101), np.ones(50)])
    Y_ = np.concatenate([np.zeros(101), np.linspace(0, 0.5, 51)[1:]])
    svg, script = map_svg(t, X_, Y_)
    points = np.array([p.split(",") for p in re.search(r'points="([^"]+)"', svg).group(1).split()], dtype=float)
    assert points.min() >= 0 and points.max() <= MAP_PX
    start, corner, end = points[0], points[100], points[-1]
    assert np.linalg.norm(corner - start) == pytest.approx(2 * np.linalg.norm(end - corner), rel=0.01)
    assert end[1] < corner[1]  # +Y is up the page
    assert "moveDot" in script and script.count(",") > 3 * 100
