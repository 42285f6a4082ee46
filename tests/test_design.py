"""Issue 9: per-robot gains, ``twabr design``, the controller registry, lqi, and the
closed loop as a block of a larger diagram."""

import json
import re

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
import yaml

from conftest import run_cli, shared_design
from twabr_drake.analysis.linear_model import linear_model
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.registry import ControllerSpec, controller_names, register, unregister


def test_design_poles_give_scipys_gain_and_the_labs_N(params):
    poles = (-2, -3, -4, -5, -9, -12)
    out = json.loads(run_cli("design", "--controller", "pole", "--poles", ",".join(map(str, poles)), "--json",
                             check=True).stdout)
    Ts = params.sample_time
    model = linear_model(params)
    K = scipy.signal.place_poles(model.A_d, model.B_d, np.exp(np.array(poles) * Ts)).gain_matrix
    np.testing.assert_allclose(out["K"], K, rtol=1e-6, atol=1e-9)
    # lab eq. 26: N = [C_t (I - (A_d - B_d K))^-1 B_d]^-1 with C_t picking x and alpha
    C_t = np.eye(6)[[0, 2]]
    N = np.linalg.inv(C_t @ np.linalg.solve(np.eye(6) - (model.A_d - model.B_d @ K), model.B_d))
    np.testing.assert_allclose(out["N"], N, rtol=1e-6, atol=1e-9)
    z = np.array([complex(*p) for p in out["poles_z"]])
    np.testing.assert_allclose(np.sort(z.real), np.sort(np.exp(np.array(poles) * Ts)), atol=1e-9)
    np.testing.assert_allclose(sorted(p[0] for p in out["poles_s"]), sorted(poles), atol=1e-6)
    assert {"controller", "K", "N", "L", "poles_s", "poles_z", "observer_poles_s", "Ts", "params"} <= set(out)


def test_linear_model_is_scipys_zero_order_hold(params):
    from twabr_drake.analysis.linearize import linearize

    A, B = linearize(params)
    model = linear_model(params)
    A_d, B_d, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), params.sample_time, "zoh")
    np.testing.assert_allclose(model.A_d, A_d, atol=1e-12)
    sys = model.to_statespace("tracked")
    assert sys.dt == params.sample_time and sys.noutputs == 2
    np.testing.assert_allclose(sys.B, B_d, atol=1e-12)


def test_gains_file_round_trip_and_refusal_for_another_robot(tmp_path):
    gains = tmp_path / "g.yaml"
    run_cli("design", "--controller", "observer", "--poles", "-2,-3,-4,-5,-10,-14", "--output", gains, check=True)
    section = yaml.safe_load(gains.read_text())["control"]
    assert section["poles"] == [-2, -3, -4, -5, -10, -14] and section["designed_for"]["robot"] == "balancebug"
    designed = json.loads(run_cli("design", "--controller", "observer", "--gains", gains, "--json", check=True).stdout)
    simulated = json.loads(run_cli("simulate", "--controller", "observer", "--gains", gains, "--duration", 1,
                                   "--json", check=True).stdout)
    np.testing.assert_allclose(simulated["K"], designed["K"], rtol=1e-12)
    other = run_cli("simulate", "--params", "nxtway_gs", "--gains", gains, "--duration", 1)
    assert other.returncode == 2 and "designed for robot 'balancebug'" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1
    from twabr_drake.model.params import packaged_params_path

    faster = tmp_path / "balancebug.yaml"  # the same name, another sample time
    faster.write_text(packaged_params_path().read_text().replace("sample_time: 0.01 ", "sample_time: 0.005 "))
    refused = run_cli("simulate", "--params", faster, "--gains", gains, "--duration", 1)
    assert refused.returncode == 2 and "designed for" in refused.stderr


