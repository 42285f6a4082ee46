"""See the robot move: the 3-D model in Drake's Meshcat, live or as a standalone HTML file.

The model is :func:`twabr_drake.model.urdf.robot_urdf` in a kinematic
``MultibodyPlant`` (never simulated: it only places the geometry), driven by a
``pose`` signal [X, Y, alpha, theta, beta_r, beta_l] such as the plants' pose
output. :func:`write_animation` replays a run's logged poses into a Meshcat
recording and saves ``Meshcat.StaticHtml()``: one self-contained file (three.js
and the scene inlined) that plays the motion in real time in any browser, with
no server and no network. :func:`live_visualizer` puts the same model into a
closed-loop diagram for a live view.
"""

from __future__ import annotations

import dataclasses
import html
import math
from pathlib import Path

import numpy as np
from pydrake.geometry import (Box, Cylinder, Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba,
                              SceneGraph)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from twabr_drake.errors import InputError
from twabr_drake.io_paths import atomic_path
from twabr_drake.model.multibody import lab_positions
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, NUM_STATES, POSE_NAMES, THETA, X, wheel_angles
from twabr_drake.model.urdf import body_box, robot_urdf, wheel_width

# The floor's checkerboard: at most this many tiles along its longer side, each
# at least MIN_TILE (m); it reaches FLOOR_MARGIN (m, at least FLOOR_MARGIN_SIZES
# robot sizes) beyond the path.
MAX_TILES = 16
MIN_TILE = 0.1
FLOOR_MARGIN = 0.6
FLOOR_MARGIN_SIZES = 3.0
LIVE_FLOOR_HALF_SIZE = 2.0  # m, the floor of a live view (the path is not known yet)
FLOOR_THICKNESS = 0.002  # m
LIGHT_TILE, DARK_TILE = np.array([0.93, 0.93, 0.9, 1]), np.array([0.55, 0.58, 0.62, 1])  # RGBA
PUBLISH_PERIOD = 1 / 32  # s, frames of a live view
# Camera: behind and to the right of the target, looking down at it (about 31 deg).
CAMERA_DIRECTION = np.array([-1.0, -1.3, 0.9])
# Meshcat's perspective camera: vertical field of view (deg); a sphere of radius R
# fills the frame's height from R / sin(FOV / 2) away (a landscape window: the
# height is the narrower angle).
CAMERA_FOV = 75.0
NEAR_SIZES, FAR_SIZES = 0.05, 200.0  # clipping planes, in robot sizes
FRAME_MARGIN = 1.1  # the framed sphere's radius is this much over what it must hold
# Framing: the whole path and the robot at every sample, if that sphere is at most
# FOLLOW_RATIO times the robot's own (the robot then fills at least about a fifth
# of the frame's height); beyond, the camera follows the robot at that ratio
# (the scene moves under it) and the path shows as it passes.
FOLLOW_RATIO = 3.0
# Overlays (colours chosen away from the blue body's: blue - red < 0 for both)
PATH_RGBA = (0.85, 0.25, 0.1, 0.9)  # the path driven: an orange-red ribbon on the floor
PATH_WIDTH_SIZES = 0.06  # its width, in robot sizes
PATH_LIFT_SIZES = 0.002  # its height above the floor, in robot sizes
MAX_PATH_POINTS = 400
REFERENCE_RGBA = (0.1, 0.7, 0.25, 0.85)  # the reference: a green disc with an arrow along alpha_r
REFERENCE_RADIUS_SIZES = 0.35  # in robot sizes
MAP_PX = 100  # the follow mode's top view of the whole path, pixels square
MAP_MARGIN = 0.08  # its margin about the path, a fraction of the path's size
OVERLAY = "/drake/overlay"  # Meshcat path of the path and the reference marker
SCENE = "/drake"  # moved under the camera when it follows the robot
MODEL_NAME = "twabr"


class PoseToPositions(LeafSystem):
    """The lab's ``pose`` [X, Y, alpha, theta, beta_r, beta_l] (m, rad) ->
    ``positions`` of the 3-D model (axle at wheel-radius height, no roll)."""

    def __init__(self, plant, params: RobotParams):
        super().__init__()
        self._plant, self._height = plant, params.r
        self._pose = self.DeclareVectorInputPort("pose", len(POSE_NAMES))
        self.DeclareVectorOutputPort("positions", plant.num_positions(), self.CalcPositions)

    def CalcPositions(self, context, output):
        output.SetFromVector(lab_positions(self._plant, self._pose.Eval(context), self._height))


