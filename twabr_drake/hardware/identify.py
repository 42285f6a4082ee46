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
from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER
from twabr_drake.model.actuators.inverse_dynamics import required_torque
from twabr_drake.model.actuators.kinematics import relative_speed_jacobian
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
            comments, used = [], 0
            head = f.readline(MAX_HEADER_BYTES + 1)
            while head.startswith("#") and used + len(head) <= MAX_HEADER_BYTES:  # the log's own notes
                comments.append(head.rstrip("\r\n"))
                used += len(head)
                head = f.readline(MAX_HEADER_BYTES + 1)
            if used + len(head) > MAX_HEADER_BYTES:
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
    out = LogData({name: data[:, i] for i, name in enumerate(header)})
    out.comments = comments
    return out


class LogData(dict):
    """A log's columns (name -> float array) and ``comments``: its first lines starting with ``#``
    (``twabr --excite`` writes the excitation there)."""

    comments: list = []


def log_excitation(log) -> dict | None:
    """The excitation a log says it was recorded with (its ``# excitation: {json}`` line), or None."""
    from twabr_drake.hardware.excitation import EXCITATION_LINE  # the line's prefix (excitation imports Drake)

    for line in getattr(log, "comments", []):
        if line.startswith(EXCITATION_LINE):
            try:
                value = json.loads(line[len(EXCITATION_LINE):])
            except ValueError:
                return None
            return value if isinstance(value, dict) else None
    return None


def _column(log, names, path):
    for name in names:
        if name in log:
            return log[name]
    raise InputError(f"--log {path}: no column {' or '.join(names)} (a log of twabr run --log or simulate --log)")


# ------------------------------------------------------------------ logs of other firmware: --columns

# Each signal a log of other firmware may hold: (its kind of unit, what twabr's log calls it).
COLUMN_KEYS = {"t": "time", "x": "length", "alpha": "angle", "theta": "angle", "theta_dot": "rate",
               "wheel_r": "angle", "wheel_l": "angle", "wheel_rate_r": "rate", "wheel_rate_l": "rate",
               "u_r": "command", "u_l": "command"}
# unit -> factor to SI (counts: per the robot's sensors: counts_per_rev; duty: of the DC motor's V_max)
UNITS = {"time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
         "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
         "angle": {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180, "rev": 2 * math.pi, "counts": None},
         "rate": {"rad/s": 1.0, "deg/s": math.pi / 180, "rpm": 2 * math.pi / 60, "counts/s": None},
         "command": {"N m": 1.0, "mN m": 1e-3, "V": 1.0, "mV": 1e-3, "duty": None, "%": None,
                     "rad/s^2": 1.0, "deg/s^2": math.pi / 180}}
COMMAND_FAMILY = {"N m": "N m", "mN m": "N m", "V": "V", "mV": "V", "duty": "V", "%": "V",
                  "rad/s^2": "rad/s^2", "deg/s^2": "rad/s^2"}
DEFAULT_UNITS = {"time": "s", "length": "m", "angle": "rad", "rate": "rad/s"}


@dataclasses.dataclass(frozen=True)
class ColumnMap:
    """Which column of another firmware's CSV is which signal, in which unit (``--columns``).

    ``entries``: signal -> (column, unit, sign). Signals (:data:`COLUMN_KEYS`): ``t``; the tilt
    ``theta`` and, if logged, the gyro's ``theta_dot``; the pose ``x``, ``alpha``, or the wheel
    angles ``wheel_r``, ``wheel_l`` (as the encoders count them: x = r (wheel_r + wheel_l) / 2,
    alpha = r (wheel_r - wheel_l) / (2 b)), or their rates ``wheel_rate_r``, ``wheel_rate_l``
    (integrated); the command ``u_r``, ``u_l``, applied from its row's time to the next, in the
    robot's command unit (N m, V, rad/s^2: a DC motor's also ``duty`` in [-1, 1] or ``%`` of V_max).
    """

    entries: dict

    def apply(self, log, robot, path: str = "log"):
        """The log in twabr's own column names (``t, meas_x, meas_alpha, meas_theta[, meas_theta_dot],
        torque_T_r, torque_T_l``), in SI units and the robot's command unit."""
        params, actuator = robot.params, robot.actuator
        counts = float(robot.sensors.counts_per_rev)

        def column(key):
            name, unit, sign = self.entries[key]
            if name not in log:
                raise InputError(f"--columns: {key} = {name!r}, but {path} has no such column (it has "
                                 f"{', '.join(k for k in log)[:300]})")
            kind = COLUMN_KEYS[key]
            factor = UNITS[kind][unit]
            if factor is None:
                if unit in ("counts", "counts/s"):
                    factor = 2 * math.pi / counts
                else:
                    if actuator is None or actuator.type != DC_MOTOR:
                        raise InputError(f"--columns: {key} in {unit}: a duty is a DC motor's command (its V_max); "
                                         f"{robot.source}'s command is in {_unit(actuator)}")
                    factor = actuator.V_max * (0.01 if unit == "%" else 1.0)
            return sign * factor * np.asarray(log[name], dtype=float)

        for key in ("u_r", "u_l"):
            unit = self.entries[key][1]
            if COMMAND_FAMILY[unit] != _unit(actuator):
                raise InputError(f"--columns: {key} in {unit}, but {robot.source}'s command is in {_unit(actuator)} "
                                 f"({'the ideal torque source' if _unit(actuator) == 'N m' else actuator.type})")
        out = LogData()
        out.comments = list(getattr(log, "comments", []))
        out["t"] = column("t")
        if "x" in self.entries:
            out["meas_x"], out["meas_alpha"] = column("x"), column("alpha")
        else:
            if "wheel_r" in self.entries:
                beta_r, beta_l = column("wheel_r"), column("wheel_l")
            else:
                from scipy.integrate import cumulative_trapezoid  # scipy: only for a log of wheel rates

                beta_r, beta_l = (cumulative_trapezoid(column(k), out["t"], initial=0.0)
                                  for k in ("wheel_rate_r", "wheel_rate_l"))
            out["meas_x"] = params.r * (beta_r + beta_l) / 2
            out["meas_alpha"] = params.r * (beta_r - beta_l) / (2 * params.b)
        out["meas_theta"] = column("theta")
        if "theta_dot" in self.entries:
            out["meas_theta_dot"] = column("theta_dot")
        out["torque_T_r"], out["torque_T_l"] = column("u_r"), column("u_l")
        if FINGERPRINT_COLUMN in log:
            out[FINGERPRINT_COLUMN] = log[FINGERPRINT_COLUMN]
        return out


