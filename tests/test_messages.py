"""Messages that read true (issue 22 item 3): numbers compared with a limit, the MPC's
reference line, why ``design --auto`` stopped, the overshoot's unit, and a "did you mean"
for a misspelt robot-file key, sub-command, choice or flag."""

import csv
import json
import re

import numpy as np
import pytest
import yaml

from twabr_drake.cli import main
from twabr_drake.cli.design import limit_sentence
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.reference_shaping import InfeasibleStep, plan_reference, step_peaks
from twabr_drake.controllers.design import design
from twabr_drake.errors import InputError, closest
from twabr_drake.model.params import load_params, packaged_params_path
from twabr_drake.numeric import format_compare
from twabr_drake.studies.autotune import AutoResult

# "<number> <unit> <op> [words] <number> <unit>": a comparison a message states
_NUMBER = r"[-+]?\d+(?:\.\d*)?(?:e[-+]?\d+)?"
COMPARISON = re.compile(rf"({_NUMBER}) (N m|rad) (<=|>|<|>=) [a-z ]*?({_NUMBER}) (N m|rad)")
HOLDS = {"<=": float.__le__, ">": float.__gt__, "<": float.__lt__, ">=": float.__ge__}


def comparisons(text):
    """Every stated comparison of ``text`` as (left, op, right), checking the units agree."""
    found = []
    for left, unit, op, right, unit2 in COMPARISON.findall(text):
        assert unit == unit2, text
        found.append((float(left), op, float(right)))
    return found