class StatePose(LeafSystem):
    """The pose from a lab state (an estimate, say) by dead reckoning.

    Input ``state`` [x, v, alpha, alpha_dot, theta, theta_dot]; output ``pose``.
    Every ``period`` seconds, X and Y advance by the change of x along the
    heading at the middle of the step (the chord of an arc points that way:
    the error is the chord's shortening, 1 - sinc(d_alpha / 2) ~ d_alpha^2 / 24);
    the wheel angles follow from x and alpha without slip.
    """

    def __init__(self, params: RobotParams, period: float):
        super().__init__()
        self._params = params
        self._state = self.DeclareVectorInputPort("state", NUM_STATES)
        # [X, Y, x, alpha] at the last update
        self._track = self.DeclareDiscreteState(4)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self.Track)
        self.DeclareVectorOutputPort("pose", len(POSE_NAMES), self.CalcPose)

    def Track(self, context, discrete_state):
        X_, Y_, x_last, alpha_last = context.get_discrete_state(self._track).CopyToVector()
        s = self._state.Eval(context)
        dx, heading = s[X] - x_last, (s[ALPHA] + alpha_last) / 2
        discrete_state.get_mutable_vector(self._track).SetFromVector(
            [X_ + dx * math.cos(heading), Y_ + dx * math.sin(heading), s[X], s[ALPHA]])

    def CalcPose(self, context, output):
        X_, Y_, _, _ = context.get_discrete_state(self._track).CopyToVector()
        s = self._state.Eval(context)
        beta_r, beta_l = wheel_angles(s[X], s[ALPHA], self._params)
        output.SetFromVector([X_, Y_, s[ALPHA], s[THETA], beta_r, beta_l])


def floor_tiles(center, half_size):
    """Checkerboard squares (x, y, size, dark) covering a square of ``half_size`` m about ``center``."""
    tile = max(MIN_TILE, 2 * half_size / MAX_TILES)
    n = int(math.ceil(2 * half_size / tile))
    x0, y0 = center[0] - n * tile / 2, center[1] - n * tile / 2
    return [(x0 + (i + 0.5) * tile, y0 + (j + 0.5) * tile, tile, (i + j) % 2 == 1) for i in range(n) for j in range(n)]


def add_robot_model(builder, params: RobotParams, floor_center=(0.0, 0.0), floor_half_size=LIVE_FLOOR_HALF_SIZE):
    """Add the 3-D model and a checkered floor, driven by a pose: returns the
    ``pose`` input port to connect and the ``SceneGraph``."""
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    Parser(plant).AddModelsFromString(robot_urdf(params), "urdf")
    world = plant.world_body()
    for k, (x, y, size, dark) in enumerate(floor_tiles(floor_center, floor_half_size)):
        plant.RegisterVisualGeometry(world, RigidTransform([x, y, -FLOOR_THICKNESS / 2]),
                                     Box(size, size, FLOOR_THICKNESS), f"floor_{k}", DARK_TILE if dark else LIGHT_TILE)
    plant.Finalize()
    to_positions = builder.AddNamedSystem("pose_to_positions", PoseToPositions(plant, params))
    # keeps a reference to the plant, which lives outside the diagram (it has no dynamics here)
    to_geometry = builder.AddNamedSystem("positions_to_geometry", MultibodyPositionToGeometryPose(plant))
    builder.Connect(to_positions.get_output_port(), to_geometry.get_input_port())
    builder.Connect(to_geometry.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return to_positions.get_input_port(), scene_graph


def start_meshcat(port: int | None = None) -> Meshcat:
    """A headless Meshcat server on localhost (``port`` None: Drake picks a free one)."""
    params = MeshcatParams(host="localhost")
    if port is not None:
        params.port = port
    try:
        meshcat = Meshcat(params)
    except RuntimeError as err:
        raise InputError(f"cannot start Meshcat on port {port!r}: {err}") from None
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    return meshcat


def robot_extent(params: RobotParams) -> np.ndarray:
    """The robot's upright bounding box [depth, width, height] (m): the body box
    (or the wheels' diameter) deep, the track and a tyre wide, from the floor to
    the top of the body."""
    p = params
    depth, _, height = body_box(p)
    return np.array([max(depth, 2 * p.r), 2 * p.b + wheel_width(p), p.r + p.l + height / 2])


def robot_size(params: RobotParams) -> float:
    """The robot's size (m): the diagonal of :func:`robot_extent`."""
    return float(np.linalg.norm(robot_extent(params)))


@dataclasses.dataclass(frozen=True)
class Framing:
    """Where the camera looks: ``target`` (m, world) from ``distance`` (m) along
    CAMERA_DIRECTION; ``follow``: the target rides with the robot (the scene is
    shifted by minus the robot's X, Y each frame), else it is fixed; ``radius`` (m)
    is the sphere about the target that fills the frame's height."""

    target: np.ndarray
    distance: float
    radius: float
    follow: bool

    @property
    def camera(self) -> np.ndarray:
        return self.target + self.distance * CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)


