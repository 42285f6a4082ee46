"""An identification experiment: balance while a reference chirp and a torque dither excite the robot.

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
* **A torque dither**: a pseudo-random binary sequence (PRBS) of
  +-``dither`` N m on each wheel, independent right and left, each value held
  for ``dither_hold`` control samples, added after the controller (then
  clipped to the torque limit again). The feedback makes the torque a function
  of the state; the dither is not, so every column of the identification's
  regressor is excited at all frequencies up to about 1 / (2 dither_hold Ts).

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


@dataclasses.dataclass(frozen=True)
class Excitation:
    """The excitation's settings (SI units; see the module docstring).

    duration : s, length of the sweep and the dither.
    f_low, f_high : Hz, the sweep's first and last frequency.
    x_amplitude : m, distance amplitude at low frequency.
    x_accel : m/s^2, the distance sweep's acceleration amplitude above its corner.
    alpha_amplitude : rad, heading amplitude at low frequency.
    alpha_accel : rad/s^2, the heading sweep's acceleration amplitude above its corner.
    dither : N m, PRBS amplitude on each wheel.
    dither_hold : control samples each dither value is held.
    fade : s, fade-in and fade-out of the sweep.
    seed : the PRBS's random seed.
    """

    duration: float = RECOMMENDED_DURATION
    f_low: float = 0.05
    f_high: float = 2.0
    x_amplitude: float = 0.15
    x_accel: float = 0.6
    alpha_amplitude: float = 0.6
    alpha_accel: float = 4.0
    dither: float = 0.02
    dither_hold: int = 2
    fade: float = 2.0
    seed: int = 0

    def __post_init__(self):
        checks = {"duration": (1.0, 1e5), "f_low": (1e-3, 50.0), "f_high": (1e-3, 50.0), "x_amplitude": (0.0, 10.0),
                  "x_accel": (0.0, 50.0), "alpha_amplitude": (0.0, 10.0), "alpha_accel": (0.0, 100.0),
                  "dither": (0.0, 100.0), "fade": (0.0, 1e4)}
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                raise InputError(f"excitation.{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
        if not self.f_low < self.f_high:
            raise InputError(f"excitation.f_low must be below f_high, got {self.f_low!r} >= {self.f_high!r}")
        if isinstance(self.dither_hold, bool) or not isinstance(self.dither_hold, int) or \
                not 1 <= self.dither_hold <= 1000:
            raise InputError(f"excitation.dither_hold must be an integer in [1, 1000], got {self.dither_hold!r}")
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
    """(t_k, d_k): the PRBS dither [d_r, d_l] (N m) of each control sample k, zero after the excitation."""
    n = int(round(e.duration / Ts))
    rng = np.random.default_rng(e.seed)
    blocks = -(-n // e.dither_hold)
    bits = rng.integers(0, 2, size=(2, blocks)) * 2.0 - 1.0
    values = np.repeat(bits, e.dither_hold, axis=1)[:, :n] * e.dither
    t = np.arange(n + 1) * Ts
    return t, np.hstack([values, np.zeros((2, 1))])


def excite_loop(e: Excitation, params, reference=(0.0, 0.0), plant=None, rotor: str = "lab"):
    """(reference trajectory, plant with the dither in front) for ``build_closed_loop`` /
    ``simulate_closed_loop`` / ``run_on_robot``. ``plant``: the robot's stand-in (a
    ``HardwareDriver``, ``TwabrMultibody``), default a ``TwabrPlant`` of ``params``."""
    if plant is None:
        plant = TwabrPlant(params, rotor)
    offset = tuple(float(v) for v in np.asarray(reference, dtype=float).ravel()[:2])
    return (excitation_reference(e, params.sample_time, offset),
            dithered_plant(plant, dither_samples(e, params.sample_time), params.torque_limit))


def dithered_plant(plant, dither, torque_limit: float):
    """A Diagram with the ports of ``plant`` whose ``torque`` input gets the dither
    (t_k, d_k) added (zero-order hold) and is clipped to +-``torque_limit``.

    Every output of ``plant`` is exported under its name. A plant without a
    ``status`` output (the simulated ones) gets one: the torque applied
    [T_r, T_l] (N m), what the driver's status reports as ``sent_T_r, sent_T_l``.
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
                f"(<= {e.alpha_accel:g} rad/s^2), PRBS torque dither +-{e.dither:g} N m per wheel "
                f"(seed {e.seed}), about the given reference")
