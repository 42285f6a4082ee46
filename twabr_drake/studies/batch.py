"""All samples of a study advanced together: the linear controllers' loop, vectorized with numpy.

One call of :func:`simulate_batch` runs S closed loops at once: S robots
(each its own :class:`~twabr_drake.model.params.RobotParams`), S initial
states, S noise seeds, and one design or S designs (``design --auto``'s
candidates). Every array carries the samples on its last axis (states on the
first), so each operation of a control period is one numpy call for all of
them, and elementwise: a sample's numbers do not depend on the others in its
batch, so a study's rows are the same however its samples are chunked. It computes
what :func:`twabr_drake.simulation.fast_loop.simulate_fast_loop` computes (and,
for LQI, which the fast loop does not run,
:func:`~twabr_drake.simulation.closed_loop.simulate_closed_loop` with
``LqiController``), sample for sample:

=========================  ===================================================
the fast loop (Drake)      here
=========================  ===================================================
``SymbolicVectorSystem``   the project's derivation itself: the code of
of nu_dot                  :func:`twabr_drake.model.dynamics.numeric_dynamics`,
                           its parameter-only subexpressions evaluated once per
                           run (:class:`BatchDynamics`; same operations, same
                           order, so the same numbers)
RK3, error-controlled,     classical RK4 with ``substeps`` fixed steps per
accuracy 1e-5, step <= Ts  sample period (:func:`default_substeps`: h times
                           the fastest plant mode <= 0.06; ``tests/test_batch.py``:
                           1e-6 in state against the fast loop)
``RandomSource``           the same numbers: Drake's generator is
(kGaussian) seeded by      ``std::mt19937`` and its Gaussian libstdc++'s polar
``RandomGenerator(seed)``  method; :func:`drake_gaussian_noise` replays both
``floor(beta/c + 1/2)``    the same rounding of each wheel angle to a count
prediction observer        xi(k) = (A_d - L C) xi(k-1) + L y(k-1) + B_d u(k-1)
``AffineSystem``           u(k) = -K x(k) + N y_r held over (t_k, t_k+1]
``ZeroOrderHold`` (delay)   one more period of hold: u(k-1) over (t_k, t_k+1]
``Saturation``             ``np.clip`` at the sampled robot's torque limit
``LqiController``          xi(k+1) = xi(k) + Ts (y_r - C_t x(k)), frozen while
                           a saturated wheel would be pushed further out
=========================  ===================================================

Logs are sampled as the fast loop's: at t_k = k Ts, before the updates at t_k
(state x(k); torque and command held over (t_(k-1), t_k]). A sample whose
logged |theta| passes pi/2 stops there (its logs end at that sample, as the
fast loop's do) and is no longer integrated.

Why numpy and not numba: the dynamics are about 90 array operations per
evaluation once the parameter-only terms are hoisted; on 1,000 samples an
operation costs about 1 us, so a control period (4 RK4 stages x 3 substeps
for the BalanceBug) costs about a millisecond for all samples: the study's
1,000 samples of 10 s took 2.6 ms of CPU each against the fast loop's 43.9
(``benchmarks/robustness.py``, cores shared with other jobs: 20x in wall
time). numba is not a dependency (llvmlite, a compiler); the issue measured
about 3x more from it, at a compile of seconds in each process: not needed
for the goal, not taken.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import math

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.model import dynamics
from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER
from twabr_drake.model.conventions import DYNAMIC_PARAMS, check_rotor
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, MEASURED, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, TRACKED, V, X
from twabr_drake.simulation.metrics import (ALPHA_BAND_FLOOR, FELL_ANGLE, SETTLING_BAND, THETA_SETTLED, X_BAND_FLOOR,
                                            overshoot_percent, step_metrics)
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.roa import MAX_TILT, RECOVERY_TIME, recovered

# RK4 steps per sample period (default): enough that h |lambda| <= RK4_STEP_RHO for the
# fastest mode lambda of the linearized plant. At 0.06 the runs stay within 1e-6 (m, rad,
# m/s, rad/s) of a converged solution for the packaged robots, 10-100x closer than the fast
# loop at its accuracy 1e-5 (BalanceBug: 3 steps; NXTway-GS, whose motors are a -255 1/s
# mode at Ts = 4 ms: 17 steps).
RK4_STEP_RHO = 0.06
MIN_SUBSTEPS = 2
# Samples advanced together: beyond a few hundred a numpy operation costs in
# proportion to the samples anyway, and the logs of a chunk stay below 100 MB.
DEFAULT_CHUNK = 1000
STATE_ARGS = ("alpha", "theta", "v", "alpha_dot", "theta_dot", "T_r", "T_l")
NUM_MEASUREMENTS = len(MEASURED)
# Drake's RandomSource draws its generator's seed from the diagram's RandomGenerator(seed).
UINT32 = 2.0**32


# ---------------------------------------------------------------- dynamics

def _names(node) -> set:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


class _Hoist(ast.NodeTransformer):
    """Replace each largest parameter-only subexpression (not a bare name or number) by a new name."""

    def __init__(self, constant: set, hoisted: list):
        self.constant, self.hoisted = constant, hoisted

    def visit(self, node):
        if isinstance(node, ast.expr) and not isinstance(node, (ast.Name, ast.Constant)) \
                and _names(node) <= self.constant:
            name = f"_c{sum(1 for s in self.hoisted if s.targets[0].id.startswith('_c'))}"
            self.hoisted.append(ast.Assign([ast.Name(name, ast.Store())], node))
            self.constant.add(name)
            return ast.Name(name, ast.Load())
        return self.generic_visit(node)


@functools.lru_cache(maxsize=None)
def split_source(source: str) -> tuple[str, str, tuple]:
    """Split the generated ``_lambdifygenerated(alpha, ..., T_l, *params)`` in two.

    Returns (constants_source, state_source, names): ``_constants(*params)``
    returns the tuple ``names`` of every value that depends on the parameters
    only (whole statements and the largest parameter-only subexpressions of
    the others, in their order, after the parameters themselves);
    ``_nu_dot(alpha, ..., T_l, *names)`` computes
    the rest. Nothing is rearranged, so ``_nu_dot(s, *_constants(p))`` does
    the very floating-point operations of the original, in the same order.
    """
    tree = ast.parse(source)
    function = tree.body[0]
    args = [a.arg for a in function.args.args]
    if tuple(args[:len(STATE_ARGS)]) != STATE_ARGS or tuple(args[len(STATE_ARGS):]) != DYNAMIC_PARAMS:
        raise RuntimeError(f"unexpected arguments of the generated dynamics: {args}")
    constant = set(DYNAMIC_PARAMS) | {"sin", "cos"}
    pre, post = [], []
    for statement in function.body:
        if isinstance(statement, ast.Assign) and _names(statement.value) <= constant:
            pre.append(statement)
            constant.add(statement.targets[0].id)
            continue
        post.append(_Hoist(constant, pre).visit(statement))
    names = DYNAMIC_PARAMS + tuple(s.targets[0].id for s in pre)
    constants = ast.FunctionDef("_constants", ast.arguments([], [ast.arg(a) for a in DYNAMIC_PARAMS], None, [], [],
                                                            None, []),
                                pre + [ast.Return(ast.Tuple([ast.Name(n, ast.Load()) for n in names], ast.Load()))],
                                [])
    state = ast.FunctionDef("_nu_dot", ast.arguments([], [ast.arg(a) for a in (*STATE_ARGS, *names)], None, [], [],
                                                     None, []), post, [])
    module = ast.Module([constants, state], [])
    ast.fix_missing_locations(module)
    return ast.unparse(module.body[0]), ast.unparse(module.body[1]), names


def dynamics_code(rotor: str = "lab") -> str:
    """The source of :func:`twabr_drake.model.dynamics.numeric_dynamics` (numpy module), as the
    plant runs it: the cached file when there is one, else the derivation's."""
    dynamics.numeric_dynamics(rotor, "numpy")  # writes the cache file if it can
    key = dynamics.derivation_key()
    try:
        header, _, body = dynamics.cache_path(rotor, "numpy", key).read_text().partition("\n")
        if header == f"# twabr-drake derivation {key}":
            return body
    except (OSError, UnicodeDecodeError):
        pass
    from twabr_drake.model.derivation import dynamics_source  # sympy (via model.derivation): only on a cache miss

    return dynamics_source(rotor, "numpy")