@pytest.mark.parametrize("section, message", [
    ("control:\n  gains: 1\n", "control: unknown key(s) ['gains']"),
    ("control:\n  poles: [-1, -2, -3]\n", "control.poles must be a list of 6 numbers"),
    ("control:\n  poles: [-1, -2, -3, -4, -5, 6]\n", "control.poles[5] = 6: every pole needs a negative real part"),
    ("control:\n  poles: [-1, -2, -3, -4, \"-5+1j\", \"-5+2j\"]\n",
     "control.poles[4] = -5+1j: complex poles come in conjugate pairs, and -5-1j is not among them"),
    ("control:\n  R: [1, 0]\n", "control.R[1] = 0: weights must be in [1e-09, 1e+09]"),
    ("control:\n  Q: [1, 1, 1, 1, 1, x]\n", "control.Q[5] = 'x' is not a number"),
    ("sensors:\n  theta_std: abc\n", "sensors.theta_std must be a number in [0, 10.0], got 'abc'"),
    ("sensors:\n  v_std: true\n", "sensors.v_std must be a number in [0, 10.0], got True"),
    ("sensors:\n  counts_per_rev: 1000\nlink:\n  counts_per_rev: 2000\n",
     "counts_per_rev is 1000 in sensors: and 2000 in link:; give it once"),
    ("control:\n  feedforward: half\n", "control.feedforward: one of ['none', 'lab'], got 'half'"),
    ("link:\n  sensor_timeout: -1\n", "link.sensor_timeout must be in (0, 10]"),
    ("sensors:\n  counts: 5\n", "sensors: unknown key(s) ['counts']"),
])
def test_robot_file_sections_are_validated(tmp_path, section, message):
    from twabr_drake.model.params import packaged_params_path

    robot = tmp_path / "robot.yaml"
    robot.write_text(packaged_params_path().read_text() + section)
    proc = run_cli("simulate", "--params", robot, "--duration", 0.1)
    assert proc.returncode == 2 and message in proc.stderr and "robot.yaml" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_the_robot_files_control_section_is_used(tmp_path):
    from twabr_drake.model.params import packaged_params_path

    robot = tmp_path / "robot.yaml"
    robot.write_text(packaged_params_path().read_text() + "control:\n  poles: [-2, -3, -4, -5, -9, -12]\n")
    from_file = json.loads(run_cli("design", "--params", robot, "--controller", "pole", "--json", check=True).stdout)
    from_flag = json.loads(run_cli("design", "--controller", "pole", "--poles", "-2,-3,-4,-5,-9,-12", "--json",
                                   check=True).stdout)
    np.testing.assert_allclose(from_file["K"], from_flag["K"], rtol=1e-12)


