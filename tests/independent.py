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
    wheel_torque: np.ndarray | None = None  # (n, 2) N m at t_k, u(k-1) held (an actuator model's; else None)


def simulate(model, K, N=None, reference=(0.0, 0.0), theta0=0.0, duration=10.0, L=None, K_i=None,
             disturbance=(0.0, 0.0), A_d=None, B_d=None, limit=True, rtol=1e-9, atol=1e-11, delay=False,
             substeps=None):
    """The discrete loop of the module docstring on the nonlinear model; stops when |theta| > pi/2.
    ``delay``: one sample of actuation delay (the plant gets sat(command(k-1)) over [t_k, t_k+1)).
    A model with more than the lab's six states (``model.num_states``: an actuator's) starts them at
    zero; the loop feeds back and measures the first six. ``substeps``: integrate each sample by
    that many classical RK4 steps instead of ``solve_ivp`` (faster; see :func:`rk4`)."""
    Ts = model.Ts
    K = np.asarray(K, dtype=float)
    N = np.zeros((2, 2)) if N is None else np.asarray(N, dtype=float)
    ref = reference if callable(reference) else (lambda k, _r=tuple(reference): _r)  # y_r(k)
    d = np.asarray(disturbance, dtype=float)
    if L is not None and (A_d is None or B_d is None):
        A_d, B_d = model.discrete()
    n = int(round(duration / Ts)) + 1
    x = np.zeros(getattr(model, "num_states", 6))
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
            feedback = x[:6]
        command = -K @ feedback + N @ r
        if K_i is not None:
            command = command - np.asarray(K_i) @ q
            if np.all(np.abs(command) <= lim):
                q = q + Ts * (r - C_TRACK @ x[:6])
        u = np.clip(command, -lim, lim)
        if delay:
            u, held = (np.zeros(2) if k == 0 else held), u
        us.append(u)
        cs.append(command)
        if L is not None:
            # the observer is fed the command within the limit (before the delay), as the robot's
            xi_prev, u_prev, y_prev = xi.copy(), np.clip(command, -lim, lim), C_MEAS @ x[:6]
        if k == n - 1:
            break
        if substeps:
            x = rk4(lambda s, _u=u + d: model.f(s, _u), x, Ts, substeps)
        else:
            sol = scipy.integrate.solve_ivp(lambda t, s: model.f(s, u + d), (0.0, Ts), x, method="DOP853",
                                            rtol=rtol, atol=atol)
            x = sol.y[:, -1]
        if abs(x[THETA]) > FELL:
            fell = True
            xs.append(x.copy())
            us.append(u)
            cs.append(command)
            break
    xs, us = np.array(xs), np.array(us)
    wheel = None
    if hasattr(model, "wheel_torque"):  # sampled as the project's log: at t_k, the command of (t_k-1, t_k] held
        wheel = np.array([model.wheel_torque(s, u) for s, u in zip(xs, np.vstack([np.zeros((1, 2)), us[:-1]]))])
    return Run(np.arange(len(xs)) * Ts, xs, us, np.array(cs), fell, wheel)


def rk4(f, x, h_total, substeps):
    """x(t + h_total) of x_dot = f(x) by ``substeps`` classical Runge-Kutta steps."""
    h = h_total / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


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


# --- actuators (issue 24): a DC motor's voltage and a stepper's acceleration command ---------------
#
# Written from the README's "Actuators" section and the robot files' comments, not from
# twabr_drake/model/actuators/: the parameters are read from the file's ``actuator:`` section with
# yaml here. Per wheel, omega = (v +- b alpha_dot) / r - theta_dot is the wheel's speed relative to
# the body (the motor is mounted on the body; + right, - left).

def actuator_section(path):
    """The robot file's ``actuator:`` mapping, read with yaml (not the project's parser)."""
    import yaml

    with open(path) as f:
        return yaml.safe_load(f)["actuator"]