@functools.lru_cache(maxsize=None)
def _split_functions(rotor: str):
    constants_source, state_source, names = split_source(dynamics_code(rotor))
    namespace = {"sin": np.sin, "cos": np.cos}
    exec(compile(constants_source + "\n\n" + state_source, f"<twabr batch dynamics {rotor}>", "exec"),  # noqa: S102
         namespace)
    return namespace["_constants"], namespace["_nu_dot"]


class BatchDynamics:
    """The plant's time derivatives for S robots at once, states along the first axis.

    Parameters
    ----------
    params : sequence of RobotParams (S of them), or one RobotParams for all samples.
    rotor : {"lab", "relative"}
    """

    def __init__(self, params, rotor: str = "lab", actuator=None):
        check_rotor(rotor)
        constants, self._nu_dot = _split_functions(rotor)
        if hasattr(params, "replace"):  # one robot
            values = [getattr(params, k) for k in DYNAMIC_PARAMS]
        else:
            values = [np.array([getattr(p, k) for p in params], dtype=float) for k in DYNAMIC_PARAMS]
        with np.errstate(all="ignore"):
            self._constants = constants(*values)
        self._motor = None
        if actuator is not None and actuator.type == STEPPER:
            self._motor = ServoLaw(params, actuator)
        elif actuator is not None and not actuator.is_ideal_torque:
            self._motor = DcMotorLaw(params, actuator)

    def subset(self, mask: np.ndarray) -> BatchDynamics:
        """The dynamics of the samples ``mask`` selects (of the S this one has)."""
        sub = BatchDynamics.__new__(BatchDynamics)
        sub._nu_dot = self._nu_dot
        sub._constants = tuple(c[mask] if np.ndim(c) else c for c in self._constants)
        sub._motor = None if self._motor is None else self._motor.subset(mask)
        return sub

    def derivative(self, s: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """ds/dt (6, S) of the six lab states ``s`` (6, S) under the torques ``tau`` (2, S), N m (with a
        DC motor: under the voltages ``tau``, V, the motor's torque following the state within the step)."""
        if isinstance(self._motor, ServoLaw):
            v_dot, alpha_ddot, theta_ddot = self.servo_nu_dot(s, tau)[0]
        else:
            if self._motor is not None:
                tau = self._motor.torque(s, tau)
            v_dot, alpha_ddot, theta_ddot = self._nu_dot(s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT],
                                                         tau[0], tau[1], *self._constants)
        out = np.empty_like(s)
        out[X], out[V], out[ALPHA] = s[V], v_dot, s[ALPHA_DOT]
        out[ALPHA_DOT], out[THETA], out[THETA_DOT] = alpha_ddot, s[THETA_DOT], theta_ddot
        return out

    def servo_nu_dot(self, s: np.ndarray, u: np.ndarray):
        """(nu_dot (3, S), tau (2, S) N m) of the ideal stepper servo: the torque that gives the wheels
        the accelerations ``u`` (rad/s^2, relative to the body; held at zero past the step-rate limit),
        from the dynamics' affine form nu_dot = a + B_t tau (as
        :func:`~twabr_drake.model.actuators.inverse_dynamics.required_torque`)."""
        servo = self._motor
        omega = servo.omega(s)
        u = np.where((np.abs(omega) >= servo.max_rate) & (np.sign(u) == np.sign(omega)), 0.0, u)
        args = (s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT])
        zero, one = np.zeros_like(s[V]), np.ones_like(s[V])
        a = np.array(self._nu_dot(*args, zero, zero, *self._constants))
        B_r = np.array(self._nu_dot(*args, one, zero, *self._constants)) - a
        B_l = np.array(self._nu_dot(*args, zero, one, *self._constants)) - a
        G = servo.G
        Ga = _matvec(G, a)
        GB = np.stack([_matvec(G, B_r), _matvec(G, B_l)], axis=1)  # (2, 2, S): rows wheel, columns torque
        rhs = u - Ga
        det = GB[0, 0] * GB[1, 1] - GB[0, 1] * GB[1, 0]
        tau = np.stack([(GB[1, 1] * rhs[0] - GB[0, 1] * rhs[1]) / det, (GB[0, 0] * rhs[1] - GB[1, 0] * rhs[0]) / det])
        return a + B_r * tau[0] + B_l * tau[1], tau

    def rk4(self, s: np.ndarray, tau: np.ndarray, h: float, steps: int) -> np.ndarray:
        """``steps`` classical Runge-Kutta steps of ``h`` s from ``s`` (6, S) with the torque held."""
        f = self.derivative
        for _ in range(steps):
            k1 = f(s, tau)
            k2 = f(s + (h / 2) * k1, tau)
            k3 = f(s + (h / 2) * k2, tau)
            k4 = f(s + h * k3, tau)
            s = s + (h / 6) * (k1 + 2 * (k2 + k3) + k4)
        return s


