"""``twabr identify``: the robot's parameters from its own logs, by least squares on the Euler-Lagrange regressor.

The reduced equations of motion (lab eq. 19, :mod:`twabr_drake.model.derivation`)

    M_hat(theta) nu_dot + V_hat nu + H_hat(theta, nu) = E_hat tau

are linear in a few *lumped* combinations of the physical parameters, once the
geometry (wheel radius r, half track b), gravity g and the gear ratio gamma are
known (a ruler and a part list give them; the encoders' odometry already uses
r and b). :func:`derive_regressor` finds them from the sympy derivation itself,
as Drake's ``DecomposeLumpedParameters`` does for a symbolic plant (the
Underactuated course's system-identification chapter): every coefficient of a
monomial in the signals (nu_dot, nu, sin(theta), cos(theta)) is a polynomial in
the unknown parameters; divided by its leading term's known factor it is a
lumped parameter pi_j, and the equations read

    W(theta, nu, nu_dot) pi = E_hat tau                                  (1)

For the lab rotor convention these are ``M + 2 m + 2 (Jwa + Jra gamma^2) / r^2``
(the forward inertia), ``M l``, ``Jyy + M l^2`` (pitch inertia about the
axle), the yaw inertia upright, ``Jxx - Jzz + M l^2`` (how the yaw inertia
changes with tilt), ``c_l + c_r`` and ``c_r - c_l``.

The data are what the robot measures: x and alpha from the encoder counts,
theta from the IMU's complementary filter (the log's ``theta`` / ``meas_theta``
column; for a ``twabr run`` log the accelerometer's view of the robot's own
acceleration, theta_acc = theta - atan(v_dot / g), which the filter passes
below 1 / (2 pi tau), is added back with the same filter), and the torque
applied (``sent_T_r, sent_T_l`` of a run log, ``torque_T_r, torque_T_l`` of a
simulation log), and the gyro's pitch rate where the log has it. Rates and
accelerations are central differences passed, like every other signal and the
torque, through one zero-phase Butterworth low-pass (scipy.signal.filtfilt):
with the torque held over each period, the second difference of a position is
exactly the mean torque of the two periods over the inertia, so (1) holds for
the filtered signals as it does for the true ones (:func:`filtered_signals`).

The three equations (forward force, yaw and pitch torques) are stacked, each
weighted by its residual's standard deviation, and solved by least squares in
relative parameters pi_j / pi_prior_j. Its SVD gives the rank and the
condition number. A lumped parameter whose direction lies in the span of the
singular vectors above ``RANK_TOLERANCE`` sigma_max is estimated (the others,
in the null space, keep the prior), and *identifiable* when its 95 % interval
is within ``IDENTIFIABLE_CI`` of its size (the sum of its terms' magnitudes:
``c_r - c_l`` is 0 for a symmetric robot, its scale is that of ``c_r + c_l``).
The 95 % intervals use the residuals' variance with the number of
independent samples counted from the residuals' autocorrelation (filtered
residuals are correlated over the filter window), widened to the difference
between the estimates from the two halves of the data where that is wider (a
bias the residuals cannot show).

The robot file written keeps the prior (``--params``) for everything the data
cannot tell: the physical parameters closest to the prior (least relative
change, :func:`physical_from_lumped`) whose lumped values are the identified
ones. A physical parameter is ``identified`` when the identifiable lumped
parameters alone determine it.

Validation: the last ``VALIDATION_FRACTION`` of every log is held out. The
identified model (and the prior, for comparison) is simulated open loop from
the measured state over windows of ``VALIDATION_WINDOW`` s (the robot is
unstable open loop, so longer windows only show the growth of the initial
error) with the logged torques, and the fit (MATLAB's ``compare``:
100 (1 - |y - y_hat| / |y - y_0|), y_0 the window's start) is reported per
measured output.
"""

from __future__ import annotations

import array
import csv
import dataclasses
import functools
import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import yaml

from twabr_drake.errors import InputError
from twabr_drake.model.conventions import DYNAMIC_PARAMS, check_rotor
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.params import PACKAGED_ROBOTS, PARAM_SPECS, RobotParams, packaged_params_path
from twabr_drake.model.robot_file import load_robot
from twabr_drake.model.settings import SENSOR_FRAMES_PER_PERIOD
from twabr_drake.model.yaml_input import read_yaml
from twabr_drake.simulation.run_log import FINGERPRINT_COLUMN  # a log's robot: its fingerprint as an integer

# Parameters the data are asked about; the rest (r, b, g, gamma) are measured with a ruler or known.
UNKNOWN_PARAMS = ("M", "m", "l", "Jxx", "Jyy", "Jzz", "Jwa", "Jwd", "Jra", "Jrd", "c_r", "c_l")
KNOWN_PARAMS = tuple(k for k in DYNAMIC_PARAMS if k not in UNKNOWN_PARAMS)
EQUATIONS = ("forward", "yaw", "pitch")  # rows of (1): N, N m, N m
SIGNALS = ("alpha", "theta", "v", "alpha_dot", "theta_dot", "v_dot", "alpha_ddot", "theta_ddot")

FILTER_CUTOFF = 5.0  # Hz, the zero-phase Butterworth low-pass every signal goes through
FILTER_ORDER = 4
FILTER_EDGE = 0.5  # s dropped at each end of a log (the filter's start-up)
RANK_TOLERANCE = 1e-3  # singular values below this times the largest are the null space
RESIDUAL_FLOOR = 1e-4  # equations are weighted by their residual, at most as if it were this part of the motors'
IDENTIFIABLE_CI = 0.02  # a lumped parameter is identifiable if its 95 % half-interval is under 2 % of its size
NULL_SPACE_TOLERANCE = 0.1  # ... and at most this much of its direction is in the null space
VALIDATION_FRACTION = 0.25  # the last quarter of every log is held out
VALIDATION_WINDOW = 0.3  # s, open-loop simulation windows of the validation
RK4_SUBSTEPS = 4  # per control period, in the validation's simulation
Z95 = 1.959963984540054  # two-sided 95 % quantile of the normal distribution
# The largest log identify reads, refused by its size before a byte is read (issue 31: a 1 GiB file ran past
# 60 s at 818 MB). An identification experiment is 60 s (`twabr run --excite`); an hour is sixty of them, more
# than any fit needs, and its regressor (3 x 7 x 360000 values at 100 Hz, 60 MB) still fits in memory. The
# bound in bytes: an hour of rows at the robot's sample time, each of the header's columns at most
# MAX_VALUE_CHARS (a float's repr, "-1.2345678901234567e-05", and its comma), plus the header.
MAX_LOG_SECONDS = 3600.0
MAX_VALUE_CHARS = 25
MAX_HEADER_BYTES = 65536
LOG_SAMPLE_TIME = 0.001  # s, the sample time the bound assumes when none is given (1 kHz: faster than any robot here)