def frame_run(X_, Y_, params: RobotParams) -> Framing:
    """Frame the robot by its size and the path it drives (X_, Y_ in m).

    The robot at every sample lies in the box of the path grown by half the
    robot's footprint (any heading) and reaching its height. If that box's
    sphere is at most FOLLOW_RATIO robot spheres, the camera is fixed on it (the
    whole path and robot in view); else it follows the robot with a sphere of
    FOLLOW_RATIO robot spheres, so that the robot never shrinks to a speck."""
    depth, width, height = robot_extent(params)
    reach = math.hypot(depth, width) / 2  # the footprint's half diagonal: any heading
    lo = np.array([np.min(X_) - reach, np.min(Y_) - reach, 0.0])
    hi = np.array([np.max(X_) + reach, np.max(Y_) + reach, height])
    robot_radius = robot_size(params) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    follow = radius > FOLLOW_RATIO * robot_radius
    if follow:
        radius, target = FOLLOW_RATIO * robot_radius, np.array([0.0, 0.0, height / 2])
    else:
        target = (lo + hi) / 2
    radius *= FRAME_MARGIN
    return Framing(target, radius / math.sin(math.radians(CAMERA_FOV) / 2), radius, follow)


def reference_marker(t, pose, state, reference):
    """Where the reference [x_r, alpha_r] (m, rad) lies on the floor: the point the
    robot reaches from its last pose by driving the rest, x_r - x, straight along its
    last heading (its last pose, when it settled), and the heading alpha_r.
    Returns (X_r, Y_r, alpha_r)."""
    x_r, alpha_r = (float(v) for v in np.asarray(reference, dtype=float).ravel()[:2])
    rest = x_r - float(np.asarray(state)[X, -1])
    heading = float(pose[2, -1])
    return pose[0, -1] + rest * math.cos(heading), pose[1, -1] + rest * math.sin(heading), alpha_r


def path_ribbon(X_, Y_, width, lift):
    """A flat strip ``width`` (m) wide along the path (X_, Y_ in m), ``lift`` (m)
    above the floor: (vertices 3 x 2n, faces 3 x 2(n-1)), or None if the robot did
    not move. Points closer than a tenth of the width to the last kept one are dropped."""
    points = [np.array([X_[0], Y_[0]])]
    for p in zip(X_[1:], Y_[1:]):
        if np.hypot(*(np.array(p) - points[-1])) > width / 10:
            points.append(np.array(p))
    if len(points) < 2:
        return None
    points = np.array(points)
    if len(points) > MAX_PATH_POINTS:
        points = points[np.linspace(0, len(points) - 1, MAX_PATH_POINTS).round().astype(int)]
    tangent = np.gradient(points, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) * width / 2
    sides = np.empty((2 * len(points), 2))
    sides[0::2], sides[1::2] = points + normal, points - normal
    vertices = np.vstack([sides.T, np.full(len(sides), lift)])
    i = 2 * np.arange(len(points) - 1)
    faces = np.hstack([np.vstack([i, i + 1, i + 2]), np.vstack([i + 1, i + 3, i + 2])]).astype(np.int32)
    return vertices, faces