class DcMotorLaw:
    """A DC motor per wheel with its current following the voltage at once (``L_m = 0``), as
    :class:`~twabr_drake.model.actuators.dc_motor.DcMotor`: the wheel torque
    n K_t (V - n K_b omega_rel) / R_m, clipped at the current limit (+-``torque_limit`` N m at the
    wheel), less friction omega_rel, with omega_rel = (v +- b alpha_dot) / r - theta_dot."""

    def __init__(self, params, actuator):
        if actuator.type != DC_MOTOR or actuator.L_m:
            raise InputError(f"the batch simulator runs a DC motor with L_m = 0 only, got type {actuator.type}"
                             f"{f', L_m = {actuator.L_m:g} H' if actuator.type == DC_MOTOR else ''}")
        robots = [params] if hasattr(params, "replace") else list(params)
        per_sample = lambda name: np.array([getattr(p, name) for p in robots], dtype=float)  # noqa: E731
        self.r, self.b, self.limit = per_sample("r"), per_sample("b"), per_sample("torque_limit")
        a = actuator
        self.gain, self.back_emf = a.gear_ratio * a.K_t / a.R_m, a.gear_ratio * a.K_b
        self.friction = a.friction

    def subset(self, mask):
        sub = DcMotorLaw.__new__(DcMotorLaw)
        sub.__dict__.update(self.__dict__)
        if self.r.size > 1:
            sub.r, sub.b, sub.limit = self.r[mask], self.b[mask], self.limit[mask]
        return sub

    def torque(self, s, volts):
        omega = np.stack([(s[V] + self.b * s[ALPHA_DOT]) / self.r - s[THETA_DOT],
                          (s[V] - self.b * s[ALPHA_DOT]) / self.r - s[THETA_DOT]])
        electrical = np.clip(self.gain * (volts - self.back_emf * omega), -self.limit, self.limit)
        return electrical - self.friction * omega


