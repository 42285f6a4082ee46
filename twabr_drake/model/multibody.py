"""The TWABR as a Drake ``MultibodyPlant`` with real wheels on a floor.

``TwabrMultibody`` is a Diagram of a discrete ``MultibodyPlant`` (time step
:data:`TIME_STEP`, Drake's SAP contact solver), its ``SceneGraph`` and a small
system that turns the multibody state into the lab's signals. The robot is
:func:`twabr_drake.model.urdf.robot_urdf`: a body free to move on the floor
(planar joint, height, roll, pitch) with two wheels that touch a rigid floor
through compliant point contacts with Coulomb friction. Nothing enforces
rolling: the wheels roll because friction makes them, so slip, tyre compliance
and the robot's roll are in this model and not in :class:`TwabrPlant`.

It has the ports of :class:`twabr_drake.model.plant.TwabrPlant`:

.. pydrake_system::

    name: TwabrMultibody
    input_ports:
    - torque
    output_ports:
    - state
    - measurement
    - pose

``state`` is what the robot's sensors give: x and alpha by odometry from the
wheel angles (x = r (beta_r + beta_l) / 2, alpha = r (beta_r - beta_l) / (2 b),
as the encoders see them), theta and theta_dot of the body about its axle (the
IMU). ``pose`` is the truth: the axle midpoint's X, Y on the floor, the body's
heading and tilt, the wheels' absolute angles. The two differ by slip and by
the tyres' deflection (the wheel rolls on radius r minus its deflection).
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np
from pydrake.geometry import Box, ProximityProperties
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from twabr_drake.model.params import RobotParams, load_params
from twabr_drake.model.plant import (ALPHA, ALPHA_DOT, MEASURED, NUM_STATES, POSE_NAMES, THETA, THETA_DOT, V, X,
                                     odometry, wheel_angles)
from twabr_drake.model.urdf import (ACTUATORS, FRICTION, LIFT_JOINT, PITCH_JOINT, PLANAR_JOINT, ROLL_JOINT,
                                    STATIC_DEFLECTION, WHEEL_JOINTS, robot_urdf)

TIME_STEP = 1e-3  # s, the MultibodyPlant's discrete step
# The floor, a box whose top is z = 0 (Drake's half-space would warn of deformable contact), m.
FLOOR_SIZE = (1000.0, 1000.0, 1.0)
# Planar joint coordinates: X, Y, heading.
PLANAR_X, PLANAR_Y, PLANAR_YAW = range(3)


def joint_indices(plant):
    """Position and velocity indices of the robot's joint coordinates in ``plant``.

    Returns a dict: name -> (position index, velocity index); the planar joint
    gives ``X``, ``Y`` and ``yaw``.
    """
    index = {}
    joint = plant.GetJointByName(PLANAR_JOINT)
    for k, name in enumerate(("X", "Y", "yaw")):
        index[name] = (joint.position_start() + k, joint.velocity_start() + k)
    for name in (LIFT_JOINT, ROLL_JOINT, PITCH_JOINT, *WHEEL_JOINTS):
        joint = plant.GetJointByName(name)
        index[name] = (joint.position_start(), joint.velocity_start())
    return index


def lab_positions(plant, pose, height):
    """Multibody positions q of ``plant`` for a pose [X, Y, alpha, theta, beta_r,
    beta_l] with the axle at ``height`` (m) and no roll."""
    index = joint_indices(plant)
    q = np.zeros(plant.num_positions())
    X_, Y_, alpha, theta, beta_r, beta_l = pose
    for name, value in (("X", X_), ("Y", Y_), ("yaw", alpha), (LIFT_JOINT, height), (PITCH_JOINT, theta),
                        (WHEEL_JOINTS[0], beta_r - theta), (WHEEL_JOINTS[1], beta_l - theta)):
        q[index[name][0]] = value
    return q


class _LabSignals(LeafSystem):
    """Multibody state -> the lab's ``state``, ``measurement`` and ``pose``."""

    def __init__(self, plant, params: RobotParams):
        super().__init__()
        self._nq = plant.num_positions()
        index = joint_indices(plant)
        self._q = {name: i for name, (i, _) in index.items()}
        self._v = {name: self._nq + j for name, (_, j) in index.items()}
        self._params = params
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("state", NUM_STATES, self.CalcState)
        self.DeclareVectorOutputPort("measurement", len(MEASURED), self.CalcMeasurement)
        self.DeclareVectorOutputPort("pose", len(POSE_NAMES), self.CalcPose)

    def _lab_state(self, s):
        wr, wl, th = WHEEL_JOINTS[0], WHEEL_JOINTS[1], PITCH_JOINT
        beta = np.array([s[self._q[wr]], s[self._q[wl]]]) + s[self._q[th]]
        beta_dot = np.array([s[self._v[wr]], s[self._v[wl]]]) + s[self._v[th]]
        out = np.empty(NUM_STATES)
        out[X], out[ALPHA] = odometry(*beta, self._params)
        out[V], out[ALPHA_DOT] = odometry(*beta_dot, self._params)
        out[THETA], out[THETA_DOT] = s[self._q[th]], s[self._v[th]]
        return out

    def CalcState(self, context, output):
        output.SetFromVector(self._lab_state(self._x.Eval(context)))

    def CalcMeasurement(self, context, output):
        output.SetFromVector(self._lab_state(self._x.Eval(context))[list(MEASURED)])

    def CalcPose(self, context, output):
        s = self._x.Eval(context)
        theta = s[self._q[PITCH_JOINT]]
        output.SetFromVector(np.array([s[self._q["X"]], s[self._q["Y"]], s[self._q["yaw"]], theta,
                                       s[self._q[WHEEL_JOINTS[0]]] + theta, s[self._q[WHEEL_JOINTS[1]]] + theta]))