def wheel_speeds(s, params):
    """(2,) rad/s: [omega_r, omega_l], the wheels' speeds relative to the body."""
    r, b = params.r, params.b
    return np.array([(s[V] + b * s[ALPHA_DOT]) / r - s[THETA_DOT], (s[V] - b * s[ALPHA_DOT]) / r - s[THETA_DOT]])


class DcMotorModel(Model):
    """The robot driven by two DC motors; input the voltages [V_r, V_l] (V), limit ``V_max``.

    T = n K_t i - friction omega at the wheel, with i = (V - n K_b omega) / R_m (L_m = 0, or
    ``quasi_static``: the design model) or L_m di/dt = V - R_m i - n K_b omega (the currents
    are then states 6 and 7, starting at zero; their time constant L_m / R_m then bounds ``simulate``'s
    RK4 ``substeps``, or integrate with ``substeps=None``)."""

    def __init__(self, params, actuator, rotor="lab", quasi_static=False):
        super().__init__(params, rotor)
        self.n = float(actuator.get("gear_ratio", 1.0))
        self.K_t, self.K_b, self.R_m = float(actuator["K_t"]), float(actuator["K_b"]), float(actuator["R_m"])
        self.friction = float(actuator.get("friction", 0.0))
        self.L_m = 0.0 if quasi_static else float(actuator.get("L_m", 0.0))
        self.limit = float(actuator["V_max"])
        self.num_states = 6 if self.L_m == 0 else 8

    def current(self, s, V):
        if self.L_m == 0:
            return (np.asarray(V) - self.n * self.K_b * wheel_speeds(s, self.params)) / self.R_m
        return s[6:8]

    def wheel_torque(self, s, V):
        """(2,) N m at the wheels."""
        return self.n * self.K_t * self.current(s, V) - self.friction * wheel_speeds(s, self.params)

    def f(self, s, V):
        plant = super().f(s, self.wheel_torque(s, V))
        if self.L_m == 0:
            return plant
        di = (np.asarray(V) - self.R_m * s[6:8] - self.n * self.K_b * wheel_speeds(s, self.params)) / self.L_m
        return np.concatenate([plant, di])


class AccelerationModel(Model):
    """The stepper robot's design model: input the wheels' accelerations relative to the body
    u = [phi_ddot_r, phi_ddot_l] (rad/s^2), the motors giving whatever torque that takes.

    The plant is affine in the torque, nu_dot = a + B tau with nu = [v, alpha_dot, theta_dot]
    (a = nu_dot at tau = 0, B's columns from unit torques), and phi_ddot = G nu_dot with
    G = d omega / d nu = [[1/r, b/r, -1], [1/r, -b/r, -1]]; so tau = (G B)^-1 (u - G a)."""

    def __init__(self, params, actuator, rotor="lab"):
        super().__init__(params, rotor)
        r, b = params.r, params.b
        self.G = np.array([[1 / r, b / r, -1.0], [1 / r, -b / r, -1.0]])
        self.limit = float(actuator["max_acceleration"])

    def required_torque(self, s, u):
        nu = [V, ALPHA_DOT, THETA_DOT]
        a = Model.f(self, s, np.zeros(2))[nu]
        B = np.column_stack([Model.f(self, s, e)[nu] - a for e in np.eye(2)])
        return np.linalg.solve(self.G @ B, np.asarray(u) - self.G @ a)

    def f(self, s, u):
        return Model.f(self, s, self.required_torque(s, u))