def _unit(actuator) -> str:
    return "N m" if actuator is None or actuator.is_ideal_torque else actuator.command_unit


def column_map(spec) -> ColumnMap:
    """``--columns``: ``key=column[:unit],...`` (a leading ``-`` on the column flips its sign), or a
    YAML file of ``key: column[:unit]`` or ``key: {column: NAME, unit: UNIT, sign: -1}``."""
    if isinstance(spec, ColumnMap):
        return spec
    text = str(spec)
    if "=" not in text and os.path.exists(text):
        data = read_yaml(text, "--columns file")
        if not isinstance(data, dict):
            raise InputError(f"--columns {text}: expected a mapping of signal: column (keys "
                             f"{', '.join(COLUMN_KEYS)})")
        items = list(data.items())
    else:
        items = []
        for part in filter(None, (p.strip() for p in text.split(","))):
            if "=" not in part:
                raise InputError(f"--columns: {part!r} is not key=column[:unit] (keys {', '.join(COLUMN_KEYS)}), "
                                 "or give a mapping file")
            key, value = part.split("=", 1)
            items.append((key.strip(), value.strip()))
    entries = {}
    for key, value in items:
        if key not in COLUMN_KEYS:
            raise InputError(f"--columns: unknown signal {key!r}; the signals are {', '.join(COLUMN_KEYS)}")
        sign = 1.0
        if isinstance(value, dict):
            name, unit, sign = value.get("column"), value.get("unit"), float(value.get("sign", 1))
        elif isinstance(value, str):
            head, _, tail = value.rpartition(":")
            name, unit = (head.strip(), tail.strip()) if head and tail.strip() in UNITS[COLUMN_KEYS[key]] \
                else (value, None)
        else:
            raise InputError(f"--columns: {key} must name a column, got {value!r}")
        if not isinstance(name, str) or not name:
            raise InputError(f"--columns: {key} must name a column, got {name!r}")
        if name.startswith("-"):
            name, sign = name[1:], -sign
        kind = COLUMN_KEYS[key]
        if unit is None:
            if kind == "command":
                raise InputError(f"--columns: {key} needs its unit (one of {', '.join(UNITS[kind])}), e.g. "
                                 f"{key}={name}:V")
            unit = DEFAULT_UNITS[kind]
        if unit not in UNITS[kind]:
            raise InputError(f"--columns: {key} in {unit!r}: a {kind} is in one of {', '.join(UNITS[kind])}")
        if sign not in (1.0, -1.0):
            raise InputError(f"--columns: {key}'s sign must be 1 or -1, got {sign!r}")
        entries[key] = (name, unit, sign)
    missing = [k for k in ("t", "theta", "u_r", "u_l") if k not in entries]
    pose = [("x", "alpha"), ("wheel_r", "wheel_l"), ("wheel_rate_r", "wheel_rate_l")]
    if not any(all(k in entries for k in pair) for pair in pose):
        missing.append("x and alpha, or wheel_r and wheel_l, or wheel_rate_r and wheel_rate_l")
    if missing:
        raise InputError(f"--columns: missing {', '.join(missing)} (the signals: {', '.join(COLUMN_KEYS)})")
    return ColumnMap(entries)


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


# ------------------------------------------------------------------ the actuator's command

def motor_gain(actuator) -> float:
    """A DC motor's wheel torque per volt at rest, n K_t / R_m (N m/V)."""
    return actuator.gear_ratio * actuator.K_t / actuator.R_m


def motor_damping(actuator) -> float:
    """A DC motor's damping at the wheel with the voltage held, n^2 K_t K_b / R_m + friction (N m s/rad)."""
    return actuator.back_emf_damping()


def command_torque(actuator, params: RobotParams, state, u, rotor: str = "lab"):
    """The wheel torques [T_r, T_l] (N m) the command ``u`` (the log's, in the actuator's unit) gives at
    the lab ``state`` (6,): the torque itself; a DC motor's n K_t / R_m V - (n^2 K_t K_b / R_m +
    friction) omega_rel (quasi-static current); a stepper's the torque its accelerations need."""
    if actuator is None or actuator.is_ideal_torque:
        return np.asarray(u, dtype=float)
    if actuator.type == DC_MOTOR:
        omega = relative_speed_jacobian(params) @ np.asarray(state, dtype=float)
        return motor_gain(actuator) * np.asarray(u, dtype=float) - motor_damping(actuator) * omega
    return np.array(required_torque([float(v) for v in state], [float(v) for v in u], params, rotor, "math"))


def torque_free_combination(params: RobotParams, reg: Regressor) -> np.ndarray:
    """n (3,) with n^T E_hat = 0, its pitch entry 1: the combination of (1) the wheel torques do not
    enter (pitch + r forward for the lab's model), what an acceleration-input log can tell."""
    known = _known(params)
    E = np.column_stack([np.array(reg.rhs(1.0, 0.0, *known), dtype=float),
                         np.array(reg.rhs(0.0, 1.0, *known), dtype=float)])
    n = np.linalg.svd(E.T)[2][-1]
    return n / n[EQUATIONS.index("pitch")]


ANCHOR_LUMPED = "M*l"  # the stepper's scale: gravity's lever M l, at s times the prior's


