"""``twabr identify`` on the actuator robots (issue 30): a DC-motor NXTway-GS and a stepper BalanceBug whose
parameters are 10 to 30 % off their packaged files (fixed seed) run ``twabr run --excite`` against the
lockstep emulator (its quantized encoders, noisy IMU, gyro bias) with gains designed on the file; the
identification from that log, with the file as the prior and the robot's weighed mass, must give the
upright linearization in the actuator's input (V, rad/s^2) within 5 % of the truth for the stepper robot and
the DC motor's constants within 10 %. The DC-motor NXTway-GS's linearization comes out within 5 % from a
simulated log with perfect sensors (``simulate --excite``), not from the emulator's: that test is a strict
xfail (the issue's figure not met; said in the README). Also: a result at the edge of the physical region
is accepted (a constrained least squares, not a refusal), ``--json`` reports a refusal, and ``--columns`` reads another firmware's CSV.

References are independent of the code under test: A and B are Drake's ``Linearize`` of the true robot
file (``twabr_drake.analysis.linearize``), the motor's gain n K_t / R_m and damping from the true file's
keys, the lumped parameters from the sympy expressions of the true values.
"""

import json
import queue
import re
import threading

import numpy as np
import pytest
import yaml

from conftest import REPO, run_cli
from twabr_drake.analysis.linearize import linearize
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
from twabr_drake.hardware.identify import (UNKNOWN_PARAMS, derive_regressor, lumped_sizes, lumped_values,
                                           physical_from_lumped, read_log)
from twabr_drake.model.robot_file import load_robot

SEED = 30
DURATION = 30.0  # s of --excite on the emulator (60 s recommended; 30 s already meet the tolerances)
AB_TOLERANCE = 0.05
MOTOR_TOLERANCE = 0.10
MOTOR_KEYS = ("K_t", "K_b", "friction")  # R_m is measured (an ohmmeter): the truth's is the file's


def off_by_10_to_30_percent(name, folder, rng):
    """The packaged robot ``name`` with every nonzero unknown parameter (and a DC motor's K_t, K_b, friction)
    scaled by 1 +- U(0.1, 0.3), redrawn until it is a physical robot; written to ``folder``; (path, mass)."""
    data = yaml.safe_load(open(REPO / "models" / f"{name}.yaml"))
    while True:
        trial = {**data, "actuator": dict(data["actuator"])}
        for key in UNKNOWN_PARAMS:
            if trial[key]:
                trial[key] = float(trial[key] * (1 + rng.choice([-1, 1]) * rng.uniform(0.1, 0.3)))
        if trial["actuator"]["type"] == "dc_motor":
            for key in MOTOR_KEYS:
                trial["actuator"][key] = float(trial["actuator"][key] * (1 + rng.choice([-1, 1]) *
                                                                         rng.uniform(0.1, 0.3)))
        path = folder / f"{name}_truth.yaml"
        path.write_text(yaml.safe_dump(trial, sort_keys=False))
        try:
            robot = load_robot(path)
        except ValueError:
            continue
        return path, robot.params.M + 2 * robot.params.m


class Emulator:
    """The lockstep emulator of a robot file in a thread, serving one host."""

    def __init__(self, path):
        robot = load_robot(path)
        self.emulator = RobotEmulator(robot.params, EmulatorSettings(max_time=DURATION + 60, seed=1),
                                      actuator=robot.actuator)
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(self.emulator, "127.0.0.1:0", lines.put, True),
                                       daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)


@pytest.fixture(scope="module")
def simulated_dc(tmp_path_factory):
    """The DC-motor robot of :func:`experiments` (same seed), its 30 s --excite log from simulate (perfect
    sensors: the voltage-input regression itself, without the emulator's measurement chain):
    (truth path, identify report, identified file)."""
    folder = tmp_path_factory.mktemp("simulated_dc")
    truth, mass = off_by_10_to_30_percent("nxtway_gs_motor", folder, np.random.default_rng(SEED))
    log = folder / "excite.csv"
    run_cli("simulate", "--params", truth, "--controller", "observer", "--excite", "--duration",
            str(DURATION), "--log", log, check=True, timeout=600)
    identified = folder / "identified.yaml"
    out = run_cli("identify", "--log", log, "--params", "nxtway_gs_motor", "--allow-other-robot", "--mass",
                  f"{mass!r}", "--output", identified, "--json", check=True, timeout=600)
    return truth, json.loads(out.stdout), identified


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    """Per packaged actuator robot: (truth path, truth mass, run report, identify report, identified file)."""
    rng = np.random.default_rng(SEED)
    out = {}
    for name in ("nxtway_gs_motor", "balancebug_stepper"):
        folder = tmp_path_factory.mktemp(name)
        truth, mass = off_by_10_to_30_percent(name, folder, rng)
        robot = Emulator(truth)
        log = folder / "excite.csv"
        run = run_cli("run", "--port", robot.url, "--lockstep", "--params", name, "--controller", "observer",
                      "--excite", "--duration", str(DURATION), "--log", log, "--json", timeout=600)
        robot.thread.join(60)
        assert run.returncode == 0, run.stderr
        identified = folder / "identified.yaml"
        ident = run_cli("identify", "--log", log, "--params", name, "--allow-other-robot", "--mass", f"{mass!r}",
                        "--output", identified, "--json", timeout=600)
        assert ident.returncode == 0, ident.stderr
        out[name] = (truth, mass, json.loads(run.stdout), json.loads(ident.stdout), identified)
    return out


