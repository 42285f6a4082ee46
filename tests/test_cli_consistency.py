"""One name, one meaning, one default (issue 22 item 3): every sub-command's parser walked.

- every option with a default shows it in its ``--help`` (and the value it shows is the default);
- a flag that several commands share has the same dest and the same default in each, except the
  differences listed (and argued) in :data:`DIFFERENCES`;
- the shared concepts: the default controller, the reference (``--ref-x``/``--ref-alpha``, and
  ``design``'s older ``--maneuver``), the initial tilt (``--theta0`` one value, ``--theta0-range``
  a range, robustness' older ``--theta0 A,B`` kept) and the reference shaping (on, with
  ``--no-shape-reference``).
"""

import argparse
import json

import numpy as np
import pytest

from twabr_drake.cli import build_parser, main
from twabr_drake.cli.common import SHAPE_REFERENCE_DEFAULT, THETA0_DEFAULT
from twabr_drake.cli.design import auto_step
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.errors import InputError

PARSER = build_parser()
COMMANDS = PARSER._subparsers._group_actions[0].choices

# Flags whose default (or dest) differs between commands on purpose: (flag, command) -> why.
DIFFERENCES = {
    ("--ref-x", "analyze"): "the step responses need a step: the lab's 1 m",
    ("--ref-alpha", "analyze"): "the step responses need a step: the lab's pi/2",
    ("--theta0", "robot-emulator"): "the emulated robot's own tilt before the first ARM (a robot set down by "
                                    "hand is not upright), not a loop's initial condition",
    ("--theta0", "robustness"): "one tilt for every sample; unset, the samples draw from --theta0-range",
    ("--log", "identify"): "the logs identify reads (repeatable), where the others write one",
}


def _help_text(sub, action):
    return sub._get_formatter()._expand_help(action)


def _forms(default):
    """The ways a help may print ``default``."""
    if isinstance(default, bool):
        return ["on", "True"] if default else ["off", "False"]
    if isinstance(default, (int, float)):
        return [f"{default:g}", repr(default), str(default)]
    if isinstance(default, (list, tuple)):
        return [",".join(map(str, default)), ", ".join(map(str, default)), str(list(default))]
    return [str(default)]


def _options(sub):
    return [a for a in sub._actions if a.option_strings and not isinstance(a, (argparse._HelpAction,
                                                                             argparse._VersionAction))]