def disturbed_plant(params, disturbance):
    """TwabrPlant with a constant torque added to its input: the same ports."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Adder, ConstantVectorSource

    from twabr_drake.model.plant import TwabrPlant

    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("twabr", TwabrPlant(params))
    adder = builder.AddSystem(Adder(2, 2))
    d = builder.AddSystem(ConstantVectorSource(np.asarray(disturbance, dtype=float)))
    builder.Connect(d.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), plant.GetInputPort("torque"))
    builder.ExportInput(adder.get_input_port(0), "torque")
    for name in ("state", "measurement", "pose"):
        builder.ExportOutput(plant.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_initial_state = lambda context, x0: _set_state(plant, diagram, context, x0)
    return diagram


def _set_state(plant, diagram, context, x0):
    from twabr_drake.model.plant import set_initial_state

    set_initial_state(plant, context, x0)  # the root context: the plant finds its own


def test_lqi_removes_the_steady_error_of_a_torque_disturbance_and_pole_does_not(params):
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    final = {}
    for controller in ("lqi", "pole"):
        run = simulate_closed_loop(params, LoopOptions(controller), reference=(0.3, 0.0), duration=20.0,
                                   plant=disturbed_plant(params, [0.02, 0.02]))
        final[controller] = np.abs(run.metrics["final_error"][:2])
        assert not run.metrics["fell"]
    print("final |x - x_r|, |alpha - alpha_r| under 0.02 N m:", final)
    assert final["lqi"][0] < 1e-3 and final["lqi"][1] < 1e-3
    assert final["pole"][0] > 10e-3  # its steady error, about 0.23 m in the linear model


def test_a_10_percent_mass_error_leaves_no_steady_error_for_either(params):
    """Designed on the nominal robot, run on a body 10 % heavier. Every upright state
    at rest is an equilibrium that needs no torque, and the lab's N equals K C_t' here,
    so pole placement ends there too: model mismatch alone gives no steady error; a
    constant torque (the disturbance above, a slope) does."""
    import dataclasses

    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.pole import tracking_output_matrix
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    heavy = dataclasses.replace(params, M=1.1 * params.M)
    for controller, bound in (("pole", 1e-6), ("lqi", 1e-3)):
        gains = design(params, LoopOptions(controller))
        if controller == "pole":
            np.testing.assert_allclose(gains.N, gains.K @ tracking_output_matrix().T, rtol=1e-9, atol=1e-12)
        run = simulate_closed_loop(heavy, LoopOptions(controller), reference=(0.3, 0.5), duration=15.0, gains=gains)
        assert not run.metrics["fell"]
        assert np.all(np.abs(run.metrics["final_error"][:2]) < bound), (controller, run.metrics["final_error"])


def test_the_loop_is_a_block_of_a_larger_diagram(params):
    """A trajectory source of the user's drives the loop's ``reference`` input."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource, VectorLogSink
    from pydrake.trajectories import PiecewisePolynomial

    from twabr_drake.simulation.closed_loop import build_closed_loop

    loop = build_closed_loop(params, LoopOptions("observer"), reference=None)
    assert loop.diagram.GetInputPort("reference").size() == 2
    builder = DiagramBuilder()
    block = builder.AddSystem(loop.diagram)
    ramp = PiecewisePolynomial.FirstOrderHold([0.0, 4.0, 10.0], np.array([[0.0, 0.8, 0.8], [0.0, 0.0, 1.0]]))
    source = builder.AddSystem(TrajectorySource(ramp))
    builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
    sink = builder.AddSystem(VectorLogSink(6, publish_period=params.sample_time))
    builder.Connect(block.GetOutputPort("state"), sink.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(12.0)
    x = sink.FindLog(simulator.get_context()).data()
    assert abs(x[0, -1] - 0.8) < 1e-3 and abs(x[2, -1] - 1.0) < 1e-3  # followed the ramp to its end
    t = sink.FindLog(simulator.get_context()).sample_times()
    at2 = np.argmin(abs(t - 2.0))
    assert 0.2 < x[0, at2] < 0.6  # and was on the way at t = 2 s (the ramp: 0.4 m)


def test_simulate_follows_a_trajectory_file(tmp_path):
    path = tmp_path / "traj.csv"
    path.write_text("t,x_r,alpha_r\n0,0,0\n3,0.5,0\n6,0.5,1\n")
    out = json.loads(run_cli("simulate", "--controller", "observer", "--trajectory", path, "--json",
                             check=True).stdout)
    assert out["reference_mode"] == "trajectory" and out["reference"] == [0.5, 1.0]
    assert not out["fell"] and max(abs(e) for e in out["final_error"][:2]) < 1e-3
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    proc = run_cli("simulate", "--trajectory", bad)
    assert proc.returncode == 2 and "needs a header t,x_r,alpha_r" in proc.stderr


def test_a_new_controller_is_one_registry_entry(params):
    """A toy controller (zero-gain feedback through the pole-placement system) registered
    at run time: LoopOptions, the closed loop, and the CLI's choices take it."""
    import dataclasses

    from twabr_drake.cli import build_parser
    from twabr_drake.controllers.state_feedback import PolePlacementController
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    @dataclasses.dataclass(frozen=True)
    class ToySettings:
        pass

    def toy_design(model, settings, options):
        return {"K": np.zeros((2, 6)), "N": np.zeros((2, 2))}

    def toy_system(params, design, options):
        return PolePlacementController(design.K, design.N, design.Ts)

    register(ControllerSpec("toy", "does nothing", ToySettings, toy_design, toy_system))
    try:
        assert "toy" in controller_names()
        run = simulate_closed_loop(params, LoopOptions("toy"), theta0=0.01, duration=2.0)
        assert run.metrics["fell"]  # no feedback: the robot falls
        args = build_parser().parse_args(["simulate", "--controller", "toy"])
        assert args.controller == "toy"
    finally:
        unregister("toy")
    with pytest.raises(ValueError, match="controller must be one of"):
        LoopOptions("toy")


LIMITS = {"nxtway_gs": 0.379, "balancebug": 0.4}  # N m, the files' torque_limit
AUTO_STEPS = {("nxtway_gs", "pole"): (0.5, 1.5708)}  # (m, rad), else 1 m and a quarter turn
# s, else 10: the NXTway-GS's LQR settles in 5.1 s but creeps to within 1 mm only after 10 s
AUTO_DURATIONS = {("nxtway_gs", "lqr"): 20.0}


@pytest.mark.parametrize("robot", LIMITS)
@pytest.mark.parametrize("controller", ["pole", "observer", "lqr", "lqi", "mpc"])
def test_auto_design_performs_the_maneuver(tmp_path, robot, controller):
    """The issue's own check, for every controller on both robots: designed by --auto,
    simulated with the gains file (MPC keeps the torque limit itself, by saturating). The
    NXTway-GS's full-state pole placement takes a 0.5 m step: on 1 m no design keeps both the
    torque limit and the 3 dB disk-margin floor (issue 22)."""
    limit = LIMITS[robot]
    gains = tmp_path / "g.yaml"
    step = AUTO_STEPS.get((robot, controller), (1.0, 1.5708))
    duration = AUTO_DURATIONS.get((robot, controller), 10.0)
    design = shared_design("--params", robot, "--controller", controller, "--auto", "--maneuver",
                           f"{step[0]:g},{step[1]:g}", "--theta0", 0.05, "--duration", duration, output=gains)
    assert design.returncode == 0, design.stderr
    auto = json.loads(design.stdout)["auto"]
    assert auto["limited_by"]
    out = json.loads(run_cli("simulate", "--params", robot, "--gains", gains, "--controller", controller,
                             "--theta0", 0.05, "--ref-x", step[0], "--ref-alpha", step[1], "--duration",
                             duration, "--json", check=True, timeout=900).stdout)
    assert not out["fell"]
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3
    assert out["max_abs_torque"] <= limit + 1e-9
    assert controller == "mpc" or out["saturated_fraction"] == 0
    from test_readme_figures import check_auto_table_row  # the README's table row, independently (issue 24)

    check_auto_table_row(robot, controller, auto, out, gains, step)
    # the margins of what --auto wrote: analyze exits 0 (issue 29: its margin search crashed on a bit)
    analyzed = run_cli("analyze", "--params", robot, "--gains", gains, "--controller", controller, "--json")
    assert analyzed.returncode == 0, analyzed.stderr
    assert json.loads(analyzed.stdout)["delay_margin_samples"] >= 0


@pytest.mark.parametrize("controller", ["pole", "observer", "lqi", "mpc"])
def test_the_packaged_nxtway_carries_gains_designed_for_it(controller):
    out = json.loads(run_cli("simulate", "--params", "nxtway_gs", "--controller", controller, "--theta0", 0.05,
                             "--ref-x", 1, "--ref-alpha", 1.5708, "--json", check=True).stdout)
    assert not out["fell"] and out["max_abs_torque"] <= 0.379 + 1e-9
    assert controller == "mpc" or out["saturated_fraction"] == 0
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3


def test_input_errors_are_exit_2_and_other_errors_are_bugs(monkeypatch, capsys):
    import twabr_drake.cli as cli
    from twabr_drake.errors import InputError

    def bad_input(args):
        raise InputError("parameter 'M' must be in [0.001, 500] kg, got -1")

    def bug(args):
        raise ValueError("a bug deep inside")

    monkeypatch.setattr(cli, "cmd_linearize", bad_input)
    assert cli.main(["linearize"]) == 2
    assert "parameter 'M' must be" in capsys.readouterr().err
    monkeypatch.setattr(cli, "cmd_linearize", bug)
    with pytest.raises(ValueError, match="a bug deep inside"):
        cli.main(["linearize"])


def test_analyze_covers_lqi_with_its_integrator(params):
    """The loop's poles are those of the augmented plant [x; xi] under [K_x K_i],
    built here from the design's gains, and the linear step ends on the reference."""
    out = json.loads(run_cli("analyze", "--controller", "lqi", "--json", check=True).stdout)
    K_x, K_i = np.array(out["K"]), np.array(out["K_i"])
    model = linear_model(params)
    Ts = params.sample_time
    A_a = np.block([[model.A_d, np.zeros((6, 2))], [-Ts * np.eye(6)[[0, 2]], np.eye(2)]])
    B_a = np.vstack([model.B_d, np.zeros((2, 2))])
    expected = np.linalg.eigvals(A_a - B_a @ np.hstack([K_x, K_i]))
    got = np.array([complex(*p) for p in out["closed_loop_poles_z"]])
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected), atol=1e-9)
    assert out["step_info"]["linear"]["x"]["SteadyStateValue"] == pytest.approx(1.0, abs=1e-6)


