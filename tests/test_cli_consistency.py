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
import re

import numpy as np
import pytest
import yaml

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
    ("--max-time", "design"): "--auto's search stops only when asked to (the emulator's session ends after an hour)",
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
    assert auto_step(design.parse_args(["--auto"])) == (1.0, 1.5708)  # the main job's step (firmware README step 2)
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


def _numbers_after(text, marker):
    """The comma-separated numbers after ``marker`` in a help text (its wrapping undone)."""
    flat = " ".join(text.split())
    match = re.search(re.escape(marker) + r" ?([-+\d.e,]+)", flat)
    assert match, (marker, flat)
    return [float(v) for v in match.group(1).rstrip(",.").split(",")]


def _cli_settings(controller, params=None):
    from twabr_drake.cli.common import command_options, robot_control

    args = PARSER.parse_args(["simulate", "--controller", controller] + (["--params", str(params)] if params else []))
    robot, control = robot_control(args)
    return command_options(args, control)


def test_the_help_states_the_defaults_a_command_uses(tmp_path):
    """The BalanceBug's numbers in the help of --Q, --R, --Q-i, --poles, --observer-poles are the
    settings simulate builds for it, and the help's rule gives those of another robot (the BalanceBug
    with its centre of mass twice as high: l doubled, a slower pitch eigenvalue p)."""
    from twabr_drake.analysis.linearize import linearize
    from twabr_drake.model.params import load_params, packaged_params_path

    sub = COMMANDS["simulate"]
    text = {a.option_strings[0]: _help_text(sub, a) for a in _options(sub)}
    lqi, observer = _cli_settings("lqi"), _cli_settings("observer")
    np.testing.assert_allclose(_numbers_after(text["--Q"], "the BalanceBug's"), np.diag(lqi.settings.Q))
    np.testing.assert_allclose(_numbers_after(text["--R"], "the BalanceBug's"), np.diag(lqi.settings.R))
    np.testing.assert_allclose(_numbers_after(text["--Q-i"], "the BalanceBug's"), np.diag(lqi.settings.Q_i))
    np.testing.assert_allclose(_numbers_after(text["--poles"], "the BalanceBug's"), observer.settings.poles)
    np.testing.assert_allclose(_numbers_after(text["--observer-poles"], "the BalanceBug's"), observer.observer_poles)
    assert "9.816/p" in " ".join(text["--Q"].split())

    data = yaml.safe_load(packaged_params_path().read_text())
    data.pop("control", None)
    data["l"] *= 2
    path = tmp_path / "tall.yaml"
    path.write_text(yaml.safe_dump(data))
    tall = load_params(path)
    lqi, observer = _cli_settings("lqi", path), _cli_settings("observer", path)
    A, _ = linearize(tall, "upright", "lab")
    p = float(np.max(np.linalg.eigvals(A).real))
    p_bug = float(np.max(np.linalg.eigvals(linearize(load_params(), "upright", "lab")[0]).real))
    assert p_bug == pytest.approx(9.816, abs=5e-4) and p < p_bug
    k = p_bug / p  # the help's k = 9.816/p
    l, tilt = tall.l, 0.8  # the default tilt limit (no link: section)
    excursions = np.array([l, l / (0.2 * k), 0.1, 0.1 / (0.1 * k), tilt / 16, tilt / 16 / (0.05 * k)])
    np.testing.assert_allclose(np.diag(lqi.settings.Q), 1 / excursions ** 2, rtol=1e-3)
    np.testing.assert_allclose(np.diag(lqi.settings.R), [1 / tall.torque_limit ** 2] * 2, rtol=1e-12)
    np.testing.assert_allclose(np.diag(lqi.settings.Q_i), 1 / (np.array([l, 0.1]) * k) ** 2, rtol=1e-3)
    bug_poles = _numbers_after(text["--poles"], "the BalanceBug's")
    np.testing.assert_allclose(observer.settings.poles, np.array(bug_poles) * p / 9.816, rtol=1e-3)