class ServoLaw:
    """A stepper as the ideal servo of its design model: the wheels' accelerations relative to the
    body are the command (rad/s^2), none past the step-rate limit (``max_step_rate`` microsteps/s
    as a wheel speed); the torque it takes is checked against the pull-out curve
    (:meth:`pullout_ratio`) instead of losing steps. (The Python loop's
    :class:`~twabr_drake.model.actuators.stepper.Stepper` models the rotor's following error.)"""

    def __init__(self, params, actuator):
        robots = [params] if hasattr(params, "replace") else list(params)
        if len({(p.r, p.b) for p in robots}) > 1:
            raise InputError("the batch simulator runs a stepper robot's samples with one wheel radius and track")
        p = robots[0]
        self.r, self.b = p.r, p.b
        self.G = np.array([[1 / p.r, p.b / p.r, -1.0], [1 / p.r, -p.b / p.r, -1.0]])  # phi_ddot = G nu_dot
        self.max_rate = actuator.max_step_rate * actuator.microstep_angle  # rad/s
        curve = np.asarray(actuator.pullout_torque, dtype=float)
        self.speeds, self.torques = curve[:, 0], curve[:, 1]

    def subset(self, mask):
        return self

    def omega(self, s):
        return np.stack([(s[V] + self.b * s[ALPHA_DOT]) / self.r - s[THETA_DOT],
                         (s[V] - self.b * s[ALPHA_DOT]) / self.r - s[THETA_DOT]])

    def pullout_ratio(self, s, tau):
        """max over the wheels of |tau| / T_po(|omega_rel|) (S,): above 1 the real stepper loses steps."""
        limit = np.interp(np.abs(self.omega(s)), self.speeds, self.torques)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.max(np.where(limit > 0, np.abs(tau) / limit, np.where(np.abs(tau) > 0, np.inf, 0.0)), axis=0)


# ---------------------------------------------------------------- noise

def _mt19937(seed: int, generator: np.random.MT19937 | None = None) -> np.random.MT19937:
    """numpy's MT19937 in the state of ``std::mt19937(seed)``: both seed by init_genrand, which
    numpy calls its legacy seeding (``RandomState(seed)``; its private ``_legacy_seeding`` is
    the same in 1 us instead of 0.2 ms)."""
    generator = np.random.MT19937(0) if generator is None else generator
    if hasattr(generator, "_legacy_seeding"):
        generator._legacy_seeding(seed)
        return generator
    state = np.random.RandomState(seed).get_state()
    generator.state = {"bit_generator": "MT19937", "state": {"key": state[1], "pos": state[2]}}
    return generator


def drake_gaussian_noise(seed: int, samples: int, size: int = NUM_STATES,
                         generator: np.random.MT19937 | None = None) -> np.ndarray:
    """The first ``samples`` outputs (samples, size) of Drake's ``RandomSource(kGaussian, size, Ts)``
    in a diagram seeded by ``SetRandomContext(context, RandomGenerator(seed))`` where it is the
    first subsystem that draws: row 0 is its output from the start, row k its output after its
    update at t_(k-1), an unrestricted update, which the Simulator handles before the discrete
    updates at the same time: so the sensors feeding a discrete update at t_k read row k + 1.

    Drake's ``RandomGenerator`` is ``std::mt19937``; the source seeds its own generator with
    the diagram generator's first number and draws ``std::normal_distribution<double>``
    (libstdc++: Marsaglia's polar method on ``generate_canonical``, two 32-bit words per
    uniform, each accepted pair giving y m then x m). Checked against Drake in
    ``tests/test_batch.py``. ``generator``: an MT19937 to reseed (creating one costs 50 us).
    """
    if not 0 <= seed < 2**32:
        raise InputError(f"noise seed must be in [0, 2^32), got {seed!r}")
    generator = _mt19937(seed, generator)
    generator = _mt19937(int(generator.random_raw()), generator)
    need = samples * size
    out = np.empty(0)
    while out.size < need:
        pairs = int((need - out.size) / 2 / (math.pi / 4) * 1.05) + 16
        raw = generator.random_raw(4 * pairs).astype(np.float64).reshape(pairs, 2, 2)
        u = (raw[:, :, 0] + raw[:, :, 1] * UINT32) / (UINT32 * UINT32)
        u = np.minimum(u, np.nextafter(1.0, 0.0))
        x, y = 2.0 * u[:, 0] - 1.0, 2.0 * u[:, 1] - 1.0
        r2 = x * x + y * y
        ok = (r2 <= 1.0) & (r2 != 0.0)
        x, y, r2 = x[ok], y[ok], r2[ok]
        mult = np.sqrt(-2 * np.log(r2) / r2)
        out = np.concatenate([out, np.column_stack([y * mult, x * mult]).ravel()])
        # The last pair's second number would be the next call's: drawn again, the stream is
        # continuous whatever the chunking (a pair is never split across two loops here
        # because every loop appends whole pairs).
    return out[:need].reshape(samples, size)


# ---------------------------------------------------------------- the loop

@dataclasses.dataclass(frozen=True)
class BatchRun:
    """S runs: t (k,), state (S, 6, k), torque and command (S, 2, k), ``lengths`` (S,): the
    logged samples of each run (its logs end there), ``metrics``: S dicts of ``step_metrics``."""

    t: np.ndarray
    state: np.ndarray
    torque: np.ndarray
    command: np.ndarray
    lengths: np.ndarray
    metrics: list

    def run(self, i: int) -> tuple:
        """(t, state, torque, command) of sample i, cut at its end."""
        n = self.lengths[i]
        return self.t[:n], self.state[i, :, :n], self.torque[i, :, :n], self.command[i, :, :n]