class TwabrMultibody(Diagram):
    """The robot on a floor, simulated by Drake's ``MultibodyPlant`` with contact.

    Input ``torque`` = [T_r, T_l] (N m, motor on wheel, reaction on body);
    outputs ``state``, ``measurement``, ``pose`` as :class:`TwabrPlant`'s (see
    the module docstring for what they measure here).

    Parameters
    ----------
    params : RobotParams, optional
        Default: the packaged BalanceBug. The rotor inertia is folded into the
        wheel's (the lab's rotor convention).
    time_step : float
        The plant's discrete step, s.
    friction : float
        Coulomb coefficient of tyre on floor.
    static_deflection : float
        How far each tyre yields under half the robot's weight, m (sets its stiffness).
    """

    takes_wheel_torque = True  # an actuator's model goes in front of it (simulation/wiring.py)

    def __init__(self, params: RobotParams | None = None, time_step: float = TIME_STEP, friction: float = FRICTION,
                 static_deflection: float = STATIC_DEFLECTION):
        super().__init__()
        if not np.isfinite(time_step) or time_step <= 0:
            raise InputError(f"time_step must be > 0 s, got {time_step!r}")
        self.params = params if params is not None else load_params()
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
        plant.set_name("multibody")
        Parser(plant).AddModelsFromString(robot_urdf(self.params, friction, static_deflection), "urdf")
        self.static_deflection = static_deflection
        floor = ProximityProperties()
        floor.AddProperty("material", "coulomb_friction", CoulombFriction(friction, friction))
        # The floor is rigid: the tyre's stiffness alone sets the contact's (Drake's
        # point contact combines the two in series; a huge one stands for rigid).
        floor.AddProperty("material", "point_contact_stiffness", 1e12)
        floor.AddProperty("material", "hunt_crossley_dissipation", 0.0)
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0, 0, -FLOOR_SIZE[2] / 2]), Box(*FLOOR_SIZE),
                                        "floor", floor)
        plant.Finalize()
        self.plant = plant
        actuators = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
        if actuators != list(ACTUATORS):
            raise RuntimeError(f"actuators in the URDF are {actuators}, expected {list(ACTUATORS)}")
        signals = builder.AddNamedSystem("lab_signals", _LabSignals(plant, self.params))
        builder.Connect(plant.get_state_output_port(), signals.GetInputPort("plant_state"))
        builder.ExportInput(plant.get_actuation_input_port(), "torque")
        for name in ("state", "measurement", "pose"):
            builder.ExportOutput(signals.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("TwabrMultibody")

    def set_initial_state(self, root_context, state):
        """Put the robot at the lab's state [x, v, alpha, alpha_dot, theta,
        theta_dot] (X = Y = 0, no roll), resting on the floor with its tyres at
        their static deflection, rolling without slip."""
        x, v, alpha, alpha_dot, theta, theta_dot = np.asarray(state, dtype=float)
        p = self.params
        plant = self.plant
        context = plant.GetMyMutableContextFromRoot(root_context)
        beta_r, beta_l = wheel_angles(x, alpha, p)
        plant.SetPositions(context, lab_positions(plant, [0.0, 0.0, alpha, theta, beta_r, beta_l],
                                                  p.r - self.static_deflection))
        index = joint_indices(plant)
        u = np.zeros(plant.num_velocities())
        for name, value in (("X", v * np.cos(alpha)), ("Y", v * np.sin(alpha)), ("yaw", alpha_dot),
                            (PITCH_JOINT, theta_dot), (WHEEL_JOINTS[0], (v + p.b * alpha_dot) / p.r - theta_dot),
                            (WHEEL_JOINTS[1], (v - p.b * alpha_dot) / p.r - theta_dot)):
            u[index[name][1]] = value
        plant.SetVelocities(context, u)

