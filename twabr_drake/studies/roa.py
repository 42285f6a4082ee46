"""Region of attraction in the initial tilt: the largest |theta0| each controller recovers from.

"Recovers" (zero reference, from rest or from an initial rate): the robot
never tilts past the fall angle (pi/2) in a 15 s run and is upright, |theta| <
0.01 rad, for its last 5 s (settled upright, not a snapshot: a robot passing
upright at 6 s may fall at 10 s), on the nonlinear plant with the controller's
saturation (and the study's noise and delay). The bound of each sign is found by bisection on [0, pi/2) to
``tolerance`` rad, assuming that recovery is monotone in |theta0| (a tilt
beyond a failing one fails too); the reported bound recovers, the bound plus
the tolerance does not.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.solvers import ClarabelSolver
from pydrake.symbolic import Expression, MakeVectorVariable, Polynomial, TaylorExpand
from pydrake.systems.analysis import RegionOfAttraction, RegionOfAttractionOptions
from pydrake.systems.primitives import SymbolicVectorSystem

from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.lqr.design import DEFAULT_Q
from twabr_drake.errors import InputError
from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V, X
from twabr_drake.simulation.metrics import THETA_SETTLED

RECOVERY_TIME = 15.0  # s, the horizon of a recovery run
RECOVERY_HOLD = 5.0  # s upright at the end of it
RECOVERED_THETA = THETA_SETTLED  # rad, upright: |theta| below this
DEFAULT_TOLERANCE = 1e-3  # rad
# The largest tilt tried: just inside the fall angle.
MAX_TILT = 1.5  # rad, < FELL_ANGLE


def recovered(metrics: dict, horizon: float = RECOVERY_TIME) -> bool:
    """Whether a run's figures (``step_metrics``: ``fell``, ``t_final``, ``upright_time``)
    say it recovered: it ran the whole ``horizon`` (s) without falling, and has been upright
    (|theta| < ``RECOVERED_THETA``) from ``horizon - RECOVERY_HOLD`` on, to its end."""
    upright = metrics["upright_time"]
    return (not metrics["fell"] and metrics["t_final"] >= horizon - 1e-9 and upright is not None
            and upright <= horizon - RECOVERY_HOLD + 1e-9)


def largest_recovered(recovers, sign: float, tolerance: float = DEFAULT_TOLERANCE) -> float:
    """Largest t in [0, MAX_TILT] (to ``tolerance``) with ``recovers(sign * t)``, by bisection.

    Returns ``sign * t`` (0.0 if even a tilt of ``tolerance`` is not recovered).
    """
    if not tolerance > 0:
        raise InputError(f"tolerance must be > 0 rad, got {tolerance!r}")
    if recovers(sign * MAX_TILT):
        return sign * MAX_TILT
    good, bad = 0.0, MAX_TILT
    while bad - good > tolerance:
        mid = (good + bad) / 2
        if recovers(sign * mid):
            good = mid
        else:
            bad = mid
    return sign * good if good > 0 else 0.0


def tilt_range(recovers, tolerance: float = DEFAULT_TOLERANCE) -> tuple[float, float]:
    """(theta0_min, theta0_max), rad: the recovered tilt range of each sign."""
    lo = largest_recovered(recovers, -1.0, tolerance)
    return (lo if lo != 0 else 0.0), largest_recovered(recovers, 1.0, tolerance)



# ---------------------------------------------------------------- sums of squares

SOS_TAYLOR_DEGREE = 3
# Why Drake's RegionOfAttraction does not apply to an observed loop (a controller's own
# reason, if it has one, is its registry entry's ``sos_reason``).
OBSERVED_LOOP_REASON = ("the loop with the observer has 12 states (plant and estimate); the 6-state SDP alone "
                        "did not finish in 10 min on the 2-core machine")


def sos_tilt_range(params, gains, Q=None, rotor: str = "lab") -> dict:
    """Inner estimate of the tilt range from Drake's ``RegionOfAttraction`` (sums of squares).

    The model certified: the pitch plane [x, v, theta, theta_dot] (alpha =
    alpha_dot = 0 is invariant when K acts equally on both wheels, as LQR's
    does), continuous time u = -K x (no zero-order hold, no torque limit),
    dynamics replaced by their Taylor polynomial of degree 3 about upright.
    The Lyapunov candidate is z' P z with A_cl' P + P A_cl = -Q (A_cl the
    linearized loop, Q the LQR's state weight on the pitch states; Drake's
    default, Q = I, certified only 0.0385 rad); Drake searches the largest
    level set; the SDP is solved by Clarabel, which Drake ships. ``sos_theta0_max_rad``: the
    sublevel set {V <= 1} along the theta axis. ``peak_torque_n_m``: |K|
    times that tilt, to compare with the torque limit (above it, the
    certificate does not hold for the robot).
    """
    import scipy.linalg  # scipy.linalg: slow to import; only the SOS search needs it

    K = np.asarray(gains.K)
    pitch = [X, V, THETA, THETA_DOT]
    if not np.allclose(K[0, pitch], K[1, pitch], rtol=1e-9, atol=1e-12 * np.abs(K).max()):
        raise InputError("K acts unequally on the wheels: the pitch-plane model is not exact")
    z = MakeVectorVariable(4, "z")  # x, v, theta, theta_dot
    zero = Expression(0.0)
    s = np.array([z[0], z[1], zero, zero, z[2], z[3]], dtype=object)
    u = -K @ s
    with np.errstate(invalid="ignore"):
        nu_dot = numeric_dynamics(rotor, "numpy")(s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT], u[0], u[1],
                                                  *(getattr(params, k) for k in DYNAMIC_PARAMS))
    exact = [z[1], nu_dot[0], z[3], nu_dot[2]]
    at_zero = {v: 0.0 for v in z}
    poly = np.array([Polynomial(TaylorExpand(e if isinstance(e, Expression) else Expression(e), at_zero,
                                             SOS_TAYLOR_DEGREE)).ToExpression() for e in exact], dtype=object)
    system = SymbolicVectorSystem(state=z, dynamics=poly)
    options = RegionOfAttractionOptions()
    options.state_variables = z
    options.solver_id = ClarabelSolver.id()
    A, B = linearize(params, "upright", rotor)
    A_cl = (A - B @ K)[np.ix_(pitch, pitch)]
    Q_pitch = np.asarray(DEFAULT_Q if Q is None else Q, dtype=float)[np.ix_(pitch, pitch)]
    P = scipy.linalg.solve_continuous_lyapunov(A_cl.T, -Q_pitch)
    options.lyapunov_candidate = z.dot(P @ z)
    start = time.perf_counter()
    lyapunov = RegionOfAttraction(system, system.CreateDefaultContext(), options)
    solve_time = time.perf_counter() - start
    # V is quadratic: V(theta e_theta) = c theta^2 <= 1.
    c = lyapunov.Evaluate({z[0]: 0.0, z[1]: 0.0, z[2]: 1.0, z[3]: 0.0})
    theta_max = float(1 / np.sqrt(c))
    return {"sos_theta0_min_rad": -theta_max, "sos_theta0_max_rad": theta_max, "solver": "Clarabel",
            "solve_time_s": solve_time, "lyapunov_degree": Polynomial(lyapunov).TotalDegree(),
            "peak_torque_n_m": float(np.max(np.abs(K[:, THETA])) * theta_max),
            "model": "pitch plane, continuous time u = -K x, no torque limit, Taylor degree 3"}


def roa_by_controller(nominal, base, controllers, tolerance, theta_dot0=0.0, seed=0, sos=False) -> dict:
    """Nominal recovered tilt range of each controller (designed and simulated on ``nominal``,
    with the study's design choices: poles, weights, rotor); with ``sos``, Drake's
    sums-of-squares inner estimate beside it where it applies."""
    from twabr_drake.studies import robustness as rb  # it imports this module

    out = {}
    for name in controllers:
        config = rb.make_config(nominal, dataclasses.replace(base, controller=name))
        lo, hi = tilt_range(lambda th: rb.recovers(config, nominal, seed, th, theta_dot0), tolerance)
        out[name] = {"theta0_min_rad": lo, "theta0_max_rad": hi, "tolerance_rad": tolerance,
                     "theta_dot0_rad_s": theta_dot0}
        if sos:
            options = config.options
            reason = OBSERVED_LOOP_REASON if options.observed else options.spec.sos_reason
            out[name]["sos"] = ({"certified": False, "reason": reason} if reason else
                                {"certified": True, **sos_tilt_range(nominal, config.gains,
                                                                      getattr(options.settings, "Q", None),
                                                                      options.rotor)})
    return out
