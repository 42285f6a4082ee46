"""Names the derivation and the plant share, importable without sympy."""

from __future__ import annotations

from twabr_drake.errors import InputError

ROTOR_CONVENTIONS = ("lab", "relative")

# Parameters that enter the dynamics, in the order the generated functions take them.
DYNAMIC_PARAMS = ("M", "m", "r", "b", "l", "g", "Jxx", "Jyy", "Jzz", "Jwa", "Jwd", "Jra", "Jrd", "gamma", "c_r", "c_l")


def check_rotor(rotor):
    if rotor not in ROTOR_CONVENTIONS:
        raise InputError(f"rotor must be one of {ROTOR_CONVENTIONS}, got {rotor!r}")