def test_auto_keeps_a_files_motor_modes_as_they_are():
    """The packaged NXTway-GS file's fast poles are its open-loop motor modes (rounded):
    ``--auto`` starts from those modes, not from a near-double pole beside each."""
    from twabr_drake.analysis.linearize import linearize
    from twabr_drake import load_robot
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.controllers.pole.tuning import pole_base

    robot = load_robot("nxtway_gs")
    A, _ = linearize(robot.design_params, "upright", "lab")
    motor = sorted(e.real for e in np.linalg.eigvals(A) if e.real < -50)  # -254.9, -95.6 1/s
    base = pole_base(robot.design_params, loop_options(robot.control, "observer")).settings
    np.testing.assert_allclose(sorted(np.real(base.poles))[:2], motor, rtol=1e-12)
    np.testing.assert_allclose(sorted(np.real(base.poles))[2:], sorted(robot.control.poles)[2:], rtol=1e-12)


def test_design_takes_complex_poles_from_flags_and_files(tmp_path):
    requested = np.array([-2, -3, -4 + 2j, -4 - 2j, -10, -14])
    out = json.loads(run_cli("design", "--controller", "pole", "--poles=-2,-3,-4+2j,-4-2j,-10,-14", "--json",
                             "--output", tmp_path / "g.yaml", check=True).stdout)
    got = np.array([complex(*p) for p in out["poles_s"]])
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(requested), rtol=1e-6)
    again = json.loads(run_cli("design", "--controller", "pole", "--gains", tmp_path / "g.yaml", "--json",
                               check=True).stdout)
    np.testing.assert_allclose(again["K"], out["K"], rtol=1e-10)