# ------------------------------------------------------------------ the regressor

@dataclasses.dataclass(frozen=True)
class Regressor:
    """Equation (1) from the derivation.

    lumped : sympy expressions pi_j(params); names : their text (``"M*l"``).
    W(signals..., known...) -> 3 x p nested lists; rhs(T_r, T_l, known...) -> 3 values.
    """

    rotor: str
    lumped: tuple
    names: tuple
    W: object
    rhs: object
    lumped_function: object  # pi(unknown..., known...) -> p values
    size_function: object  # sum of the magnitudes of each pi's terms


def _structure(rotor: str):
    """The lumped parameters and the regressor as sympy, from :func:`derivation.derive`."""
    import sympy as sp  # sympy: slow to import; only when the regressor is derived

    from twabr_drake.model.derivation import SYMBOLS, T_l, T_r, derive, nu, q  # model.derivation imports sympy (slow)

    d = derive(rotor)
    nu_dot = sp.Matrix(sp.symbols("v_dot alpha_ddot theta_ddot", real=True))
    theta = q[3]
    s, c = sp.symbols("sin_theta cos_theta", real=True)
    lhs = d.M_hat * nu_dot + d.V_hat * nu + d.H_hat
    unknown = [SYMBOLS[k] for k in UNKNOWN_PARAMS]
    generators = list(nu_dot) + list(nu) + [s, c]
    lumped, rows = [], []
    for row in lhs:
        # cos^2 = 1 - sin^2: the coefficient of a plain acceleration is then the upright inertia
        row = sp.expand(sp.expand(row.subs({sp.sin(theta): s, sp.cos(theta): c})).subs(c**2, 1 - s**2))
        entries = {}
        for monomial, coeff in sp.Poly(row, *generators).terms():
            # the known factor: of the first term with a plain number as coefficient, else of the leading one
            terms = sp.Poly(coeff, *unknown).terms()
            lead = next((k for _, k in terms if k.is_number), terms[0][1])
            pi = sp.expand(coeff / lead)
            if pi not in lumped:
                lumped.append(pi)
            signal = sp.Mul(*(g**k for g, k in zip(generators, monomial)))
            j = lumped.index(pi)
            entries[j] = entries.get(j, 0) + lead * signal
        rows.append(entries)
    W = sp.Matrix(3, len(lumped), lambda i, j: rows[i].get(j, 0))
    rhs = d.E_hat * sp.Matrix([T_r, T_l])
    # check: W pi reproduces the derivation's left-hand side
    full = (W * sp.Matrix(lumped)).subs({s: sp.sin(theta), c: sp.cos(theta)})
    assert all(sp.expand(sp.expand_trig(a - b).subs(sp.cos(theta)**2, 1 - sp.sin(theta)**2)) == 0
               for a, b in zip(full, lhs)), "the regressor does not reproduce the equations of motion"
    signal_symbols = [q[2], theta, *nu, *nu_dot]
    known = [SYMBOLS[k] for k in KNOWN_PARAMS]
    W = W.subs({s: sp.sin(theta), c: sp.cos(theta)})
    return lumped, W, rhs, signal_symbols, known, unknown, (T_r, T_l)


@functools.lru_cache(maxsize=None)
def derive_regressor(rotor: str = "lab") -> Regressor:
    """Equation (1) for a rotor convention, as numpy functions (cached)."""
    import sympy as sp  # sympy: slow to import; only when the regressor is derived

    check_rotor(rotor)
    lumped, W, rhs, signals, known, unknown, torques = _structure(rotor)
    W_f = sp.lambdify([*signals, *known], W.tolist(), modules="numpy", cse=True)
    rhs_f = sp.lambdify([*torques, *known], list(rhs), modules="numpy")
    pi_f = sp.lambdify([*unknown, *known], lumped, modules="math")
    # the size of each lumped parameter: the sum of its terms' magnitudes (c_r - c_l is 0 for a symmetric
    # robot, but its scale is that of c_r + c_l)
    size_f = sp.lambdify([*unknown, *known], [sum(sp.Abs(a) for a in sp.Add.make_args(p)) for p in lumped],
                         modules="math")
    names = tuple(str(p).replace("**", "^") for p in lumped)
    return Regressor(rotor, tuple(lumped), names, W_f, rhs_f, pi_f, size_f)


def lumped_sizes(params: RobotParams, rotor: str = "lab") -> np.ndarray:
    """The scale of each lumped parameter (the sum of its terms' magnitudes) for ``params``."""
    reg = derive_regressor(rotor)
    return np.array(reg.size_function(*(getattr(params, k) for k in UNKNOWN_PARAMS), *_known(params)), dtype=float)


def _known(params: RobotParams):
    return [getattr(params, k) for k in KNOWN_PARAMS]


def lumped_values(params: RobotParams, rotor: str = "lab") -> np.ndarray:
    """pi(params): the lumped parameters of a robot, in the order of ``derive_regressor(rotor).names``."""
    reg = derive_regressor(rotor)
    return np.array(reg.lumped_function(*(getattr(params, k) for k in UNKNOWN_PARAMS), *_known(params)), dtype=float)


# ------------------------------------------------------------------ logs and the measurement chain

@dataclasses.dataclass
class Segment:
    """One log's armed stretch, resampled on its control samples.

    t : (n,) s; y : (3, n) measured [x, alpha, theta] (m, rad, rad);
    tau : (2, n) torque applied over [t_k, t_k+1) (N m); source : the file.
    """

    t: np.ndarray
    y: np.ndarray
    tau: np.ndarray
    source: str
    filtered_theta: bool  # theta comes from the driver's complementary filter
    theta_dot: np.ndarray | None = None  # (n,) the gyro's pitch rate (rad/s), if the log has it


