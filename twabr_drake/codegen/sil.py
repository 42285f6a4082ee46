"""Software in the loop: the generated C chain, compiled with the system compiler,
in the closed loop through ``ctypes``, in place of the host chain and controller.

:func:`compile_library` builds the generated files into a shared library
(cached by a sha256 of the sources and the compiler command);
:class:`ChainLibrary` calls its C API; :class:`GeneratedChain` is the Drake
system (input ``frame``, the raw values of one SENSOR frame, and ``reference``;
output ``torque``). :func:`run_sil_loop` runs plant -> :class:`SensorFrames` ->
C chain -> plant, and :func:`run_python_loop` the same plant and frames through
the host's own chain (:class:`HostSensing`, then ``build_closed_loop``'s
observer, controller, reference shaper and torque limit, as ``twabr run``
builds them), so the two can be compared sample for sample.

A DC-motor or stepper robot (``actuator``): the chain's command is the actuator's (V, or
rad/s^2 relative to the body), and the plant is the actuator's model in front of the
Lagrange plant (``ActuatedPlant``: ``DcMotor`` with its back EMF; ``Stepper``, whose step
generator integrates the acceleration to a step rate within ``max_step_rate`` and whose
rotor follows while the torque stays below its pull-out curve).
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from twabr_drake.cache import cache_dir, key_of
from twabr_drake.codegen.frames import NUM_FRAME, FrameSettings, HostSensing, SensorFrames, calibrate, initial_estimate
from twabr_drake.errors import InputError
from twabr_drake.model.actuators.systems import ActuatedPlant, actuator_system
from twabr_drake.model.plant import TwabrPlant, set_initial_state
from twabr_drake.model.settings import LinkSettings
from twabr_drake.simulation.closed_loop import build_closed_loop, design as make_design
from twabr_drake.simulation.metrics import FELL_ANGLE, step_metrics

CC = os.environ.get("CC", "gcc")
# No FMA contraction and no fast-math: the double build computes what numpy computes.
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-pedantic", "-ffp-contract=off")


def _compiler_version(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        raise InputError(f"software in the loop needs a C compiler ({cc!r}): {err}") from None


def compile_library(files: dict, cc: str = CC) -> Path:
    """Compile the generated ``files`` ({name: text}) into a shared library; returns its
    path. Cached in ``twabr_drake.cache.cache_dir() / "codegen"`` under a key of the
    sources, the flags and the compiler's version; warnings are errors."""
    key = key_of(*(f"{n}\0{files[n]}" for n in sorted(files)), CFLAGS, _compiler_version(cc))[:32]
    out = cache_dir() / "codegen" / key / "libtwabr_controller.so"
    if out.exists():
        return out
    with tempfile.TemporaryDirectory(prefix="twabr_codegen_") as tmp:
        tmp = Path(tmp)
        for name, text in files.items():
            (tmp / name).write_text(text)
        sources = sorted(str(tmp / n) for n in files if n.endswith(".c"))
        lib = tmp / out.name
        proc = subprocess.run([cc, *CFLAGS, "-Werror", "-o", str(lib), *sources, "-lm"], capture_output=True,
                              text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the generated C failed:\n{proc.stderr}")
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_suffix(f".{os.getpid()}.tmp")
        shutil.copyfile(lib, part)
        os.replace(part, out)
    return out


def _sensor_type():
    class Sensor(ctypes.Structure):
        _fields_ = [("t_us", ctypes.c_uint32), ("enc_r", ctypes.c_int32), ("enc_l", ctypes.c_int32),
                    ("acc", ctypes.c_int16 * 3), ("gyro", ctypes.c_int16 * 3), ("flags", ctypes.c_uint16)]
    return Sensor


Sensor = _sensor_type()


class ChainLibrary:
    """The C API of one compiled chain. Each instance loads a private copy of the
    library, so two instances never share the chain's static state.

    Parameters
    ----------
    path : the shared library (:func:`compile_library`).
    precision : "double" or "single" (the library's twabr_real).
    """

    def __init__(self, path, precision: str = "double"):
        self.real = ctypes.c_float if precision == "single" else ctypes.c_double
        with tempfile.TemporaryDirectory(prefix="twabr_sil_") as tmp:
            private = Path(tmp) / "libtwabr_controller.so"
            shutil.copyfile(path, private)
            self.lib = ctypes.CDLL(str(private))  # mapped: the file may go
        lib, real = self.lib, self.real
        lib.twabr_controller_calibrate.argtypes = [ctypes.POINTER(Sensor)]
        lib.twabr_controller_set_reference.argtypes = [real, real]
        lib.twabr_controller_step.argtypes = [ctypes.POINTER(Sensor), ctypes.POINTER(real)]
        lib.twabr_controller_estimate.restype = ctypes.POINTER(real)
        lib.twabr_controller_status.restype = ctypes.c_uint32
        self._torque = (real * 2)()
        self._sensor = Sensor()

    def _fill(self, frame):
        v = [int(round(float(a))) for a in frame]
        s = self._sensor
        s.t_us, s.enc_r, s.enc_l = v[0] % 2**32, v[1], v[2]
        s.acc[0], s.acc[1], s.acc[2] = v[3:6]
        s.gyro[0], s.gyro[1], s.gyro[2] = v[6:9]
        s.flags = v[9]
        return ctypes.byref(s)

    def init(self):
        self.lib.twabr_controller_init()

    def calibrate(self, frame):
        self.lib.twabr_controller_calibrate(self._fill(frame))

    def arm(self):
        self.lib.twabr_controller_arm()

    def set_reference(self, x_r, alpha_r):
        self.lib.twabr_controller_set_reference(float(x_r), float(alpha_r))

    def step(self, frame) -> np.ndarray:
        self.lib.twabr_controller_step(self._fill(frame), self._torque)
        return np.array(self._torque[:2], dtype=float)

    def estimate(self) -> np.ndarray:
        p = self.lib.twabr_controller_estimate()
        return np.array(p[:6], dtype=float)

    def status(self) -> int:
        return int(self.lib.twabr_controller_status())

    def start(self, calibration_frames, reference=(0.0, 0.0)):
        """init, calibrate on the frames at rest, set the reference, arm."""
        self.init()
        for frame in calibration_frames:
            self.calibrate(frame)
        self.set_reference(*reference)
        self.arm()


class GeneratedChain(LeafSystem):
    """The generated C chain as a discrete Drake system, period Ts.

    Inputs ``frame`` (``FRAME_FIELDS``: one SENSOR frame's raw values) and
    ``reference`` (the target [x_r m, alpha_r rad]). At every sample t_k it sets
    the reference, calls ``twabr_controller_step`` on the frame and holds the
    torque on ``torque`` (N m) and the estimate it acted on on ``estimate``.
    The chain's state lives in the library (calibrate and arm it first:
    :meth:`ChainLibrary.start`): use one system per run.
    """

    def __init__(self, library: ChainLibrary, Ts: float):
        super().__init__()
        self.library = library
        self._frame = self.DeclareVectorInputPort("frame", NUM_FRAME)
        self._reference = self.DeclareVectorInputPort("reference", 2)
        self._u = self.DeclareDiscreteState(BasicVector(np.zeros(2)))
        self._x = self.DeclareDiscreteState(BasicVector(np.zeros(6)))
        self._status = self.DeclareDiscreteState(BasicVector(np.zeros(1)))
        self.DeclarePeriodicDiscreteUpdateEvent(Ts, 0.0, self._update)
        self.DeclareStateOutputPort("torque", self._u)
        self.DeclareStateOutputPort("estimate", self._x)
        self.DeclareStateOutputPort("status", self._status)

    def _update(self, context, discrete_state):
        lib = self.library
        lib.set_reference(*self._reference.Eval(context))
        discrete_state.set_value(self._u, lib.step(self._frame.Eval(context)))
        discrete_state.set_value(self._x, lib.estimate())
        discrete_state.set_value(self._status, [float(lib.status())])


@dataclasses.dataclass
class LoopRun:
    """One run, logged at t_k before the updates at t_k (as ``simulate_closed_loop``).

    t : (k,) s. state : (6, k) the plant's true state. torque : (2, k) N m held
    over (t_(k-1), t_k]. frame : (10, k) the frame of t_k. calibration : (n, 10)
    frames before arming. metrics : ``step_metrics`` of the true state.
    """

    t: np.ndarray
    state: np.ndarray
    torque: np.ndarray
    frame: np.ndarray
    calibration: np.ndarray
    metrics: dict
    estimate: np.ndarray | None = None


# Fixed integration steps per control period: both loops take the same steps, so
# equal torques give equal states (an error-controlled step could differ).
STEPS_PER_PERIOD = 4


class TorqueFrameValues(LeafSystem):
    """The torque the robot applies: input ``torque`` (N m) rounded to the float32 of a
    TORQUE frame's payload (docs/protocol.md), output ``applied``.

    Both loops apply their commands through it, as the emulator (and a robot) applies
    what the frame carries. It also keeps the two loops on one trajectory: commands
    that differ in the last bits of a double (numpy's BLAS sums in another order than
    the C) become the same float32, so the plant, and every frame after, stay the same
    (without it the unstable tilt mode grows the last-bit difference until an encoder
    count flips, about 2.5 s into a run).
    """

    def __init__(self):
        super().__init__()
        self._torque = self.DeclareVectorInputPort("torque", 2)
        self.DeclareVectorOutputPort("applied", 2, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(self._torque.Eval(context).astype(np.float32).astype(float))


def _plant_and_frames(builder, params, frames: FrameSettings, duration, theta0, rotor, Ts, actuator=None):
    """The plant behind its sensor frames and the float32 command of the link; returns
    (plant, sensors, the command input port, x0). ``actuator``: a DC motor's or a stepper's
    model in front of the plant (the command in its unit); None or type torque: N m."""
    x0 = np.zeros(6)
    x0[4] = theta0
    plant = TwabrPlant(params, rotor)
    if actuator is not None and not actuator.is_ideal_torque:
        plant = ActuatedPlant(plant, actuator_system(params, actuator, rotor))
    plant = builder.AddNamedSystem("plant", plant)
    sensors = builder.AddNamedSystem("sensor_frames", SensorFrames(params, frames, Ts, duration, x0))
    applied = builder.AddNamedSystem("torque_frame", TorqueFrameValues())
    builder.Connect(applied.GetOutputPort("applied"), plant.GetInputPort("torque"))
    builder.Connect(plant.GetOutputPort("state"), sensors.GetInputPort("state"))
    return plant, sensors, applied.GetInputPort("torque"), x0


def _simulate(diagram, plant, x0, Ts, duration, logs, before=None):
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    set_initial_state(plant, context, x0)
    if before is not None:
        before(context)
    integrator = simulator.get_mutable_integrator()
    integrator.set_fixed_step_mode(True)
    integrator.set_maximum_step_size(Ts / STEPS_PER_PERIOD)
    plant_context = plant.GetMyContextFromRoot(context)
    simulator.Initialize()
    t = 0.0
    while t < duration - 1e-12:
        t = min(t + 1.0, duration)
        simulator.AdvanceTo(t)
        if abs(plant.GetOutputPort("state").Eval(plant_context)[4]) > FELL_ANGLE:
            break
    return {name: (sink.FindLog(context).sample_times(), sink.FindLog(context).data()) for name, sink in logs.items()}


def _run(data, sensors, params, reference, x0, estimate=None, limit=None) -> LoopRun:
    t, state = data["state"]
    torque, frame = data["torque"][1], data["frame"][1]
    limit = params.torque_limit if limit is None else limit  # the command's, in its unit
    metrics = step_metrics(t, state, torque, torque, np.asarray(reference, dtype=float), x0, limit)
    return LoopRun(t, state, torque, frame, sensors.calibration_frames(), metrics, estimate)


def run_sil_loop(params, library: ChainLibrary, reference=(0.0, 0.0), duration: float = 8.0, theta0: float = 0.02,
                 frames: FrameSettings = FrameSettings(), rotor: str = "lab", actuator=None) -> LoopRun:
    """The nonlinear plant, its sensor frames and the generated chain in the loop.

    The chain is calibrated on ``calibration_time`` s of frames at rest at tilt
    ``theta0`` (rad), given the target ``reference`` (m, rad), armed at t = 0.
    ``actuator``: the robot's (the chain must have been generated for it): its model
    takes the chain's command (``LoopRun.torque`` is then in its unit).
    """
    Ts = params.sample_time
    builder = DiagramBuilder()
    plant, sensors, torque_in, x0 = _plant_and_frames(builder, params, frames, duration, theta0, rotor, Ts, actuator)
    chain = builder.AddNamedSystem("generated_chain", GeneratedChain(library, Ts))
    target = builder.AddNamedSystem("reference", ConstantVectorSource(np.asarray(reference, dtype=float)))
    builder.Connect(sensors.GetOutputPort("frame"), chain.GetInputPort("frame"))
    builder.Connect(target.get_output_port(), chain.GetInputPort("reference"))
    builder.Connect(chain.GetOutputPort("torque"), torque_in)
    logs = {"state": LogVectorOutput(plant.GetOutputPort("state"), builder, Ts),
            "torque": LogVectorOutput(chain.GetOutputPort("torque"), builder, Ts),
            "frame": LogVectorOutput(sensors.GetOutputPort("frame"), builder, Ts),
            "estimate": LogVectorOutput(chain.GetOutputPort("estimate"), builder, Ts)}
    diagram = builder.Build()
    library.start(sensors.calibration_frames(), reference)
    data = _simulate(diagram, plant, x0, Ts, duration, logs)
    limit = None if actuator is None or actuator.is_ideal_torque else actuator.command_limit(params)
    return _run(data, sensors, params, reference, x0, data["estimate"][1], limit)


def run_python_loop(params, options, design=None, reference=(0.0, 0.0), reference_rates=None, duration: float = 8.0,
                    theta0: float = 0.02, frames: FrameSettings = FrameSettings(), link=None) -> LoopRun:
    """The same plant and frames through the host's Python chain: :class:`HostSensing`
    (the driver's sensing) as the plant of ``build_closed_loop`` with ``options``
    (``run_options``: pole on the sensed state, the others on the observer), the
    observer started from the sensors as the generated chain's ``arm`` does."""
    link = link if link is not None else LinkSettings(counts_per_rev=frames.counts_per_rev)
    if link.counts_per_rev != frames.counts_per_rev:
        raise InputError("the host's counts_per_rev must be the frames' (link and sensors)")
    d = design if design is not None else make_design(params, options)
    Ts = d.Ts
    inner = DiagramBuilder()
    plant, sensors, torque_in, x0 = _plant_and_frames(inner, params, frames, duration, theta0, options.rotor, Ts,
                                                      options.actuator)
    cal = calibrate(sensors.calibration_frames())
    sensing = inner.AddNamedSystem("host_sensing", HostSensing(params, link, cal, Ts))
    inner.Connect(sensors.GetOutputPort("frame"), sensing.GetInputPort("frame"))
    logs = {"state": LogVectorOutput(plant.GetOutputPort("state"), inner, Ts),
            "frame": LogVectorOutput(sensors.GetOutputPort("frame"), inner, Ts)}
    inner.ExportInput(torque_in, "torque")
    inner.ExportOutput(sensing.GetOutputPort("state"), "state")
    inner.ExportOutput(sensing.GetOutputPort("measurement"), "measurement")
    robot = inner.Build()
    robot.set_name("emulated_robot")
    loop = build_closed_loop(params, options, reference, plant=robot, reference_rates=reference_rates, gains=d)
    logs["torque"] = loop.logs["torque"]
    if loop.observer is not None:
        logs["estimate"] = loop.logs["estimate"]
    before = None
    if loop.observer is not None:  # its first estimate xi(0) = xi0: state [xi_prev, y_prev], xi_prev = A_d^-1 xi0
        observer = loop.observer
        xi_prev = np.linalg.solve(observer.A_d, initial_estimate(cal, params, link.counts_per_rev))
        held = np.concatenate([xi_prev, observer.C_d @ xi_prev])

        def before(context):
            observer.GetMyMutableContextFromRoot(context).SetDiscreteState(0, held)
    data = _simulate(loop.diagram, plant, x0, Ts, duration, logs, before)
    return _run(data, sensors, params, reference, x0, data["estimate"][1] if "estimate" in data else None,
                options.command_limit(params))