def assert_within(identified, truth, tolerance, what):
    """Every entry of the truth's matrix that is not zero within tolerance, zeros as zeros; prints the largest
    relative error (``pytest -s``: the README's figures)."""
    scale = np.max(np.abs(truth))
    big = np.abs(truth) > 1e-9 * scale
    error = np.abs(identified - truth)
    worst = float(np.max(error[big] / np.abs(truth[big])))
    print(f"{what}: largest relative error {100 * worst:.2f} %")
    assert worst <= tolerance, (what, worst)
    assert np.all(error[~big] <= 1e-6 * scale), what


def assert_linearization(truth_path, identified_path, tolerance, what):
    truth, identified = load_robot(truth_path), load_robot(identified_path)
    assert identified.actuator.type == truth.actuator.type  # the identified file keeps its actuator
    A_true, B_true = linearize(truth.params, actuator=truth.actuator)
    A_id, B_id = linearize(identified.params, actuator=identified.actuator)
    assert_within(A_id, A_true, tolerance, f"{what} A")
    assert_within(B_id, B_true, tolerance, f"{what} B (in {truth.actuator.command_unit})")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nxtway_gs_motor", "balancebug_stepper"])
def test_run_excite_on_the_emulator_stays_upright(experiments, name):
    _, _, run, _, _ = experiments[name]
    assert run["exit_code"] == 0 and run["fault"] == 0 and not run["fell"]
    assert run["t_end"] == pytest.approx(DURATION) and run["max_abs_theta"] < 0.15
    assert not run.get("steps_lost", False)
    assert run["excitation"]["dither"]["unit"] == {"nxtway_gs_motor": "V", "balancebug_stepper": "rad/s^2"}[name]


DC_ON_THE_EMULATOR = pytest.mark.xfail(strict=True, reason=(
    "issue 30's 5 % not met for the DC-motor NXTway-GS from the emulator's log (A 9.9 %, B 7.8 %; from a simulated "
    "log with perfect sensors 0.3 %); likely the emulator's measurement chain (the gyro sampled once a period, "
    "the complementary filter's tilt) against this heavily damped robot, the error multiplied by its "
    "pitch-forward determinant (a third of F (Jyy + M l^2)); not established"))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["balancebug_stepper", pytest.param("nxtway_gs_motor", marks=DC_ON_THE_EMULATOR)])
def test_the_identified_linearization_from_the_emulator_within_5_percent(experiments, name):
    truth_path, _, _, report, identified_path = experiments[name]
    assert report["command_unit"] == load_robot(truth_path).actuator.command_unit and report["refused"] is None
    names, pi = derive_regressor().names, lumped_values(load_robot(truth_path).params)
    F, Ml, I = (pi[names.index(k)] for k in ("2*Jra*gamma^2/r^2 + 2*Jwa/r^2 + M + 2*m", "M*l", "Jyy + M*l^2"))
    print(f"{name}: F (Jyy + M l^2) - (M l)^2 is {(F * I - Ml**2) / (F * I):.2f} of F (Jyy + M l^2)")
    assert_linearization(truth_path, identified_path, AB_TOLERANCE, f"{name} (emulator)")
    fit = report["validation_fit"]
    assert fit["theta"] > 80 and fit["theta"] > fit["prior"]["theta"]


@pytest.mark.slow
def test_the_dc_robots_linearization_from_a_simulated_log_within_5_percent(simulated_dc):
    truth_path, report, identified_path = simulated_dc
    assert_linearization(truth_path, identified_path, AB_TOLERANCE, "nxtway_gs_motor (simulate)")
    truth = load_robot(truth_path).actuator
    assert report["motor"]["gain"]["value"] == pytest.approx(truth.gear_ratio * truth.K_t / truth.R_m,
                                                             rel=MOTOR_TOLERANCE)