def max_log_bytes(columns: int, sample_time: float | None = None) -> int:
    """The size of the largest log identify reads: MAX_LOG_SECONDS of rows at ``sample_time``
    (default LOG_SAMPLE_TIME), each of ``columns`` values at most MAX_VALUE_CHARS, and the header."""
    rows = MAX_LOG_SECONDS / (sample_time or LOG_SAMPLE_TIME)
    return int(MAX_HEADER_BYTES + rows * (columns * MAX_VALUE_CHARS + 2))


def read_log(path, sample_time: float | None = None) -> dict:
    """A ``twabr run --log`` or ``twabr simulate --log`` CSV as a dict of float arrays, read in
    bounded memory: a regular file (no FIFO or device), refused by its size before its rows are
    read when larger than :func:`max_log_bytes` (``sample_time``: the robot's, s), and line by line,
    a line longer than any row twabr writes refused as it is read."""
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        raise InputError(f"--log: cannot read {str(path)!r}: {err.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"--log {path}: not a regular file (a FIFO, a device or a folder)")
        f = os.fdopen(fd, "r", newline="", encoding="utf-8")
    except BaseException:
        os.close(fd)
        raise
    with f:
        try:
            head = f.readline(MAX_HEADER_BYTES + 1)
            if len(head) > MAX_HEADER_BYTES:
                raise InputError(f"--log {path}: its first line (the header) is longer than {MAX_HEADER_BYTES} "
                                 "characters: not a log of twabr run --log or simulate --log")
            header = next(csv.reader([head]), [])
            if not header:
                raise InputError(f"--log {path}: needs a header and rows")
            limit = max_log_bytes(len(header), sample_time)
            if info.st_size > limit:
                raise InputError(f"--log {path}: {info.st_size} bytes, more than an identification could need: at "
                                 f"most {limit} bytes ({MAX_LOG_SECONDS / 3600:g} h of {len(header)} columns at "
                                 f"{1e3 * (sample_time or LOG_SAMPLE_TIME):g} ms)")
            line_limit = len(header) * MAX_VALUE_CHARS + 2
            values = array.array("d")
            rows = 0
            while True:
                line = f.readline(line_limit + 1)
                if not line:
                    break
                if len(line) > line_limit:
                    raise InputError(f"--log {path}: row {rows + 1} is longer than {line_limit} characters, more "
                                     f"than {len(header)} numbers take: not a log row")
                row = next(csv.reader([line]), [])
                if not row:
                    continue
                if len(row) != len(header):
                    raise InputError(f"--log {path}: every row needs {len(header)} values")
                try:
                    values.extend(float(v) for v in row)
                except ValueError:
                    raise InputError(f"--log {path}: every value must be a number") from None
                rows += 1
        except OSError as err:
            raise InputError(f"--log: cannot read {str(path)!r}: {err.strerror}") from None
        except (UnicodeDecodeError, csv.Error) as err:
            raise InputError(f"--log {path}: not a CSV file ({err})") from None
    if rows == 0:
        raise InputError(f"--log {path}: needs a header and rows")
    data = np.frombuffer(values, dtype=float).reshape(rows, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def _column(log, names, path):
    for name in names:
        if name in log:
            return log[name]
    raise InputError(f"--log {path}: no column {' or '.join(names)} (a log of twabr run --log or simulate --log)")


GYRO_COLUMNS = ("meas_theta_dot",)  # the gyro's bias-corrected pitch rate, when a log has it


def segment_from_log(log: dict, path: str = "log", gyro_columns=GYRO_COLUMNS) -> Segment:
    """The measurement chain of a log: encoders' x, alpha; the IMU's theta; the applied torque.

    A run log (it has the driver's ``armed`` column) is cut to its armed, fault-free
    samples; its theta is the complementary filter's.
    """
    t = _column(log, ("t",), path)
    y = np.vstack([_column(log, (f"meas_{n}", n), path) for n in ("x", "alpha", "theta")])
    tau = np.vstack([_column(log, (f"sent_{n}", f"torque_{n}"), path) for n in ("T_r", "T_l")])
    run_log = "armed" in log
    keep = np.all(np.isfinite(y), axis=0) & np.all(np.isfinite(tau), axis=0)
    if run_log:
        keep &= (log["armed"] == 1) & (log.get("fault", np.zeros_like(t)) == 0)
    index = np.flatnonzero(keep)
    if index.size == 0:
        raise InputError(f"--log {path}: no armed sample")
    # the longest contiguous stretch
    breaks = np.flatnonzero(np.diff(index) != 1)
    starts = np.r_[0, breaks + 1]
    ends = np.r_[breaks + 1, index.size]
    longest = int(np.argmax(ends - starts))
    index = index[starts[longest]:ends[longest]]
    if "sent_T_r" in log:
        # the driver's status of row k was read just before t_k: it holds what was sent at t_(k-1)
        tau = np.hstack([tau[:, 1:], np.full((2, 1), np.nan)])
        index = index[:-1] if index[-1] == t.size - 1 else index
        index = index[np.all(np.isfinite(tau[:, index]), axis=0)]
    gyro = next((log[c] for c in gyro_columns if c in log), None)
    if gyro is None and "est_theta_dot" in log and all(
            f"est_{n}" in log and np.array_equal(log[f"est_{n}"], log[n]) for n in ("x", "alpha", "theta")):
        # a run log whose est_ columns are the driver's own sensed state (the pole controller's): its
        # x, alpha, theta are the measurement's, and its theta_dot is the gyro's rate
        gyro = log["est_theta_dot"]
    return Segment(t[index], y[:, index], tau[:, index], str(path), run_log,
                   None if gyro is None else gyro[index])


def _trim_samples(Ts: float) -> int:
    """Samples dropped at each end of a segment (the zero-phase filter's start-up)."""
    return int(math.ceil(FILTER_EDGE / Ts))


def smoothing_filter(Ts: float):
    """The zero-phase low-pass applied alike to every signal: x -> filtfilt(butter) x."""
    from scipy.signal import butter, filtfilt  # scipy.signal: slow to import, only this function needs it

    cutoff = min(FILTER_CUTOFF, 0.4 / Ts)  # Hz, below Nyquist
    b, a = butter(FILTER_ORDER, cutoff, fs=1.0 / Ts)
    return lambda x: filtfilt(b, a, x, padtype="odd", padlen=min(3 * max(len(a), len(b)), len(x) - 1))


def filtered_signals(seg: Segment, params: RobotParams, filter_tau: float, sensor_period: float | None = None):
    """Positions, rates and accelerations, and the torque, all through the same zero-phase filter.

    Rates and accelerations are central first and second differences, then
    filtered: with the torque held over [t_k, t_k+1), the second difference
    (y_k+1 - 2 y_k + y_k-1) / Ts^2 of a double integrator is exactly
    (u_k + u_k-1) / 2 over its inertia, so the torque is taken as that mean,
    and every term of (1) goes through the same linear filter.
    ``sensor_period``: s between the robot's sensor frames (default: the sample
    time over ``SENSOR_FRAMES_PER_PERIOD``, as the emulator and the BalanceBug send them).
    Returns (signals dict of (n,) arrays, tau (2, n)).
    """
    from scipy.signal import lfilter  # scipy.signal: slow to import, only this function needs it

    Ts = float(np.median(np.diff(seg.t)))
    sensor_period = Ts / SENSOR_FRAMES_PER_PERIOD if sensor_period is None else sensor_period
    if np.max(np.abs(np.diff(seg.t) - Ts)) > 0.01 * Ts:
        raise InputError(f"--log {seg.source}: the samples are not evenly spaced in t")
    if seg.t.size < 6 * _trim_samples(Ts) + 10:
        raise InputError(f"--log {seg.source}: {seg.t.size} armed samples; at least "
                         f"{6 * _trim_samples(Ts) + 10} are needed")
    smooth = smoothing_filter(Ts)

    def first(y):
        return np.gradient(y, Ts)  # central differences inside, one-sided at the ends

    def second(y):
        d = np.empty_like(y)
        d[1:-1] = (y[2:] - 2 * y[1:-1] + y[:-2]) / Ts**2
        d[0], d[-1] = d[1], d[-2]
        return d

    x, alpha, theta = seg.y
    if seg.filtered_theta:
        # The filter's accelerometer branch saw theta - atan(v_dot / g) ~ theta - v_dot / g: add back
        # what it let through, LP[v_dot] / g = (v - LP[v]) / (tau g) for its low-pass LP (from v, not
        # from a second difference: exact for the linear part whatever the sensor rate). Its gyro
        # branch sums omega_k dt with the rate at the end of each sensor period dt: it leads by dt / 2.
        k = filter_tau / (filter_tau + Ts)
        v = first(x)
        theta = theta + (v - lfilter([1 - k], [1, -k], v)) / (filter_tau * params.g)
        theta = theta - sensor_period / 2 * first(theta)
    tau = seg.tau.copy()
    tau[:, 1:] = 0.5 * (seg.tau[:, 1:] + seg.tau[:, :-1])
    tau = np.vstack([smooth(row) for row in tau])
    # the gyro, where the log has it, gives the pitch rate itself: one difference fewer to the acceleration
    theta_dot = first(theta) if seg.theta_dot is None else seg.theta_dot
    theta_ddot = second(theta) if seg.theta_dot is None else first(seg.theta_dot)
    signals = {"measured": np.vstack([x, alpha, theta]),  # unfiltered, theta corrected
               "x": smooth(x), "alpha": smooth(alpha), "theta": smooth(theta),
               "v": smooth(first(x)), "alpha_dot": smooth(first(alpha)), "theta_dot": smooth(theta_dot),
               "v_dot": smooth(second(x)), "alpha_ddot": smooth(second(alpha)), "theta_ddot": smooth(theta_ddot)}
    return signals, tau


def regression_data(signals, tau, params: RobotParams, reg: Regressor, trim: int):
    """A (3, n, p) and b (3, n) of W pi = E_hat tau, the first and last ``trim`` samples dropped."""
    known = _known(params)
    n = tau.shape[1]
    W = reg.W(*(signals[s] for s in SIGNALS), *known)
    A = np.zeros((3, n, len(reg.names)))
    for i in range(3):
        for j in range(len(reg.names)):
            A[i, :, j] = np.broadcast_to(np.asarray(W[i][j], dtype=float), (n,))
    b = np.vstack([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in reg.rhs(tau[0], tau[1], *known)])
    sl = slice(trim, n - trim)
    return A[:, sl], b[:, sl]


# ------------------------------------------------------------------ least squares

def residual_floors(params: RobotParams, reg: Regressor) -> np.ndarray:
    """Per equation, RESIDUAL_FLOOR of what the motors can do: |E_hat| applied to the torque limit
    on both wheels, alike and opposed (N, N m, N m)."""
    known = _known(params)
    limit = params.torque_limit
    alike = np.abs(np.array(reg.rhs(limit, limit, *known), dtype=float))
    opposed = np.abs(np.array(reg.rhs(limit, -limit, *known), dtype=float))
    return RESIDUAL_FLOOR * np.maximum(alike, opposed)


def _effective_samples(residual: np.ndarray) -> float:
    """n / (1 + 2 sum rho_k): independent samples in an autocorrelated residual (rho summed
    until it first drops below zero)."""
    r = residual - residual.mean()
    n = r.size
    denom = float(r @ r)
    if denom <= 0:
        return float(n)
    total = 0.0
    for lag in range(1, min(n // 4, 200)):
        rho = float(r[:-lag] @ r[lag:]) / denom
        if rho <= 0:
            break
        total += rho
    return n / (1 + 2 * total)


@dataclasses.dataclass
class LumpedFit:
    value: np.ndarray  # (p,) identified lumped parameters (the prior where not identifiable)
    prior: np.ndarray
    ci95: np.ndarray  # (p,) half-widths (nan where not identifiable)
    identifiable: np.ndarray  # (p,) bool
    singular_values: np.ndarray
    rank: int
    condition: float
    residual_rms: dict  # per equation, in its unit
    weights: np.ndarray  # (3,) 1 / residual std
    estimated: np.ndarray | None = None  # (p,) bool: outside the null space (identifiable ones among them)


def least_squares(A: np.ndarray, b: np.ndarray, prior: np.ndarray, sizes: np.ndarray | None = None,
                  floors: np.ndarray | None = None) -> LumpedFit:
    """Solve W pi = E_hat tau (A (3, n, p), b (3, n)) as described in the module docstring.

    ``floors`` (3,): the smallest residual standard deviation each equation is weighted by
    (default: none), so an equation the data do not excite (a robot that never turns: its yaw
    equation fits noise-free data to 1e-9) cannot make its tiny columns count."""
    p = prior.size
    floors = np.full(3, 1e-12) if floors is None else np.maximum(np.asarray(floors, dtype=float), 1e-12)
    sizes = np.abs(prior) if sizes is None else np.asarray(sizes, dtype=float)
    scale = np.where(sizes > 0, sizes, 1.0)  # relative parameters pi / size

    def stack(weights):
        As = np.concatenate([w * A[i] for i, w in enumerate(weights)]) * scale
        bs = np.concatenate([w * b[i] for i, w in enumerate(weights)])
        return As, bs

    # pass 1: equal weights per equation (by the spread of its torque side); pass 2: by residual std
    weights = 1.0 / np.maximum(np.std(b, axis=1), floors)
    for _ in range(2):
        As, bs = stack(weights)
        z, *_ = np.linalg.lstsq(As, bs, rcond=None)
        residual = (np.einsum("inp,p->in", A, z * scale) - b)
        weights = 1.0 / np.maximum(np.std(residual, axis=1), floors)
    As, bs = stack(weights)
    U, sigma, Vt = np.linalg.svd(As, full_matrices=False)
    keep = sigma > RANK_TOLERANCE * sigma[0]
    rank = int(np.count_nonzero(keep))
    null = Vt[~keep]  # rows: null-space directions
    in_null = np.sqrt(np.sum(null**2, axis=0)) if null.size else np.zeros(p)
    estimated = in_null < NULL_SPACE_TOLERANCE  # the data tell these (the null space keeps the prior)
    value = prior.copy()
    ci = np.full(p, np.nan)
    if estimated.any():
        z, cov = _solve_subset(As, bs, A, b, weights, scale, prior, estimated)
        value[estimated] = z * scale[estimated]
        ci[estimated] = Z95 * np.sqrt(np.diag(cov)) * scale[estimated]
        # what the residuals cannot show (a bias of the filtering, of the model): the two halves of the
        # data must agree; their difference is taken as a 95 % half-width when it is the wider
        n = A.shape[1]
        halves = []
        for part in (slice(0, n // 2), slice(n // 2, n)):
            Ah, bh = A[:, part], b[:, part]
            Ash = np.concatenate([w * Ah[i] for i, w in enumerate(weights)]) * scale
            bsh = np.concatenate([w * bh[i] for i, w in enumerate(weights)])
            halves.append(_solve_subset(Ash, bsh, Ah, bh, weights, scale, prior, estimated)[0])
        ci[estimated] = np.maximum(ci[estimated], np.abs(halves[0] - halves[1]) * scale[estimated])
    # identifiable: told, and to within IDENTIFIABLE_CI of its size (95 %); the others told less well are
    # still estimated (fixing them at a wrong prior would bias the rest), but the robot file keeps their prior
    identifiable = estimated & (ci <= IDENTIFIABLE_CI * scale)
    residual = np.einsum("inp,p->in", A, value) - b
    rms = {name: float(np.sqrt(np.mean(residual[i] ** 2))) for i, name in enumerate(EQUATIONS)}
    condition = float(sigma[0] / sigma[rank - 1]) if rank else math.inf
    return LumpedFit(value, prior, ci, identifiable, sigma, rank, condition, rms, weights, estimated)


def _solve_subset(As, bs, A, b, weights, scale, prior, subset):
    """Relative least squares over ``subset`` with the others at the prior; (z, covariance of z)."""
    z_prior = prior / scale
    fixed = ~subset
    target = bs - As[:, fixed] @ z_prior[fixed]
    Asub = As[:, subset]
    if Asub.shape[1] == 0:
        return np.zeros(0), np.zeros((0, 0))
    z, *_ = np.linalg.lstsq(Asub, target, rcond=None)
    # residual variance per equation with its effective sample count
    n = A.shape[1]
    value = prior.copy()
    value[subset] = z * scale[subset]
    residual = np.einsum("inp,p->in", A, value) - b
    # weighted residuals: unit variance per equation by construction; correlation inflates
    inflation = max(n / _effective_samples(weights[i] * residual[i]) for i in range(3))
    s2 = float(np.sum((np.concatenate([w * residual[i] for i, w in enumerate(weights)])) ** 2)) / max(
        As.shape[0] - Asub.shape[1], 1)
    cov = s2 * inflation * np.linalg.pinv(Asub.T @ Asub)
    return z, cov


# ------------------------------------------------------------------ back to physical parameters

def physical_from_lumped(prior: RobotParams, target: np.ndarray, mask: np.ndarray, rotor: str = "lab",
                         cov: np.ndarray | None = None):
    """The physical parameters nearest the prior (least sum of squared relative changes)
    whose lumped parameters ``mask`` equal ``target``.

    Parameters at zero in the prior stay zero (the prior says they are negligible).
    Returns (RobotParams, identified: dict name -> bool, ci95: dict name -> half-width or None).
    """
    free = [k for k in UNKNOWN_PARAMS if getattr(prior, k) != 0]
    p0 = np.array([getattr(prior, k) for k in free])
    reg = derive_regressor(rotor)
    known = _known(prior)
    base = {k: getattr(prior, k) for k in UNKNOWN_PARAMS}
    idx = np.flatnonzero(mask)

    def pi(z):
        values = dict(base, **{k: p0[i] * (1 + z[i]) for i, k in enumerate(free)})
        return np.array(reg.lumped_function(*(values[k] for k in UNKNOWN_PARAMS), *known))[idx]

    goal = target[idx]
    z = np.zeros(len(free))
    J = np.zeros((idx.size, len(free)))
    for _ in range(50):
        f = pi(z)
        for i in range(len(free)):
            h = 1e-7
            dz = z.copy()
            dz[i] += h
            J[:, i] = (pi(dz) - f) / h / goal
        step_target = (goal - f) / goal + J @ z
        z_new = np.linalg.pinv(J, rcond=1e-10) @ step_target
        if np.max(np.abs(z_new - z)) < 1e-12:
            z = z_new
            break
        z = z_new
    values = dict(base, **{k: p0[i] * (1 + z[i]) for i, k in enumerate(free)})
    try:
        params = prior.replace(**values)
    except ValueError as err:
        raise InputError(f"identify: the identified lumped parameters need physical values outside their "
                         f"ranges ({err}); check the logs and --params") from None
    J_pinv = np.linalg.pinv(J, rcond=1e-10)
    projector = np.eye(len(free)) - J_pinv @ J  # null space of the identifiable lumped parameters
    identified = {k: False for k in UNKNOWN_PARAMS}
    ci95 = {k: None for k in UNKNOWN_PARAMS}
    cov_z = None
    if cov is not None and idx.size:
        rel = cov[np.ix_(idx, idx)] / np.outer(goal, goal)
        cov_z = J_pinv @ rel @ J_pinv.T
    for i, k in enumerate(free):
        if np.linalg.norm(projector[:, i]) < 1e-6:
            identified[k] = True
            if cov_z is not None:
                ci95[k] = float(Z95 * math.sqrt(max(cov_z[i, i], 0.0)) * p0[i])
    return params, identified, ci95


# ------------------------------------------------------------------ validation

def _simulate_window(params, rotor, x0, tau, Ts):
    """Open-loop RK4 of the nonlinear model from x0 (6,) with ZOH torques tau (2, m): (6, m + 1) states."""
    f = numeric_dynamics(rotor, "math")
    p = [getattr(params, k) for k in DYNAMIC_PARAMS]

    def deriv(s, u):
        x, v, alpha, alpha_dot, theta, theta_dot = s
        v_dot, alpha_ddot, theta_ddot = f(alpha, theta, v, alpha_dot, theta_dot, u[0], u[1], *p)
        return np.array([v, v_dot, alpha_dot, alpha_ddot, theta_dot, theta_ddot])

    out = np.zeros((6, tau.shape[1] + 1))
    s = np.array(x0, dtype=float)
    out[:, 0] = s
    h = Ts / RK4_SUBSTEPS
    for k in range(tau.shape[1]):
        u = tau[:, k]
        for _ in range(RK4_SUBSTEPS):
            k1 = deriv(s, u)
            k2 = deriv(s + h / 2 * k1, u)
            k3 = deriv(s + h / 2 * k2, u)
            k4 = deriv(s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(s)) or abs(s[4]) > math.pi:
            out[:, k + 1:] = np.nan
            break
        out[:, k + 1] = s
    return out


def _jacobian(params, rotor, state):
    """d(state_dot)/d(state) (6 x 6) of the nonlinear model at ``state`` and zero torque (central differences)."""
    f = numeric_dynamics(rotor, "math")
    p = [getattr(params, k) for k in DYNAMIC_PARAMS]

    def deriv(s):
        x, v, alpha, alpha_dot, theta, theta_dot = s
        v_dot, alpha_ddot, theta_ddot = f(alpha, theta, v, alpha_dot, theta_dot, 0.0, 0.0, *p)
        return np.array([v, v_dot, alpha_dot, alpha_ddot, theta_dot, theta_ddot])

    J = np.zeros((6, 6))
    for i in range(6):
        h = 1e-6
        d = np.zeros(6)
        d[i] = h
        J[:, i] = (deriv(state + d) - deriv(state - d)) / (2 * h)
    return J


def predict_window(params, rotor, x0_guess, tau, y, Ts):
    """The model's outputs [x, alpha, theta] over a window from the initial state that fits
    the measured ``y`` (3, m + 1) best (one Gauss-Newton step from ``x0_guess`` with the
    linearized sensitivity, as MATLAB's ``compare`` estimates initial conditions)."""
    from scipy.linalg import expm  # scipy.linalg: slow to import, only this function needs it

    first = _simulate_window(params, rotor, x0_guess, tau, Ts)
    A = _jacobian(params, rotor, np.asarray(x0_guess, dtype=float))
    step = expm(A * Ts)
    m = tau.shape[1] + 1
    Phi = np.zeros((3 * m, 6))
    P = np.eye(6)
    for k in range(m):
        Phi[3 * k:3 * k + 3] = P[[0, 2, 4]]
        P = step @ P
    residual = (y - first[[0, 2, 4]]).T.ravel()
    if not np.all(np.isfinite(residual)):
        return first[[0, 2, 4]]
    weights = 1.0 / np.maximum(np.std(y, axis=1), 1e-6)  # each output counts alike
    Wr = np.tile(weights, m)
    delta, *_ = np.linalg.lstsq(Phi * Wr[:, None], residual * Wr, rcond=None)
    return _simulate_window(params, rotor, x0_guess + delta, tau, Ts)[[0, 2, 4]]


def validation_fit(segments, params_by_name: dict, rotor: str, Ts: float) -> dict:
    """Fit (%) per measured output of each model in ``params_by_name`` on the held-out samples:
    100 (1 - |y - y_hat| / |y - mean(y)|) over the windows, each window's mean removed."""
    window = max(2, int(round(VALIDATION_WINDOW / Ts)))
    errors = {name: np.zeros(3) for name in params_by_name}
    spread = np.zeros(3)
    windows = 0
    for seg, signals, start in segments:
        n = seg.t.size
        state = np.vstack([signals[k] for k in ("x", "v", "alpha", "alpha_dot", "theta", "theta_dot")])
        y = signals["measured"]
        stop = n - _trim_samples(Ts) - window
        for k0 in range(start, stop, window):
            measured = y[:, k0:k0 + window + 1]
            spread += np.sum((measured - measured.mean(axis=1, keepdims=True)) ** 2, axis=1)
            windows += 1
            for name, params in params_by_name.items():
                predicted = predict_window(params, rotor, state[:, k0], seg.tau[:, k0:k0 + window], measured, Ts)
                diff = np.where(np.isfinite(predicted), predicted - measured, measured)
                errors[name] += np.sum(diff**2, axis=1)
    if windows == 0:
        raise InputError("identify: the held-out part of the logs is shorter than one validation window")
    out = {}
    for name in params_by_name:
        fit = 100.0 * (1.0 - np.sqrt(errors[name]) / np.sqrt(np.maximum(spread, 1e-300)))
        out[name] = {k: float(v) for k, v in zip(("x", "alpha", "theta"), fit)}
    out["window_s"] = window * Ts
    out["windows"] = windows
    return out


# ------------------------------------------------------------------ the whole identification

@dataclasses.dataclass
class Identification:
    prior: RobotParams
    params: RobotParams
    rotor: str
    names: tuple
    fit: LumpedFit
    identified: dict
    ci95: dict
    validation: dict
    sources: list
    samples: int
    data: dict = dataclasses.field(default_factory=dict)  # for the plot: held-out measured and simulated

    def report(self) -> dict:
        """The JSON of ``twabr identify --json``."""
        fit = self.fit
        parameters = {k: {"value": getattr(self.params, k), "prior": getattr(self.prior, k),
                          "ci95": self.ci95.get(k), "identified": bool(self.identified.get(k, False))}
                      for k in UNKNOWN_PARAMS}
        for k in KNOWN_PARAMS:
            parameters[k] = {"value": getattr(self.params, k), "prior": getattr(self.prior, k), "ci95": None,
                             "identified": False, "known": True}
        estimated = fit.estimated if fit.estimated is not None else fit.identifiable
        lumped = {name: {"value": float(fit.value[j]), "prior": float(fit.prior[j]),
                         "ci95": None if not estimated[j] else float(fit.ci95[j]),
                         "identifiable": bool(fit.identifiable[j]), "estimated": bool(estimated[j]),
                         "in_robot_file": float(fit.value[j] if fit.identifiable[j] else fit.prior[j])}
                  for j, name in enumerate(self.names)}
        return {"parameters": parameters, "lumped": lumped, "rank": fit.rank, "condition": fit.condition,
                "singular_values": [float(s) for s in fit.singular_values],
                "residual_rms": fit.residual_rms, "validation_fit": self.validation, "rotor": self.rotor,
                "logs": self.sources, "samples": self.samples}


def log_robots(log: dict, path) -> set:
    """The fingerprints (12 hex digits) of the robots a log says it is from (its ``robot_fingerprint``
    column, written by ``twabr run --log`` and ``simulate --log``); empty for a log without it."""
    column = log.get(FINGERPRINT_COLUMN)
    if column is None:
        return set()
    values = set(np.unique(column[np.isfinite(column)]).tolist())
    if any(not (v == int(v) and 0 <= v < 16**12) for v in values):
        raise InputError(f"--log {path}: {FINGERPRINT_COLUMN} must hold a robot's fingerprint (12 hex digits as an "
                         "integer, as twabr writes it)")
    return {f"{int(v):012x}" for v in values}


def check_log_robots(logs: dict, robot, allow_other_robot: bool = False) -> None:
    """Refuse logs ({path: log}) from another robot than ``robot`` (the prior, ``--params``), or from
    several robots at once, unless ``allow_other_robot``: a fit mixing robots, or one started from
    another robot's prior, is no robot's. Logs without a fingerprint column (older ones) are not judged."""
    if allow_other_robot:
        return
    found = {path: log_robots(log, path) for path, log in logs.items()}
    every = set().union(*found.values()) if found else set()
    if len(every) > 1:
        which = "; ".join(f"{path}: {', '.join(sorted(fps))}" for path, fps in found.items() if fps)
        raise InputError(f"--log: the logs are from {len(every)} robots (fingerprints {which}): identify one robot "
                         "at a time, or give --allow-other-robot")
    mine = robot.fingerprint()
    for path, fps in found.items():
        if fps and fps != {mine}:
            raise InputError(f"--log {path}: from robot fingerprint {next(iter(fps))}, not from the --params robot "
                             f"{robot.name!r} ({robot.source}, fingerprint {mine}): give that robot's file as "
                             "--params, or --allow-other-robot")


def identify(paths, prior_robot=None, rotor: str = "lab", validation_fraction: float = VALIDATION_FRACTION,
             allow_other_robot: bool = False):
    """Identify from one or more log files (see the module docstring); returns :class:`Identification`.
    Logs from another robot than ``prior_robot``, or from several, are refused unless ``allow_other_robot``
    (:func:`check_log_robots`)."""
    robot = prior_robot if prior_robot is not None and not isinstance(prior_robot, (str, Path)) \
        else load_robot(prior_robot)
    prior = robot.params
    filter_tau = robot.link.filter_tau
    reg = derive_regressor(rotor)
    if not 0 < validation_fraction < 1:
        raise InputError(f"validation fraction must be in (0, 1), got {validation_fraction!r}")
    As, bs, held_out, sources, samples = [], [], [], [], 0
    logs = {str(path): read_log(path, prior.sample_time) for path in paths}
    check_log_robots(logs, robot, allow_other_robot)
    for path in paths:
        seg = segment_from_log(logs[str(path)], str(path))
        signals, tau = filtered_signals(seg, prior, filter_tau)
        n = seg.t.size
        split = int(round(n * (1 - validation_fraction)))
        trim = _trim_samples(prior.sample_time)
        A, b = regression_data({k: signals[k][:split] for k in SIGNALS}, tau[:, :split], prior, reg, trim)
        As.append(A)
        bs.append(b)
        held_out.append((seg, signals, split))
        sources.append(str(path))
        samples += A.shape[1]
    A = np.concatenate(As, axis=1)
    b = np.concatenate(bs, axis=1)
    prior_pi = lumped_values(prior, rotor)
    fit = least_squares(A, b, prior_pi, lumped_sizes(prior, rotor), residual_floors(prior, reg))
    cov = np.diag(np.where(fit.identifiable, (np.nan_to_num(fit.ci95) / Z95) ** 2, 0.0))
    params, identified, ci95 = physical_from_lumped(prior, fit.value, fit.identifiable, rotor, cov)
    validation = validation_fit(held_out, {"identified": params, "prior": prior}, rotor, prior.sample_time)
    fits = {"x": validation["identified"]["x"], "alpha": validation["identified"]["alpha"],
            "theta": validation["identified"]["theta"], "prior": validation["prior"],
            "window_s": validation["window_s"], "windows": validation["windows"],
            "held_out_fraction": validation_fraction}
    result = Identification(prior, params, rotor, reg.names, fit, identified, ci95, fits, sources, samples)
    result.data = {"held_out": held_out}
    return result


# ------------------------------------------------------------------ the robot file

def write_robot_file(result: Identification, prior_path, output) -> None:
    """The prior's file with its physical values replaced by the identified ones; its
    ``sensors:``, ``link:`` and ``control:`` sections kept (a ``control:`` section's
    ``designed_for`` and a ``nominal:`` section, which name the prior robot, dropped)."""
    output = Path(output)
    if prior_path is None:
        prior_path = packaged_params_path()
    elif str(prior_path) in PACKAGED_ROBOTS:
        prior_path = packaged_params_path(str(prior_path))
    data = read_yaml(prior_path, "parameter file")
    data = data if isinstance(data, dict) else {}
    out = {k: float(getattr(result.params, k)) for k in PARAM_SPECS}
    for section in ("control", "sensors", "link"):
        if isinstance(data.get(section), dict):
            section_data = dict(data[section])
            section_data.pop("designed_for", None)
            out[section] = section_data
    lines = [f"{IDENTIFIED_HEADER}{', '.join(result.sources)}",
             f"# prior: {prior_path}; rotor convention {result.rotor}",
             "# identified (95 % interval): " + ", ".join(
                 f"{k} = {getattr(result.params, k):.6g} +- {result.ci95[k]:.2g}" if result.ci95.get(k) else k
                 for k in UNKNOWN_PARAMS if result.identified.get(k)) if any(result.identified.values())
             else "# no physical parameter is identified on its own",
             "# lumped parameters (value, 95 % interval, identifiable):"]
    for j, name in enumerate(result.names):
        if result.fit.identifiable[j]:
            lines.append(f"#   {name} = {result.fit.value[j]:.6g} +- {result.fit.ci95[j]:.3g}")
        else:
            lines.append(f"#   {name} = {result.fit.prior[j]:.6g} (the prior: not identifiable)")
    lines.append("# every other value is the prior's, changed as little as the identified lumped parameters allow")
    text = "\n".join(lines) + "\n" + yaml.safe_dump(out, sort_keys=False, default_flow_style=False)
    try:
        output.write_text(text)
    except OSError as err:
        raise InputError(f"--output: cannot write {str(output)!r}: {err.strerror}") from None


# ------------------------------------------------------------------ command

def summary_lines(result: Identification) -> list:
    fit = result.fit
    lines = [f"identify: {result.samples} samples from {len(result.sources)} log(s); regressor rank {fit.rank} of "
             f"{len(result.names)}, condition number {fit.condition:.3g}"]
    lines.append("lumped parameters (identified +- 95 %, prior):")
    for j, name in enumerate(result.names):
        if fit.identifiable[j]:
            lines.append(f"  {name:<48} {fit.value[j]:.6g} +- {fit.ci95[j]:.2g}  (prior {fit.prior[j]:.6g})")
        elif fit.estimated is not None and fit.estimated[j]:
            lines.append(f"  {name:<48} not identifiable: {fit.value[j]:.3g} +- {fit.ci95[j]:.2g}, "
                         f"wider than {100 * IDENTIFIABLE_CI:g} %: the robot file keeps the prior {fit.prior[j]:.6g}")
        else:
            lines.append(f"  {name:<48} not identifiable (null space): kept the prior {fit.prior[j]:.6g}")
    ids = [k for k in UNKNOWN_PARAMS if result.identified[k]]
    lines.append("physical parameters identified on their own: " + (", ".join(
        f"{k} = {getattr(result.params, k):.4g}" for k in ids) if ids else "none (only the lumped ones)"))
    rms = ", ".join(f"{k} {v:.3g}" for k, v in fit.residual_rms.items())
    lines.append(f"residual rms: {rms} (N, N m, N m)")
    v = result.validation
    lines.append(f"validation on the held-out {100 * v['held_out_fraction']:.0f} % ({v['windows']} open-loop windows "
                 f"of {v['window_s']:.2f} s): fit x {v['x']:.1f} %, alpha {v['alpha']:.1f} %, theta {v['theta']:.1f} % "
                 f"(prior: x {v['prior']['x']:.1f} %, alpha {v['prior']['alpha']:.1f} %, "
                 f"theta {v['prior']['theta']:.1f} %)")
    return lines


IDENTIFIED_HEADER = "# Identified by twabr identify from "  # the first line of what identify writes


def _written_by_identify(path) -> bool:
    """Whether ``path`` is an earlier result of identify (its first line), which a rerun replaces."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.readline(len(IDENTIFIED_HEADER)) == IDENTIFIED_HEADER
    except OSError:
        return False


def identify_command(args, print_json=None) -> int:
    """``twabr identify --log RUN.csv [--log ...] [--params PRIOR] --output ROBOT.yaml [--rotor] [--json]
    [--plot FILE.png]``. ``args.log``: a list of paths."""
    logs = getattr(args, "logs", None) or getattr(args, "log", None) or []
    logs = list(logs) if isinstance(logs, (list, tuple)) else [logs]
    if not logs or any(p is None for p in logs):
        raise InputError("identify: give at least one --log FILE.csv")
    output = getattr(args, "output", None)
    if output and Path(output).exists() and not getattr(args, "overwrite", False) and not _written_by_identify(output):
        raise InputError(f"--output {output} exists and was not written by twabr identify: identify does not "
                         "replace a robot file (give another name, or --overwrite)")
    result = identify(logs, getattr(args, "params", None), getattr(args, "rotor", None) or "lab",
                      allow_other_robot=getattr(args, "allow_other_robot", False))
    if output:
        write_robot_file(result, getattr(args, "params", None), output)
    if getattr(args, "plot", None):
        from twabr_drake.reporting.identify_plot import plot_identification  # cycle: identify_plot imports this module

        plot_identification(result, args.plot)
    if getattr(args, "json", False):
        report = result.report()
        if output:
            report["output"] = str(output)
        if print_json is not None:
            print_json(report)
        else:
            print(json.dumps(report, indent=2, allow_nan=False, default=lambda v: None))
    else:
        for line in summary_lines(result):
            print(line)
        if output:
            print(f"robot file: {output}")
        if getattr(args, "plot", None):
            print(f"figure: {args.plot}")
    return 0
