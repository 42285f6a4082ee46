"""Live telemetry in Rerun (``--rerun``, ``--rerun-save FILE.rrd`` on ``twabr run`` and ``twabr simulate``).

A :class:`RerunTelemetry` system sits in the closed loop beside the controller
and, at every control sample t_k, logs to a Rerun recording (timelines
``time``, s, and ``sample``, k):

=====================  ==============================================================
entity                 what
=====================  ==============================================================
``state``              the plant's state [x, v, alpha, alpha_dot, theta, theta_dot]
                       (the simulation's truth; on the robot, the driver's sensed state)
``estimate``           the state the controller acts on (the observer's estimate, or
                       the sensed state)
``measurement``        [x, alpha, theta] from the encoders and the IMU
``command``            the controller's torque [T_r, T_l] (N m), before the limit
``torque``             the torque applied, after the limit
``reference``          [x_r, alpha_r] (m, rad)
``link``               on the robot: the driver's status (``STATUS_NAMES``: frames,
                       sensor_age, wall_time, lag, ...); absent in a simulation
``robot/body``         the robot's 3-D pose: ``Transform3D`` (floor position X, Y,
                       heading alpha about z, tilt theta about y), with a body box and
                       two wheels logged once
=====================  ==============================================================

Each vector is one entity with one scalar series per component (named by
``SeriesLines``); a recording reads back with Rerun's own API
(``rerun.chunk.RrdReader``, :func:`read_recording`).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from twabr_drake.errors import InputError
from twabr_drake.model.plant import INPUT_NAMES, MEASUREMENT_NAMES, POSE_NAMES, STATE_NAMES

APPLICATION_ID = "twabr"
CHANNELS = ("state", "estimate", "measurement", "command", "torque", "reference", "link")
REFERENCE_NAMES = ("x_r", "alpha_r")


def open_recording(spawn: bool = False, save=None, name: str = APPLICATION_ID):
    """A ``rerun.RecordingStream`` that spawns a viewer (``spawn``) and/or records to ``save`` (.rrd)."""
    try:
        import rerun as rr  # optional dependency (rerun-sdk), only with --rerun
    except ImportError:
        raise InputError("--rerun needs the rerun-sdk package: pip install rerun-sdk") from None
    if save is not None and not str(save).endswith(".rrd"):
        raise InputError(f"--rerun-save must name a .rrd file, got {str(save)!r}")
    rec = rr.RecordingStream(name)
    sinks = []
    if save is not None:
        sinks.append(rr.FileSink(str(save)))
    if spawn:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if not sinks:
        raise InputError("telemetry needs --rerun or --rerun-save")
    rec.set_sinks(*sinks)
    return rec


def _quaternion_xyzw(alpha: float, theta: float):
    """Rz(alpha) Ry(theta) as a unit quaternion [x, y, z, w]."""
    ca, sa, ct, st = math.cos(alpha / 2), math.sin(alpha / 2), math.cos(theta / 2), math.sin(theta / 2)
    # (0, 0, sa, ca) * (0, st, 0, ct)
    return [-sa * st, ca * st, sa * ct, ca * ct]


class RerunTelemetry(LeafSystem):
    """Logs its inputs to a Rerun recording at every control sample (offset ``offset`` s after t_k).

    Parameters
    ----------
    recording : rerun.RecordingStream
    Ts : s, the control period.
    channels : name -> component names, one vector input port each (see the module docstring).
    params : RobotParams (wheel radius, half track, l for the 3-D body).
    pose : True if a ``pose`` input [X, Y, alpha, theta, beta_r, beta_l] is given; else the pose
        is dead-reckoned from the ``estimate`` input's x and alpha.
    """

    def __init__(self, recording, Ts: float, channels: dict, params, pose: bool, offset: float | None = None):
        super().__init__()
        import rerun as rr  # optional dependency (rerun-sdk), only with --rerun

        self._rr = rr
        self.recording = recording
        self.params = params
        self.samples = 0
        self._ports = {name: self.DeclareVectorInputPort(name, len(labels)) for name, labels in channels.items()}
        self._pose = self.DeclareVectorInputPort("pose", len(POSE_NAMES)) if pose else None
        self._xy = [0.0, 0.0]
        self._last = None
        # half a period after t_k, as the run's log: the measurement read before t_k, the command of t_k
        self._offset = Ts / 2 if offset is None else offset
        for name, labels in channels.items():
            recording.log(name, rr.SeriesLines(names=list(labels)), static=True)
        self._log_geometry()
        self.DeclarePeriodicPublishEvent(Ts, self._offset, self.Publish)

    def _log_geometry(self):
        rr, p = self._rr, self.params
        body = max(2 * p.l, 0.05)
        self.recording.log("robot/body/chassis", rr.Boxes3D(half_sizes=[[0.03, 0.8 * p.b, body / 2]],
                                                            centers=[[0, 0, body / 2]], colors=[[80, 120, 200]]),
                           static=True)
        self.recording.log("robot/body/wheels", rr.Boxes3D(half_sizes=[[p.r, 0.01, p.r]] * 2,
                                                           centers=[[0, p.b, 0], [0, -p.b, 0]],
                                                           colors=[[40, 40, 40]] * 2), static=True)

    def Publish(self, context):
        rr, rec = self._rr, self.recording
        t = context.get_time() - self._offset  # the sample's instant t_k
        rec.set_time("time", duration=t)
        rec.set_time("sample", sequence=self.samples)
        values = {name: port.Eval(context) for name, port in self._ports.items()}
        for name, v in values.items():
            rec.log(name, rr.Scalars(np.asarray(v, dtype=float)))
        if self._pose is not None:
            X, Y, alpha, theta = self._pose.Eval(context)[:4]
        else:  # dead reckoning from the state the controller acts on
            s = values["estimate"]
            x, alpha, theta = float(s[0]), float(s[2]), float(s[4])
            if self._last is not None:
                dx = x - self._last[0]
                heading = 0.5 * (alpha + self._last[1])
                self._xy[0] += dx * math.cos(heading)
                self._xy[1] += dx * math.sin(heading)
            self._last = (x, alpha)
            X, Y = self._xy
        rec.log("robot/body", rr.Transform3D(translation=[float(X), float(Y), self.params.r],
                                             quaternion=rr.Quaternion(xyzw=_quaternion_xyzw(float(alpha),
                                                                                             float(theta)))))
        self.samples += 1


def telemetry_view(recording, params, status_names=None, offset: float | None = None):
    """A ``visualize`` callback for ``build_closed_loop`` / ``run_on_robot`` / ``simulate_closed_loop``
    that adds a :class:`RerunTelemetry` wired to the loop's signals (it asks for the loop's ports)."""

    def view(builder, pose_port, state_port, ports=None):
        if ports is None:
            raise RuntimeError("telemetry needs the closed loop's ports (build_closed_loop passes them)")
        channels = {"state": STATE_NAMES, "estimate": STATE_NAMES, "measurement": MEASUREMENT_NAMES,
                    "command": INPUT_NAMES, "torque": INPUT_NAMES, "reference": REFERENCE_NAMES}
        status = ports.plant.GetOutputPort("status") if ports.plant.HasOutputPort("status") else None
        names = status_names
        if status is not None and names is None:
            names = tuple(f"status_{i}" for i in range(status.size()))
        if status is not None and status.size() == len(INPUT_NAMES) and status_names is None:
            status = None  # a dithered simulated plant's status is the torque applied, logged already
        if status is not None:
            channels["link"] = names
        telemetry = builder.AddNamedSystem("rerun_telemetry", RerunTelemetry(
            recording, params.sample_time, channels, params, pose_port is not None, offset))
        builder.Connect(ports.state, telemetry.GetInputPort("state"))
        builder.Connect(ports.acted_on, telemetry.GetInputPort("estimate"))
        builder.Connect(ports.measurement, telemetry.GetInputPort("measurement"))
        builder.Connect(ports.command, telemetry.GetInputPort("command"))
        builder.Connect(ports.torque, telemetry.GetInputPort("torque"))
        builder.ConnectInput("reference", telemetry.GetInputPort("reference"))
        if status is not None:
            builder.Connect(status, telemetry.GetInputPort("link"))
        if pose_port is not None:
            builder.Connect(pose_port, telemetry.GetInputPort("pose"))
        view.telemetry = telemetry

    view.wants_ports = True
    return view


def read_recording(path) -> dict:
    """A recording read back with Rerun's own reader: entity path -> {"sample": (n,) ints,
    "time": (n,) s, component column name -> list of values}."""
    from rerun.chunk import RrdReader  # optional dependency (rerun-sdk), only to read a recording

    out = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entry = out.setdefault(chunk.entity_path, {})
        for name in names:
            if name.startswith("rerun.controls") or name == "log_time":
                continue
            column = batch.column(name).to_pylist()
            if name == "time":
                column = [None if v is None else (v.total_seconds() if hasattr(v, "total_seconds") else v * 1e-9)
                          for v in column]
            entry.setdefault(name, []).extend(column)
    return out