def _cli(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("value, limit, expected", [
    (15.0003, 15.0, ("15.0003", "15")),  # the "15 N m > the torque limit 15 N m"
    (0.38002, 0.38, ("0.38002", "0.38")),
    (0.37999, 0.38, ("0.37999", "0.38")),
    (2.133, 0.4, ("2.133", "0.4")),
    (0.4, 0.4, ("0.4", "0.4")),
    (1 + 2 ** -52, 1.0, ("1.0000000000000002", "1")),
])
def test_format_compare_prints_the_order_of_the_numbers(value, limit, expected):
    a, b = format_compare(value, limit)
    assert (a, b) == expected
    assert (float(a) > float(b)) == (value > limit) and (float(a) < float(b)) == (value < limit)


def test_a_refused_step_just_over_the_torque_limit_reads_true(params):
    """A torque limit a hair under the nominal peak: 4 digits would print both as one number."""
    options = LoopOptions("observer")
    d = design(params, options)
    step = (1.0, 1.5708)
    peak = step_peaks(d, step).torque
    limit = peak * (1 - 2e-6)
    with pytest.raises(InfeasibleStep) as err:
        plan_reference(d, step, limit, shape=False)
    stated = comparisons(str(err.value))
    assert stated and all(HOLDS[op](left, right) for left, op, right in stated), str(err.value)
    torque = [c for c in stated if c[1] == ">"]
    assert torque and torque[0][0] != torque[0][2]


def test_the_mpc_step_line_does_not_call_its_peak_within_the_limit():
    """MPC keeps the torque limit itself: its plan checks the tilt only, and says so; the
    unconstrained loop's nominal peak (above the limit) is not 'within the torque limit'."""
    params = load_params()
    options = LoopOptions("mpc")
    d = design(params, options)
    step = (1.0, 1.5708)
    peaks = step_peaks(d, step)
    assert peaks.torque > params.torque_limit  # the case of the issue (1.419 N m against 0.15 N m)
    plan = plan_reference(d, step, params.torque_limit, shape=False, check_torque=False)
    text = plan.describe()
    assert plan.mode == "step" and "within the torque limit" not in text
    assert f"{peaks.torque:.4g} N m" in text and "keeps" in text
    assert all(HOLDS[op](left, right) for left, op, right in comparisons(text)), text
    checked = plan_reference(d, step, params.torque_limit, shape=True, check_torque=True)
    assert checked.mode == "shaped" and f"peak torque {peaks.torque:.4g} N m > the torque limit" in checked.describe()


def test_every_plan_line_states_true_comparisons(params):
    for name in ("pole", "observer", "lqr", "lqi"):
        d = design(params, LoopOptions(name))
        for step in [(0.2, 0.0), (1.0, 1.5708), (5.0, 0.0)]:
            text = plan_reference(d, step, params.torque_limit, shape=True).describe()
            stated = comparisons(text)
            assert stated and all(HOLDS[op](left, right) for left, op, right in stated), text


def test_why_auto_stopped_is_a_sentence():
    fell = AutoResult(None, "the robot falls at t = 5.48 s", [])
    assert limit_sentence(fell) == "the next faster design fails: the robot falls at t = 5.48 s"
    slower = AutoResult(None, "slower settling of the faster designs", [])
    assert limit_sentence(slower) == "the faster designs that pass settle later"


def test_overshoot_x_is_a_fraction_and_overshoot_x_percent_its_percent(tmp_path, capsys):
    """Against the log: (max x - x_r) / x_r of the logged true x, and 100 times it."""
    log = tmp_path / "run.csv"
    code, out, _ = _cli(capsys, "simulate", "--controller", "lqr", "--ref-x", "0.2", "--duration", "6",
                        "--json", "--log", log)
    assert code == 0
    result = json.loads(out)
    rows = list(csv.DictReader(log.open()))
    x = np.array([float(r["x"]) for r in rows])
    expected = max(0.0, (x.max() - 0.2) / 0.2)
    assert expected > 1e-3  # a run that overshoots, so the unit shows
    assert result["overshoot_x"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert result["overshoot_x_percent"] == pytest.approx(100 * expected, rel=1e-9)


# ---------------------------------------------------------------- did you mean

def _robot(tmp_path, change):
    data = yaml.safe_load(packaged_params_path().read_text())
    change(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("change, says", [
    (lambda d: d.__setitem__("Jyyy", d.pop("Jyy")), "unknown parameter key(s) ['Jyyy']; did you mean 'Jyy'?"),
    (lambda d: d.__setitem__("jzz", d.pop("Jzz")), "unknown parameter key(s) ['jzz']; did you mean 'Jzz'?"),
    (lambda d: d.__setitem__("sensor", {"counts_per_rev": 720}), "did you mean 'sensors'?"),
    (lambda d: d.__setitem__("sensors", {"count_per_rev": 720}), "sensors: unknown key(s) ['count_per_rev']; "
     "did you mean 'counts_per_rev'?"),
    (lambda d: d.__setitem__("link", {"tilt_limt": 0.5}), "did you mean 'tilt_limit'?"),
    (lambda d: d.__setitem__("control", {"pols": [-1, -2, -3, -4, -5, -6]}), "did you mean 'poles'?"),
])
def test_a_misspelt_robot_file_key_gets_a_suggestion(tmp_path, capsys, change, says):
    code, _, err = _cli(capsys, "simulate", "--params", _robot(tmp_path, change), "--duration", "0.1")
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_a_missing_key_alone_is_still_named_missing(tmp_path):
    with pytest.raises(InputError, match=r"missing parameter key\(s\) \['Jzz'\]"):
        load_params(_robot(tmp_path, lambda d: d.pop("Jzz")))
    with pytest.raises(InputError, match=r"unknown parameter key\(s\) \['mass'\]; allowed") as err:
        load_params(_robot(tmp_path, lambda d: d.__setitem__("mass", 1.0)))
    assert "did you mean" not in str(err.value)  # nothing close: no guess


@pytest.mark.parametrize("argv, says", [
    (["simulate", "--ref-xx", "1"], "unrecognized arguments: --ref-xx 1; did you mean '--ref-x'?"),
    (["simulate", "--thetaO=0.1"], "did you mean '--theta0'?"),
    (["design", "--manuever", "1,0"], "did you mean '--maneuver'?"),
    (["run", "--port", "loop://", "--shape-refrence"], "did you mean '--shape-reference'?"),
    (["simulat"], "invalid choice: 'simulat'"),
    (["simulat"], "did you mean 'simulate'?"),
    (["simulate", "--controller", "obsrver"], "did you mean 'observer'?"),
    (["simulate", "--controller", "lqi", "--feedforward", "lb"], "did you mean 'lab'?"),
    (["simulate", "--estimator", "kalmann"], "did you mean 'kalman'?"),
])
def test_a_misspelt_flag_or_choice_gets_a_suggestion(capsys, argv, says):
    code, _, err = _cli(capsys, *argv)
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_no_suggestion_for_a_flag_like_nothing_known(capsys):
    code, _, err = _cli(capsys, "simulate", "--foo", "1")
    assert code == 2 and "unrecognized arguments: --foo 1" in err and "did you mean" not in err


def test_closest_against_difflib_ratio():
    """The suggestion is the choice difflib rates closest, at least SUGGESTION_CUTOFF alike."""
    import difflib

    from twabr_drake.errors import SUGGESTION_CUTOFF

    choices = ["Jxx", "Jyy", "Jzz", "torque_limit", "sample_time"]
    for word in ["Jyyy", "torque_limt", "sampletime", "zzz"]:
        ratios = {c: difflib.SequenceMatcher(None, word.lower(), c.lower()).ratio() for c in choices}
        best = max(ratios, key=ratios.get)
        assert closest(word, choices) == (best if ratios[best] >= SUGGESTION_CUTOFF else None), word


def test_the_floors_reasons_read_true():
    """design --auto's reasons: a disk margin a hair under its floor, an overshoot a hair over its limit."""
    from twabr_drake.analysis.floors import Floors, Margins, margin_shortfalls, overshoot_shortfall

    floors = Floors(1, 3.0, 10.0)
    (reason,) = margin_shortfalls(Margins(2, False, 2.9996, 20.0), floors)
    value, floor = re.search(rf"\+-({_NUMBER}) dB < --min-disk-margin ({_NUMBER}) dB", reason).groups()
    assert float(value) < float(floor) == 3.0, reason
    reason = overshoot_shortfall(0.100004, floors)
    value, limit = re.search(rf"({_NUMBER}) % > --max-overshoot ({_NUMBER}) %", reason).groups()
    assert float(value) > float(limit) == 10.0, reason
    assert overshoot_shortfall(0.1, floors) == "" and margin_shortfalls(Margins(1, False, 3.0, 20.0), floors) == []