def actuator_equations(A, b, actuator, params: RobotParams, reg: Regressor, prior_pi):
    """The equations of the fit for the robot's actuator, from (1) with the logged command as tau:
    (A, b, equation names, residual floors, anchor lumped index or None, scale_free).

    * torque: (1) as it is (the torque in N m fixes the scale).
    * DC motor: tau = n K_t / R_m V - damping omega_rel. The damping multiplies the relative
      wheel speed as the plant's c_r, c_l do: the lumped ``c_l + c_r`` becomes the total damping.
      The gain is taken at its prior (b times it): the fit is of the lumped parameters over
      s = gain / prior gain, which the robot's mass fixes (:func:`physical_from_lumped`).
    * stepper: the torques are not measured: the one combination of (1) free of them
      (:func:`torque_free_combination`), homogeneous in the lumped parameters; M l is held at its
      prior (the anchor), the others are fitted as ratios to it (the c's drop out: a stepper's
      wheels move as commanded whatever the friction)."""
    floors = residual_floors(params, reg)
    if actuator is None or actuator.is_ideal_torque:
        return A, b, EQUATIONS, floors, None, False
    if actuator.type == DC_MOTOR:
        return A, motor_gain(actuator) * b, EQUATIONS, floors, None, True
    n = torque_free_combination(params, reg)
    row = np.einsum("i,inp->np", n, A)[None]
    j = reg.names.index(ANCHOR_LUMPED)
    rhs = -row[:, :, j] * prior_pi[j]
    row[:, :, j] = 0.0
    return row, rhs, ("pitch + r forward",), np.array([float(np.abs(n) @ floors)]), j, True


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
                  floors: np.ndarray | None = None, equations=EQUATIONS) -> LumpedFit:
    """Solve W pi = E_hat tau (A (k, n, p), b (k, n); k = 3 equations, or those ``equations`` name:
    a stepper's one, :func:`actuator_equations`) as described in the module docstring.

    ``floors`` (k,): the smallest residual standard deviation each equation is weighted by
    (default: none), so an equation the data do not excite (a robot that never turns: its yaw
    equation fits noise-free data to 1e-9) cannot make its tiny columns count."""
    p = prior.size
    rows = A.shape[0]
    floors = np.full(rows, 1e-12) if floors is None else np.maximum(np.asarray(floors, dtype=float), 1e-12)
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
    rms = {name: float(np.sqrt(np.mean(residual[i] ** 2))) for i, name in enumerate(equations)}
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
    inflation = max(n / _effective_samples(weights[i] * residual[i]) for i in range(A.shape[0]))
    s2 = float(np.sum((np.concatenate([w * residual[i] for i, w in enumerate(weights)])) ** 2)) / max(
        As.shape[0] - Asub.shape[1], 1)
    cov = s2 * inflation * np.linalg.pinv(Asub.T @ Asub)
    return z, cov


# ------------------------------------------------------------------ back to physical parameters