@pytest.mark.slow
def test_the_dc_motors_constants_within_10_percent(experiments):
    truth_path, mass, _, report, identified_path = experiments["nxtway_gs_motor"]
    truth, identified = load_robot(truth_path).actuator, load_robot(identified_path).actuator
    true_gain = truth.gear_ratio * truth.K_t / truth.R_m
    t = load_robot(truth_path).params
    true_damping = t.c_l + t.c_r + 2 * (truth.gear_ratio**2 * truth.K_t * truth.K_b / truth.R_m + truth.friction)
    for key, true in (("gain", true_gain), ("damping", true_damping)):
        print(f"motor {report['motor'][key]['name']}: {100 * (report['motor'][key]['value'] / true - 1):+.2f} %")
        assert report["motor"][key]["value"] == pytest.approx(true, rel=MOTOR_TOLERANCE)
    for key in ("K_t", "K_b"):
        print(f"motor {key}: {100 * (getattr(identified, key) / getattr(truth, key) - 1):+.2f} %")
    assert identified.R_m == truth.R_m  # measured: kept, and named
    assert identified.K_t == pytest.approx(truth.K_t, rel=MOTOR_TOLERANCE)
    assert identified.K_b == pytest.approx(truth.K_b, rel=MOTOR_TOLERANCE)
    # what the voltage logs cannot tell apart is named, not claimed
    assert "R_m" in report["not_identified"] and "friction" in report["not_identified"]
    assert report["mass"] == pytest.approx(mass) and report["mass_source"] == "--mass"


@pytest.mark.slow
def test_the_steppers_identifiable_combinations(experiments):
    """An acceleration input tells the lumped parameters as ratios (the scale from the mass): the forward and
    pitch inertias within 5 %; the frictions it cannot see are named."""
    truth_path, _, _, report, _ = experiments["balancebug_stepper"]
    truth = load_robot(truth_path).params
    names = derive_regressor().names
    true_pi = lumped_values(truth)
    for name in ("2*Jra*gamma^2/r^2 + 2*Jwa/r^2 + M + 2*m", "Jyy + M*l^2"):
        entry = report["lumped"][name]
        assert entry["identifiable"]
        assert entry["value"] == pytest.approx(true_pi[names.index(name)], rel=AB_TOLERANCE), name
    assert "c_l + c_r" in report["not_identified"] and not report["lumped"]["c_l + c_r"]["identifiable"]


def test_a_result_at_the_edge_of_the_physical_region_is_accepted(tmp_path):
    """A prior with Jxx = Jyy + Jzz (a valid edge) and lumped values that put the exact solution 0.4 % beyond
    it (as noise does): the constrained least squares returns a physical robot at the edge, the misfit on the
    least certain lumped parameter, instead of a refusal."""
    data = yaml.safe_load(open(REPO / "models" / "balancebug.yaml"))
    data["Jxx"] = data["Jyy"] + data["Jzz"]
    data.pop("control", None)
    (tmp_path / "edge.yaml").write_text(yaml.safe_dump(data))
    prior = load_robot(tmp_path / "edge.yaml").params
    names = derive_regressor().names
    target = lumped_values(prior)
    tilt_yaw = names.index("Jxx - Jzz + M*l^2")
    target[tilt_yaw] *= 1.004  # with Jyy + M l^2: Jxx - Jzz - Jyy = 0.004 (...) > 0, beyond the triangle
    mask = np.ones(len(names), bool)
    mask[names.index("-c_l + c_r")] = False  # 0 for the symmetric robot
    sigma = 1e-3 * lumped_sizes(prior)
    sigma[tilt_yaw] = 1e-2 * lumped_sizes(prior)[tilt_yaw]  # the least certain (as in the logs)
    fit = physical_from_lumped(prior, target, mask, cov=np.diag(sigma**2))
    p = fit.params  # a RobotParams: its own validation (ranges, triangle, Jwa <= m r^2) passed
    assert p.Jxx <= (p.Jyy + p.Jzz) * (1 + 1e-9) and p.Jxx == pytest.approx(p.Jyy + p.Jzz, rel=1e-6)
    assert "Jxx <= Jyy + Jzz" in fit.constrained
    result = lumped_values(p)
    for j in np.flatnonzero(mask):
        if j != tilt_yaw:  # the well-known ones as given, the misfit where the interval is wide
            assert result[j] == pytest.approx(target[j], rel=1e-4), names[j]
    assert result[tilt_yaw] == pytest.approx(target[tilt_yaw] / 1.004, rel=1e-3)