def draw_overlays(meshcat: Meshcat, pose, params: RobotParams, marker=None):
    """The path driven (a ribbon) and, if given, the reference ``marker``
    (X_r, Y_r, alpha_r) as a disc with an arrow, under OVERLAY."""
    size = robot_size(params)
    ribbon = path_ribbon(pose[0], pose[1], PATH_WIDTH_SIZES * size, PATH_LIFT_SIZES * size)
    if ribbon is not None:
        meshcat.SetTriangleMesh(f"{OVERLAY}/path", *ribbon, Rgba(*PATH_RGBA))
    if marker is not None:
        X_r, Y_r, alpha_r = marker
        radius, thin = REFERENCE_RADIUS_SIZES * size, 2 * PATH_LIFT_SIZES * size
        meshcat.SetObject(f"{OVERLAY}/reference/disc", Cylinder(radius, thin), Rgba(*REFERENCE_RGBA))
        meshcat.SetTransform(f"{OVERLAY}/reference/disc", RigidTransform([0, 0, thin / 2]))
        meshcat.SetObject(f"{OVERLAY}/reference/arrow", Box(2 * radius, radius / 4, 2 * thin), Rgba(*REFERENCE_RGBA))
        meshcat.SetTransform(f"{OVERLAY}/reference/arrow", RigidTransform([radius, 0, thin]))
        meshcat.SetTransform(f"{OVERLAY}/reference", RigidTransform(RotationMatrix.MakeZRotation(alpha_r),
                                                                     [X_r, Y_r, 0.0]))


def live_framing(params: RobotParams) -> Framing:
    """A live view (the path is not known yet): the start, FOLLOW_RATIO robot spheres around it."""
    radius = FRAME_MARGIN * FOLLOW_RATIO * robot_size(params) / 2
    return Framing(np.array([0.0, 0.0, robot_extent(params)[2] / 2]),
                   radius / math.sin(math.radians(CAMERA_FOV) / 2), radius, False)


def set_camera(meshcat: Meshcat, framing: Framing, params: RobotParams):
    """A perspective camera of CAMERA_FOV, clipping planes by the robot's size, placed by ``framing``."""
    size = robot_size(params)
    meshcat.SetCamera(Meshcat.PerspectiveCamera(fov=CAMERA_FOV, aspect=1.0, near=NEAR_SIZES * size,
                                                far=FAR_SIZES * size + 2 * framing.distance))
    meshcat.SetCameraPose(framing.camera, framing.target)


def _visualizer_params(publish_period=PUBLISH_PERIOD):
    return MeshcatVisualizerParams(publish_period=publish_period, prefix=MODEL_NAME)