def physical_from_lumped(prior: RobotParams, target: np.ndarray, mask: np.ndarray, rotor: str = "lab",
                         cov: np.ndarray | None = None, actuator=None, scale_free: bool = False,
                         mass: float | None = None, anchor: int | None = None) -> "PhysicalFit":
    """The physical parameters nearest the prior (least sum of squared relative changes)
    whose lumped parameters ``mask`` equal ``target``, within the physical ranges.

    Parameters at zero in the prior stay zero (the prior says they are negligible).
    ``actuator`` (a DC motor): its K_t, K_b and friction are parameters too (R_m and the gear
    are measured: kept), the lumped ``c_l + c_r`` is the total damping c_l + c_r + 2 (n^2 K_t
    K_b / R_m + friction), and ``target`` was fitted with the motor's gain n K_t / R_m at its
    prior. ``scale_free``: the logs fix the lumped parameters only up to a common scale s (a
    voltage or acceleration input: no torque in N m is measured); s is found with the robot's
    mass M + 2 m = ``mass`` (kg, weighed; default the prior's), the anchor (the gain for a DC
    motor, lumped ``anchor`` for a stepper) at s times its prior.

    First the equations exactly, by Gauss-Newton with the least change (what the data cannot
    tell keeps the prior); where that leaves the physical ranges (positive masses and
    inertias, the triangle inequality of the body's inertias, Jwa <= m r^2), the constrained
    least squares (SLSQP): the lumped misfit weighted by ``cov`` under those constraints.
    """
    from scipy.optimize import minimize  # scipy.optimize: slow to import, only this function needs it

    dc = actuator is not None and actuator.type == DC_MOTOR
    free = [k for k in UNKNOWN_PARAMS if getattr(prior, k) != 0]
    motor = [k for k in MOTOR_PARAMS if dc and getattr(actuator, k)]
    names = free + motor
    p0 = np.array([getattr(prior, k) for k in free] + [getattr(actuator, k) for k in motor], dtype=float)
    reg = derive_regressor(rotor)
    known = _known(prior)
    base = {k: getattr(prior, k) for k in UNKNOWN_PARAMS}
    if dc:
        base.update({k: getattr(actuator, k) for k in MOTOR_PARAMS})
    idx = np.flatnonzero(mask)
    goal = np.asarray(target, dtype=float)[idx]
    mass0 = float(mass) if mass is not None else prior.M + 2 * prior.m
    gain0 = motor_gain(actuator) if dc else None
    c_sum = reg.names.index("c_l + c_r")
    n_var = len(names) + (1 if scale_free else 0)

    def values(v):
        return dict(base, **{k: p0[i] * (1 + v[i]) for i, k in enumerate(names)})

    def scale(v):
        return math.exp(SCALE_STEP * v[-1]) if scale_free else 1.0

    def lumped(vals):
        pi = np.array(reg.lumped_function(*(vals[k] for k in UNKNOWN_PARAMS), *known), dtype=float)
        if dc:  # the motor's damping at the wheel adds to the plant's c_r, c_l (the same relative speed)
            pi[c_sum] += 2 * (actuator.gear_ratio**2 * vals["K_t"] * vals["K_b"] / actuator.R_m + vals["friction"])
        return pi

    def equations(v):
        """Relative misfits: the identifiable lumped parameters, then the anchor and the mass (exact)."""
        vals, s = values(v), scale(v)
        out = list(lumped(vals)[idx] / (s * goal) - 1.0)
        if scale_free and dc:
            out.append(actuator.gear_ratio * vals["K_t"] / actuator.R_m / (s * gain0) - 1.0)
        if scale_free and anchor is not None:
            out.append(lumped(vals)[anchor] / (s * target[anchor]) - 1.0)
        if scale_free:
            out.append((vals["M"] + 2 * vals["m"]) / mass0 - 1.0)
        return np.array(out)

    n_soft = idx.size

    def jacobian(v):
        f = equations(v)
        J = np.zeros((f.size, n_var))
        for i in range(n_var):
            dv = v.copy()
            dv[i] += 1e-7
            J[:, i] = (equations(dv) - f) / 1e-7
        return J

    v = np.zeros(n_var)
    for _ in range(50):  # the equations exactly, least change (minimum norm)
        f, J = equations(v), jacobian(v)
        v_new = np.linalg.pinv(J, rcond=1e-10) @ (J @ v - f)  # the least-norm v of the linearized equations
        if not np.all(np.isfinite(v_new)):
            break
        step = np.max(np.abs(v_new - v))
        v = v_new
        if step < 1e-12:
            break
    constrained = []
    problems = _physical_problems(values(v), prior, actuator, motor)
    if problems or not np.all(np.isfinite(v)):
        # the constrained least squares: misfits weighted by their intervals, a small pull to the prior
        rel_ci = np.ones(n_soft)
        if cov is not None and idx.size:
            rel_ci = np.sqrt(np.maximum(np.diag(cov)[idx], 0.0)) / np.abs(goal)
        rel_ci = np.maximum(rel_ci, MIN_RELATIVE_SIGMA)
        exact = slice(n_soft, None)

        def objective(w):
            f = equations(w)
            return float(np.sum((f[:n_soft] / rel_ci) ** 2) + PRIOR_PULL * np.sum(w[:len(names)] ** 2))

        constraints = [{"type": "ineq", "fun": lambda w: _inequalities(values(w), prior)}]
        if scale_free:
            constraints.append({"type": "eq", "fun": lambda w: equations(w)[exact]})
        bounds = _bounds(names, p0) + ([(-50.0, 50.0)] if scale_free else [])
        start = np.clip(np.where(np.isfinite(v), v, 0.0), [lo for lo, _ in bounds], [hi for _, hi in bounds])
        best = None
        for guess in (start, np.zeros(n_var)):
            res = minimize(objective, guess, method="SLSQP", bounds=bounds, constraints=constraints,
                           options={"maxiter": 500, "ftol": 1e-14})
            if not _physical_problems(values(res.x), prior, actuator, motor) and (best is None or res.fun < best.fun):
                best = res
        if best is None:
            raise InputError(f"identify: no physical robot has the identified lumped parameters "
                             f"({'; '.join(problems)}): check the logs and --params")
        v = best.x
        constrained = [name for name, value in zip(INEQUALITY_NAMES, _inequalities(values(v), prior))
                       if value < ACTIVE_TOLERANCE]
        constrained += [names[i] for i, (lo, hi) in enumerate(bounds[:len(names)])
                        if v[i] - lo < ACTIVE_TOLERANCE or hi - v[i] < ACTIVE_TOLERANCE]
    vals = values(v)
    params = prior.replace(**{k: vals[k] for k in UNKNOWN_PARAMS})
    fitted_actuator = dataclasses.replace(actuator, **{k: vals[k] for k in MOTOR_PARAMS}) if dc else actuator
    J = jacobian(v)
    J_pinv = np.linalg.pinv(J, rcond=1e-10)
    projector = np.eye(n_var) - J_pinv @ J  # null space of the identifiable lumped parameters
    identified = {k: False for k in UNKNOWN_PARAMS + (MOTOR_PARAMS if dc else ())}
    ci95 = {k: None for k in identified}
    cov_v = None
    if cov is not None and idx.size:
        rel = np.zeros((J.shape[0], J.shape[0]))
        rel[:n_soft, :n_soft] = cov[np.ix_(idx, idx)] / np.outer(goal, goal)
        cov_v = J_pinv @ rel @ J_pinv.T
    for i, k in enumerate(names):
        if np.linalg.norm(projector[:, i]) < 1e-6:
            identified[k] = True
            if cov_v is not None:
                ci95[k] = float(Z95 * math.sqrt(max(cov_v[i, i], 0.0)) * p0[i])
    s = scale(v)
    s_ci = None
    if scale_free and cov_v is not None:
        s_ci = float(Z95 * math.sqrt(max(cov_v[-1, -1], 0.0)) * SCALE_STEP * s)
    return PhysicalFit(params, fitted_actuator, identified, ci95, s, s_ci, constrained, lumped(vals))


MOTOR_PARAMS = ("K_t", "K_b", "friction")  # a DC motor's constants the fit may change (R_m, the gear: measured)
SCALE_STEP = 10.0  # ln s = SCALE_STEP v: the scale's variable barely weighs in the least change
PRIOR_PULL = 1e-8  # the constrained fit's pull to the prior (what the data cannot tell)
MIN_RELATIVE_SIGMA = 1e-5  # a lumped parameter's weight at most as if it were known to this part
ACTIVE_TOLERANCE = 1e-6  # a constraint within this (relative) is at its edge
INEQUALITY_NAMES = ("Jxx <= Jyy + Jzz", "Jyy <= Jxx + Jzz", "Jzz <= Jxx + Jyy", "Jwa <= m r^2")


@dataclasses.dataclass
class PhysicalFit:
    params: RobotParams
    actuator: object  # the ActuatorConfig with the identified motor constants (a DC motor), else the prior's
    identified: dict  # name -> bool
    ci95: dict  # name -> 95 % half-width or None
    scale: float  # s: the logs' scale (1 for a torque input)
    scale_ci95: float | None
    constrained: list  # the physical constraints the result sits at (empty: the equations held exactly)
    lumped: np.ndarray  # the result's lumped parameters (the DC motor's damping in c_l + c_r)


