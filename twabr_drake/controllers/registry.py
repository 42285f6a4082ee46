"""The controllers, by name: one registry drives the CLI's choices, ``twabr run``'s
choices and the JSON keys. A new controller is one module and one ``register`` call.

Each entry gives its design function ``design(model, options) -> {"K", "N", ...}``
(plain arrays; ``options`` is the loop's ``LoopOptions``) and a factory of its
Drake system ``make_system(params, design, options)`` with input ports ``state``
and ``reference`` and output port ``torque``.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses
from typing import Callable


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """name : CLI name. design, make_system : see the module docstring.
    observed : acts on the observer's estimate by default (else on the state).
    hardware : offered by ``twabr run``. tuning : what ``design --auto`` scales
    ("poles" or "weights"). saturation_allowed : may hit the torque limit by design.
    feedforward_choice : its design takes ``LoopOptions.feedforward`` (tried both ways by ``--auto``).
    help : one line for ``--help``."""

    name: str
    design: Callable
    make_system: Callable
    help: str
    observed: bool = False
    hardware: bool = True
    tuning: str = "weights"
    saturation_allowed: bool = False
    feedforward_choice: bool = False


_REGISTRY: dict[str, ControllerSpec] = {}


def register(spec: ControllerSpec) -> ControllerSpec:
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def controller_names(hardware: bool = False) -> tuple:
    _load_builtins()
    return tuple(n for n, s in _REGISTRY.items() if s.hardware or not hardware)


def get_controller(name: str) -> ControllerSpec:
    _load_builtins()
    if name not in _REGISTRY:
        raise InputError(f"controller must be one of {tuple(_REGISTRY)}, got {name!r}")
    return _REGISTRY[name]


_loaded = False


def _load_builtins():
    global _loaded
    if not _loaded:
        _loaded = True
        import twabr_drake.controllers.builtin  # noqa: F401  (registers pole, observer, lqr, lqi, mpc)