@pytest.mark.parametrize("flags, message", [
    (("--controller", "lqr", "--Q=0,0,0,0,0,0"), "LQR weights: the mode at z = 1+0j (of x) does not decay"),
    (("--controller", "mpc", "--Q=1,1,0,1,1,1"), "the mode at z = 1+0j (of alpha) does not decay"),
    (("--controller", "lqi", "--Q=1e9,1e9,1e9,1e9,1e9,1e9", "--R=1e-9,1e-9"), "LQI weights: the Riccati solution"),
    (("--controller", "lqr", "--R=1e-20,1"), "--R[0] = 1e-20: weights must be in [1e-09, 1e+09]"),
])
def test_weights_the_riccati_equation_cannot_take_are_input_errors(flags, message):
    proc = run_cli("design", *flags)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_gains_name_what_they_were_designed_for(tmp_path):
    """A gains file runs its own controller by default, and is refused for another
    rotor convention or sample time with that named; so is a pasted control: section."""
    from twabr_drake.model.params import packaged_params_path

    gains = tmp_path / "g.yaml"
    run_cli("design", "--controller", "lqi", "--rotor", "relative", "--output", gains, check=True)
    out = json.loads(run_cli("simulate", "--gains", gains, "--rotor", "relative", "--duration", 1, "--json",
                             check=True).stdout)
    assert out["controller"] == "lqi"  # not simulate's default, pole
    other = run_cli("simulate", "--gains", gains, "--controller", "pole", "--rotor", "relative", "--duration", 1)
    assert other.returncode == 0 and "designed for --controller lqi; running pole" in other.stderr
    lab = run_cli("simulate", "--gains", gains, "--duration", 1)
    assert lab.returncode == 2 and "designed with --rotor relative, not lab" in lab.stderr
    faster = tmp_path / "balancebug.yaml"
    faster.write_text(packaged_params_path().read_text().replace("sample_time: 0.01 ", "sample_time: 0.005 "))
    refused = run_cli("simulate", "--params", faster, "--gains", gains, "--rotor", "relative", "--duration", 1)
    assert refused.returncode == 2 and "designed for sample time 0.01 s, not 0.005 s" in refused.stderr
    pasted = tmp_path / "pasted.yaml"
    pasted.write_text(faster.read_text() + "\n".join(gains.read_text().splitlines()[1:]) + "\n")
    refused = run_cli("simulate", "--params", pasted, "--rotor", "relative", "--duration", 1)
    assert refused.returncode == 2 and "designed for sample time 0.01 s" in refused.stderr, refused.stderr