def _inequalities(vals: dict, prior: RobotParams) -> np.ndarray:
    """>= 0 where physical, relative to the inertias' size: the triangle inequalities, Jwa <= m r^2."""
    J = (vals["Jxx"], vals["Jyy"], vals["Jzz"])
    size = max(sum(J), 1e-300)
    out = [(J[1] + J[2] - J[0]) / size, (J[0] + J[2] - J[1]) / size, (J[0] + J[1] - J[2]) / size]
    rim = vals["m"] * prior.r**2
    out.append((rim - vals["Jwa"]) / max(rim, 1e-300))
    return np.array(out) - 1e-10  # strictly inside the file's check (its tolerance 1e-9)


def _bounds(names, p0):
    """Relative changes within each parameter's physical range (PARAM_SPECS; the motor's ranges)."""
    out = []
    for k, v0 in zip(names, p0):
        lo, hi = PARAM_SPECS[k][:2] if k in PARAM_SPECS else MOTOR_RANGES[k]
        out.append((lo / v0 - 1.0, hi / v0 - 1.0))
    return out


MOTOR_RANGES = {"K_t": (1e-4, 100.0), "K_b": (1e-4, 100.0), "friction": (0.0, 100.0)}  # config.py's


def _physical_problems(vals: dict, prior: RobotParams, actuator, motor) -> list:
    """What keeps ``vals`` from being a robot (empty: a robot)."""
    problems = []
    if not all(np.isfinite(float(v)) for v in vals.values()):
        return ["not finite"]
    try:
        prior.replace(**{k: vals[k] for k in UNKNOWN_PARAMS})
    except ValueError as err:
        problems.append(str(err))
    for k in motor:
        lo, hi = MOTOR_RANGES[k]
        if not lo <= vals[k] <= hi:
            problems.append(f"actuator.{k} = {vals[k]:.4g} outside [{lo:g}, {hi:g}]")
    return problems


# ------------------------------------------------------------------ validation

def _simulate_window(params, rotor, x0, tau, Ts, actuator=None):
    """Open-loop RK4 of the nonlinear model from x0 (6,) with ZOH commands tau (2, m) (torques, or the
    ``actuator``'s command: :func:`command_torque`): (6, m + 1) states."""
    f = numeric_dynamics(rotor, "math")
    p = [getattr(params, k) for k in DYNAMIC_PARAMS]

    def deriv(s, u):
        x, v, alpha, alpha_dot, theta, theta_dot = s
        T = command_torque(actuator, params, s, u, rotor)
        v_dot, alpha_ddot, theta_ddot = f(alpha, theta, v, alpha_dot, theta_dot, T[0], T[1], *p)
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


def _jacobian(params, rotor, state, actuator=None):
    """d(state_dot)/d(state) (6 x 6) of the nonlinear model at ``state`` and zero command (central differences)."""
    f = numeric_dynamics(rotor, "math")
    p = [getattr(params, k) for k in DYNAMIC_PARAMS]

    def deriv(s):
        x, v, alpha, alpha_dot, theta, theta_dot = s
        T = command_torque(actuator, params, s, (0.0, 0.0), rotor)
        v_dot, alpha_ddot, theta_ddot = f(alpha, theta, v, alpha_dot, theta_dot, T[0], T[1], *p)
        return np.array([v, v_dot, alpha_dot, alpha_ddot, theta_dot, theta_ddot])

    J = np.zeros((6, 6))
    for i in range(6):
        h = 1e-6
        d = np.zeros(6)
        d[i] = h
        J[:, i] = (deriv(state + d) - deriv(state - d)) / (2 * h)
    return J


def predict_window(params, rotor, x0_guess, tau, y, Ts, actuator=None):
    """The model's outputs [x, alpha, theta] over a window from the initial state that fits
    the measured ``y`` (3, m + 1) best (one Gauss-Newton step from ``x0_guess`` with the
    linearized sensitivity, as MATLAB's ``compare`` estimates initial conditions)."""
    from scipy.linalg import expm  # scipy.linalg: slow to import, only this function needs it

    first = _simulate_window(params, rotor, x0_guess, tau, Ts, actuator)
    A = _jacobian(params, rotor, np.asarray(x0_guess, dtype=float), actuator)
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
    return _simulate_window(params, rotor, x0_guess + delta, tau, Ts, actuator)[[0, 2, 4]]


def validation_fit(segments, params_by_name: dict, rotor: str, Ts: float) -> dict:
    """Fit (%) per measured output of each model in ``params_by_name`` (name -> params, or
    (params, actuator)) on the held-out samples: 100 (1 - |y - y_hat| / |y - mean(y)|) over the
    windows, each window's mean removed."""
    params_by_name = {name: value if isinstance(value, tuple) else (value, None)
                      for name, value in params_by_name.items()}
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
            for name, (params, actuator) in params_by_name.items():
                predicted = predict_window(params, rotor, state[:, k0], seg.tau[:, k0:k0 + window], measured, Ts,
                                           actuator)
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
    actuator: object = None  # the prior's ActuatorConfig (None: the ideal torque source)
    fitted_actuator: object = None  # the identified one (a DC motor's constants), else the prior's
    scale: float = 1.0  # s: the logs' common scale of the lumped parameters (voltage, acceleration input)
    scale_ci95: float | None = None
    mass: float | None = None  # kg, M + 2 m the scale was fixed with
    mass_source: str | None = None
    constrained: list = dataclasses.field(default_factory=list)  # the physical constraints at their edge
    not_identified: dict = dataclasses.field(default_factory=dict)  # name -> why it is the prior's
    excitation: list = dataclasses.field(default_factory=list)  # per log: its header's excitation (or None)
    refused: str | None = None  # why nothing is written as identified (None: a result)
    motor: dict = dataclasses.field(default_factory=dict)  # a DC motor's identified combinations

    @property
    def command_unit(self) -> str:
        return "N m" if self.actuator is None or self.actuator.is_ideal_torque else self.actuator.command_unit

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
                         "in_robot_file": float(self.result_lumped[j])}
                  for j, name in enumerate(self.names)}
        out = {"parameters": parameters, "lumped": lumped, "rank": fit.rank, "condition": fit.condition,
               "singular_values": [float(s) for s in fit.singular_values],
               "residual_rms": fit.residual_rms, "validation_fit": self.validation, "rotor": self.rotor,
               "logs": self.sources, "samples": self.samples,
               "actuator": "torque" if self.actuator is None else self.actuator.type,
               "command_unit": self.command_unit, "scale": self.scale, "scale_ci95": self.scale_ci95,
               "mass": self.mass, "mass_source": self.mass_source, "constrained": list(self.constrained),
               "not_identified": dict(self.not_identified), "excitation": self.excitation,
               "refused": self.refused}
        if self.actuator is not None and self.actuator.type == DC_MOTOR:
            fitted = self.fitted_actuator
            out["motor"] = dict(self.motor)
            out["motor"].update({k: {"value": getattr(fitted, k), "prior": getattr(self.actuator, k),
                                     "ci95": self.ci95.get(k), "identified": bool(self.identified.get(k, False))}
                                 for k in MOTOR_PARAMS + ("R_m",)})
        return out

    @property
    def result_lumped(self) -> np.ndarray:
        return self.data.get("result_lumped", np.where(self.fit.identifiable, self.fit.value, self.fit.prior))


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




