"""The controllers, by name: the only door to them.

A controller is one folder, ``twabr_drake/controllers/<name>/``, whose
``__init__.py`` calls :func:`register` with a :class:`ControllerSpec`: its
design, its Drake system, its typed settings (whose fields give the
``control:`` keys and the CLI flags), and what the rest of the project asks of
it (reference limits, the robot, ``--auto``, the fast C++ loop). Folders of
this package are found by themselves, and so are folders in the directories
named by the environment variable ``TWABR_CONTROLLERS_PATH`` (``os.pathsep``
separated): adding a controller changes no other file.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import math
import os
import pkgutil
import sys
from pathlib import Path
from typing import Callable

from twabr_drake.errors import InputError

PLUGIN_PATH_VARIABLE = "TWABR_CONTROLLERS_PATH"
# Subpackages of controllers/ that are not loop controllers.
_NOT_CONTROLLERS = {"downward"}


def _no_limits(settings):
    return (math.inf, math.inf)


def _unchanged(options, params, lockstep):
    return options


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """One controller.

    name : CLI name. help : one line for ``--help``.
    settings : its typed settings dataclass (fields made with ``controllers.settings.setting``).
    design(model, settings, options) -> {"K", "N", ...}: gains on a ``LinearModel``.
    make_system(params, design, options) -> a Drake system with input ports ``state``
        and ``reference`` and output port ``torque`` (and optionally ``status``).
    observed : acts on the observer's estimate by default (else on the state).
    hardware : offered by ``twabr run``. on_robot(options, params, lockstep) -> the
        options for the robot (e.g. a solve-time limit); default unchanged.
    observed_on_robot : acts on the estimate on the robot (the driver's rates are differences).
    tune(options, scale) -> options: what ``design --auto`` scales (``tuning`` names it:
        "poles" or "weights"). candidates(options) -> the base options ``--auto`` tries.
    tiers(options, fixed) -> [(label, options), ...]: ever more robust starting settings
        ``--auto`` also searches (the robustness floors; the fastest passing candidate of
        any tier wins); None: the options alone.
    fallback_tiers(options, fixed) -> [(label, options), ...]: searched only when no candidate
        of ``tiers`` passes (None: none).
    saturation_allowed : may hit the torque limit by design (it keeps the limit itself).
    reference_rates(settings) -> (x rate m/s, alpha rate rad/s): the largest rates a
        shaped reference may have for it.
    fast_block(design, options) -> a C++ Drake system with the ports of ``make_system``,
        for the all-C++ loop (None: it has none).
    linear_law : its law is the design's u = -K x + N y_r (with a K_i: the integral action and
        anti-windup of ``LqiController``), so studies run it on the batch simulator
        (:mod:`twabr_drake.studies.batch`).
    roa_default : in the nominal region-of-attraction table by default.
    sos_reason : why Drake's SOS region of attraction does not apply (None: it does).
    emit_c : code generator of its C99 controller (None: not generated yet).
    """

    name: str
    help: str
    settings: type
    design: Callable
    make_system: Callable
    observed: bool = False
    hardware: bool = True
    observed_on_robot: bool = True
    on_robot: Callable = _unchanged
    tuning: str = "weights"
    tune: Callable | None = None
    candidates: Callable | None = None
    family: Callable | None = None
    tiers: Callable | None = None
    fallback_tiers: Callable | None = None
    saturation_allowed: bool = False
    reference_rates: Callable = _no_limits
    fast_block: Callable | None = None
    linear_law: bool = False
    roa_default: bool = True
    sos_reason: str | None = None
    emit_c: Callable | None = None


_REGISTRY: dict[str, ControllerSpec] = {}

# The default of every command that closes a loop: the controller a robot runs from its own
# sensors (tests/test_cli_consistency.py). The full-state one is the default of the library's
# fast loop (simulation/fast_loop.py), whose callers give the state.
DEFAULT_CONTROLLER = "observer"
DEFAULT_FULL_STATE_CONTROLLER = "pole"


def register(spec: ControllerSpec) -> ControllerSpec:
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def _ordered() -> list:
    """The built-in controllers in the order the CLI lists them, then the others by name."""
    _load()
    return sorted(_REGISTRY.values(), key=lambda s: (_BUILTIN_ORDER.index(s.name) if s.name in _BUILTIN_ORDER
                                                    else len(_BUILTIN_ORDER), s.name))


def controller_names(hardware: bool = False) -> tuple:
    return tuple(s.name for s in _ordered() if s.hardware or not hardware)


def all_controllers() -> tuple:
    return tuple(_ordered())


def get_controller(name: str) -> ControllerSpec:
    _load()
    if name not in _REGISTRY:
        raise InputError(f"controller must be one of {tuple(_REGISTRY)}, got {name!r}")
    return _REGISTRY[name]


_loaded = False
# The built-in controllers in the order the CLI lists them; other folders follow by name.
_BUILTIN_ORDER = ("pole", "observer", "lqr", "lqi", "mpc")


def _load():
    global _loaded
    if _loaded:
        return
    _loaded = True
    here = Path(__file__).parent
    found = sorted((m.name for m in pkgutil.iter_modules([str(here)]) if m.ispkg and m.name not in _NOT_CONTROLLERS),
                   key=lambda n: (_BUILTIN_ORDER.index(n) if n in _BUILTIN_ORDER else len(_BUILTIN_ORDER), n))
    for name in found:
        importlib.import_module(f"twabr_drake.controllers.{name}")
    for directory in filter(None, os.environ.get(PLUGIN_PATH_VARIABLE, "").split(os.pathsep)):
        for m in sorted(pkgutil.iter_modules([directory]), key=lambda m: m.name):
            if m.ispkg:
                _load_plugin(Path(directory) / m.name, m.name)


def _load_plugin(folder: Path, name: str):
    module_name = f"twabr_drake_plugin_{name}"
    if module_name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(module_name, folder / "__init__.py",
                                                  submodule_search_locations=[str(folder)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
