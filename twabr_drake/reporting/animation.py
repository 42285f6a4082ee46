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

import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from twabr_drake.errors import InputError
from twabr_drake.io_paths import atomic_path
from twabr_drake.model.multibody import lab_positions
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, NUM_STATES, POSE_NAMES, THETA, X, wheel_angles
from twabr_drake.model.urdf import robot_urdf

# The floor's checkerboard: at most this many tiles along its longer side, each
# at least MIN_TILE (m); it reaches FLOOR_MARGIN (m) beyond the path.
MAX_TILES = 16
MIN_TILE = 0.1
FLOOR_MARGIN = 0.6
LIVE_FLOOR_HALF_SIZE = 2.0  # m, the floor of a live view (the path is not known yet)
FLOOR_THICKNESS = 0.002  # m
LIGHT_TILE, DARK_TILE = np.array([0.93, 0.93, 0.9, 1]), np.array([0.55, 0.58, 0.62, 1])  # RGBA
PUBLISH_PERIOD = 1 / 32  # s, frames of a live view
# Camera: behind and to the right of the path's centre, looking down at it,
# at CAMERA_DISTANCE times the path's size (at least MIN_VIEW m).
CAMERA_DIRECTION = np.array([-1.0, -1.3, 0.9])
CAMERA_DISTANCE = 0.85
MIN_VIEW = 0.5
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


def frame_path(meshcat: Meshcat, X_, Y_):
    """Point the camera at the middle of the path from behind its start, far
    enough to see all of it."""
    lo, hi = np.array([np.min(X_), np.min(Y_)]), np.array([np.max(X_), np.max(Y_)])
    center = np.append((lo + hi) / 2, 0.05)
    size = max(MIN_VIEW, float(np.max(hi - lo)))
    direction = CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)
    meshcat.SetCameraPose(center + CAMERA_DISTANCE * size * direction, center)


def _visualizer_params(publish_period=PUBLISH_PERIOD):
    return MeshcatVisualizerParams(publish_period=publish_period, prefix=MODEL_NAME)


def animation_html(t, pose, params: RobotParams, meshcat: Meshcat | None = None) -> str:
    """Self-contained HTML that replays ``pose`` (6 x k, sampled at ``t`` in s) in real time."""
    t, pose = np.asarray(t, dtype=float), np.asarray(pose, dtype=float)
    if pose.ndim != 2 or pose.shape[0] != len(POSE_NAMES) or pose.shape[1] != t.size or t.size == 0:
        raise InputError(f"pose must be {len(POSE_NAMES)} x k with k = len(t) > 0, got {pose.shape} and {t.size}")
    meshcat = meshcat or start_meshcat()
    meshcat.Delete()
    meshcat.DeleteRecording()
    lo, hi = pose[:2].min(axis=1), pose[:2].max(axis=1)
    half = float(np.max(hi - lo)) / 2 + FLOOR_MARGIN
    builder = DiagramBuilder()
    pose_port, scene_graph = add_robot_model(builder, params, (lo + hi) / 2, half)
    builder.ExportInput(pose_port, "pose")
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, _visualizer_params())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    visualizer_context = visualizer.GetMyContextFromRoot(context)
    pose_input = diagram.get_input_port()
    visualizer.StartRecording(set_transforms_while_recording=False)
    for k in range(t.size):
        context.SetTime(t[k] - t[0])
        pose_input.FixValue(context, BasicVector(pose[:, k]))
        visualizer.ForcedPublish(visualizer_context)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    frame_path(meshcat, pose[0], pose[1])
    return meshcat.StaticHtml()


def write_animation(path, result, params: RobotParams, meshcat: Meshcat | None = None) -> Path:
    """Write the run's motion (a ``SimulationResult`` with a ``pose`` log) as an HTML file."""
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"animation file must end in .html, got {path.name!r}")
    html = animation_html(result.t, result.logs["pose"], params, meshcat)
    with atomic_path(path) as tmp:  # SIGTERM mid-write leaves the old file, never a 0-byte one
        tmp.write_text(html)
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
        meshcat.SetCameraPose(CAMERA_DISTANCE * 2 * MIN_VIEW * CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION),
                              np.array([0.0, 0.0, 0.05]))

    return visualize
