"""How ``design --auto`` tunes pole placement: it scales the four slowest poles
(the drive and turn modes) by c. The two fastest (the balance) are the two
fastest of the requested ones and the open loop's stable poles (a fast stable
mode, like the NXTway-GS's motors at -95 and -255 1/s, is left where it is:
moving it costs gain); with an observer, its poles are tried at 1, 2 and 4
times their requested speed."""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.analysis.linearize import linearize

# the slow poles stay slower than the balance poles; 1: the requested poles themselves are a candidate
POLE_SCALES = tuple(sorted({*np.geomspace(0.1, 2.5, 15).tolist(), 1.0}))
TUNED_POLES = 4  # the slowest poles, scaled
OBSERVER_SPEEDS = (1.0, 2.0, 4.0)  # observer poles tried at these multiples of the requested ones
SAME_POLE = 1e-3  # relative distance within which a requested pole is an open-loop pole


def _sorted_poles(options):
    return sorted(options.settings.poles, key=lambda p: abs(np.real(p)))


def scaled(options, scale: float):
    """The four slowest poles times ``scale``."""
    poles = _sorted_poles(options)
    new = tuple(scale * p for p in poles[:TUNED_POLES]) + tuple(poles[TUNED_POLES:])
    return dataclasses.replace(options, settings=dataclasses.replace(options.settings, poles=new))


def pole_base(params, options):
    """The poles ``--auto`` starts from (see the module docstring)."""
    # the design model's own modes: a DC motor's back-EMF damping is part of the plant the poles are placed on
    A, _ = linearize(params, "upright", options.rotor, options.actuator)
    stable = [float(np.real(p)) for p in np.linalg.eigvals(A) if np.real(p) < -1e-9 and abs(np.imag(p)) < 1e-9]
    poles = _sorted_poles(options)
    # a requested pole at an open-loop pole (a file's rounded motor mode) is that mode, not another one
    requested = [p for p in poles[TUNED_POLES:] if not any(abs(p - q) <= SAME_POLE * abs(q) for q in stable)]
    fast = sorted(requested + stable, key=lambda p: -abs(np.real(p)))[:len(poles) - TUNED_POLES]
    new = tuple(poles[:TUNED_POLES]) + tuple(sorted(fast, key=abs))
    return dataclasses.replace(options, settings=dataclasses.replace(options.settings, poles=new))


def candidates(params, options, fixed=()):
    """(bases, scales) that ``--auto`` tries."""
    options = pole_base(params, options)
    bases = [options]
    if options.observed:
        bases = [dataclasses.replace(options, observer_poles=tuple(k * np.asarray(options.observer_poles)))
                 for k in OBSERVER_SPEEDS]
    return bases, POLE_SCALES


def family(options) -> tuple:
    """What makes two candidates the same base (the scale aside)."""
    return tuple(np.round(np.asarray(options.observer_poles, dtype=complex), 9))