class StepperModel(Model):
    """The stepper robot as simulated: input the commanded accelerations u (rad/s^2), limit
    ``max_acceleration``. States 6, 7: the rotors' following errors e (rad); 8, 9: the step
    rates w (rad/s), all zero at the start (in step, at rest).

    w_dot = u (held at zero while w is at +-max_step_rate and u pushes further), e_dot = w - omega,
    T = clip(T_po(|omega|) sin(N e) + D (w - omega), -T_po, T_po), N = steps_per_rev / 4 (the
    README's stiff servo), T_po the pull-out curve interpolated linearly, D the driver's damping
    (``servo_damping``; the file leaves it out: the project's documented default 0.02 N m s/rad)."""

    DEFAULT_SERVO_DAMPING = 0.02  # N m s/rad (twabr_drake/model/actuators/config.py's DEFAULT_SERVO_DAMPING)

    def __init__(self, params, actuator, rotor="lab"):
        super().__init__(params, rotor)
        self.teeth = int(actuator.get("steps_per_rev", 200)) // 4
        microstep = 2 * np.pi / (int(actuator.get("steps_per_rev", 200)) * int(actuator.get("microsteps", 16)))
        self.max_rate = float(actuator.get("max_step_rate", 20000)) * microstep  # rad/s
        self.damping = float(actuator.get("servo_damping", self.DEFAULT_SERVO_DAMPING))
        curve = np.asarray(actuator["pullout_torque"], dtype=float)
        self.speeds, self.torques = curve[:, 0], curve[:, 1]
        self.limit = float(actuator["max_acceleration"])
        self.num_states = 10

    def wheel_torque(self, s, u=None):
        """(2,) N m at the wheels (a function of the state alone)."""
        omega = wheel_speeds(s, self.params)
        pullout = np.interp(np.abs(omega), self.speeds, self.torques)
        return np.clip(pullout * np.sin(self.teeth * s[6:8]) + self.damping * (s[8:10] - omega), -pullout, pullout)

    def f(self, s, u):
        omega, w = wheel_speeds(s, self.params), s[8:10]
        u = np.where((w >= self.max_rate) & (u > 0) | (w <= -self.max_rate) & (u < 0), 0.0, u)
        return np.concatenate([Model.f(self, s, self.wheel_torque(s)), w - omega, u])


# --- actuator nonidealities (issue 24): dead zone, deadband compensation, gear backlash ---------
#
# Written from the README's "Deadband, backlash and Coulomb friction" section and the models as
# twabr_drake/model/actuators/nonideal.py's docstrings define them, not from its code: per wheel,
# torque limit -> (compensation) -> dead zone -> backlash -> plant.

def dead_zone(u, d):
    """N m: nothing for a command of at most ``d``, else the command less ``d`` on its side."""
    u = np.asarray(u, dtype=float)
    return np.where(np.abs(u) > d, u - np.copysign(d, u), 0.0)


def deadband_inverse(u, d, ramp):
    """N m: the dead zone's inverse u + d sign(u), linear (u (1 + d / ramp)) for |u| < ramp."""
    u = np.asarray(u, dtype=float)
    return np.where(np.abs(u) >= ramp, u + np.copysign(d, u), u * (1.0 + d / ramp))


class GearPlay:
    """Two wheels' gear play: a motor side of inertia ``J`` (kg m^2) free in a gap of ``gap`` rad
    (total), updated every ``h`` s with the motor torque and the wheel's speed relative to the body
    at the update, the wheel torque it returns held over the next ``h``.

    Free (inside the gap, or at a side with the torque pulling away): the motor side accelerates
    at tau / J, the wheel gets nothing. Reaching a side: a plastic impact, the motor side's momentum
    relative to the wheel, J (omega - w), handed to the wheel over the next h, the motor side then
    moving with the wheel. At a side with the torque pushing into it: the torque passes. The motor
    sides start mid-gap at rest."""

    def __init__(self, gap, J, h):
        self.half, self.J, self.h = gap / 2.0, J, h
        self.offset = np.zeros(2)  # rad, motor side less wheel, in [-gap/2, gap/2]
        self.speed = np.zeros(2)  # rad/s, the motor side's, relative to the body

    def update(self, tau, w):
        out = np.zeros(2)
        for i in range(2):
            at = np.sign(self.offset[i]) if abs(self.offset[i]) >= self.half else 0.0
            if at != 0.0 and at * tau[i] > 0.0:  # engaged, pushing
                self.speed[i], out[i] = w[i], tau[i]
                continue
            speed = self.speed[i] + tau[i] * self.h / self.J  # uniform acceleration over h, exactly
            offset = self.offset[i] + (self.speed[i] - w[i]) * self.h + 0.5 * tau[i] * self.h**2 / self.J
            if abs(offset) >= self.half:  # the impact
                self.offset[i], self.speed[i], out[i] = np.copysign(self.half, offset), w[i], \
                    self.J * (speed - w[i]) / self.h
            else:
                self.offset[i], self.speed[i] = offset, speed
        return out


