"""Typed controller settings and the ``control:`` section built from them.

Each controller's settings are one frozen dataclass whose fields are declared
with :func:`setting`: a default, a unit, a help line, the ``control:`` key it is
read from (``"Q"``, or ``"mpc.horizon"`` for a nested key), the CLI flag that
sets it, and a ``parse(where, value)`` that validates a file or flag value and
returns the field's value. The ``control:`` section of a robot or gains file
(:class:`ControlSettings`) accepts exactly the keys the registered controllers
declare, plus ``observer_poles`` (the estimator's), ``controller`` and
``designed_for``; nothing else in the project lists them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from twabr_drake.controllers.registry import all_controllers
from twabr_drake.errors import InputError, did_you_mean, short_repr

# ---------------------------------------------------------------- fields


def setting(default=None, *, help: str, unit: str = "", key: str | None = None, flag: str | None = None,
            metavar: str | None = None, parse: Callable | None = None, dump: Callable | None = None,
            choices=None, factory: Callable | None = None, default_help: str | None = None):
    """A settings field.

    key : the ``control:`` key (dotted for a nested one, ``"mpc.horizon"``); None: not in files.
    flag : the CLI flag that sets it (``--poles``); None: none.
    parse(where, value) : validated value from a file or flag value (``where`` names it in errors).
    dump(value) : the YAML form (default: lists of floats for arrays and tuples).
    choices : allowed values (for a flag's ``choices`` and the check).
    default_help : how the default is found, for the flag's help, when it is not the value itself
        ("Bryson's rule from the robot file"); None: the help shows the default value.
    """
    metadata = {"help": help, "unit": unit, "key": key, "flag": flag, "metavar": metavar, "parse": parse,
                "dump": dump, "choices": choices, "default_help": default_help}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    name: str
    key: str | None
    flag: str | None
    help: str
    unit: str
    metavar: str | None
    parse: Callable
    dump: Callable
    choices: tuple | None
    owner: type
    default: object = None  # the field's default value (None: none)
    default_help: str | None = None  # how the default is found, when the value alone does not say


def field_specs(settings_type) -> list[FieldSpec]:
    """The declared fields of a settings dataclass (those made with :func:`setting`)."""
    out = []
    for f in dataclasses.fields(settings_type):
        m = f.metadata
        if "help" not in m:
            continue
        choices = tuple(m["choices"]) if m["choices"] is not None else None
        parse = m["parse"] or (choice(choices) if choices else (lambda where, v: v))
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else \
            (None if f.default is dataclasses.MISSING else f.default)
        out.append(FieldSpec(f.name, m["key"], m["flag"], m["help"], m["unit"], m["metavar"], parse,
                             m["dump"] or _dump, choices, settings_type, default, m.get("default_help")))
    return out


def _dump(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return [_dump(v) for v in value]
    if isinstance(value, complex):
        return f"{value.real:.12g}{value.imag:+.12g}j"
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def settings_with(settings_type, values: dict, where: str = "settings"):
    """An instance of ``settings_type`` with ``values`` (field name -> value) over its defaults;
    unknown names are an error."""
    names = {f.name for f in dataclasses.fields(settings_type)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise InputError(f"{where}: unknown setting(s) {unknown}; allowed: {sorted(names)}")
    return settings_type(**values)


def convert_settings(settings, settings_type):
    """``settings`` as ``settings_type``: the fields they share carried over (LQR's Q to MPC, say)."""
    if settings is None:
        return settings_type()
    if isinstance(settings, settings_type):
        return settings
    names = {f.name for f in dataclasses.fields(settings_type)}
    return settings_type(**{f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
                            if f.name in names})


# ---------------------------------------------------------------- parsers


def numbers(n: int, lo: float = -math.inf, hi: float = math.inf, complex_ok: bool = False, what: str = ""):
    """n finite numbers in [lo, hi] (complex as Python complex or "a+bj" strings, if allowed);
    ``what`` names them in the range error ("weights must be in ...")."""
    def parse(where, value):
        if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != n:
            raise InputError(f"{where} must be a list of {n} numbers, got {short_repr(value)}")
        out = []
        for i, v in enumerate(value):
            at = f"{where}[{i}]"
            if isinstance(v, str):
                try:
                    v = complex(v.replace(" ", "")) if complex_ok else float(v)
                except ValueError:
                    hint = ' (complex poles as "-3+2j")' if complex_ok else ""
                    raise InputError(f"{at} = {short_repr(v)} is not a number{hint}") from None
                if "_" in str(value[i]):
                    raise InputError(f"{at} = {short_repr(value[i])} is not a number")
            elif isinstance(v, bool) or not isinstance(v, (int, float, complex, np.number) if complex_ok
                                                       else (int, float, np.integer, np.floating)):
                raise InputError(f"{at} = {short_repr(v)} is not a number")
            if not np.isfinite(v):
                raise InputError(f"{at} = {short_repr(v)} must be finite")
            v = complex(v) if isinstance(v, complex) or np.iscomplexobj(v) else float(v)
            v = v.real if isinstance(v, complex) and v.imag == 0 else v
            if not isinstance(v, complex) and not lo <= v <= hi:
                raise InputError(f"{at} = {v:g}: {what + ' ' if what else ''}must be in [{lo:g}, {hi:g}]")
            out.append(v)
        return tuple(out)
    return parse


def poles(n: int = 6):
    """n continuous poles (1/s): negative real parts, complex ones in conjugate pairs."""
    base = numbers(n, complex_ok=True)

    def parse(where, value):
        ps = base(where, value)
        for i, p in enumerate(ps):
            if np.real(p) >= 0:
                raise InputError(f"{where}[{i}] = {pole_text(p)}: every pole needs a negative real part "
                                 "(1/s, stable)")
            if isinstance(p, complex) and not any(np.isclose(q, np.conj(p), rtol=1e-12, atol=0) for q in ps):
                raise InputError(f"{where}[{i}] = {pole_text(p)}: complex poles come in conjugate pairs, "
                                 f"and {pole_text(np.conj(p))} is not among them")
        return ps
    return parse


def pole_text(p):
    return f"{p.real:g}{p.imag:+g}j" if isinstance(p, complex) else f"{p:g}"


def diagonal_weights(n: int, lo: float, hi: float):
    """A weight matrix given by its n diagonal entries in [lo, hi] (beyond, the Riccati equation
    is ill-conditioned in double precision); a square matrix is taken as is."""
    diag = numbers(n, lo, hi, what="weights")

    def parse(where, value):
        if isinstance(value, np.ndarray) and value.ndim == 2:
            return np.array(value, dtype=float)
        return np.diag(diag(where, value))
    return parse


def dump_diagonal(matrix):
    return [float(v) for v in np.diag(np.atleast_2d(matrix))]


def choice(options):
    def parse(where, value):
        if value not in options:
            raise InputError(f"{where}: one of {list(options)}, got {short_repr(value)}")
        return value
    return parse


def number(lo: float, hi: float, integer: bool = False, lo_open: bool = False):
    def parse(where, value):
        kind = "an integer" if integer else "a number"
        bounds = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        if isinstance(value, bool) or not isinstance(value, (int, np.integer) if integer
                                                     else (int, float, np.integer, np.floating)):
            raise InputError(f"{where} must be {kind} in {bounds}, got {short_repr(value)}")
        if not math.isfinite(value) or value < lo or (lo_open and value == lo) or value > hi:
            raise InputError(f"{where} must be in {bounds}, got {short_repr(value)}")
        return int(value) if integer else float(value)
    return parse


# ---------------------------------------------------------------- the control: section

# Keys of the section that belong to no controller.
COMMON_KEYS = ("controller", "designed_for")
DESIGNED_FOR_KEYS = {"robot", "fingerprint", "sample_time"}


def control_fields() -> dict[str, FieldSpec]:
    """Every ``control:`` key the registered controllers (and the estimator) declare, by key."""
    from twabr_drake.controllers.options import LOOP_SETTINGS  # cycle: controllers.options imports this module

    out = {}
    for settings_type in list(LOOP_SETTINGS) + [s.settings for s in all_controllers()]:
        for f in field_specs(settings_type):
            if f.key is not None:
                out.setdefault(f.key, f)
    return out


def _flatten(data: dict, section: str, nested: set) -> dict:
    flat = {}
    for k, v in data.items():
        if k in nested:
            if not isinstance(v, dict):
                raise InputError(f"{section}.{k}: a mapping, got {short_repr(v)}")
            for kk, vv in v.items():
                flat[f"{k}.{kk}"] = vv
        else:
            flat[k] = v
    return flat


@dataclasses.dataclass(frozen=True)
class ControlSettings:
    """The ``control:`` section of a robot file (or a gains file from ``twabr design``).

    values : key -> validated value, only the keys the file (or the flags) set;
        ``settings.get("poles")`` or ``settings.poles`` (None when not set).
    controller : the controller a gains file was designed for.
    designed_for : {robot, fingerprint, sample_time, rotor}: the robot (file
        name, and a hash of its physical values), Ts and rotor convention a gains
        file was designed for; a gains file is refused for another robot, sample
        time or rotor convention.
    """

    values: dict = dataclasses.field(default_factory=dict)
    controller: str | None = None
    designed_for: dict | None = None

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return self.values.get(name)

    def get(self, key, default=None):
        return self.values.get(key, default)

    @classmethod
    def from_dict(cls, data, section: str = "control") -> "ControlSettings":
        data = {} if data is None else data
        if not isinstance(data, dict):
            raise InputError(f"{section}: expected a mapping of keys, got {short_repr(data)}")
        fields = control_fields()
        nested = {k.split(".")[0] for k in fields if "." in k}
        flat = _flatten({k: v for k, v in data.items() if k not in COMMON_KEYS}, section, nested)
        unknown = [k for k in flat if k not in fields]
        if unknown:
            allowed = sorted({k.split(".")[0] for k in fields} | set(COMMON_KEYS))
            raise InputError(f"{section}: unknown key(s) {unknown}{did_you_mean(unknown, [*fields, *allowed])}; "
                             f"allowed keys are {allowed}"
                             + "".join(f"; {section}.{k.split('.')[0]} takes "
                                       f"{sorted(x.split('.')[1] for x in fields if x.startswith(k.split('.')[0] + '.'))}"
                                       for k in unknown[:1] if "." in k))
        values = {k: fields[k].parse(f"{section}.{k}", v) for k, v in flat.items() if v is not None}
        controller = data.get("controller")
        designed_for = data.get("designed_for")
        if "designed_for" in data and designed_for is None:  # "designed_for:" and nothing: a file cut short
            raise InputError(f"{section}.designed_for is empty: it needs robot, fingerprint and sample_time (a file "
                             "cut short? write it again with twabr design --output)")
        if designed_for is not None:
            if not isinstance(designed_for, dict) or not DESIGNED_FOR_KEYS <= set(designed_for) \
                    <= DESIGNED_FOR_KEYS | {"rotor"}:
                raise InputError(f"{section}.designed_for: needs robot, fingerprint and sample_time (and may give "
                                 f"rotor), got {short_repr(designed_for)}")
            designed_for = dict(designed_for)
        return cls(values, None if controller is None else str(controller), designed_for)

    def merged(self, other: "ControlSettings") -> "ControlSettings":
        """These settings with every value ``other`` sets put over them."""
        return ControlSettings({**self.values, **other.values}, other.controller or self.controller,
                               other.designed_for or self.designed_for)

    def to_dict(self) -> dict:
        """The YAML form (nested keys as mappings, complex poles as strings)."""
        fields = control_fields()
        out = {}
        if self.controller is not None:
            out["controller"] = self.controller
        if self.designed_for is not None:
            out["designed_for"] = self.designed_for
        for key, value in self.values.items():
            dumped = fields[key].dump(value)
            head, _, tail = key.partition(".")
            if tail:
                out.setdefault(head, {})[tail] = dumped
            else:
                out[key] = dumped
        return out


def settings_from_control(settings_type, control: ControlSettings, base=None):
    """``settings_type`` with what ``control`` sets over ``base`` (default: its defaults)."""
    values = {f.name: control.values[f.key] for f in field_specs(settings_type)
              if f.key is not None and f.key in control.values}
    base = convert_settings(base, settings_type)
    return dataclasses.replace(base, **values)


def control_of(settings, extra: dict | None = None) -> dict:
    """The ``control:`` values (by key) that reproduce ``settings``."""
    out = {f.key: getattr(settings, f.name) for f in field_specs(type(settings)) if f.key is not None}
    out.update(extra or {})
    return out
