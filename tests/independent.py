"""An independent closed loop for checking the README's figures (issue 24).

Nothing here uses the project's controllers, observer, discretization, closed-loop
diagram or metrics: only the equations of motion (``twabr_drake.model.dynamics``,
the derivation checked against the lab in tests/test_derivation.py) and the robot
files. The linear model is linearized here by central differences and discretized
by the matrix exponential; gains come from scipy's ``place_poles`` / ``solve_discrete_are``
or are passed in (from ``twabr design --json``); the loop runs with
``scipy.integrate.solve_ivp`` between samples, the torque held (zero-order hold).

The discrete loop, as the README and the lab describe it, sample k at t_k = k Ts:

- state feedback: u(k) = sat(-K x(t_k) + N y_r);
- prediction observer: xi(k) = A_d xi(k-1) + B_d u(k-1) + L (y(k-1) - C xi(k-1)),
  xi(0) = 0, u(k) = sat(-K xi(k) + N y_r), y = [x, alpha, theta];
- LQI: u(k) = sat(-K_x x(k) - K_i q(k) + N y_r), q(k+1) = q(k) + Ts (y_r - C_t x(k)),
  q held while a wheel's unclipped command is beyond the limit (conditional integration).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import scipy.integrate
import scipy.linalg

from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics

X, V, ALPHA, ALPHA_DOT, THETA, THETA_DOT = range(6)
C_MEAS = np.eye(6)[[X, ALPHA, THETA]]
C_TRACK = np.eye(6)[[X, ALPHA]]
FELL = np.pi / 2


def cli_json(*args, cwd=None):
    """``twabr ARGS --json`` as a user runs it; the parsed output."""
    proc = subprocess.run([sys.executable, "-m", "twabr_drake.cli", *map(str, args), "--json"], capture_output=True,
                          text=True, timeout=900, cwd=cwd)
    assert proc.returncode in (0, 4, 5), proc.stderr  # 4: fell, 5: did not settle (simulate)
    return json.loads(proc.stdout)


class Model:
    """The robot's equations of motion x_dot = f(x, u), x = [x, v, alpha, alpha_dot, theta, theta_dot]."""

    def __init__(self, params, rotor="lab"):
        self.params = params
        self._nu_dot = numeric_dynamics(rotor, "math")
        self._p = [float(getattr(params, k)) for k in DYNAMIC_PARAMS]
        self.Ts = params.sample_time
        self.limit = params.torque_limit

    def f(self, s, u):
        v_dot, alpha_ddot, theta_ddot = self._nu_dot(s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT],
                                                     u[0], u[1], *self._p)
        return np.array([s[V], v_dot, s[ALPHA_DOT], alpha_ddot, s[THETA_DOT], theta_ddot])

    def linearized(self, h=1e-6):
        """(A, B) at the upright rest state by central differences."""
        x0, u0 = np.zeros(6), np.zeros(2)
        A = np.column_stack([(self.f(x0 + h * e, u0) - self.f(x0 - h * e, u0)) / (2 * h) for e in np.eye(6)])
        B = np.column_stack([(self.f(x0, u0 + h * e) - self.f(x0, u0 - h * e)) / (2 * h) for e in np.eye(2)])
        return A, B

    def discrete(self):
        """(A_d, B_d): zero-order hold of the linearization, by the matrix exponential."""
        A, B = self.linearized()
        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 8))]]) * self.Ts)
        return E[:6, :6], E[:6, 6:]


def place(A_d, B_d, poles_s, Ts):
    """Discrete pole placement of continuous poles (1/s) by scipy."""
    import scipy.signal

    return scipy.signal.place_poles(A_d, B_d, np.exp(np.asarray(poles_s, dtype=complex) * Ts)).gain_matrix


@dataclasses.dataclass
class Run:
    t: np.ndarray  # (n,) s, the samples t_k
    x: np.ndarray  # (n, 6) plant state at t_k
    u: np.ndarray  # (n, 2) torque applied over [t_k, t_k+1)
    command: np.ndarray  # (n, 2) before the limit
    fell: bool