def _per_sample(value, S: int, shape: tuple, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape == shape:
        a = np.broadcast_to(a, (S, *shape))
    if a.shape != (S, *shape):
        raise InputError(f"{name} must be {shape} or ({S}, {', '.join(map(str, shape))}), got shape {a.shape}")
    return a


def _gains(designs, S: int, name: str, shape: tuple) -> np.ndarray:
    """One gain of the designs: (shape) if there is one design, else (S, *shape)."""
    values = [getattr(d, name) for d in designs]
    if any(v is None for v in values):
        raise InputError(f"the design has no {'observer gain L' if name == 'L' else name}")
    if len(values) == 1:
        return _per_sample(values[0], 1, shape, f"design.{name}")[0]
    return _per_sample(np.stack([np.asarray(v, dtype=float) for v in values]), S, shape, f"design.{name}")


def default_substeps(design) -> int:
    """RK4 steps per period: h |lambda| <= ``RK4_STEP_RHO`` for the plant's fastest mode
    (lambda = log(z) / Ts for the eigenvalues z of the design's A_d), at least ``MIN_SUBSTEPS``."""
    z = np.linalg.eigvals(np.asarray(design.A_d, dtype=float)).astype(complex)
    rho_Ts = float(np.max(np.abs(np.log(z)))) if z.size else 0.0
    return max(MIN_SUBSTEPS, math.ceil(rho_Ts / RK4_STEP_RHO))


class _Metrics:
    """The figures of :func:`~twabr_drake.simulation.metrics.step_metrics`, gathered sample by
    sample as the runs go (no logs kept); ``tests/test_batch.py`` checks them against
    ``step_metrics`` of the logs."""

    def __init__(self, reference: np.ndarray, x0: np.ndarray, limit: np.ndarray):
        S = x0.shape[0]
        self.reference, self.x0, self.limit = reference, x0, limit
        self.x_band = np.maximum(SETTLING_BAND * np.abs(reference[0] - x0[:, X]), X_BAND_FLOOR)
        self.a_band = np.maximum(SETTLING_BAND * np.abs(reference[1] - x0[:, ALPHA]), ALPHA_BAND_FLOOR)
        self.step_x = reference[0] - x0[:, X]
        self.sign_x = np.sign(self.step_x)
        self.saturation = limit * (1 - 1e-9)
        self.max_theta = np.full(S, -np.inf)
        self.max_torque = np.full(S, -np.inf)
        self.max_beyond = np.full(S, -np.inf)
        self.saturated = np.zeros(S, dtype=np.int64)
        self.last_outside = np.full(S, -1)
        self.inside = np.zeros(S, dtype=bool)
        self.last_tilted = np.full(S, -1)  # the last sample with |theta| >= THETA_SETTLED (upright_time)
        self.upright = np.zeros(S, dtype=bool)

    def add(self, k: int, s, applied, held, alive):
        theta = np.abs(s[THETA])
        inside = ((theta < THETA_SETTLED) & (np.abs(s[X] - self.reference[0]) <= self.x_band)
                  & (np.abs(s[ALPHA] - self.reference[1]) <= self.a_band))
        self.inside = np.where(alive, inside, self.inside)
        self.last_outside = np.where(alive & ~inside, k, self.last_outside)
        upright = theta < THETA_SETTLED
        self.upright = np.where(alive, upright, self.upright)
        self.last_tilted = np.where(alive & ~upright, k, self.last_tilted)
        self.max_theta = np.where(alive, np.maximum(self.max_theta, theta), self.max_theta)
        self.max_torque = np.where(alive, np.maximum(self.max_torque, np.abs(applied).max(axis=0)), self.max_torque)
        self.max_beyond = np.where(alive, np.maximum(self.max_beyond, (s[X] - self.reference[0]) * self.sign_x),
                                   self.max_beyond)
        self.saturated += alive & np.any(np.abs(held) >= self.saturation, axis=0)

    def result(self, t, final, lengths) -> list:
        out = []
        for i in range(final.shape[1]):
            n = lengths[i]
            fell = bool(abs(final[THETA, i]) > FELL_ANGLE)
            settling = None
            if not fell and self.inside[i]:
                settling = float(t[0] if self.last_outside[i] < 0 else t[self.last_outside[i] + 1])
            upright = None
            if not fell and self.upright[i]:
                upright = float(t[0] if self.last_tilted[i] < 0 else t[self.last_tilted[i] + 1])
            step = self.step_x[i]
            out.append({
                "t_final": float(t[n - 1]),
                "settling_time": settling,
                "upright_time": upright,
                "overshoot_x": None if abs(step) < 1e-12 else float(max(0.0, self.max_beyond[i] / abs(step))),
                "overshoot_x_percent": None if abs(step) < 1e-12 else overshoot_percent(
                    float(max(0.0, self.max_beyond[i] / abs(step)))),
                "final_error": [float(final[X, i] - self.reference[0, i]), float(final[ALPHA, i] - self.reference[1, i]),
                                float(final[THETA, i])],
                "max_abs_theta": float(self.max_theta[i]),
                "max_abs_torque": float(self.max_torque[i]),
                "saturated_fraction": float(self.saturated[i] / n),
                "fell": fell,
            })
        return out


def _matvec(M, x):
    """M x for each sample: M (a, b) shared or (S, a, b), x (b, S): (a, S).

    Summed column by column in a fixed order, with elementwise operations only, so a
    sample's result does not depend on the other samples of its batch (a BLAS product's
    rounding may depend on the matrix sizes): rows are the same in any chunking."""
    columns = M.shape[-1]
    if M.ndim == 2:
        out = M[:, :1] * x[0]
        for j in range(1, columns):
            out = out + M[:, j:j + 1] * x[j]
        return out
    out = M[:, :, 0].T * x[0]
    for j in range(1, columns):
        out = out + M[:, :, j].T * x[j]
    return out


def simulate_batch(plant_params, design, initial_states=None, theta0=0.0, reference=(0.0, 0.0),
                   duration: float = 10.0, noise=None, delay: bool = False, seeds=0, observed: bool = False,
                   design_params=None, rotor: str = "lab", substeps: int | None = None,
                   keep_logs: bool = True, on_step=None, actuator=None) -> BatchRun:
    """Run S closed loops of a linear control law on the nonlinear plant, together.

    The law is the design's: u(k) = -K x(k) + N y_r, held over (t_k, t_(k+1)]
    (pole placement, LQR: any K), with integral action when the design has a
    K_i (LQI: u(k) = -K x(k) - K_i xi(k) + N y_r, the command clipped to the
    torque limit and the integrator frozen while it would push a saturated
    wheel further out, as ``LqiController``), acting on the sensed state or,
    ``observed``, on the prediction observer's estimate (the design's L). It
    is not the law of a controller that solves a problem each sample (MPC):
    the caller runs only controllers whose law this is.

    Parameters
    ----------
    plant_params : sequence of S RobotParams (each robot's torque limit is its saturation's).
    design : one ``Design`` for all samples, or a sequence of S (same Ts; all with or all without K_i).
    initial_states : (S, 6) or (6,), or None: from rest at tilt ``theta0`` ((S,) or scalar, rad).
    reference : [x_r m, alpha_r rad], or (S, 2).
    duration : s, > 0.
    noise : SensorNoise, or None for perfect sensors.
    delay : one sample of actuation delay (the wiring's ``ZeroOrderHold``, as the fast loop).
    seeds : the noise seed of each sample ((S,) or one int), as ``simulate_fast_loop``'s ``seed``.
    observed : act on the observer's estimate (``LoopOptions.observed``).
    design_params : robot(s) whose r, b the sensors convert with (default plant_params).
    rotor : {"lab", "relative"}, the plant's rotor convention.
    substeps : RK4 steps per sample period; default :func:`default_substeps` of the (first) design.
    keep_logs : False: the ``BatchRun`` keeps only t, lengths and metrics (gathered as the runs go).
    on_step : called with no arguments after each control period (a progress bar; it may raise to stop).
    actuator : None or type torque (the command is the wheel torque, limited at ``torque_limit``), a
        DC motor with ``L_m = 0`` (:class:`DcMotorLaw`: the command is the voltage, limited at ``V_max``)
        or a stepper (:class:`ServoLaw`: the command is the wheels' acceleration, limited at
        ``max_acceleration``; each run's metrics gain ``pullout_ratio``, the largest torque it needed
        over the pull-out torque at its speed). The logs' and metrics' torque is the command, as the
        Python loop's.
    """
    plant_params = [plant_params] if hasattr(plant_params, "replace") else list(plant_params)
    S = len(plant_params)
    if S < 1:
        raise InputError("the batch needs at least one sample")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    designs = list(design) if isinstance(design, (list, tuple)) else [design]
    substeps = default_substeps(designs[0]) if substeps is None else substeps
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"substeps must be an integer >= 1, got {substeps!r}")
    if len(designs) not in (1, S):
        raise InputError(f"give one design or one per sample ({S}), got {len(designs)}")
    Ts = float(designs[0].Ts)
    if any(abs(d.Ts - Ts) > 1e-12 for d in designs):
        raise InputError("every design of a batch must have the same sample time Ts")
    integral = designs[0].K_i is not None
    if any((d.K_i is not None) != integral for d in designs):
        raise InputError("the designs of a batch must all have integral action (K_i) or all not")

    def gain(name, shape):
        return _gains(designs, S, name, shape)

    K, N = gain("K", (NUM_INPUTS, NUM_STATES)), gain("N", (NUM_INPUTS, 2))
    r = np.ascontiguousarray(_per_sample(reference, S, (2,), "reference").T)  # (2, S)
    feedforward = _matvec(N, r)
    if integral:
        K_i = gain("K_i", (NUM_INPUTS, 2))
        C_t = np.eye(NUM_STATES)[list(TRACKED)]
    if observed:
        L, A_d = gain("L", (NUM_STATES, NUM_MEASUREMENTS)), gain("A_d", (NUM_STATES, NUM_STATES))
        B_d = gain("B_d", (NUM_STATES, NUM_INPUTS))
        F = A_d - L @ np.eye(NUM_STATES)[list(MEASURED)]  # A_d - L C_d: (6, 6) or (S, 6, 6)

    if initial_states is None:
        s = np.zeros((NUM_STATES, S))
        s[THETA] = np.broadcast_to(np.asarray(theta0, dtype=float), (S,))
    else:
        s = np.array(_per_sample(initial_states, S, (NUM_STATES,), "initial_states").T)
    x0 = s.T.copy()
    if actuator is not None and actuator.is_ideal_torque:
        actuator = None
    limit = np.array([p.torque_limit if actuator is None else actuator.command_limit(p) for p in plant_params],
                     dtype=float)
    dynamics = BatchDynamics(plant_params, rotor, actuator)  # per-sample arrays even for one robot: the same numbers
    servo = isinstance(dynamics._motor, ServoLaw)
    pullout = np.zeros(S)  # a stepper's largest |torque| / pull-out torque so far

    steps = int(math.floor(duration / Ts + 1e-9))  # control periods; logs at t_0 .. t_steps
    t = np.arange(steps + 1) * Ts
    if noise is not None:
        seeds = np.broadcast_to(np.asarray(seeds), (S,))
        # The source's update at t_k is an unrestricted one, which Drake handles before the
        # discrete updates at t_k: the sensors read at t_k the source's output number k + 1.
        generator = np.random.MT19937(0)
        w = np.stack([drake_gaussian_noise(int(seed), steps + 2, generator=generator)[1:] for seed in seeds],
                     axis=2)  # (k, 6, S)
        std = noise.state_std()[:, None]
        sensor_params = plant_params if design_params is None else \
            ([design_params] * S if hasattr(design_params, "replace") else list(design_params))
        wheel_r = np.array([p.r for p in sensor_params])
        wheel_b = np.array([p.b for p in sensor_params])
        count = 2 * np.pi / noise.counts_per_rev

    if keep_logs:
        log_state = np.full((steps + 1, NUM_STATES, S), np.nan)
        log_torque = np.full((steps + 1, NUM_INPUTS, S), np.nan)
        log_command = np.full((steps + 1, NUM_INPUTS, S), np.nan)
    else:
        figures = _Metrics(r, x0, limit)
    held = np.zeros((NUM_INPUTS, S))  # the controller's held command
    queued = np.zeros((NUM_INPUTS, S))  # the delay's hold: the controller's command of the sample before
    xi_prev = np.zeros((NUM_STATES, S))  # the observer's state [xi(k-1), y(k-1)], zero at the start
    y_prev = np.zeros((NUM_MEASUREMENTS, S))
    integrator = np.zeros((2, S))
    lengths = np.full(S, steps + 1)
    alive = np.ones(S, dtype=bool)
    running = dynamics  # the dynamics of the samples alive
    h = Ts / substeps
    measured = list(MEASURED)
    for k in range(steps + 1):
        applied = np.clip(queued if delay else held, -limit, limit)  # over (t_(k-1), t_k]
        if keep_logs:
            log_state[k], log_torque[k], log_command[k] = s, applied, held
        else:
            figures.add(k, s, applied, held, alive)
        fallen = alive & (np.abs(s[THETA]) > FELL_ANGLE)
        if fallen.any():
            lengths[fallen] = k + 1
            alive &= ~fallen
            running = dynamics.subset(alive)
        if k == steps or not alive.any():
            break
        # the sensors at t_k
        if noise is not None:
            sensed = s + std * w[k]
            beta_r = np.floor((s[X] + wheel_b * s[ALPHA]) / wheel_r / count + 0.5) * count
            beta_l = np.floor((s[X] - wheel_b * s[ALPHA]) / wheel_r / count + 0.5) * count
            sensed[X] = wheel_r * (beta_r + beta_l) / 2
            sensed[ALPHA] = wheel_r * (beta_r - beta_l) / (2 * wheel_b)
        else:
            sensed = s
        acted_on = sensed
        if observed:
            # fed the limited command u(k-1), before the delay (the wiring's estimator input)
            xi = _matvec(F, xi_prev) + _matvec(L, y_prev) + _matvec(B_d, np.clip(held, -limit, limit))
            xi_prev, y_prev = xi, sensed[measured]
            acted_on = xi
        # the updates at t_k, all from the values before them
        u = feedforward - _matvec(K, acted_on)
        if integral:
            u = u - _matvec(K_i, integrator)
            step = Ts * (r - C_t @ acted_on)
            push = np.sign(-_matvec(K_i, step)) == np.sign(u)
            frozen = np.any((np.abs(u) > limit) & push, axis=0)
            integrator = integrator + np.where(frozen, 0.0, step)
            u = np.clip(u, -limit, limit)
        queued, held = held, u
        applied = np.clip(queued if delay else held, -limit, limit)  # over (t_k, t_(k+1)]
        if servo:  # the torque the stepper must give at t_k, against its pull-out curve
            with np.errstate(all="ignore"):
                _, tau = running.servo_nu_dot(s[:, alive], applied[:, alive])
                pullout[alive] = np.maximum(pullout[alive], dynamics._motor.pullout_ratio(s[:, alive], tau))
        with np.errstate(all="ignore"):
            if running is dynamics:
                s = dynamics.rk4(s, applied, h, substeps)
            else:
                s = s.copy()
                s[:, alive] = running.rk4(s[:, alive], applied[:, alive], h, substeps)
        if on_step is not None:
            on_step()
    if not keep_logs:
        metrics = figures.result(t, s, lengths)
        if servo:
            for m, ratio in zip(metrics, pullout):
                m["pullout_ratio"] = float(ratio)
        return BatchRun(t, None, None, None, lengths, metrics)
    metrics = []
    for i in range(S):
        n = lengths[i]
        metrics.append(step_metrics(t[:n], log_state[:n, :, i].T, log_torque[:n, :, i].T, log_command[:n, :, i].T,
                                    r[:, i], x0[i], plant_params[i].torque_limit,
                                    fell=bool(abs(log_state[n - 1, THETA, i]) > FELL_ANGLE)))
    if servo:
        for m, ratio in zip(metrics, pullout):
            m["pullout_ratio"] = float(ratio)
    return BatchRun(t, log_state.transpose(2, 1, 0), log_torque.transpose(2, 1, 0), log_command.transpose(2, 1, 0),
                    lengths, metrics)