SCALE_NOTE = {DC_MOTOR: "a voltage input fixes the lumped parameters and the motor's gain n K_t / R_m only up to a "
                        "common scale",
              STEPPER: "an acceleration input fixes the lumped parameters only up to a common scale"}


def identify(paths, prior_robot=None, rotor: str = "lab", validation_fraction: float = VALIDATION_FRACTION,
             allow_other_robot: bool = False, mass: float | None = None, columns=None):
    """Identify from one or more log files (see the module docstring); returns :class:`Identification`
    (its ``refused`` says why nothing is identified, if so: :func:`identify_command` then writes no file
    and exits 2). Logs from another robot than ``prior_robot``, or from several, are refused unless
    ``allow_other_robot`` (:func:`check_log_robots`). ``mass``: the robot's weighed mass M + 2 m (kg),
    which fixes the scale of a voltage- or acceleration-input log (default: the prior's).
    ``columns``: a :class:`ColumnMap` for logs of other firmware."""
    robot = prior_robot if prior_robot is not None and not isinstance(prior_robot, (str, Path)) \
        else load_robot(prior_robot)
    prior = robot.params
    actuator = None if robot.actuator is None or robot.actuator.is_ideal_torque else robot.actuator
    filter_tau = robot.link.filter_tau
    reg = derive_regressor(rotor)
    if not 0 < validation_fraction < 1:
        raise InputError(f"validation fraction must be in (0, 1), got {validation_fraction!r}")
    if mass is not None and not (isinstance(mass, (int, float)) and 2e-3 <= mass <= 700):
        raise InputError(f"--mass must be the robot's mass M + 2 m in [0.002, 700] kg, got {mass!r}")
    As, bs, held_out, sources, samples, excitations = [], [], [], [], 0, []
    logs = {str(path): read_log(path, prior.sample_time) for path in paths}
    check_log_robots(logs, robot, allow_other_robot)
    prior_pi = lumped_values(prior, rotor)
    for path in paths:
        log = logs[str(path)]
        excitations.append(log_excitation(log))
        if columns is not None:
            log = columns.apply(log, robot, str(path))
        seg = segment_from_log(log, str(path))
        signals, tau = filtered_signals(seg, prior, filter_tau)
        n = seg.t.size
        split = int(round(n * (1 - validation_fraction)))
        trim = _trim_samples(prior.sample_time)
        A, b = regression_data({k: signals[k][:split] for k in SIGNALS}, tau[:, :split], prior, reg, trim)
        A, b, equations, floors, anchor, scale_free = actuator_equations(A, b, actuator, prior, reg, prior_pi)
        As.append(A)
        bs.append(b)
        held_out.append((seg, signals, split))
        sources.append(str(path))
        samples += A.shape[1]
    A = np.concatenate(As, axis=1)
    b = np.concatenate(bs, axis=1)
    fit_prior, sizes = prior_pi.copy(), lumped_sizes(prior, rotor)
    if actuator is not None and actuator.type == DC_MOTOR:  # c_l + c_r is the total damping, the motor's with it
        c_sum, c_diff = reg.names.index("c_l + c_r"), reg.names.index("-c_l + c_r")
        fit_prior[c_sum] += 2 * motor_damping(actuator)
        sizes[c_sum] += 2 * motor_damping(actuator)
        sizes[c_diff] = sizes[c_sum]
    fit = least_squares(A, b, fit_prior, sizes, floors, equations)
    not_identified = {}
    for j, name in enumerate(reg.names):
        if fit.identifiable[j]:
            continue
        if anchor is not None and j == anchor:
            why = "the scale's anchor: held at s times the prior (the stepper's torques are not measured)"
        elif fit.estimated is not None and fit.estimated[j] and scale_free:
            why = (f"its 95 % interval +-{fit.ci95[j]:.3g} is wider than {100 * IDENTIFIABLE_CI:g} % of its size: "
                   "the estimate is used with its interval (the prior is at another scale: the logged command "
                   "is not a torque)")
        elif fit.estimated is not None and fit.estimated[j]:
            why = (f"its 95 % interval +-{fit.ci95[j]:.3g} is wider than {100 * IDENTIFIABLE_CI:g} % of its size: "
                   "the prior's value is kept")
        else:
            why = "the logs do not excite it (null space): the prior's value is kept"
        not_identified[name] = why
    result = Identification(prior, prior, rotor, reg.names, fit, {k: False for k in UNKNOWN_PARAMS},
                            {k: None for k in UNKNOWN_PARAMS}, {}, sources, samples,
                            actuator=actuator, fitted_actuator=actuator, excitation=excitations,
                            not_identified=not_identified)
    result.data = {"held_out": held_out}
    if not fit.identifiable.any():
        result.refused = ("the logs tell none of the lumped parameters within "
                          f"{100 * IDENTIFIABLE_CI:g} % (rank {fit.rank} of {len(reg.names)}): record an "
                          "identification experiment (twabr run --excite --duration 60 --log FILE.csv)")
        return result
    mass_value = float(mass) if mass is not None else prior.M + 2 * prior.m
    # a torque input: the identifiable lumped parameters, the prior for the others. A voltage or acceleration
    # input fixes them only relative to each other: every estimated one (weighted by its interval), since a
    # prior kept beside them would be at another scale
    used = fit.estimated if scale_free else fit.identifiable
    cov = np.diag(np.where(used, (np.nan_to_num(fit.ci95) / Z95) ** 2, 0.0))
    try:
        physical = physical_from_lumped(prior, fit.value, used, rotor, cov, actuator, scale_free,
                                        mass_value if scale_free else None, anchor)
    except InputError as err:
        result.refused = str(err).removeprefix("identify: ")
        return result
    s = physical.scale
    if scale_free:
        # the lumped parameters in their own units: the fit's (relative to the anchor) times s
        fit.value = np.where(fit.estimated, fit.value * s, fit.value)
        fit.ci95 = fit.ci95 * s
        result.mass, result.mass_source = mass_value, "--mass" if mass is not None else \
            "the prior (--params): weigh the robot and give --mass"
    result.params, result.identified, result.ci95 = physical.params, physical.identified, physical.ci95
    result.fitted_actuator, result.scale, result.scale_ci95 = physical.actuator, s, physical.scale_ci95
    result.constrained = physical.constrained
    result.data["result_lumped"] = physical.lumped
    if actuator is not None and actuator.type == DC_MOTOR:
        c_sum = reg.names.index("c_l + c_r")
        result.motor = {"gain": {"name": "n K_t / R_m", "unit": "N m/V", "value": motor_gain(physical.actuator),
                                 "prior": motor_gain(actuator),
                                 "ci95": None if physical.scale_ci95 is None else
                                 motor_gain(actuator) * physical.scale_ci95,
                                 "identified": True},
                        "damping": {"name": "c_l + c_r + 2 (n^2 K_t K_b / R_m + friction)", "unit": "N m s/rad",
                                    "value": float(physical.lumped[c_sum]), "prior": float(prior_pi[c_sum] + 2 *
                                                                                          motor_damping(actuator)),
                                    "identified": bool(fit.identifiable[c_sum])}}
        not_identified["R_m"] = "measured (an ohmmeter): kept; the voltage logs tell n K_t / R_m, not R_m"
        for k in MOTOR_PARAMS:
            if not physical.identified.get(k):
                not_identified[k] = ("the logs tell the total damping c_l + c_r + 2 (n^2 K_t K_b / R_m + friction) "
                                     "only: nearest the prior") if k != "K_t" else \
                    "with R_m kept, from the gain n K_t / R_m"
    if actuator is not None and actuator.type == STEPPER:
        for name in ("c_l + c_r", "-c_l + c_r"):
            not_identified[name] = ("a stepper's wheels move as commanded whatever the friction: the prior's value "
                                    "is kept")
    for k in UNKNOWN_PARAMS:
        if not physical.identified[k] and k not in not_identified:
            not_identified.setdefault(k, "only in lumped combinations (nearest the prior that has them)")
    validation = validation_fit(held_out, {"identified": (physical.params, physical.actuator),
                                           "prior": (prior, actuator)}, rotor, prior.sample_time)
    result.validation = {"x": validation["identified"]["x"], "alpha": validation["identified"]["alpha"],
                         "theta": validation["identified"]["theta"], "prior": validation["prior"],
                         "window_s": validation["window_s"], "windows": validation["windows"],
                         "held_out_fraction": validation_fraction}
    return result