def simulate(model, K, N=None, reference=(0.0, 0.0), theta0=0.0, duration=10.0, L=None, K_i=None,
             disturbance=(0.0, 0.0), A_d=None, B_d=None, limit=True, rtol=1e-9, atol=1e-11, delay=False):
    """The discrete loop of the module docstring on the nonlinear model; stops when |theta| > pi/2.
    ``delay``: one sample of actuation delay (the plant gets sat(command(k-1)) over [t_k, t_k+1))."""
    Ts = model.Ts
    K = np.asarray(K, dtype=float)
    N = np.zeros((2, 2)) if N is None else np.asarray(N, dtype=float)
    ref = reference if callable(reference) else (lambda k, _r=tuple(reference): _r)  # y_r(k)
    d = np.asarray(disturbance, dtype=float)
    if L is not None and (A_d is None or B_d is None):
        A_d, B_d = model.discrete()
    n = int(round(duration / Ts)) + 1
    x = np.zeros(6)
    x[THETA] = theta0
    xi = np.zeros(6)  # observer estimate
    q = np.zeros(2)  # LQI integrator
    xs, us, cs = [], [], []
    fell = False
    lim = model.limit if limit else np.inf
    for k in range(n):
        xs.append(x.copy())
        r = np.asarray(ref(k), dtype=float)
        if L is not None:
            if k > 0:
                xi = A_d @ xi_prev + B_d @ u_prev + np.asarray(L) @ (y_prev - C_MEAS @ xi_prev)
            feedback = xi
        else:
            feedback = x
        command = -K @ feedback + N @ r
        if K_i is not None:
            command = command - np.asarray(K_i) @ q
            if np.all(np.abs(command) <= lim):
                q = q + Ts * (r - C_TRACK @ x)
        u = np.clip(command, -lim, lim)
        if delay:
            u, held = (np.zeros(2) if k == 0 else held), u
        us.append(u)
        cs.append(command)
        if L is not None:
            # the observer is fed the command within the limit (before the delay), as the robot's
            xi_prev, u_prev, y_prev = xi.copy(), np.clip(command, -lim, lim), C_MEAS @ x
        if k == n - 1:
            break
        sol = scipy.integrate.solve_ivp(lambda t, s: model.f(s, u + d), (0.0, Ts), x, method="DOP853",
                                        rtol=rtol, atol=atol)
        x = sol.y[:, -1]
        if abs(x[THETA]) > FELL:
            fell = True
            xs.append(x.copy())
            us.append(u)
            cs.append(command)
            break
    return Run(np.arange(len(xs)) * Ts, np.array(xs), np.array(us), np.array(cs), fell)


def settling_time(run, reference):
    """The README's criterion: the first sample from which on |theta| < 0.01 rad and x, alpha
    stay within 2 % of their steps (at least 2 mm / 2 mrad); None if not settled at the end."""
    bx = max(0.02 * abs(reference[0]), 0.002)
    ba = max(0.02 * abs(reference[1]), 0.002)
    inside = ((np.abs(run.x[:, THETA]) < 0.01) & (np.abs(run.x[:, X] - reference[0]) <= bx)
              & (np.abs(run.x[:, ALPHA] - reference[1]) <= ba))
    if run.fell or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(run.t[0] if outside.size == 0 else run.t[outside[-1] + 1])


def recovers(model, K, theta0, L=None, K_i=None, duration=15.0, hold=5.0):
    """The README's region-of-attraction criterion: never past pi/2 in ``duration`` s, and
    |theta| < 0.01 rad at every sample of its last ``hold`` s (settled upright)."""
    run = simulate(model, K, theta0=theta0, duration=duration, L=L, K_i=K_i, rtol=1e-8, atol=1e-10)
    last = run.t >= duration - hold - 1e-9
    return not run.fell and run.t[-1] >= duration - 1e-9 and bool(np.all(np.abs(run.x[last, THETA]) < 0.01))