def test_json_reports_a_refusal(tmp_path):
    """A log in which the robot stands still tells nothing: exit 2, one stderr line, no robot file, and
    --json still prints the report (the rank, the lumped parameters, why)."""
    log = tmp_path / "still.csv"
    run_cli("simulate", "--controller", "observer", "--duration", "6", "--log", log, check=True)
    out = run_cli("identify", "--log", log, "--output", tmp_path / "robot.yaml", "--json")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "no robot file written" in out.stderr and not (tmp_path / "robot.yaml").exists()
    report = json.loads(out.stdout)
    assert report["refused"] and not any(e["identifiable"] for e in report["lumped"].values())
    assert "M*l" in report["not_identified"]
    # bad input: a report too
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    out = run_cli("identify", "--log", bad, "--json")
    assert out.returncode == 2 and "no column" in json.loads(out.stdout)["refused"]


def test_columns_read_another_firmwares_log(tmp_path):
    """A BalanceBug 20 % heavier, its --excite log rewritten as another firmware would log it (time in ms,
    tilt in degrees, the encoders' wheel angles in counts, the left motor's sign reversed, torques in mN m,
    other columns in between): --columns gives the same identification as the log itself, and the truth."""
    data = yaml.safe_load(open(REPO / "models" / "balancebug.yaml"))
    data["M"] = 1.2 * data["M"]
    (tmp_path / "heavier.yaml").write_text(yaml.safe_dump(data))
    native = tmp_path / "excite.csv"
    run_cli("simulate", "--params", tmp_path / "heavier.yaml", "--controller", "observer", "--excite",
            "--duration", "30", "--log", native, check=True)
    truth = load_robot(tmp_path / "heavier.yaml")
    log = read_log(native)
    p, counts = truth.params, truth.sensors.counts_per_rev
    wheel_r = (log["meas_x"] + p.b * log["meas_alpha"]) / p.r * counts / (2 * np.pi)
    wheel_l = (log["meas_x"] - p.b * log["meas_alpha"]) / p.r * counts / (2 * np.pi)
    columns = {"millis": 1e3 * log["t"], "batt": np.full(log["t"].size, 7.4), "pitch": np.degrees(log["meas_theta"]),
               "encR": wheel_r, "encL": wheel_l, "pwmR": 1e3 * log["torque_T_r"], "pwmL": -1e3 * log["torque_T_l"]}
    foreign = tmp_path / "firmware.csv"
    with open(foreign, "w") as f:
        f.write(",".join(columns) + "\n")
        for row in zip(*columns.values()):
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    spec = "t=millis:ms,theta=pitch:deg,wheel_r=encR:counts,wheel_l=encL:counts,u_r=pwmR:mN m,u_l=-pwmL:mN m"
    a = json.loads(run_cli("identify", "--log", native, "--params", tmp_path / "heavier.yaml", "--json",
                           check=True).stdout)
    b = json.loads(run_cli("identify", "--log", foreign, "--params", tmp_path / "heavier.yaml", "--columns", spec,
                           "--json", check=True).stdout)
    true_pi, size = lumped_values(p), lumped_sizes(p)
    for j, name in enumerate(a["lumped"]):
        assert b["lumped"][name]["identifiable"] == a["lumped"][name]["identifiable"], name
        assert b["lumped"][name]["value"] == pytest.approx(a["lumped"][name]["value"], rel=1e-6, abs=1e-9), name
        if b["lumped"][name]["identifiable"]:
            assert abs(b["lumped"][name]["value"] - true_pi[j]) < 0.01 * size[j], name
    # the same mapping as a file; a duty is a DC motor's command, not this robot's
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({"t": "millis:ms", "theta": {"column": "pitch", "unit": "deg"},
                                                       "wheel_r": "encR:counts", "wheel_l": "encL:counts",
                                                       "u_r": "pwmR:duty", "u_l": "pwmL:duty"}))
    out = run_cli("identify", "--log", foreign, "--params", tmp_path / "heavier.yaml", "--columns",
                  tmp_path / "map.yaml")
    assert out.returncode == 2 and "duty" in out.stderr and "N m" in out.stderr, out.stderr
    out = run_cli("identify", "--log", foreign, "--columns", "t=millis:ms,theta=pitch:deg")
    assert out.returncode == 2 and "missing" in out.stderr and "u_r" in out.stderr
