"""The generated C chain (issue 18): dependency-free C99, the same frames as the
emulator's, the host's Python chain reproduced frame for frame, and in the
closed loop (software in the loop) for every controller on both robots.

Why two loops stay on one trajectory: both apply their torque commands as the
robot does, rounded to the float32 of a TORQUE frame (``TorqueFrameValues``), so
commands that differ in the last bits of a double (numpy's BLAS sums a matrix
product in another order than the C) give the same plant motion and the same
quantized frames. The SIL loop then equals the Python loop for the whole run.

Where they part: a chain whose controller-observer pair is unstable on its own
(spectral radius rho > 1: NXTway-GS lqr and lqi, BalanceBug lqi), fed the same
frames, grows its own last-bit differences by rho per sample (no loop closes
around the difference between two implementations); once the torques differ by
a float32 step the plants part, and a quantization step later the frames. Such a
pair is compared to 1e-9 N m while rho^k stays below REPLAY_GROWTH, and then by
its settling time (to 1 %) and the size of its torque difference.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from twabr_drake.codegen.frames import FrameSettings, sensor_values

MANEUVER = (1.0, math.pi / 2)
# s, per robot: every controller settles by 6.2 s on the BalanceBug, by 8 s on the NXTway-GS (whose steps are
# shaped on the robot: ramps of 3.6 to 3.7 s)
DURATION = {"balancebug": 7.0, "nxtway_gs": 10.0}
THETA0 = 0.02  # rad, held at rest before arming, as the emulator's default
LINEAR = ("pole", "observer", "lqr", "lqi")
ROBOTS = ("balancebug", "nxtway_gs")
# (robot, controller): every controller on both robots (the NXTway-GS's MPC with its file's N = 100)
CASES = [(r, c) for r in ROBOTS for c in LINEAR + ("mpc",)]
CONTROLLERS = LINEAR + ("mpc",)
# Torque agreement with the Python loop: 1e-9 N m (MPC, whose Python QP is DAQP's to 1e-9: 1e-6)
AGREE = {"mpc": 1e-6}
SINGLE_TORQUE = 1e-3  # N m: loops apart (single precision, an unstable chain) agree to this, or to one count's step


def _setup(robot_name, controller):
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.hardware.run import run_options
    from twabr_drake.controllers.control_section import load_robot
    from twabr_drake.simulation.closed_loop import design
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot = load_robot(robot_name)
    options = run_options(controller, robot.params, loop_options(robot.control, controller), lockstep=True)
    d = design(robot.params, options)
    plan = plan_loop_reference(robot.params, options, MANEUVER, shape=True, gains=d, on_robot=True)
    return robot, options, d, rates_of(plan)


_PYTHON_RUNS = {}
_LIBRARIES = {}


def python_run(robot_name, controller):
    """The Python host chain in the loop (shared by the tests of one module run)."""
    key = (robot_name, controller)
    if key not in _PYTHON_RUNS:
        from twabr_drake.codegen.sil import run_python_loop

        robot, options, d, rates = _setup(robot_name, controller)
        frames = FrameSettings(counts_per_rev=robot.sensors.counts_per_rev)
        _PYTHON_RUNS[key] = run_python_loop(robot.params, options, d, MANEUVER, rates, DURATION[robot_name], THETA0, frames,
                                            robot.link)
    return _PYTHON_RUNS[key]


def library(robot_name, controller, precision):
    """A fresh ChainLibrary of the generated chain (compiled once: the cache is keyed by the source hash)."""
    from twabr_drake.codegen.chain import emit
    from twabr_drake.codegen.sil import ChainLibrary, compile_library

    key = (robot_name, controller, precision)
    if key not in _LIBRARIES:
        robot, options, d, rates = _setup(robot_name, controller)
        _LIBRARIES[key] = compile_library(emit(d, robot.params, options, precision, rates, robot.link, robot_name))
    return ChainLibrary(_LIBRARIES[key], precision)


# ---------------------------------------------------------------- the C itself

@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("precision", ["double", "single"])
def test_generated_c_is_dependency_free_c99(controller, precision):
    from twabr_drake.codegen.chain import emit

    robot, options, d, rates = _setup("balancebug", controller)
    files = emit(d, robot.params, options, precision, rates, robot.link, "balancebug")
    assert set(files) == {"twabr_controller.h", "twabr_controller.c"}
    text = "\n".join(files.values())
    assert set(re.findall(r"#include\s*<([^>]+)>", text)) == {"stdint.h", "math.h"}
    assert not re.search(r"\b(malloc|calloc|realloc|free|alloca|printf)\s*\(", text)
    header = files["twabr_controller.h"]
    assert f"#define TWABR_TS {robot.params.sample_time!r}" in header
    from twabr_drake.model.robot_file import fingerprint

    assert f'#define TWABR_FINGERPRINT "{fingerprint(robot.params)}"' in header
    assert f"typedef {'float' if precision == 'single' else 'double'} twabr_real;" in header
    # no function calls itself (no recursion): each body checked for its own name
    source = files["twabr_controller.c"]
    for name, body in re.findall(r"\n(?:static )?(?:void|int|uint32_t|twabr_real|const twabr_real \*) (\w+)\([^)]*\)\s*\{(.*?)\n\}",
                                 source, re.S):
        assert not re.search(rf"\b{name}\s*\(", body), name
    library("balancebug", controller, precision)  # compiles with -std=c99 -pedantic -Wall -Wextra -Werror


def test_sensor_values_are_the_emulators():
    """sensor_values() against RobotEmulator.sensor_frame on the same state, history and noise."""
    from twabr_drake.hardware import protocol
    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator
    from twabr_drake.model.params import load_params
    from twabr_drake.model.plant import set_initial_state

    params = load_params()
    settings = EmulatorSettings()
    noise = np.array([0.3, -1.2, 0.7, 2.1, -0.4, 1.5])

    class FixedNoise:
        def normal(self, size):
            return noise.copy()

        def random(self):
            return 1.0

    emulator = RobotEmulator(params, settings)
    state = np.array([0.31, 0.42, -0.7, 1.3, 0.05, -0.8])
    set_initial_state(emulator.plant, emulator.context, state)
    emulator.rng = FixedNoise()
    emulator.ever_armed = emulator.armed = True
    emulator._prev_v, emulator._span, emulator.t = 0.39, 0.005, 12.345678
    decoded = protocol.FrameDecoder().feed(emulator.sensor_frame())[0].payload[:10]
    frames = FrameSettings(settings.counts_per_rev, settings.accel_noise, settings.gyro_noise, settings.gyro_bias)
    ours = sensor_values(state, 0.39, 0.005, True, 12.345678, params, frames, noise)
    np.testing.assert_array_equal(ours, np.array(decoded))


# ---------------------------------------------------------------- frame for frame

def chain_growth(d, observed):
    """Spectral radius of the chain's own dynamics with its measurement held: the
    controller-observer pair xi(k+1) = (A_d - B_d K - L C_d) xi(k) (with LQI's
    integrator, [[A_d - B_d K_x - L C_d, -B_d K_i], [-Ts C_t, I]]); 0 for state feedback
    on the sensed state. A replay's rounding differences grow by this factor per sample."""
    if not observed:
        return 0.0
    C_d, C_t = np.eye(6)[[0, 2, 4]], np.eye(6)[[0, 2]]
    F = d.A_d - d.B_d @ d.K - d.L @ C_d
    if d.K_i is not None:
        F = np.block([[F, -d.B_d @ d.K_i], [-d.Ts * C_t, np.eye(2)]])
    return float(np.max(np.abs(np.linalg.eigvals(F))))