# ---------------------------------------------------------------- studies

def runs_on_batch(options, actuators: bool = False) -> bool:
    """Whether the controller of ``options`` has a law the batch simulator runs
    (its registry entry's ``linear_law``) on a robot it models: the ideal torque source, and
    (``actuators``: a caller that passes the actuator, ``design --auto``) a DC motor whose current
    follows the voltage (``L_m = 0``) or a stepper as the ideal servo of its design model
    (:class:`ServoLaw`; ``design --auto`` confirms its choice on the Python loop's stepper). An
    inductive motor, nonidealities or a deadband compensation run on the Python loop. (A
    robustness study stays on the Python loop with an actuator: it may sample the motor's
    constants, which the batch would not see.)"""
    if not getattr(options.spec, "linear_law", False):
        return False
    a = options.actuator
    plain = a is None or not (a.deadband or a.backlash or a.coulomb_friction)
    motor_ok = a is None or a.is_ideal_torque or (actuators and plain and (
        (a.type == DC_MOTOR and not a.L_m) or a.type == STEPPER))
    return motor_ok and not options.deadband_compensation and not (options.nonideal is not None and options.nonideal.any)


def loop_metrics(config, params, seeds, initial_states, reference, duration: float,
                 chunk: int = DEFAULT_CHUNK) -> list[dict]:
    """The figures of ``step_metrics`` of each run of a study's loop (``StudyConfig``: the
    nominal design and the loop options), S robots at once, ``chunk`` at a time (a
    sample's figures do not depend on the chunk it runs in)."""
    o = config.options
    initial_states = np.asarray(initial_states, dtype=float)
    reference = np.broadcast_to(np.asarray(reference, dtype=float), (len(params), 2))
    out = []
    for i in range(0, len(params), chunk):
        part = slice(i, i + chunk)
        out += simulate_batch(params[part], config.gains, initial_states=initial_states[part],
                              reference=reference[part], duration=duration, noise=o.noise, delay=o.delay,
                              seeds=list(seeds[part]), observed=o.observed, rotor=o.rotor, keep_logs=False).metrics
    return out