def test_the_walk_sees_every_command():
    assert {"simulate", "design", "analyze", "run", "robustness", "codegen", "robot-emulator"} <= set(COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_default_is_shown_in_the_help(command):
    sub = COMMANDS[command]
    missing = []
    for action in _options(sub):
        default = action.default
        text = _help_text(sub, action)
        if action.dest.startswith("setting_"):  # a controller setting: the default lives in its field
            if "default:" not in text:
                missing.append(f"{action.option_strings[0]}: {text!r}")
            continue
        if default is None or default is False or default == argparse.SUPPRESS or default == []:
            continue
        if "default" not in text or not any(form in text for form in _forms(default)):
            missing.append(f"{action.option_strings[0]} (default {default!r}): {text!r}")
    assert not missing, "\n".join(missing)


def test_a_shared_flag_has_one_dest_and_one_default():
    uses = {}
    for command, sub in COMMANDS.items():
        for action in _options(sub):
            for flag in action.option_strings:
                uses.setdefault(flag, []).append((command, action.dest, action.default))
    differing = []
    for flag, where in uses.items():
        usual = [(d, repr(v)) for c, d, v in where if (flag, c) not in DIFFERENCES]
        if len(set(usual)) > 1:
            differing.append(f"{flag}: {where}")
    assert not differing, "\n".join(differing)
    for flag, command in DIFFERENCES:  # every listed difference is real (a stale entry fails)
        mine = [(d, repr(v)) for c, d, v in uses[flag] if c == command]
        others = {(d, repr(v)) for c, d, v in uses[flag] if (flag, c) not in DIFFERENCES}
        assert mine and mine[0] not in others, (flag, command)


def test_one_default_controller():
    """Every command that closes a loop runs the observer unless told: it is the controller a
    real robot runs (the state from its sensors alone), the one run, codegen and the emulator
    pair use; simulate's was the full-state pole placement."""
    with_controller = [c for c, sub in COMMANDS.items() if any("--controller" in a.option_strings
                                                             for a in sub._actions)]
    assert {"simulate", "design", "analyze", "run", "robustness", "codegen"} <= set(with_controller)
    for command in with_controller:
        sub = COMMANDS[command]
        assert sub.get_default("controller_default") == DEFAULT_CONTROLLER == "observer", command
        action = next(a for a in sub._actions if "--controller" in a.option_strings)
        assert f"else {DEFAULT_CONTROLLER})" in _help_text(sub, action), command


def test_simulate_runs_the_default_controller(capsys):
    assert main(["simulate", "--duration", "0.05", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == DEFAULT_CONTROLLER and np.shape(out["L"]) == (6, 3)


def test_one_reference():
    for command in ("simulate", "design", "run", "robustness", "codegen", "analyze"):
        flags = {f for a in COMMANDS[command]._actions for f in a.option_strings}
        assert {"--ref-x", "--ref-alpha"} <= flags, command
    design = COMMANDS["design"]
    by_ref = design.parse_args(["--auto", "--ref-x", "1", "--ref-alpha", "1.5708"])
    by_maneuver = design.parse_args(["--auto", "--maneuver", "1,1.5708"])
    assert auto_step(by_ref) == auto_step(by_maneuver) == (1.0, 1.5708)
    with pytest.raises(InputError, match="give one of them"):
        auto_step(design.parse_args(["--auto", "--maneuver", "1,0", "--ref-x", "2"]))
    with pytest.raises(InputError, match="--auto needs a step"):
        auto_step(design.parse_args(["--auto"]))
    with pytest.raises(InputError, match="add --auto"):
        auto_step(design.parse_args(["--ref-x", "1"]))
    assert auto_step(design.parse_args([])) is None


def test_one_initial_tilt():
    """--theta0 is one tilt (rad) everywhere; a range is --theta0-range; robustness' older
    --theta0 A,B still reads as that range."""
    for command in ("simulate", "design"):
        sub = COMMANDS[command]
        assert sub.get_default("theta0") == THETA0_DEFAULT
        assert sub.parse_args(["--theta0", "0.1"]).theta0 == 0.1
    assert COMMANDS["robot-emulator"].parse_args(["--listen", "127.0.0.1:0", "--theta0", "0.1"]).theta0 == 0.1
    rob = COMMANDS["robustness"]
    assert rob.parse_args(["--theta0", "0.05"]).theta0 == (0.05, 0.05)
    assert rob.parse_args(["--theta0", "-0.1,0.2"]).theta0 == (-0.1, 0.2)
    assert rob.parse_args(["--theta0-range", "-0.1,0.2"]).theta0_range == (-0.1, 0.2)
    from twabr_drake.cli.robustness import theta0_range

    assert theta0_range(rob.parse_args([])) is None
    with pytest.raises(InputError, match="give one of them"):
        theta0_range(rob.parse_args(["--theta0", "0.1", "--theta0-range", "0,0.1"]))


def test_one_shaping_default():
    for command in ("simulate", "run", "codegen"):
        sub = COMMANDS[command]
        flags = {f for a in sub._actions for f in a.option_strings}
        assert {"--shape-reference", "--no-shape-reference"} <= flags, command
        assert sub.get_default("shape_reference") is SHAPE_REFERENCE_DEFAULT is True, command
        assert sub.parse_args(["--no-shape-reference"] + (["--port", "x"] if command == "run" else [])
                              + (["--output", "d"] if command == "codegen" else [])).shape_reference is False


def test_an_infeasible_step_is_shaped_by_default_and_refused_without(capsys):
    """The README's 5 m step of the BalanceBug under the observer: shaped (simulate as run), and
    refused with --no-shape-reference."""
    code = main(["simulate", "--ref-x", "5", "--duration", "0.05", "--json"])
    assert code in (0, 5) and json.loads(capsys.readouterr().out)["reference_mode"] == "shaped"
    code = main(["simulate", "--ref-x", "5", "--no-shape-reference", "--duration", "0.05"])
    assert code == 2 and "not feasible as a step" in capsys.readouterr().err