# A replay is compared while the growth of its rounding differences stays below these factors.
REPLAY_GROWTH = {"double": 1e5, "single": 1e2}
REPLAY_TIME = 2.0  # s, at most


@pytest.mark.parametrize("robot_name,controller", CASES)
def test_chain_equals_the_python_host_chain_frame_for_frame(robot_name, controller):
    """The Python loop's frames (calibration, then one per sample) into the C chain:
    the same torque at every sample, to 1e-9 N m in double (1e-3 in single), over
    2 s or, for a controller-observer pair that is unstable on its own (NXTway-GS lqr
    and lqi: 14.6 and 17.1 1/s), while its growth stays below REPLAY_GROWTH (in the
    loop the plant closes it: test_sil_loop_*)."""
    robot, options, d, rates = _setup(robot_name, controller)
    run = python_run(robot_name, controller)
    rho = chain_growth(d, options.observed)
    for precision, tolerance in (("double", AGREE.get(controller, 1e-9)), ("single", 1e-3)):
        n = int(round(REPLAY_TIME / d.Ts))
        if rho > 1:
            n = min(n, int(math.log(REPLAY_GROWTH[precision]) / math.log(rho)))
        lib = library(robot_name, controller, precision)
        lib.start(run.calibration, MANEUVER)
        torques = np.array([lib.step(frame) for frame in run.frame.T[:n]]).T
        # the loop's log at t_(k+1) holds the torque computed from the frame of t_k
        error = np.max(np.abs(torques - run.torque[:, 1:n + 1]))
        print(f"{robot_name} {controller} {precision}: frame-for-frame max |dT| {error:.3g} N m over {n} frames "
              f"({n * d.Ts:.2f} s; chain growth {rho:.4f} per sample)")
        assert error <= tolerance


