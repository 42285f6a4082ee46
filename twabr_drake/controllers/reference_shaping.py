"""Feasible references: the nominal step check and a rate-limited reference.

A step of the reference y_r = [x_r, alpha_r] drives the linear nominal closed
loop x(k+1) = (A_d - B_d K) x(k) + B_d N y_r, u(k) = -K x(k) + N y_r (lab eqs
22-26) from rest. :func:`step_peaks` gives its peak wheel torque and peak tilt;
if either is beyond its limit the step is not feasible (the real robot
saturates, and a large tilt leaves the linear model's range: it falls).

:class:`ReferenceShaper` (a Drake system) instead moves the reference to the
target at a limited rate. For a reference whose increments are at most
rho Ts per sample, the linear response is bounded by rho times the l1 norm of
the step response (superposition of steps):

    |u(k)| <= rho * Ts * sum_j |s_u(j)|,   |theta(k)| <= rho * Ts * sum_j |s_theta(j)|,

so :func:`plan_reference` picks the ramp time T (both components arrive
together) that keeps these bounds within :data:`SHAPING_MARGIN` of the torque
and tilt limits: the nominal robot gets there without saturating or tipping.
A step is feasible when its own nominal peaks are within the same margin.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linear_design import NUM_REFERENCES
from twabr_drake.controllers.design import Design
from twabr_drake.controllers.lqi.design import augmented_model
from twabr_drake.model.plant import THETA
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT
from twabr_drake.numeric import format_compare

# A step's nominal peaks, and the shaped reference's bounds, stay within this
# fraction of the limits, leaving the rest for disturbances, the initial tilt
# and the nonlinearity (sin(theta), the saturation).
SHAPING_MARGIN = 0.5
# A step is feasible with its nominal peak torque up to the limit itself (no saturation: the
# linear model holds), and its nominal tilt within ``margin`` of the tilt limit.
STEP_TORQUE_MARGIN = 1.0
# The step response is summed until the slowest closed-loop mode decays to this.
RESPONSE_DECAY = 1e-9
MAX_RESPONSE_SAMPLES = 200_000


def loop_matrices(design: Design):
    """(F, G, K_z): the nominal closed loop z(k+1) = F z(k) + G y_r, u(k) = -K_z z(k) + N y_r
    of a ``Design`` (its model's A_d, B_d, Ts and its gains).

    z = x for state feedback; with integral action (``K_i``, LQI) z = [x; xi],
    xi(k+1) = xi(k) + Ts (y_r - C_t x(k)) (C_t: the model's tracked outputs [x, alpha]).
    """
    A_d, B_d, K, N = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (design.A_d, design.B_d, design.K,
                                                                          design.N))
    if design.K_i is None:
        return A_d - B_d @ K, B_d @ N, K
    K_i, Ts = design.K_i, check_sample_time(design.Ts)
    C_t = np.asarray(design.model.C_track, dtype=float)
    A_z, B_z = augmented_model(A_d, B_d, C_t, Ts)
    K_z = np.hstack([K, np.asarray(K_i, dtype=float)])
    p = C_t.shape[0]
    G = B_z @ N + np.vstack([np.zeros((A_d.shape[0], p)), Ts * np.eye(p)])
    return A_z - B_z @ K_z, G, K_z


def step_response(design: Design, reference, n_samples=None):
    """Nominal closed-loop response of a ``Design`` to a step of ``reference`` from rest
    (with the integrator when it has a ``K_i``; see :func:`loop_matrices`).

    Returns
    -------
    u : (n, 2) ndarray, N m, the torques u(0), u(1), ...
    theta : (n,) ndarray, rad
    """
    F, G, K_z = loop_matrices(design)
    N = np.atleast_2d(np.asarray(design.N, dtype=float))
    if n_samples is None:
        radius = float(np.max(np.abs(np.linalg.eigvals(F))))
        if not radius < 1:
            raise InputError(f"the nominal closed loop is not stable (spectral radius {radius:.6g} >= 1)")
        n_samples = int(min(MAX_RESPONSE_SAMPLES, max(10, math.ceil(math.log(RESPONSE_DECAY) / math.log(radius)))))
    r = np.asarray(reference, dtype=float)
    f, g = G @ r, N @ r
    z = np.zeros((n_samples, F.shape[0]))  # z(0) = 0, z(k) = sum_{j<k} F^j f
    z[1:] = np.cumsum(_powers_times(F, f, n_samples - 1), axis=0)
    return g - z @ K_z.T, z[:, THETA].copy()


def _powers_times(F, f, n):
    """Rows F^0 f, F^1 f, ..., F^(n-1) f, by doubling: log2(n) products, not n (this is
    ``design --auto``'s hot path: a slow loop needs up to ``MAX_RESPONSE_SAMPLES``)."""
    out = np.empty((max(n, 1), f.size))
    out[0] = f
    filled, power = 1, F
    while filled < n:
        more = min(filled, n - filled)
        out[filled:filled + more] = out[:more] @ power.T
        filled += more
        power = power @ power
    return out[:n]


@dataclasses.dataclass(frozen=True)
class StepPeaks:
    """Peaks of the nominal response to one reference step, and its l1 norms."""

    torque: float  # N m, max over samples and wheels of |u|
    tilt: float  # rad, max |theta|
    torque_l1: float  # N m s, max over wheels of Ts sum |u(k)|
    tilt_l1: float  # rad s, Ts sum |theta(k)|


def step_peaks(design: Design, reference) -> StepPeaks:
    """Peak torque and tilt of a ``Design``'s nominal closed-loop response to a step to
    ``reference`` (with LQI's integrator when it has a ``K_i``)."""
    Ts = check_sample_time(design.Ts)
    u, theta = step_response(design, reference)
    return StepPeaks(float(np.max(np.abs(u))), float(np.max(np.abs(theta))),
                     float(Ts * np.max(np.sum(np.abs(u), axis=0))), float(Ts * np.sum(np.abs(theta))))


@dataclasses.dataclass(frozen=True)
class ReferencePlan:
    """How the reference reaches its target.

    mode : "step" (feasible as a step: its nominal peaks within ``margin``
        of the limits), or "shaped" (rate limited, arriving after ``ramp_time``, s).
    rates : (2,) m/s and rad/s, the rate limits of the shaped reference
        (``inf`` for a step).
    peaks : the nominal step's peaks.
    """

    mode: str
    target: tuple
    rates: tuple
    ramp_time: float
    peaks: StepPeaks
    torque_limit: float
    tilt_limit: float
    margin: float
    torque_checked: bool = True  # False: the controller keeps the torque limit itself (MPC), tilt checked only
    unit: str = "N m"  # of the command and its limit: an actuator's (V for a DC motor, rad/s^2 for a stepper)
    reason: str = ""  # another check's reason the step was shaped (a stepper's pull-out torque)
    step_torque_margin: float = STEP_TORQUE_MARGIN  # the fraction of the limit a step's nominal peak may use

    def describe(self) -> str:
        """One line for the command's output: the step, or the ramp and which nominal peak
        was beyond its bound; every peak printed beside its bound so that the comparison reads true."""
        x_r, alpha_r = self.target
        torque, tilt = peak_clauses(self.peaks, self.torque_limit, self.tilt_limit, self.margin, self.unit,
                                    self.step_torque_margin)
        kept = (f"; the {_command(self.unit)} is the controller's own to limit: it keeps {self.torque_limit:g} "
                f"{self.unit}, its unconstrained nominal peak {self.peaks.torque:.4g} {self.unit}")
        if self.mode == "step":
            checked = f"{torque} and {tilt}" if self.torque_checked else tilt
            return (f"reference: step to x = {x_r:g} m, alpha = {alpha_r:g} rad; nominal {checked}"
                    f"{'' if self.torque_checked else kept}")
        peaks = [c for c, ok in ((torque, self.torque_ok or not self.torque_checked), (tilt, self.tilt_ok))
                 if not ok]
        beyond = ([f"nominal {' and '.join(peaks)}"] if peaks else []) + ([self.reason] if self.reason else [])
        return (f"reference: shaped, a ramp to x = {x_r:g} m, alpha = {alpha_r:g} rad in {self.ramp_time:.3g} s "
                f"(at most {self.rates[0]:.3g} m/s, {self.rates[1]:.3g} rad/s); as a step, "
                f"{'; and '.join(beyond)}")

    @property
    def torque_ok(self) -> bool:
        """The nominal step's peak torque within ``step_torque_margin`` of the torque limit."""
        return self.peaks.torque <= self.step_torque_margin * self.torque_limit

    @property
    def tilt_ok(self) -> bool:
        """The nominal step's peak tilt within ``margin`` of the tilt limit."""
        return self.peaks.tilt <= self.margin * self.tilt_limit


def _command(unit: str) -> str:
    """What the controller commands: "torque" (N m), else the actuator's "command" (V, rad/s^2)."""
    return "torque" if unit == "N m" else "command"


def peak_clauses(peaks: StepPeaks, torque_limit: float, tilt_limit: float, margin: float,
                 unit: str = "N m", step_torque_margin: float = STEP_TORQUE_MARGIN) -> tuple[str, str]:
    """("peak torque 0.3802 N m > the torque limit 0.38 N m", "peak tilt 0.2 rad <= 0.4 rad (0.5 of the
    tilt limit 0.8 rad)"): each nominal peak against its bound, with the comparison that holds, printed
    with the digits that make it read true (:func:`twabr_drake.numeric.format_compare`). ``unit``: the
    command's (an actuator's V or rad/s^2: "peak command 7.9 V <= the command limit 8 V");
    ``step_torque_margin``: the fraction of the limit the peak may use ("0.9 of the torque limit")."""
    torque_bound = step_torque_margin * torque_limit
    value, bound = format_compare(peaks.torque, torque_bound)
    sign = ">" if peaks.torque > torque_bound else "<="
    what = _command(unit)
    where = f"the {what} limit" if step_torque_margin == 1 else f"{step_torque_margin:g} of the {what} limit"
    torque = f"peak {what} {value} {unit} {sign} {where} {bound} {unit}"
    tilt_bound = margin * tilt_limit
    value, bound = format_compare(peaks.tilt, tilt_bound)
    sign = ">" if peaks.tilt > tilt_bound else "<="
    tilt = f"peak tilt {value} rad {sign} {bound} rad ({margin:g} of the tilt limit {tilt_limit:g} rad)"
    return torque, tilt


class InfeasibleStep(InputError):
    """A reference step beyond the limits; ``reason``: which peak, how far."""

    def __init__(self, reason: str, reference):
        self.reason = reason
        super().__init__(f"reference [{reference[0]:g} m, {reference[1]:g} rad] is not feasible as a step: {reason}; "
                         "use a smaller step, or shape it (--shape-reference, the default)")


def plan_reference(design: Design, reference, torque_limit: float, tilt_limit: float = DEFAULT_TILT_LIMIT,
                   shape: bool = False, check_torque: bool = True, margin: float = SHAPING_MARGIN,
                   max_rates=(math.inf, math.inf), unit: str = "N m",
                   step_torque_margin: float = STEP_TORQUE_MARGIN) -> ReferencePlan:
    """Check a step to ``reference`` against the limits; shape it or refuse it.

    Parameters
    ----------
    design : the loop's ``Design`` (its model's A_d, B_d, Ts; K, N, and K_i for LQI,
        whose nominal loop then includes the integrator, :func:`loop_matrices`).
    reference : (2,) m, rad; the robot starts at rest at [0, 0].
    torque_limit : N m per wheel (an actuator's command limit, in ``unit``). tilt_limit : rad.
    shape : if the step is not feasible, plan a rate-limited reference
        (``True``) or raise ``ValueError`` (``False``).
    check_torque : ``False`` for a controller that keeps the torque limit
        itself (MPC): then a step is checked for its tilt only (the shaped
        reference still keeps the unconstrained loop's torque bound).
    max_rates : (2,) m/s, rad/s; upper bounds on the shaped reference's rates
        (e.g. ``margin`` times the MPC's speed bound ``v_max``).
    step_torque_margin : fraction of the torque limit a step's nominal peak torque may
        use (1: up to the limit, where the linear model still holds; ``twabr run``
        leaves headroom for the robot's sensing errors).
    margin : fraction of the limits a step's nominal peaks, and the shaped
        reference's bounds, may use. A step that uses more leaves the linear
        model's range: a 2.2 m step of the BalanceBug under the observer, peak
        tilt 0.77 rad nominally, saturates and falls on the nonlinear plant.
    """
    reference = tuple(float(v) for v in reference)
    for name, value in (("torque_limit", torque_limit), ("tilt_limit", tilt_limit)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    for name, value in (("margin", margin), ("step_torque_margin", step_torque_margin)):
        if not 0 < value <= 1:
            raise InputError(f"{name} must be in (0, 1], got {value!r}")
    peaks = step_peaks(design, reference)
    Ts = design.Ts
    # The torque is linear up to the limit; the tilt is where the model's nonlinearity bites.
    torque_ok = not check_torque or peaks.torque <= step_torque_margin * torque_limit
    tilt_ok = peaks.tilt <= margin * tilt_limit
    if torque_ok and tilt_ok:
        return ReferencePlan("step", reference, (math.inf, math.inf), 0.0, peaks, torque_limit, tilt_limit, margin,
                             check_torque, unit, step_torque_margin=step_torque_margin)
    if not shape:
        torque, tilt = peak_clauses(peaks, torque_limit, tilt_limit, margin, unit, step_torque_margin)
        what = [c for c, ok in ((torque, torque_ok), (tilt, tilt_ok)) if not ok]
        raise InfeasibleStep(f"the nominal closed loop reaches {' and '.join(what)}", reference)
    # Ramp time T: bounds peaks.torque_l1 / T <= margin * torque_limit and the same for the tilt.
    T = max(peaks.tilt_l1 / (margin * tilt_limit), peaks.torque_l1 / (margin * torque_limit), Ts,
            *(abs(v) / cap for v, cap in zip(reference, max_rates)))
    rates = tuple(abs(v) / T for v in reference)
    return ReferencePlan("shaped", reference, rates, T, peaks, torque_limit, tilt_limit, margin, check_torque, unit,
                         step_torque_margin=step_torque_margin)


class ReferenceShaper(LeafSystem):
    """A rate-limited reference, period Ts.

    At every sample the output ``reference`` r(k) moves towards the input
    ``target`` by at most ``rates * Ts`` per component:
    r(k+1) = r(k) + clip(target - r(k), -rates Ts, rates Ts), r(0) =
    ``initial``. Wire it between the reference source and the controller's
    ``reference`` input.

    .. code-block:: yaml

        name: ReferenceShaper
        input_ports:
        - target
        output_ports:
        - reference

    Parameters
    ----------
    rates : (2,) array_like, m/s and rad/s, >= 0 (``inf``: no limit, 0: hold).
    Ts : float, s.
    initial : (2,) array_like, m and rad; default zero.
    """

    def __init__(self, rates, Ts, initial=None):
        super().__init__()
        self.rates = np.asarray(rates, dtype=float).reshape(NUM_REFERENCES)
        if not np.all(self.rates >= 0):  # also refuses NaN
            raise InputError(f"rates must be >= 0 (m/s, rad/s), got {self.rates.tolist()}")
        self.Ts = check_sample_time(Ts)
        initial = np.zeros(NUM_REFERENCES) if initial is None else np.asarray(initial, dtype=float)
        self._step = self.rates * self.Ts
        self._target = self.DeclareVectorInputPort("target", NUM_REFERENCES)
        self._r = self.DeclareDiscreteState(BasicVector(initial.reshape(NUM_REFERENCES)))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self._update)
        self.DeclareStateOutputPort("reference", self._r)

    def _update(self, context, discrete_state):
        r = context.get_discrete_state(self._r).CopyToVector()
        target = self._target.Eval(context)
        discrete_state.set_value(self._r, r + np.clip(target - r, -self._step, self._step))