def test_design_output_never_replaces_a_robot_file(tmp_path):
    from twabr_drake.model.params import packaged_params_path

    robot = tmp_path / "mine.yaml"
    robot.write_text(packaged_params_path().read_text())
    before = robot.read_bytes()
    proc = run_cli("design", "--params", robot, "--output", robot)
    assert proc.returncode == 2 and "is the robot file of --params" in proc.stderr and robot.read_bytes() == before
    other = run_cli("design", "--output", robot)
    assert other.returncode == 2 and "is not a gains file" in other.stderr and robot.read_bytes() == before
    gains = tmp_path / "g.yaml"
    for _ in range(2):  # a gains file may be replaced
        run_cli("design", "--output", gains, check=True)


@pytest.mark.parametrize("args, message", [
    (("design", "--maneuver", "1,0"), "--maneuver is the step --auto tunes for"),
    (("simulate", "--trajectory", "t.csv", "--ref-x", 1), "--trajectory gives the reference"),
])
def test_flags_that_would_be_ignored_are_refused(args, message):
    proc = run_cli(*args)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_a_failed_auto_says_why_in_one_short_line():
    proc = run_cli("design", "--controller", "lqr", "--auto", "--maneuver", "50,0")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "peak torque" in proc.stderr and re.search(r"none of \d+ lqr candidates", proc.stderr)
    assert len(proc.stderr) < 450
    assert "Try a smaller step" in proc.stderr  # what to do about it (issue 22)


@pytest.mark.parametrize("options", [
    dict(controller="lqi", feedforward="lab", Q_i=np.diag([30.0, 20.0])),
    dict(controller="mpc", mpc={"horizon": 40, "v_max": 0.8, "Q": np.diag([1.0, 2, 3, 4, 5, 6])}),
    dict(controller="lqr", use_observer=True, observer_poles=(-30, -32, -34, -36, -38, -40)),
])
def test_the_control_section_reproduces_the_design(params, options):
    """What design --output and robustness failure files write: read back, the same
    loop (an LQI with feedforward lab, an MPC's own settings, an observed LQR)."""
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.options import control_section
    from twabr_drake.controllers.settings import ControlSettings

    original = LoopOptions(**options)
    back = loop_options(ControlSettings.from_dict(control_section(original)), original.controller,
                        use_observer=original.use_observer)
    a, b = design(params, original), design(params, back)
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(a.N, b.N)
    assert (a.L is None) == (b.L is None) and (a.L is None or np.array_equal(a.L, b.L))
    assert getattr(back.settings, "feedforward", None) == getattr(original.settings, "feedforward", None)
    assert {k: getattr(back.settings, k) for k in ("horizon", "v_max") if k in options.get("mpc", {})} == \
        {k: getattr(original.settings, k) for k in ("horizon", "v_max") if k in options.get("mpc", {})}