def test_chain_estimate_is_the_hosts_sensed_state():
    """pole acts on the sensed state: the C's estimate is HostSensing's (the driver's) state."""
    from twabr_drake.codegen.frames import HostSensing, calibrate
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    run = python_run("balancebug", "pole")
    robot, options, d, rates = _setup("balancebug", "pole")
    lib = library("balancebug", "pole", "double")
    lib.start(run.calibration, MANEUVER)
    sensing = HostSensing(robot.params, robot.link, calibrate(run.calibration), d.Ts)
    context = sensing.CreateDefaultContext()
    worst = 0.0
    for frame in run.frame.T[:300]:
        sensing.GetInputPort("frame").FixValue(context, frame)
        expected = sensing.GetOutputPort("state").Eval(context)
        lib.step(frame)
        worst = max(worst, float(np.max(np.abs(lib.estimate() - expected))))
        state = context.get_mutable_discrete_state()
        sensing._update(context, state)
    assert worst <= 1e-12
    del DiagramBuilder, ConstantVectorSource


# ---------------------------------------------------------------- software in the loop

@pytest.mark.parametrize("robot_name,controller", CASES)
def test_sil_loop_double_equals_the_python_loop(robot_name, controller):
    from twabr_drake.codegen.sil import run_sil_loop

    robot, options, d, rates = _setup(robot_name, controller)
    py = python_run(robot_name, controller)
    sil = run_sil_loop(robot.params, library(robot_name, controller, "double"), MANEUVER, DURATION[robot_name], THETA0,
                       FrameSettings(counts_per_rev=robot.sensors.counts_per_rev), options.rotor)
    n = min(py.t.size, sil.t.size)
    assert py.t.size == sil.t.size
    differs = np.flatnonzero(np.any(sil.frame[:, :n] != py.frame[:, :n], axis=0))
    first = differs[0] if differs.size else n
    rho = chain_growth(d, options.observed)
    if rho <= 1:  # a stable chain: the same frames and torques for the whole run
        assert first == n
    # an unstable chain: compared while its own growth stays below REPLAY_GROWTH, and until the frames part
    horizon = min(first, int(math.log(REPLAY_GROWTH["double"]) / math.log(rho)) if rho > 1 else n)
    before = np.max(np.abs(sil.torque[:, :horizon] - py.torque[:, :horizon]))
    after = np.max(np.abs(sil.torque[:, :n] - py.torque[:, :n]))
    print(f"{robot_name} {controller}: equal frames until t = {py.t[min(first, n - 1)]:.3f} s; max |dT| {before:.3g} "
          f"N m until t = {horizon * d.Ts:.3f} s, {after:.3g} N m over the run; settling "
          f"{py.metrics['settling_time']} / {sil.metrics['settling_time']} s, fell {py.metrics['fell']} / "
          f"{sil.metrics['fell']}")
    assert before <= AGREE.get(controller, 1e-9)
    assert horizon * d.Ts >= 0.5  # the quantization hides last bits for half a second at least
    _same_outcome(py, sil, n, robot, d, options.observed)


