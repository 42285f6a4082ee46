"""``twabr simulate --excite --log`` then ``twabr identify`` (issue 20): the command line end to end on a
simulated robot 20 % heavier than its prior, and bad logs refused with one line."""

import json

import numpy as np
import pytest
import yaml

from conftest import REPO, run_cli
from twabr_drake.hardware.identify import lumped_sizes, lumped_values
from twabr_drake.model.params import load_params
from twabr_drake.model.robot_file import load_robot


@pytest.fixture(scope="module")
def heavier(tmp_path_factory):
    """A robot file 20 % heavier in body (M) than the packaged BalanceBug, and a 30 s --excite log of it."""
    folder = tmp_path_factory.mktemp("identify_cli")
    data = yaml.safe_load(open(REPO / "models" / "balancebug.yaml"))
    data["M"] = 1.2 * data["M"]
    (folder / "heavier.yaml").write_text(yaml.safe_dump(data))
    run_cli("simulate", "--params", folder / "heavier.yaml", "--controller", "observer", "--excite", "--duration",
            "30", "--log", folder / "excite.csv", check=True)
    return folder


def test_identify_from_a_simulated_excite_log(heavier):
    # the log is of the heavier robot's file (its fingerprint), the prior the packaged one: told (issue 31)
    out = run_cli("identify", "--log", heavier / "excite.csv", "--output", heavier / "identified.yaml", "--plot",
                  heavier / "identify.png", "--json", "--allow-other-robot", check=True)
    report = json.loads(out.stdout)
    truth = load_params(heavier / "heavier.yaml")
    true_pi, size = lumped_values(truth), lumped_sizes(truth)
    for j, (name, entry) in enumerate(report["lumped"].items()):
        if entry["identifiable"]:
            assert abs(entry["value"] - true_pi[j]) < 0.01 * size[j], name  # perfect sensors: within 1 %
    assert sum(e["identifiable"] for e in report["lumped"].values()) >= 6
    assert (heavier / "identify.png").stat().st_size > 10_000
    identified = load_robot(heavier / "identified.yaml").params
    assert identified.r == truth.r and identified.torque_limit == truth.torque_limit
    # the forward inertia M + 2 m + ... is found; M alone is not (m, Jwa, Jra share its column)
    assert report["parameters"]["M"]["identified"] is False
    fit = report["validation_fit"]
    assert fit["theta"] > 90 and fit["theta"] > fit["prior"]["theta"]
    # identify replaces its own earlier result (a rerun), never another robot file unless --overwrite
    again = run_cli("identify", "--log", heavier / "excite.csv", "--output", heavier / "identified.yaml",
                    "--allow-other-robot")
    assert again.returncode == 0, again.stderr
    assert load_robot(heavier / "identified.yaml").params == identified
    refused = run_cli("identify", "--log", heavier / "excite.csv", "--output", heavier / "heavier.yaml")
    assert refused.returncode == 2 and "does not replace" in refused.stderr and "--overwrite" in refused.stderr


@pytest.mark.parametrize("content, message", [
    ("t,x\n0,1\n", "no column"),
    ("", "needs a header"),
    ("t,x,alpha,theta,sent_T_r,sent_T_l\n0,a,0,0,0,0\n", "must be a number"),
    ("t,meas_x,meas_alpha,meas_theta,torque_T_r,torque_T_l\n" + "".join(f"{0.01 * k},0,0,0,0,0\n" for k in range(20)),
     "at least"),
])
def test_bad_logs_are_one_line(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    out = run_cli("identify", "--log", path)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_missing_log_file(tmp_path):
    out = run_cli("identify", "--log", tmp_path / "nope.csv")
    assert out.returncode == 2 and "cannot read" in out.stderr
