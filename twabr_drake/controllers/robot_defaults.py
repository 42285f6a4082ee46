"""Default controller settings scaled to the robot (issue 22 item 2).

The fixed defaults (``DEFAULT_Q``, ``DEFAULT_R``, ``DEFAULT_Q_I``, ``DEFAULT_POLES``,
``DEFAULT_OBSERVER_POLES``) were tuned on the BalanceBug. A command that loads a robot
file uses these instead, made from that robot's own numbers, so that every controller
(and its ``design --auto``) starts from settings of the right size on a new robot:

* **time scale** tau = 1/p, with p (1/s) the unstable pitch eigenvalue of the open loop
  (upright, lab rotor convention), how fast the robot falls: 9.816 1/s for the BalanceBug,
  7.43 1/s for the NXTway-GS.
* **position scale** x_s = l (m), the axle to the body's centre of mass: the robot's size.
* **heading scale** alpha_s = 0.1 rad: a heading error is an angle, whatever the size.
* **tilt scale** theta_s = tilt_limit / 16 (0.05 rad at the default 0.8 rad limit, the
  ``link: tilt_limit`` of the file): the excursion of normal balancing, far from the fault.
* **torque scale** u_s = the torque limit (N m).

LQR, LQI and MPC weights by Bryson's rule, 1 / (acceptable excursion)^2: Q = diag(x_s, v_s,
alpha_s, alpha_dot_s, theta_s, theta_dot_s)^-2 with each rate the excursion over a time
(v_s = x_s / T_v, ...), R = u_s^-2 I, and Q_i the position and heading excursions held for
T_i. The times are the BalanceBug's (T_v 0.2 s, T_alpha 0.1 s, T_theta 0.05 s, T_i 1 s) times
tau / tau_BalanceBug, so the BalanceBug gets exactly its former defaults. Poles: the former
defaults (state feedback -2.5 ... -14 1/s, observer -20 ... -30 1/s) times p / p_BalanceBug.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.analysis.linearize import linearize
from twabr_drake.estimation.observer import DEFAULT_OBSERVER_POLES
from twabr_drake.model.params import RobotParams
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT

# The BalanceBug (models/balancebug.yaml), which the fixed defaults were tuned on;
# tests/test_robust_design.py checks these against the packaged file.
REFERENCE_PITCH_RATE = 9.815817593579771  # 1/s, its unstable open-loop eigenvalue
REFERENCE_TILT_LIMIT = DEFAULT_TILT_LIMIT  # rad
# Its defaults' times, s (each rate's scale is its excursion over this time).
DRIVE_TIME = 0.2  # x 0.1 m over it: v 0.5 m/s
TURN_TIME = 0.1  # alpha 0.1 rad: alpha_dot 1 rad/s
TILT_TIME = 0.05  # theta 0.05 rad: theta_dot 1 rad/s
INTEGRAL_TIME = 1.0  # the integrals: 0.1 m s, 0.1 rad s
HEADING_SCALE = 0.1  # rad
TILT_FRACTION = 1 / 16  # theta_s = tilt limit / 16
# The BalanceBug's pole placement defaults (1/s); controllers/pole/settings.py's DEFAULT_POLES.
REFERENCE_POLES = (-2.5, -3.5, -4.0, -5.0, -10.0, -14.0)
SCALED_FIELDS = ("Q", "R", "Q_i", "poles")


def pitch_rate(params: RobotParams) -> float:
    """p, 1/s: the largest real part of the upright open loop's eigenvalues (lab rotor
    convention); if the model is not unstable (a robot file that hangs), sqrt(g / l)."""
    A, _ = linearize(params, "upright", "lab")
    p = float(np.max(np.real(np.linalg.eigvals(A))))
    return p if p > 1e-6 else float(np.sqrt(params.g / params.l))


def excursions(params: RobotParams, tilt_limit: float = DEFAULT_TILT_LIMIT, p: float | None = None) -> dict:
    """Bryson's acceptable excursions (SI units): ``state`` (6,) and ``integral`` (2,), ``torque``;
    ``p``: the pitch rate if known (default :func:`pitch_rate`)."""
    ratio = REFERENCE_PITCH_RATE / (pitch_rate(params) if p is None else p)  # time scale over the BalanceBug's
    x_s, alpha_s, theta_s = params.l, HEADING_SCALE, TILT_FRACTION * tilt_limit
    state = np.array([x_s, x_s / (DRIVE_TIME * ratio), alpha_s, alpha_s / (TURN_TIME * ratio),
                      theta_s, theta_s / (TILT_TIME * ratio)])
    integral = np.array([x_s, alpha_s]) * INTEGRAL_TIME * ratio
    return {"state": state, "integral": integral, "torque": float(params.torque_limit)}


def robot_defaults(settings_type, params: RobotParams, tilt_limit: float = DEFAULT_TILT_LIMIT) -> dict:
    """{field: value} of the fields of ``settings_type`` that are scaled to the robot
    (``SCALED_FIELDS``: Q, R, Q_i, poles)."""
    names = {f for f in getattr(settings_type, "__dataclass_fields__", {})}
    if not names & set(SCALED_FIELDS):
        return {}
    p = pitch_rate(params)
    e = excursions(params, tilt_limit, p)
    scale = p / REFERENCE_PITCH_RATE
    values = {"Q": np.diag(1 / e["state"] ** 2), "R": np.diag(1 / np.array([e["torque"]] * 2) ** 2),
              "Q_i": np.diag(1 / e["integral"] ** 2), "poles": tuple(scale * p for p in REFERENCE_POLES)}
    return {k: v for k, v in values.items() if k in names}


def default_observer_poles(params: RobotParams) -> tuple:
    """The observer's default poles (1/s), ``DEFAULT_OBSERVER_POLES`` times p / p_BalanceBug."""
    scale = pitch_rate(params) / REFERENCE_PITCH_RATE
    return tuple(scale * p for p in DEFAULT_OBSERVER_POLES)