def count_torque(d, params, counts_per_rev, observed):
    """N m: the largest torque step one encoder count on one wheel makes, through the
    gains in one sample (a closed form of the design): on the sensed state
    (x, v, alpha, alpha_dot by differences over Ts) K delta; on the estimate, the
    observer's correction L delta_y then K."""
    beta = 2 * math.pi / counts_per_rev  # rad, one count
    dx, dalpha = params.r * beta / 2, params.r * beta / (2 * params.b)  # odometry's x and alpha per count
    K = d.K if d.K_i is None else d.K[:, :6]
    if observed:
        return float(np.max(np.abs(K @ d.L @ np.array([dx, dalpha, 0.0]))))
    return float(np.max(np.abs(K @ np.array([dx, dx / d.Ts, dalpha, dalpha / d.Ts, 0.0, 0.0]))))


def _same_outcome(py, sil, n, robot, d, observed):
    """The same outcome once the trajectories parted: neither falls, the same settling
    time to 1 %, and torques apart by at most 1e-3 N m plus what the frames' encoder
    difference explains: c counts apart on a wheel move x by c counts and v by up to 2 c
    counts per Ts, so at most 2 c :func:`count_torque` on each of the two wheels."""
    assert py.metrics["fell"] == sil.metrics["fell"]
    assert not py.metrics["fell"]
    apart = int(np.max(np.abs(sil.frame[1:3, :n] - py.frame[1:3, :n])))  # counts
    step = count_torque(d, robot.params, robot.sensors.counts_per_rev, observed)
    bound = SINGLE_TORQUE + 2 * 2 * apart * step
    print(f"  frames apart by up to {apart} counts (one: {step:.3g} N m): torque bound {bound:.3g} N m")
    assert np.max(np.abs(sil.torque[:, :n] - py.torque[:, :n])) <= bound
    a, b = py.metrics["settling_time"], sil.metrics["settling_time"]
    assert a is not None and b is not None and abs(a - b) <= 0.01 * a


@pytest.mark.parametrize("robot_name,controller", CASES)
def test_sil_loop_single_precision_settles_as_the_python_loop(robot_name, controller):
    from twabr_drake.codegen.sil import run_sil_loop

    robot, options, d, rates = _setup(robot_name, controller)
    py = python_run(robot_name, controller)
    sil = run_sil_loop(robot.params, library(robot_name, controller, "single"), MANEUVER, DURATION[robot_name], THETA0,
                       FrameSettings(counts_per_rev=robot.sensors.counts_per_rev), options.rotor)
    n = min(py.t.size, sil.t.size)
    print(f"{robot_name} {controller} single: max |dT| {np.max(np.abs(sil.torque[:, :n] - py.torque[:, :n])):.3g} "
          f"N m (one count: {count_torque(d, robot.params, robot.sensors.counts_per_rev, options.observed):.3g}); settling {py.metrics['settling_time']} / {sil.metrics['settling_time']} s")
    _same_outcome(py, sil, n, robot, d, options.observed)


# ---------------------------------------------------------------- on the emulated Cortex-M4F

@pytest.mark.parametrize("controller", CONTROLLERS)
def test_cortex_m4_torques_equal_the_host_build(controller, tmp_path):
    """The generated chain built for a Cortex-M4F (QEMU mps2-an386, H1's runner) over 1.5 s of
    the BalanceBug maneuver's recorded frames: the torques of the host build (x86-64, glibc) to
    1e-6 N m in double and 1e-4 in single (newlib's and glibc's atan2 may differ in the last bit)."""
    from twabr_drake.codegen.chain import emit
    from twabr_drake.hardware import mcu

    missing = mcu.toolchain_missing()
    if missing:
        pytest.skip(missing)
    robot, options, d, rates = _setup("balancebug", controller)
    run = python_run("balancebug", controller)
    frames = run.frame.T[:150]
    for precision, tolerance in (("double", 1e-6), ("single", 1e-4)):
        out = tmp_path / precision
        out.mkdir()
        for name, text in emit(d, robot.params, options, precision, rates, robot.link, "balancebug").items():
            (out / name).write_text(text)
        table = [tuple(int(v) for v in f) for f in [*run.calibration, *frames]]
        result = mcu.run_on_mcu(out, table, calibration=len(run.calibration), reference=MANEUVER)
        lib = library("balancebug", controller, precision)
        lib.start(run.calibration, MANEUVER)
        host = np.array([lib.step(f) for f in frames])
        error = np.max(np.abs(result.torque - host))
        print(f"{controller} {precision}: Cortex-M4F vs host max |dT| {error:.3g} N m; "
              f"{int(np.median(result.instructions))} instructions per step (median), {result.flash_bytes} B flash")
        assert result.precision == precision and result.torque.shape == host.shape
        assert error <= tolerance