def recoveries(config, params, seeds, theta0, theta_dot0: float = 0.0) -> np.ndarray:
    """:func:`twabr_drake.studies.robustness.recovers` of each (robot, seed, tilt), at once."""
    states = np.zeros((len(params), NUM_STATES))
    states[:, THETA], states[:, THETA_DOT] = theta0, theta_dot0
    metrics = loop_metrics(config, params, seeds, states, (0.0, 0.0), RECOVERY_TIME)
    return np.array([recovered(m) for m in metrics])


def tilt_ranges(config, params, seeds, tolerance: float, theta_dot0: float = 0.0) -> list[tuple]:
    """:func:`twabr_drake.studies.roa.tilt_range` of each robot, the bisections of all robots
    and both signs in step (each sample's sequence of tilts is the one its own bisection tries)."""
    if not tolerance > 0:
        raise InputError(f"tolerance must be > 0 rad, got {tolerance!r}")
    S = len(params)
    lanes_params, lanes_seeds = list(params) * 2, list(seeds) * 2
    sign = np.repeat([-1.0, 1.0], S)
    whole = recoveries(config, lanes_params, lanes_seeds, sign * MAX_TILT, theta_dot0)
    good, bad = np.zeros(2 * S), np.full(2 * S, MAX_TILT)
    active = ~whole & (bad - good > tolerance)
    while active.any():
        lanes = np.flatnonzero(active)
        mid = (good[lanes] + bad[lanes]) / 2
        ok = recoveries(config, [lanes_params[j] for j in lanes], [lanes_seeds[j] for j in lanes],
                        sign[lanes] * mid, theta_dot0)
        good[lanes] = np.where(ok, mid, good[lanes])
        bad[lanes] = np.where(ok, bad[lanes], mid)
        active = ~whole & (bad - good > tolerance)
    bound = np.where(whole, sign * MAX_TILT, np.where(good > 0, sign * good, 0.0))
    return [(float(bound[i]) if bound[i] != 0 else 0.0, float(bound[S + i]) if bound[S + i] != 0 else 0.0)
            for i in range(S)]


def sample_rows(config, tasks) -> list[dict]:
    """The rows :func:`twabr_drake.studies.robustness.run_sample` gives for ``tasks``, on the batch
    (a chunk of a study; see ``executors.run_tasks``)."""
    params = [rb.sampled_params(config.nominal, task["factors"]) for task in tasks]
    seeds = [task["seed"] for task in tasks]
    metrics = loop_metrics(config, params, seeds, [rb.initial_state(task["theta0"]) for task in tasks],
                           config.reference, config.duration)
    rows = [rb.sample_row(task, p, m) for task, p, m in zip(tasks, params, metrics)]
    if config.roa:
        for row, (lo, hi) in zip(rows, tilt_ranges(config, params, seeds, config.roa_tolerance,
                                                   config.roa_theta_dot0)):
            row.update(roa_theta0_min=lo, roa_theta0_max=hi)
    return rows