def simulate_nonideal(model, K, L, theta0=0.05, duration=60.0, deadband=0.0, backlash=0.0, compensation=0.0,
                      motor_inertia=None, period=1e-3, ramp_fraction=0.1, substeps=1):
    """The prediction-observer loop of the module docstring (y_r = 0) with the nonidealities between
    the limit and the plant: sat(command) -> (``compensation`` > 0: :func:`deadband_inverse` with a
    ramp of ``ramp_fraction`` of it) -> :func:`dead_zone` -> (``backlash`` > 0: :class:`GearPlay`,
    J = ``motor_inertia``, default the rotor reflected to the wheel Jra gamma^2, every ``period`` s)
    -> the plant, integrated by ``substeps`` classical RK4 steps per ``period``. The observer is fed the command
    within the limit. The backlash's update at t_k reads the command held before the controller's
    own update at t_k (simultaneous discrete updates, as in the project's Drake diagram): u(k-1)
    over [t_k, t_k + period), u(k) after. Returns a :class:`Run` (no fall check beyond pi/2)."""
    p = model.params
    Ts, lim = model.Ts, model.limit
    m = int(round(Ts / period))
    A_d, B_d = model.discrete()
    K, L = np.asarray(K, dtype=float), np.asarray(L, dtype=float)
    J = p.Jra * p.gamma**2 if motor_inertia is None else motor_inertia
    play = GearPlay(backlash, J, period) if backlash else None
    n = int(round(duration / Ts)) + 1
    x = np.zeros(6)
    x[THETA] = theta0
    xi, motor_prev = np.zeros(6), np.zeros(2)
    xs, us, cs = [], [], []
    fell = False
    for k in range(n):
        xs.append(x.copy())
        if k > 0:
            xi = A_d @ xi + B_d @ u_prev + L @ (y_prev - C_MEAS @ xi)
        command = -K @ xi
        u = np.clip(command, -lim, lim)
        u_prev, y_prev = u, C_MEAS @ x
        motor = dead_zone(deadband_inverse(u, compensation, ramp_fraction * compensation) if compensation else u,
                          deadband)
        us.append(u)
        cs.append(command)
        if k == n - 1:
            break
        for j in range(m):
            if play is None:
                torque = motor
            else:
                torque = play.update(motor_prev if j == 0 else motor, wheel_speeds(x, p))
            x = rk4(lambda s, _u=torque: model.f(s, _u), x, period, substeps)
        motor_prev = motor
        if abs(x[THETA]) > FELL:
            fell = True
            break
    return Run(np.arange(len(xs)) * Ts, np.array(xs), np.array(us), np.array(cs), fell)


def cycle_by_crossings(t, theta, start):
    """The sustained oscillation of ``theta`` after ``start`` (s), measured cycle by cycle: cut at
    its upward crossings of its mean (linear interpolation), each whole cycle's (max - min) / 2.
    Returns (amplitude: the cycles' mean, rad; their spread max - min, rad; period: the mean
    crossing interval, s; number of whole cycles); None with fewer than 2 cycles."""
    keep = t >= start
    t, y = t[keep], theta[keep] - np.mean(theta[keep])
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if up.size < 3:
        return None
    crossings = t[up] - y[up] * (t[up + 1] - t[up]) / (y[up + 1] - y[up])
    halves = [np.ptp(y[a:b + 1]) / 2 for a, b in zip(up[:-1], up[1:])]
    return float(np.mean(halves)), float(np.ptp(halves)), float(np.mean(np.diff(crossings))), len(halves)