def test_codegen_command_writes_the_files_and_reports_them(tmp_path, capsys):
    import argparse
    import json

    from twabr_drake.codegen.command import run_codegen

    args = argparse.Namespace(params="nxtway_gs", gains=None, poles=None, observer_poles=None, Q=None, R=None,
                              feedforward=None, rotor="lab", controller="lqi", controller_default="observer",
                              controller_hardware=True, output=str(tmp_path / "out"), precision="single", json=True,
                              ref_x=1.0, ref_alpha=1.5708, shape_reference=True, horizon=None)
    assert run_codegen(args, lambda obj: print(json.dumps(obj))) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"files", "controller", "precision", "Ts", "flash_bytes", "ram_bytes"}
    assert report["controller"] == "lqi" and report["precision"] == "single" and report["Ts"] == 0.004
    assert sorted(report["files"]) == sorted(str(tmp_path / "out" / n) for n in
                                             ("twabr_controller.h", "twabr_controller.c"))
    assert "#define TWABR_TS 0.004" in (tmp_path / "out" / "twabr_controller.h").read_text()
    import shutil

    if shutil.which("arm-none-eabi-size"):
        assert 0 < report["flash_bytes"] < 16 * 1024 and 0 < report["ram_bytes"] < 1024
    else:
        assert report["flash_bytes"] is None and report["ram_bytes"] is None


def test_cli_codegen_and_simulate_codegen(tmp_path):
    """``twabr codegen --json`` writes the files; ``twabr simulate --codegen`` runs them in the loop."""
    import json

    from conftest import run_cli

    out = json.loads(run_cli("codegen", "--params", "nxtway_gs", "--controller", "observer", "--output",
                             tmp_path / "c", "--precision", "single", "--json", check=True).stdout)
    assert out["controller"] == "observer" and out["Ts"] == 0.004 and len(out["files"]) == 2
    assert (tmp_path / "c" / "twabr_controller.c").exists()
    sim = json.loads(run_cli("simulate", "--controller", "lqi", "--codegen", "single", "--ref-x", 1, "--ref-alpha",
                             1.5708, "--theta0", 0.02, "--duration", 7, "--json", check=True).stdout)
    assert sim["codegen"] is True and sim["codegen_precision"] == "single" and not sim["fell"]
    assert abs(sim["settling_time"] - python_run("balancebug", "lqi").metrics["settling_time"]) <= 0.05
    refused = run_cli("simulate", "--codegen", "--noise")
    assert refused.returncode == 2 and "--noise does not apply with --codegen" in refused.stderr


def test_a_step_near_the_torque_limit_falls_on_the_robot_chain_and_is_shaped_there():
    """Why ``twabr run`` plans with ON_ROBOT_TORQUE_MARGIN: the NXTway-GS's observer step
    (nominal peak 0.988 of the torque limit) and its MPC step (saturating; MPC keeps the
    limit itself) balance in simulation but fall on the robot's chain, whose tilt comes
    from the complementary filter; planned for the robot, both are shaped and balance
    (test_sil_loop_*)."""
    from twabr_drake.codegen.sil import run_python_loop
    from twabr_drake.simulation.reference_plan import ON_ROBOT_TORQUE_MARGIN, plan_loop_reference

    for controller in ("observer", "mpc"):
        robot, options, d, rates = _setup("nxtway_gs", controller)
        simulated = plan_loop_reference(robot.params, options, MANEUVER, shape=True, gains=d)
        on_robot = plan_loop_reference(robot.params, options, MANEUVER, shape=True, gains=d, on_robot=True)
        assert (simulated.mode, on_robot.mode) == ("step", "shaped")
        assert on_robot.peaks.torque > ON_ROBOT_TORQUE_MARGIN * robot.params.torque_limit
        assert f"{ON_ROBOT_TORQUE_MARGIN:g} of the torque limit" in on_robot.describe()
        frames = FrameSettings(counts_per_rev=robot.sensors.counts_per_rev)
        step = run_python_loop(robot.params, options, d, MANEUVER, None, 2.0, THETA0, frames, robot.link)
        assert step.metrics["fell"]
        assert not python_run("nxtway_gs", controller).metrics["fell"]