# ------------------------------------------------------------------ the robot file

def write_robot_file(result: Identification, prior_path, output) -> None:
    """The prior's file with its physical values replaced by the identified ones; its
    ``sensors:``, ``link:``, ``actuator:`` (a DC motor's K_t, K_b, friction identified) and
    ``control:`` sections kept (a ``control:`` section's ``designed_for`` and a ``nominal:``
    section, which name the prior robot, dropped)."""
    if result.refused:
        raise InputError(f"identify: {result.refused}")
    output = Path(output)
    if prior_path is None:
        prior_path = packaged_params_path()
    elif str(prior_path) in PACKAGED_ROBOTS:
        prior_path = packaged_params_path(str(prior_path))
    data = read_yaml(prior_path, "parameter file")
    data = data if isinstance(data, dict) else {}
    out = {k: float(getattr(result.params, k)) for k in PARAM_SPECS}
    for section in ("actuator", "control", "sensors", "link"):
        if isinstance(data.get(section), dict):
            section_data = dict(data[section])
            section_data.pop("designed_for", None)
            if section == "actuator" and result.fitted_actuator is not None and \
                    result.fitted_actuator.type == DC_MOTOR:
                section_data.update({k: float(getattr(result.fitted_actuator, k)) for k in MOTOR_PARAMS})
            out[section] = section_data
    lines = [f"{IDENTIFIED_HEADER}{', '.join(result.sources)}",
             f"# prior: {prior_path}; rotor convention {result.rotor}; the command in {result.command_unit}",
             "# identified (95 % interval): " + ", ".join(
                 f"{k} = {_value(result, k):.6g} +- {result.ci95[k]:.2g}" if result.ci95.get(k) else k
                 for k in result.identified if result.identified.get(k)) if any(result.identified.values())
             else "# no physical parameter is identified on its own",
             "# lumped parameters (value, 95 % interval, identifiable):"]
    for j, name in enumerate(result.names):
        if result.fit.identifiable[j]:
            lines.append(f"#   {name} = {result.fit.value[j]:.6g} +- {result.fit.ci95[j]:.3g}")
        else:
            lines.append(f"#   {name} = {result.fit.prior[j]:.6g} (the prior: not identifiable)")
    if result.mass is not None:
        lines.append(f"# scale: M + 2 m = {result.mass:.6g} kg ({result.mass_source})")
    if result.constrained:
        lines.append(f"# at the physical constraints: {', '.join(result.constrained)}")
    lines.append("# every other value is the prior's, changed as little as the identified lumped parameters allow")
    text = "\n".join(lines) + "\n" + yaml.safe_dump(out, sort_keys=False, default_flow_style=False)
    try:
        output.write_text(text)
    except OSError as err:
        raise InputError(f"--output: cannot write {str(output)!r}: {err.strerror}") from None