def map_svg(t, X_, Y_, marker=None) -> tuple[str, str]:
    """A top view of the whole path (X right, Y up) for the bottom left corner, and the
    script lines that move the robot's dot (black; the reference green) along it: (svg, script). At most
    MAX_PATH_POINTS samples, MAP_PX square, the path's box kept square."""
    t, X_, Y_ = (np.asarray(v, dtype=float) for v in (t, X_, Y_))
    keep = np.unique(np.linspace(0, t.size - 1, min(t.size, MAX_PATH_POINTS)).round().astype(int))
    xs, ys = [X_[keep]], [Y_[keep]]
    if marker is not None:
        xs.append([marker[0]])
        ys.append([marker[1]])
    xs, ys = np.concatenate(xs), np.concatenate(ys)
    centre = np.array([(xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2])
    half = max(np.ptp(xs), np.ptp(ys), 1e-6) / 2 * (1 + 2 * MAP_MARGIN)

    def px(x, y):  # floor (m) -> SVG pixels, Y up
        return (MAP_PX / 2 * (1 + (np.asarray(x) - centre[0]) / half),
                MAP_PX / 2 * (1 - (np.asarray(y) - centre[1]) / half))

    u, v = px(X_[keep], Y_[keep])
    points = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(u, v))
    reference = ""
    if marker is not None:
        mu, mv = px(marker[0], marker[1])
        reference = f'<circle cx="{float(mu):.1f}" cy="{float(mv):.1f}" r="6" fill="rgb(26,179,64)"/>'
    r, g, b = (int(255 * c) for c in PATH_RGBA[:3])
    scale = 2 * half / MAP_PX  # m per pixel
    svg = f"""
<div id="twabr-map" style="position:fixed;left:10px;bottom:10px;z-index:10;padding:4px;border-radius:4px;
     width:{MAP_PX}px;background:rgba(255,255,255,0.85);font:11px sans-serif;color:#111;pointer-events:none">
  <div>top view, Y up<br>{MAP_PX * scale:.2g} m across</div>
  <svg width="{MAP_PX}" height="{MAP_PX}" viewBox="0 0 {MAP_PX} {MAP_PX}">
    <rect width="{MAP_PX}" height="{MAP_PX}" fill="rgb(236,236,230)"/>
    {reference}
    <polyline points="{points}" fill="none" stroke="rgb({r},{g},{b})" stroke-width="3"/>
    <circle id="twabr-map-robot" cx="{u[0]:.1f}" cy="{v[0]:.1f}" r="5" fill="rgb(20,20,20)"/>
  </svg>
</div>"""
    times = ",".join(f"{x:.4f}" for x in t[keep] - t[0])
    us, vs = ",".join(f"{x:.1f}" for x in u), ",".join(f"{x:.1f}" for x in v)
    script = f"""
  var mapT = [{times}], mapU = [{us}], mapV = [{vs}], dot = document.getElementById("twabr-map-robot");
  function moveDot(time) {{
    var k = 0;
    while (k + 1 < mapT.length && mapT[k + 1] <= time) k++;
    dot.setAttribute("cx", mapU[k]);
    dot.setAttribute("cy", mapV[k]);
  }}"""
    return svg, script


def hud_html(t0: float, t1: float, lines, minimap=None) -> str:
    """A fixed box, top left: the animation's time (s, the run's clock) and ``lines``
    of legend; ``minimap``: the (svg, script) of :func:`map_svg`, bottom left."""
    legend = "".join(f"<div>{html.escape(line)}</div>" for line in lines)
    svg, script = minimap if minimap is not None else ("", "")
    move = "moveDot(viewer.animator.time);" if minimap is not None else ""
    return f"""
<div id="twabr-hud" style="position:fixed;left:10px;top:10px;z-index:10;padding:6px 10px;border-radius:4px;
     background:rgba(255,255,255,0.85);font:15px sans-serif;color:#111;pointer-events:none">
  <div id="twabr-time" style="font-weight:bold">t = {t0:.2f} s of {t1:.2f} s</div>{legend}
</div>{svg}
<script>
(function () {{
  var label = document.getElementById("twabr-time");{script}
  // run.html#t=4.5 opens paused at t = 4.5 s of the run (a still that does not depend on how fast
  // the page played: screenshots, a figure for a report)
  var still = /[#&]t=([0-9.]+)/.exec(window.location.hash);
  function tick() {{
    if (typeof viewer !== "undefined" && viewer.animator) {{
      if (still && viewer.animator.seek) {{
        viewer.animator.pause();
        var at = Math.max(0, Math.min(parseFloat(still[1]), {t1!r}) - {t0!r});
        viewer.animator.seek(at);
        viewer.animator.display_progress(at);
      }}
      label.textContent = "t = " + ({t0!r} + viewer.animator.time).toFixed(2) + " s of {t1:.2f} s";
      {move}
    }}
    requestAnimationFrame(tick);
  }}
  tick();
}})();
</script>
"""


