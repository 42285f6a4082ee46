"""An identification experiment: balance while a reference chirp and a command dither excite the robot.

``twabr run --excite`` and ``twabr simulate --excite`` run the usual closed loop
(any controller, on the robot or the nonlinear plant) with two additions, both
deterministic (a fixed seed) so a run can be repeated:

* **A reference chirp** in distance and heading, about the run's reference
  (``--ref-x``, ``--ref-alpha``): a logarithmic sweep from ``f_low`` to
  ``f_high`` (Hz) whose amplitude falls as 1 / f^2 above the corner where it
  reaches ``x_amplitude`` / ``alpha_amplitude``, so the commanded acceleration
  stays at about ``x_accel`` (m/s^2) / ``alpha_accel`` (rad/s^2) and the robot
  stays near upright; the heading sweeps downwards while the distance sweeps
  upwards, so the two are not correlated. The sweep fades in and out over
  ``fade`` s and ends at the run's reference.
* **A command dither**: a pseudo-random binary sequence (PRBS) of
  +-``dither`` on each wheel in the command's unit (``unit``: N m for the
  ideal torque source, V for a DC motor, rad/s^2 for a stepper), independent
  right and left, each value held for ``dither_hold`` control samples, added
  after the controller (then clipped to the command's limit again), in front
  of the actuator. The feedback makes the command a function of the state; the
  dither is not, so every column of the identification's regressor is excited
  at all frequencies up to about 1 / (2 dither_hold Ts).

Sized to the actuator (:func:`sized_excitation`, what ``--excite`` runs): the
command the chirp needs is estimated from the robot's linear model in the
command's unit (the upright linearization with its actuator): per wheel, the
largest |u| of a perfect tracking of the distance sweep plus that of the
heading sweep (an upper bound: the loop does not track the sweep's upper end).
The limit it is judged against is the command's limit, or for a motor whose
wheel torque is limited (a DC motor's current limit ``torque_limit``, a
stepper's pull-out torque at rest) the command that gives that torque at rest,
whichever is lower. Where the chirp would need more than ``CHIRP_SHARE`` of
that limit its accelerations and amplitudes are scaled down to it. The dither
is ``DITHER_FRACTION`` of the limit (the BalanceBug's 0.02 N m of its 0.4 N m),
at most ``DITHER_HEADROOM`` of what the chirp leaves; the ideal torque robots
keep the 0.02 N m they were identified with (``tests/test_identify.py``)
where it fits. The amplitudes, their units and the spectrum
(:func:`describe_excitation`) go into the log's first lines (``# excitation:``,
which ``twabr identify`` reads back) and the run's JSON (``excitation``).

How long: the identification (``twabr identify``) needs the slowest sweep
frequency a few times over and some 30 s of dither; 60 s
(:data:`RECOMMENDED_DURATION`) identify the BalanceBug's inertial lumped
parameters within about 1 % (``tests/test_identify.py``). Use ``--duration``
of at least the excitation's ``duration``; the excitation is off (the plain
reference, no dither) after it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, Saturation, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from twabr_drake.errors import InputError
from twabr_drake.model.plant import TwabrPlant

RECOMMENDED_DURATION = 60.0  # s
DEFAULT_DITHER = 0.02  # N m, the torque dither the ideal torque robots were identified with (5 % of 0.4 N m)
DITHER_FRACTION = 0.05  # of the command's limit: the BalanceBug's 0.02 N m of its 0.4 N m
DITHER_HEADROOM = 0.25  # at most this part of what the chirp leaves of the limit (the feedback's own share)
CHIRP_SHARE = 0.7  # the chirp's estimated command at most this part of the limit (else the sweep is scaled down)
LOG_COMMENT = "# "  # the log's first lines: the excitation (describe_excitation), then the CSV header
EXCITATION_LINE = "# excitation: "  # a log line holding the excitation as JSON


@dataclasses.dataclass(frozen=True)
class Excitation:
    """The excitation's settings (SI units; see the module docstring).

    duration : s, length of the sweep and the dither.
    f_low, f_high : Hz, the sweep's first and last frequency.
    x_amplitude : m, distance amplitude at low frequency.
    x_accel : m/s^2, the distance sweep's acceleration amplitude above its corner.
    alpha_amplitude : rad, heading amplitude at low frequency.
    alpha_accel : rad/s^2, the heading sweep's acceleration amplitude above its corner.
    dither : PRBS amplitude on each wheel, in ``unit``.
    dither_hold : control samples each dither value is held.
    fade : s, fade-in and fade-out of the sweep.
    seed : the PRBS's random seed.
    unit : the dither's (the command's) unit: "N m", "V" or "rad/s^2".
    limit : the command's limit per wheel in ``unit`` the dither is clipped at (None: the robot's
        ``torque_limit``, the ideal torque source's).
    chirp_command : the chirp's estimated command per wheel in ``unit`` (None: not estimated).
    chirp_scale : the sweep's accelerations and amplitudes as a part of the defaults (1: as given).
    """

    duration: float = RECOMMENDED_DURATION
    f_low: float = 0.05
    f_high: float = 2.0
    x_amplitude: float = 0.15
    x_accel: float = 0.6
    alpha_amplitude: float = 0.6
    alpha_accel: float = 4.0
    dither: float = DEFAULT_DITHER
    dither_hold: int = 2
    fade: float = 2.0
    seed: int = 0
    unit: str = "N m"
    limit: float | None = None
    chirp_command: float | None = None
    chirp_scale: float = 1.0

    def __post_init__(self):
        checks = {"duration": (1.0, 1e5), "f_low": (1e-3, 50.0), "f_high": (1e-3, 50.0), "x_amplitude": (0.0, 10.0),
                  "x_accel": (0.0, 50.0), "alpha_amplitude": (0.0, 10.0), "alpha_accel": (0.0, 100.0),
                  "dither": (0.0, 1e5), "fade": (0.0, 1e4), "chirp_scale": (0.0, 1.0)}
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                raise InputError(f"excitation.{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
        if not self.f_low < self.f_high:
            raise InputError(f"excitation.f_low must be below f_high, got {self.f_low!r} >= {self.f_high!r}")
        if isinstance(self.dither_hold, bool) or not isinstance(self.dither_hold, int) or \
                not 1 <= self.dither_hold <= 1000:
            raise InputError(f"excitation.dither_hold must be an integer in [1, 1000], got {self.dither_hold!r}")
        if self.unit not in ("N m", "V", "rad/s^2"):
            raise InputError(f"excitation.unit must be one of 'N m', 'V', 'rad/s^2', got {self.unit!r}")
        if self.limit is not None and not (isinstance(self.limit, (int, float)) and 0 < self.limit <= 1e6):
            raise InputError(f"excitation.limit must be a number in (0, 1e6] ({self.unit}), got {self.limit!r}")
        if 2 * self.fade >= self.duration:
            raise InputError(f"excitation.fade must be under half the duration ({self.duration / 2:g} s), "
                             f"got {self.fade!r}")


def _sweep(t, e: Excitation, amplitude, accel, upwards: bool):
    """A log sweep whose amplitude is min(amplitude, accel / (2 pi f)^2), faded in and out."""
    ratio = e.f_high / e.f_low
    T = e.duration
    s = np.clip(t / T, 0.0, 1.0)
    if not upwards:
        s = 1.0 - s
    # instantaneous frequency f(s) = f_low ratio^s; phase = 2 pi int f dt
    f = e.f_low * ratio**s
    phase = 2 * np.pi * e.f_low * T / np.log(ratio) * (ratio**s - 1.0)
    if not upwards:
        phase = -phase
    amp = np.minimum(amplitude, accel / (2 * np.pi * f) ** 2) if accel > 0 else np.zeros_like(f)
    envelope = np.clip(np.minimum(t, T - t) / e.fade, 0.0, 1.0) if e.fade > 0 else (t <= T).astype(float)
    return amp * envelope * np.sin(phase)


def reference_samples(e: Excitation, Ts: float, offset=(0.0, 0.0)):
    """(t, [x_r, alpha_r]) sampled every Ts / 4 over the excitation, then held: m, rad."""
    t = np.arange(0.0, e.duration + Ts / 8, Ts / 4)
    x = offset[0] + _sweep(t, e, e.x_amplitude, e.x_accel, True)
    alpha = offset[1] + _sweep(t, e, e.alpha_amplitude, e.alpha_accel, False)
    return t, np.vstack([x, alpha])


def excitation_reference(e: Excitation, Ts: float, offset=(0.0, 0.0)):
    """The reference [x_r, alpha_r](t) as a pydrake first-order-hold ``PiecewisePolynomial``."""
    t, values = reference_samples(e, Ts, offset)
    return PiecewisePolynomial.FirstOrderHold(t, values)


def dither_samples(e: Excitation, Ts: float):
    """(t_k, d_k): the PRBS dither [d_r, d_l] (in ``e.unit``) of each control sample k, zero after the excitation."""
    n = int(round(e.duration / Ts))
    rng = np.random.default_rng(e.seed)
    blocks = -(-n // e.dither_hold)
    bits = rng.integers(0, 2, size=(2, blocks)) * 2.0 - 1.0
    values = np.repeat(bits, e.dither_hold, axis=1)[:, :n] * e.dither
    t = np.arange(n + 1) * Ts
    return t, np.hstack([values, np.zeros((2, 1))])


# ------------------------------------------------------------------ sized to the actuator

def effective_limit(params, actuator=None, rotor: str = "lab") -> float:
    """The command per wheel (in the command's unit) the excitation is sized against: the command's
    limit, or the command that gives the motor's wheel-torque limit at rest where that is lower
    (a DC motor's ``torque_limit``, its current limit; a stepper's pull-out torque at rest)."""
    if actuator is None or actuator.is_ideal_torque:
        return float(params.torque_limit)
    from twabr_drake.model.actuators.linear import torque_map  # start-up: --excite only

    limit = float(actuator.command_limit(params))
    _, T_u = torque_map(params, actuator, rotor)
    gain = float(np.max(np.abs(np.diag(T_u))))  # N m of wheel torque per unit of command, at rest
    torque = float(actuator.pullout(0.0)) if actuator.type == "stepper" else float(params.torque_limit)
    if gain > 0 and torque > 0:
        limit = min(limit, torque / gain)
    return limit


def chirp_command(params, actuator=None, rotor: str = "lab", e: Excitation = Excitation()) -> float:
    """Upper bound of the command per wheel (the command's unit) the chirp of ``e`` needs: the
    largest |u| of a perfect tracking of the distance sweep (both wheels alike) plus that of the
    heading sweep (the wheels opposed), from the upright linearization with the actuator,
    x(jw) = G(jw) u(jw), over the sweep's band."""
    from twabr_drake.analysis.linearize import linearize  # start-up: --excite only

    A, B = linearize(params, "upright", rotor, None if actuator is None or actuator.is_ideal_torque else actuator)
    w = 2 * np.pi * np.geomspace(e.f_low, e.f_high, 200)
    need = 0.0
    for column, output, amplitude, accel in ((B[:, 0] + B[:, 1], 0, e.x_amplitude, e.x_accel),
                                             (B[:, 0] - B[:, 1], 2, e.alpha_amplitude, e.alpha_accel)):
        gain = np.array([abs(np.linalg.solve(1j * wk * np.eye(A.shape[0]) - A, column)[output]) for wk in w])
        reference = np.minimum(amplitude, accel / w**2)
        need += float(np.max(reference / np.maximum(gain, 1e-300)))
    return need


def sized_excitation(params, actuator=None, rotor: str = "lab", duration: float = RECOMMENDED_DURATION,
                     seed: int = 0) -> Excitation:
    """The excitation for this robot in its command's unit (see the module docstring): the default
    chirp, scaled down where it would need more than ``CHIRP_SHARE`` of the limit, and a dither of
    ``DITHER_FRACTION`` of the limit (``DEFAULT_DITHER`` N m for the ideal torque source) within
    ``DITHER_HEADROOM`` of what the chirp leaves."""
    torque = actuator is None or actuator.is_ideal_torque
    unit = "N m" if torque else actuator.command_unit
    limit = effective_limit(params, actuator, rotor)
    base = Excitation(duration=duration, seed=seed, unit=unit, limit=float(
        params.torque_limit if torque else actuator.command_limit(params)))
    need = chirp_command(params, actuator, rotor, base)
    scale = min(1.0, CHIRP_SHARE * limit / need) if need > 0 else 1.0
    need *= scale
    dither = DEFAULT_DITHER if torque else DITHER_FRACTION * limit
    dither = min(dither, DITHER_HEADROOM * max(limit - need, 0.0))
    return dataclasses.replace(base, x_amplitude=scale * base.x_amplitude, x_accel=scale * base.x_accel,
                               alpha_amplitude=scale * base.alpha_amplitude, alpha_accel=scale * base.alpha_accel,
                               dither=float(dither), chirp_command=float(need), chirp_scale=float(scale))


def describe_excitation(e: Excitation, Ts: float | None = None) -> dict:
    """The excitation's amplitudes (with their units) and spectrum, as the run's JSON ``excitation`` and
    the log's ``# excitation:`` line hold them. ``Ts``: the control period (s), for the PRBS's band."""
    out = {"duration_s": e.duration, "chirp": {
        "f_low_hz": e.f_low, "f_high_hz": e.f_high, "x_amplitude_m": e.x_amplitude, "x_accel_m_s2": e.x_accel,
        "alpha_amplitude_rad": e.alpha_amplitude, "alpha_accel_rad_s2": e.alpha_accel, "fade_s": e.fade,
        "scale": e.chirp_scale},
        "dither": {"amplitude": e.dither, "unit": e.unit, "hold_samples": e.dither_hold, "seed": e.seed,
                   "limit": e.limit, "chirp_command": e.chirp_command}}
    if Ts is not None:
        out["dither"]["band_hz"] = 1.0 / (2 * e.dither_hold * Ts)  # the PRBS's power is flat to about here
        out["dither"]["sample_time_s"] = Ts
    return out


def log_comment_lines(e: Excitation, Ts: float | None = None) -> list:
    """The lines a log of the excitation starts with (before its CSV header): a readable one and
    ``# excitation: {json}`` (``twabr identify`` reads the latter back)."""
    import json  # start-up: --excite only

    return [f"{LOG_COMMENT}twabr --excite: {ExcitationPlan(e).describe()}",
            EXCITATION_LINE + json.dumps(describe_excitation(e, Ts), sort_keys=True)]


def prepend_log_lines(path, lines) -> None:
    """Put ``lines`` (comment lines) before the CSV of ``path`` (a log written already)."""
    import os  # start-up: --excite only

    text = open(path, encoding="utf-8").read()
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write("".join(line + "\n" for line in lines) + text)
    os.replace(tmp, path)


def excite_loop(e: Excitation, params, reference=(0.0, 0.0), plant=None, rotor: str = "lab", actuator=None,
                nonideal=None):
    """(reference trajectory, plant with the dither in front) for ``build_closed_loop`` /
    ``simulate_closed_loop`` / ``run_on_robot``. ``plant``: the robot's stand-in (a
    ``HardwareDriver``, ``TwabrMultibody``), default a ``TwabrPlant`` of ``params``.

    ``actuator`` (the robot's ``ActuatorConfig``, a DC motor or a stepper): a simulated plant (one
    that takes the wheel torque) gets its actuator inside, after the dither (the loop then adds
    none), and ``nonideal`` (``Nonidealities``) between the actuator and the plant; a robot's
    stand-in (the driver) takes the command as it is: its actuator is the robot's own."""
    if plant is None:
        plant = TwabrPlant(params, rotor)
    if getattr(plant, "takes_wheel_torque", False) and actuator is not None and not actuator.is_ideal_torque:
        from twabr_drake.model.actuators.nonideal import NonidealPlant  # start-up: --excite only
        from twabr_drake.model.actuators.systems import ActuatedPlant, actuator_system  # start-up: --excite only

        if nonideal is not None and nonideal.any:
            plant = NonidealPlant(plant, params, nonideal)
        plant = ActuatedPlant(plant, actuator_system(params, actuator, rotor))
    offset = tuple(float(v) for v in np.asarray(reference, dtype=float).ravel()[:2])
    limit = e.limit if e.limit is not None else params.torque_limit
    return (excitation_reference(e, params.sample_time, offset),
            dithered_plant(plant, dither_samples(e, params.sample_time), limit))


def dithered_plant(plant, dither, torque_limit: float):
    """A Diagram with the ports of ``plant`` whose ``torque`` input (the command: N m, or an
    actuator's V, rad/s^2) gets the dither (t_k, d_k) added (zero-order hold) and is clipped to
    +-``torque_limit`` (the command's limit, in its unit).

    Every output of ``plant`` is exported under its name. A plant without a
    ``status`` output (the simulated ones) gets one: the command applied
    [T_r, T_l], what the driver's status reports as ``sent_T_r, sent_T_l``.
    """
    t, values = dither
    Ts = float(t[1] - t[0])
    builder = DiagramBuilder()
    inner = builder.AddNamedSystem("robot", plant)
    source = builder.AddNamedSystem("torque_dither",
                                    TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, values)))
    # sampled at each t_k like the controller's own command, so both change together
    hold = builder.AddNamedSystem("dither_hold", ZeroOrderHold(Ts, 2))
    adder = builder.AddNamedSystem("add_dither", Adder(2, 2))
    limit = builder.AddNamedSystem("dither_torque_limit", Saturation([-torque_limit] * 2, [torque_limit] * 2))
    builder.ExportInput(adder.get_input_port(0), "torque")
    builder.Connect(source.get_output_port(), hold.get_input_port())
    builder.Connect(hold.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), limit.get_input_port())
    builder.Connect(limit.get_output_port(), inner.GetInputPort("torque"))
    for i in range(inner.num_output_ports()):
        port = inner.get_output_port(i)
        builder.ExportOutput(port, port.get_name())
    if not inner.HasOutputPort("status"):
        builder.ExportOutput(limit.get_output_port(), "status")
    diagram = builder.Build()
    diagram.set_name("dithered_" + (plant.get_name() or "plant"))
    diagram.reports_applied_torque = not inner.HasOutputPort("status")  # its status is the torque applied
    if hasattr(plant, "set_initial_state"):  # an actuated plant (its actuator's state after the lab's six)
        def set_initial_state(context, state, inner=inner):
            inner.set_initial_state(context, state)
        diagram.set_initial_state = set_initial_state
    return diagram


class ExcitationPlan:
    """The reference plan of an ``--excite`` run (as ``reference_plan.TrajectoryPlan``: followed as given)."""

    mode = "trajectory"
    ramp_time = 0.0
    rates = None

    def __init__(self, excitation: Excitation):
        self.excitation = excitation

    def describe(self) -> str:
        e = self.excitation
        return (f"reference: excitation (--excite) for {e.duration:g} s: chirp {e.f_low:g}-{e.f_high:g} Hz, "
                f"x +-{e.x_amplitude:g} m (<= {e.x_accel:g} m/s^2), alpha +-{e.alpha_amplitude:g} rad "
                f"(<= {e.alpha_accel:g} rad/s^2), PRBS dither +-{e.dither:.3g} {e.unit} per wheel on the command "
                f"(held {e.dither_hold} samples, seed {e.seed}"
                + (f", limit {e.limit:g} {e.unit}" if e.limit is not None else "") + "), about the given reference")