def _value(result: Identification, k: str) -> float:
    return getattr(result.params, k) if k in UNKNOWN_PARAMS else getattr(result.fitted_actuator, k)


# ------------------------------------------------------------------ command

def summary_lines(result: Identification) -> list:
    fit = result.fit
    unit = result.command_unit
    lines = [f"identify: {result.samples} samples from {len(result.sources)} log(s) (the command in {unit}); "
             f"regressor rank {fit.rank} of {len(result.names)}, condition number {fit.condition:.3g}"]
    for path, e in zip(result.sources, result.excitation):
        if e:
            d = e.get("dither", {})
            lines.append(f"  {path}: excitation {e.get('duration_s', 0):g} s, dither +-{d.get('amplitude', 0):.3g} "
                         f"{d.get('unit', '')} (PRBS hold {d.get('hold_samples')})")
    lines.append("lumped parameters (identified +- 95 %, prior):")
    for j, name in enumerate(result.names):
        if fit.identifiable[j]:
            lines.append(f"  {name:<48} {fit.value[j]:.6g} +- {fit.ci95[j]:.2g}  (prior {fit.prior[j]:.6g})")
        elif fit.estimated is not None and fit.estimated[j]:
            lines.append(f"  {name:<48} {fit.value[j]:.4g} +- {fit.ci95[j]:.2g}, not identifiable: "
                         f"{result.not_identified.get(name, 'kept the prior')} (prior {fit.prior[j]:.6g})")
        else:
            lines.append(f"  {name:<48} not identifiable: {result.not_identified.get(name, 'kept the prior')}"
                         f" ({fit.prior[j]:.6g})")
    if result.mass is not None:
        lines.append(f"scale: {SCALE_NOTE.get(result.actuator.type, '')}; fixed by M + 2 m = {result.mass:.4g} kg "
                     f"({result.mass_source}): s = {result.scale:.4g}")
    for key, entry in result.motor.items() if result.refused is None else ():
        if key in ("gain", "damping"):
            lines.append(f"motor {entry['name']} = {entry['value']:.5g} {entry['unit']} (prior {entry['prior']:.5g})")
    if result.refused is not None:
        lines.append(f"refused: {result.refused}")
        return lines
    ids = [k for k in result.identified if result.identified[k]]
    lines.append("physical parameters identified on their own: " + (", ".join(
        f"{k} = {_value(result, k):.4g}" for k in ids) if ids else "none (only the lumped ones)"))
    kept = [k for k in result.not_identified if k in UNKNOWN_PARAMS or k in MOTOR_PARAMS or k == "R_m"]
    if kept:
        lines.append("not identified on their own (the nearest values to the prior that have the identified lumped "
                     "values): " + ", ".join(kept))
    if result.constrained:
        lines.append(f"the result sits at the physical constraints: {', '.join(result.constrained)}")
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


def _emit(report: dict, print_json) -> None:
    if print_json is not None:
        print_json(report)
    else:
        print(json.dumps(report, indent=2, allow_nan=False, default=lambda v: None))


def identify_command(args, print_json=None) -> int:
    """``twabr identify --log RUN.csv [--log ...] [--params PRIOR] --output ROBOT.yaml [--rotor] [--json]
    [--plot FILE.png] [--mass KG] [--columns MAP]``. ``args.log``: a list of paths. With ``--json`` a
    refusal (bad input, or logs that tell nothing) prints ``{"refused": why, ...}`` before its one
    stderr line (exit 2)."""
    want_json = getattr(args, "json", False)
    try:
        return _identify_command(args, print_json, want_json)
    except InputError as err:
        if want_json and not getattr(err, "reported", False):
            _emit({"refused": str(err), "error": str(err)}, print_json)
        raise


def _identify_command(args, print_json, want_json) -> int:
    logs = getattr(args, "logs", None) or getattr(args, "log", None) or []
    logs = list(logs) if isinstance(logs, (list, tuple)) else [logs]
    if not logs or any(p is None for p in logs):
        raise InputError("identify: give at least one --log FILE.csv")
    output = getattr(args, "output", None)
    if output and Path(output).exists() and not getattr(args, "overwrite", False) and not _written_by_identify(output):
        raise InputError(f"--output {output} exists and was not written by twabr identify: identify does not "
                         "replace a robot file (give another name, or --overwrite)")
    columns = getattr(args, "columns", None)
    result = identify(logs, getattr(args, "params", None), getattr(args, "rotor", None) or "lab",
                      allow_other_robot=getattr(args, "allow_other_robot", False), mass=getattr(args, "mass", None),
                      columns=column_map(columns) if columns else None)
    if result.refused is not None:
        if want_json:
            _emit(result.report(), print_json)
        else:
            for line in summary_lines(result):
                print(line)
        err = InputError(f"identify: {result.refused}; no robot file written")
        err.reported = True
        raise err
    if output:
        write_robot_file(result, getattr(args, "params", None), output)
    if getattr(args, "plot", None):
        from twabr_drake.reporting.identify_plot import plot_identification  # cycle: identify_plot imports this module

        plot_identification(result, args.plot)
    if want_json:
        report = result.report()
        if output:
            report["output"] = str(output)
        _emit(report, print_json)
    else:
        for line in summary_lines(result):
            print(line)
        if output:
            print(f"robot file: {output}")
        if getattr(args, "plot", None):
            print(f"figure: {args.plot}")
    return 0