def animation_html(t, pose, params: RobotParams, meshcat: Meshcat | None = None, marker=None,
                   reference=None) -> str:
    """Self-contained HTML that replays ``pose`` (6 x k, sampled at ``t`` in s) in real time.

    The camera frames the robot by its size and path (:func:`frame_run`); the path
    driven is drawn on the floor, the reference ``marker`` (X_r, Y_r, alpha_r in m,
    m, rad; see :func:`reference_marker`) as a green disc with an arrow, and a box
    in the top left corner shows the time and the legend (``reference`` [x_r,
    alpha_r], m and rad, labels the marker)."""
    t, pose = np.asarray(t, dtype=float), np.asarray(pose, dtype=float)
    if pose.ndim != 2 or pose.shape[0] != len(POSE_NAMES) or pose.shape[1] != t.size or t.size == 0:
        raise InputError(f"pose must be {len(POSE_NAMES)} x k with k = len(t) > 0, got {pose.shape} and {t.size}")
    meshcat = meshcat or start_meshcat()
    meshcat.Delete()
    meshcat.DeleteRecording()
    framing = frame_run(pose[0], pose[1], params)
    lo, hi = pose[:2].min(axis=1), pose[:2].max(axis=1)
    margin = max(FLOOR_MARGIN, FLOOR_MARGIN_SIZES * robot_size(params))
    if framing.follow:  # the floor must also fill the moving view
        margin = max(margin, 2 * framing.distance)
    half = float(np.max(hi - lo)) / 2 + margin
    builder = DiagramBuilder()
    pose_port, scene_graph = add_robot_model(builder, params, (lo + hi) / 2, half)
    builder.ExportInput(pose_port, "pose")
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, _visualizer_params())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    visualizer_context = visualizer.GetMyContextFromRoot(context)
    pose_input = diagram.get_input_port()
    draw_overlays(meshcat, pose, params, marker)
    visualizer.StartRecording(set_transforms_while_recording=False)
    for k in range(t.size):
        context.SetTime(t[k] - t[0])
        pose_input.FixValue(context, BasicVector(pose[:, k]))
        visualizer.ForcedPublish(visualizer_context)
        if framing.follow:  # keep the robot under the camera: move the scene by minus its X, Y
            meshcat.SetTransform(SCENE, RigidTransform([-pose[0, k], -pose[1, k], 0.0]), t[k] - t[0])
    visualizer.StopRecording()
    visualizer.PublishRecording()
    set_camera(meshcat, framing, params)
    lines = ["orange-red: the path driven"]
    if marker is not None:
        what = "the reference" if reference is None else \
            f"the reference x_r = {reference[0]:.3g} m, alpha_r = {math.degrees(reference[1]):.3g} deg"
        lines.append(f"green disc and arrow: {what}")
    minimap = None
    if framing.follow:  # the whole path is not in the view: a top view of it, bottom left
        lines.append("the camera follows the robot; the map shows the whole path")
        minimap = map_svg(t, pose[0], pose[1], marker)
    page = meshcat.StaticHtml()
    hud = hud_html(float(t[0]), float(t[-1]), lines, minimap)
    return page.replace("</body>", hud + "</body>", 1) if "</body>" in page else page + hud


def write_animation(path, result, params: RobotParams, meshcat: Meshcat | None = None) -> Path:
    """Write the run's motion (a ``SimulationResult`` with a ``pose`` log) as an HTML
    file, with the path driven and the run's reference marked."""
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"animation file must end in .html, got {path.name!r}")
    pose = np.asarray(result.logs["pose"], dtype=float)
    marker = reference = None
    if "state" in result.logs and getattr(result, "reference", None) is not None and pose.size:
        reference = np.asarray(result.reference, dtype=float).ravel()
        marker = reference_marker(result.t, pose, result.logs["state"], reference)
    html_text = animation_html(result.t, pose, params, meshcat, marker, reference)
    with atomic_path(path) as tmp:  # SIGTERM mid-write leaves the old file, never a 0-byte one
        tmp.write_text(html_text)
    return path


def live_visualizer(meshcat: Meshcat, params: RobotParams, period: float):
    """A ``visualize(builder, pose_port, state_port)`` for ``build_closed_loop``:
    the model in ``meshcat`` follows ``pose_port``, or, when the plant has none
    (the robot), the dead-reckoned pose of ``state_port`` (the estimate)."""

    def visualize(builder, pose_port, state_port):
        model_pose, scene_graph = add_robot_model(builder, params)
        if pose_port is None:
            dead_reckoning = builder.AddNamedSystem("estimated_pose", StatePose(params, period))
            builder.Connect(state_port, dead_reckoning.get_input_port())
            pose_port = dead_reckoning.get_output_port()
        builder.Connect(pose_port, model_pose)
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, _visualizer_params())
        set_camera(meshcat, live_framing(params), params)

    return visualize
