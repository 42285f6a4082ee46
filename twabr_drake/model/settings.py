"""Settings of a robot beyond its physics, one dataclass per section of a robot file.

Every field is documented with its unit, and validated on construction: a bad
value is a ``ValueError`` naming the field and its allowed range. These are the
only place the defaults are written.
"""

from __future__ import annotations

from twabr_drake.errors import InputError, short_repr

import dataclasses
import math

import numpy as np


# Defaults that more than one section or system shares.
DEFAULT_COUNTS_PER_REV = 3200  # the BalanceBug's encoders: 200 steps at 1/16 microstepping
DEFAULT_TILT_LIMIT = 0.8  # rad: a fault on the robot, and the tilt a reference step is checked against
MAX_TILT_LIMIT = 1.5  # rad, the largest tilt limit: short of lying flat (pi/2)
SENSOR_FRAMES_PER_PERIOD = 2  # a robot's sensor rate by default: one lost frame does not starve a sample


def check_range(section, name, value, lo, hi, lo_open=False, integer=False):
    kind = "an integer" if integer else "a number"
    bounds = f"{'(' if lo_open else '['}{lo}, {hi}]"
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
        raise InputError(f"{section}.{name} must be {kind} in {bounds}, got {value!r}")
    if not math.isfinite(value) or value < lo or (lo_open and value == lo) or value > hi:
        raise InputError(f"{section}.{name} must be in {bounds}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class LinkSettings:
    """The host's side of the robot link: timing budgets and safety limits.

    sensor_timeout : s; no valid sensor frame for this long, or a newest frame
        this old (latency, a flood), is a fault. 0.1 s is the robot's own
        command watchdog.
    max_lag : s; the host loop falling this far behind real time is a fault
        (the computer could not keep up); shorter stalls are only reported.
    tilt_limit : rad; |theta| beyond it while armed is a fault.
    arm_tilt : rad; arming is refused beyond this tilt.
    counts_per_rev : encoder counts per wheel turn.
    max_wheel_speed : rad/s; an encoder step the wheels cannot make at this
        speed is a fault (a corrupted counter, not motion).
    crc_burst, crc_window : that many CRC errors within the last crc_window
        control samples is a fault.
    filter_tau : s; complementary filter time constant.
    read_lead, send_lag : s before / after each control sample the link is
        read / written.
    """

    sensor_timeout: float = 0.1
    max_lag: float = 0.1
    tilt_limit: float = DEFAULT_TILT_LIMIT
    arm_tilt: float = 0.2
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV
    max_wheel_speed: float = 100.0
    crc_burst: int = 6
    crc_window: int = 10
    filter_tau: float = 2.0
    read_lead: float = 0.002
    send_lag: float = 0.001

    def __post_init__(self):
        check = lambda name, lo, hi, **kw: check_range("link", name, getattr(self, name), lo, hi, **kw)  # noqa: E731
        check("sensor_timeout", 0, 10, lo_open=True)
        check("max_lag", 0, 10, lo_open=True)
        check("tilt_limit", 0, MAX_TILT_LIMIT, lo_open=True)
        check("arm_tilt", 0, self.tilt_limit, lo_open=True)
        check("counts_per_rev", 1, 10**7, integer=True)
        check("max_wheel_speed", 0, 1e4, lo_open=True)
        check("crc_window", 1, 10**4, integer=True)
        check("crc_burst", 1, self.crc_window, integer=True)
        check("filter_tau", 0, 100, lo_open=True)
        check("read_lead", 0, 1)
        check("send_lag", 0, 1)


def _numbers(section, name, value, n, complex_ok=False):
    """A tuple of n finite numbers (complex ones, when complex_ok, as Python complex
    or "a+bj" strings); an error names the first bad element by its index."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise InputError(f"{section}.{name} must be a list of {n} numbers, got {short_repr(value)}")
    out = []
    for i, v in enumerate(value):
        where = f"{section}.{name}[{i}]"
        if complex_ok and isinstance(v, str):
            try:
                v = complex(v.replace(" ", ""))
            except ValueError:
                raise InputError(f"{where} = {short_repr(v)} is not a number (complex poles as \"-3+2j\")") from None
        elif isinstance(v, bool) or not isinstance(v, (int, float, complex) if complex_ok else (int, float)):
            raise InputError(f"{where} = {short_repr(v)} is not a number")
        if not np.isfinite(v):
            raise InputError(f"{where} = {short_repr(v)} must be finite")
        if isinstance(v, complex):
            out.append(v.real if v.imag == 0 else v)
        else:
            out.append(float(v))
    return tuple(out)


def section_dict(data, cls, section) -> dict:
    """A section's mapping (empty if absent), its keys all fields of ``cls``."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise InputError(f"{section}: expected a mapping of keys, got {short_repr(data)}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise InputError(f"{section}: unknown key(s) {unknown}; allowed keys are {names}")
    return data


def _poles(section, name, value):
    poles = _numbers(section, name, value, 6, complex_ok=True)
    for i, p in enumerate(poles):
        if np.real(p) >= 0:
            raise InputError(f"{section}.{name}[{i}] = {_pole_text(p)}: every pole needs a negative real part "
                             "(1/s, stable)")
        if isinstance(p, complex) and not any(np.isclose(q, np.conj(p), rtol=1e-12, atol=0) for q in poles):
            raise InputError(f"{section}.{name}[{i}] = {_pole_text(p)}: complex poles come in conjugate pairs, "
                             f"and {_pole_text(np.conj(p))} is not among them")
    return poles


def _pole_text(p):
    return f"{p.real:g}{p.imag:+g}j" if isinstance(p, complex) else f"{p:g}"


# Diagonal weights: beyond these the Riccati equation is ill-conditioned in double precision.
WEIGHT_RANGES = {"Q": (0.0, 1e9), "R": (1e-9, 1e9), "Q_i": (0.0, 1e9)}
MPC_KEYS = {"horizon": (1, 500, True), "theta_max": (1e-3, 1.5, False), "v_max": (1e-3, 100, False),
            "slack_weight": (1e-3, 1e9, False)}


@dataclasses.dataclass(frozen=True)
class ControlSettings:
    """The ``control:`` section of a robot file (or a gains file from ``twabr design``).

    None means the controller's own default (``DEFAULT_POLES``, ...).

    poles, observer_poles : 6 continuous poles each, 1/s (complex as "a+bj").
    Q : 6 diagonal state weights of LQR, LQI and MPC, in SI units^-2.
    R : 2 diagonal input weights, 1/(N m)^2.
    Q_i : 2 LQI integral weights, 1/(m s)^2 and 1/(rad s)^2.
    feedforward : LQI's reference feedforward, "none" (the reference enters
        through the integrator only) or "lab" (N of eq. 26).
    mpc : MPC settings: horizon (samples), theta_max (rad), v_max (m/s), slack_weight.
    controller : the controller a gains file was designed for (informative).
    designed_for : {robot, fingerprint, sample_time, rotor}: the robot (file
        name, and a hash of its physical values), Ts and rotor convention a gains
        file was designed for; a gains file is refused for another robot, sample
        time or rotor convention.
    """

    poles: tuple | None = None
    observer_poles: tuple | None = None
    Q: tuple | None = None
    R: tuple | None = None
    Q_i: tuple | None = None
    feedforward: str | None = None
    mpc: dict = dataclasses.field(default_factory=dict)
    controller: str | None = None
    designed_for: dict | None = None

    @classmethod
    def from_dict(cls, data, section="control"):
        data = section_dict(data, cls, section)
        values = {}
        for name in ("poles", "observer_poles"):
            if data.get(name) is not None:
                values[name] = _poles(section, name, data[name])
        for name, n in (("Q", 6), ("R", 2), ("Q_i", 2)):
            if data.get(name) is not None:
                w = _numbers(section, name, data[name], n)
                lo, hi = WEIGHT_RANGES[name]
                for i, v in enumerate(w):
                    if not lo <= v <= hi:
                        raise InputError(f"{section}.{name}[{i}] = {v:g}: weights must be in [{lo:g}, {hi:g}]")
                values[name] = w
        if data.get("feedforward") is not None:
            from twabr_drake.controllers.options import FEEDFORWARDS

            if data["feedforward"] not in FEEDFORWARDS:
                raise InputError(f"{section}.feedforward: one of {list(FEEDFORWARDS)}, "
                                 f"got {short_repr(data['feedforward'])}")
            values["feedforward"] = data["feedforward"]
        mpc = data.get("mpc") or {}
        if not isinstance(mpc, dict) or any(k not in MPC_KEYS for k in mpc):
            raise InputError(f"{section}.mpc: a mapping with keys from {list(MPC_KEYS)}, got {short_repr(mpc)}")
        for key, (lo, hi, integer) in MPC_KEYS.items():
            if key in mpc:
                check_range(f"{section}.mpc", key, mpc[key], lo, hi, integer=integer)
        values["mpc"] = dict(mpc)
        if data.get("controller") is not None:
            values["controller"] = str(data["controller"])
        if data.get("designed_for") is not None:
            d = data["designed_for"]
            needed = {"robot", "fingerprint", "sample_time"}
            if not isinstance(d, dict) or not needed <= set(d) <= needed | {"rotor"}:
                raise InputError(f"{section}.designed_for: needs robot, fingerprint and sample_time (and may give "
                                 f"rotor), got {short_repr(d)}")
            values["designed_for"] = dict(d)
        return cls(**values)

    def merged(self, other: "ControlSettings") -> "ControlSettings":
        """These settings with every value ``other`` sets put over them."""
        changes = {f.name: getattr(other, f.name) for f in dataclasses.fields(self)
                   if getattr(other, f.name) not in (None, {})}
        if self.mpc and other.mpc:
            changes["mpc"] = {**self.mpc, **other.mpc}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The YAML form (complex poles as strings)."""
        def pole(p):
            return f"{p.real:.12g}{p.imag:+.12g}j" if isinstance(p, complex) else float(p)

        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v in (None, {}):
                continue
            if f.name in ("poles", "observer_poles"):
                v = [pole(p) for p in v]
            elif isinstance(v, tuple):
                v = [float(x) for x in v]
            out[f.name] = v
        return out


def link_from_dict(data, counts_per_rev=None, section="link") -> LinkSettings:
    """The ``link:`` section (keys of ``LinkSettings``); the encoder resolution
    comes from the ``sensors:`` section unless the link section sets it."""
    data = section_dict(data, LinkSettings, section)
    if counts_per_rev is not None:
        data = {"counts_per_rev": counts_per_rev, **data}
    return LinkSettings(**data)
