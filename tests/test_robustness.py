"""twabr robustness: statistics against independent references, identical rows on every executor,
failure files that replay, the region of attraction against direct simulations."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, run_cli, wait_for_dask_workers

from twabr_drake.model.plant import THETA
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.simulation.metrics import step_metrics
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.roa import RECOVERY_HOLD, RECOVERY_TIME, recovered, tilt_range

DASK_PORTS = range(7400, 7500)  # the ports this project's tests may use
# A study with failures: 50 % model error, noise and delay.
STUDY = ("--controller", "observer", "--samples", "10", "--uncertainty", "0.5", "--noise", "--delay",
         "--seed", "1", "--duration", "6")


@pytest.mark.parametrize("k,n", [(0, 10), (7, 10), (10, 10), (181, 200), (1, 3)])
def test_wilson_interval_matches_scipy(k, n):
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert rb.wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_drivers_closed_form():
    # Failure iff x > 5 for x = 1..10: Spearman rho = 5 / sqrt(33) (ranks 1..10 against tied ranks 3 and 8);
    # y is unrelated (a fixed permutation), theta0 is constant and left out.
    y = [3, 9, 1, 7, 5, 10, 2, 8, 4, 6]
    rows = [{"x": float(i), "y": float(y[i - 1]), "theta0": 0.1, "success": i <= 5, "max_abs_theta": 0.1}
            for i in range(1, 11)]
    target, ranked = rb.drivers(rows, ["y", "x"])
    assert target == "failure" and [d["parameter"] for d in ranked] == ["x", "y"]
    assert ranked[0]["spearman_rho"] == pytest.approx(5 / np.sqrt(33), abs=1e-12)


def test_samples_do_not_depend_on_how_many():
    spec = rb.uniform_spec(0.2)
    few, many = rb.make_tasks(spec, 3, 5), rb.make_tasks(spec, 50, 5)
    assert few == many[:3]
    factors = np.array([[t["factors"][k] for k in rb.UNCERTAIN_PARAMS] for t in many])
    assert factors.min() >= 0.8 and factors.max() <= 1.2 and "g" not in spec.factors


def test_spec_file_draws_what_it_names(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text("parameters:\n  M: {uniform: [0.9, 1.1]}\n  l: {normal: [1.0, 0.1]}\ntheta0: [0.05, 0.05]\n")
    spec = rb.load_spec(path)
    tasks = rb.make_tasks(spec, 400, 2)
    assert all(set(t["factors"]) == {"M", "l"} and t["theta0"] == 0.05 for t in tasks)
    l_factor = np.array([t["factors"]["l"] for t in tasks])
    assert l_factor.min() >= 0.7 and l_factor.max() <= 1.3  # clipped to mean +- 3 std
    assert abs(np.mean(l_factor) - 1.0) < 4 * 0.1 / np.sqrt(400) and abs(np.std(l_factor) - 0.1) < 0.015
    assert rb.load_spec(path, theta0=(-0.2, 0.1)).theta0 == (-0.2, 0.1)  # --theta0 overrides the file


def test_spec_file_errors_name_the_value(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("parameters:\n  M: {uniform: [1.2, 0.8]}\n")
    with pytest.raises(ValueError, match=r"parameter 'M': uniform factor needs 0 < low <= high, got \[1.2, 0.8\]"):
        rb.load_spec(bad)
    bad.write_text("parameters:\n  Q: {normal: [1.0, 0.1]}\n")
    with pytest.raises(ValueError, match=r"cannot vary \['Q'\]"):
        rb.load_spec(bad)
    proc = run_cli("robustness", "--theta0", "0.2,0.1")
    assert proc.returncode == 2 and "--theta0 needs" in proc.stderr and "'0.2,0.1'" in proc.stderr


def test_no_model_error_no_noise_all_succeed(tmp_path):
    proc = run_cli("robustness", "--controller", "lqr", "--samples", "6", "--uncertainty", "0", "--json",
                   "--duration", "6", "--plot", tmp_path / "study.png", check=True)
    out = json.loads(proc.stdout)
    for key in ("samples", "successes", "success_rate", "success_rate_ci95", "failures", "worst", "drivers",
                "wall_time_s"):
        assert key in out
    assert out["samples"] == 6 and out["success_rate"] == 1.0 and out["failures"] == 0
    assert out["success_rate_ci95"][1] == 1.0 and 0.5 < out["success_rate_ci95"][0] < 1.0
    assert "samples" in proc.stderr and "6/6" in proc.stderr  # the progress bar
    assert (tmp_path / "study.png").stat().st_size > 20000


def _free_port():
    for port in DASK_PORTS:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) != 0:
                return port
    raise RuntimeError("no free port in 7400-7499")


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A local Dask cluster: a `dask scheduler` and a `dask worker` process (2 processes, 1 thread each)."""
    dask = str(Path(sys.executable).parent / "dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    # Scratch files in pytest's directory; each process in its own process group, so the
    # teardown ends the worker processes the nanny forked too.
    env = dict(os.environ, DASK_TEMPORARY_DIRECTORY=str(tmp_path_factory.mktemp("dask")))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env, "start_new_session": True}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              **quiet)]
    try:
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                                      cwd=REPO, **quiet))
        wait_for_dask_workers(address, 2, env)
        yield address
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)  # the group of a process this fixture started
            proc.wait(timeout=20)


@pytest.fixture(scope="module")
def study_runs(tmp_path_factory, dask_cluster):
    """The same study with 1 worker, 2 workers and the Dask cluster."""
    out = {}
    for name, extra in (("one", ["--workers", "1"]), ("two", ["--workers", "2"]),
                        ("dask", ["--scheduler", dask_cluster])):
        directory = tmp_path_factory.mktemp(name)
        proc = run_cli("robustness", *STUDY, *extra, "--output", directory, "--json", check=True)
        out[name] = (directory, json.loads(proc.stdout))
    return out


def test_same_rows_on_one_worker_two_workers_and_dask(study_runs):
    tables = {name: (d / "samples.csv").read_text() for name, (d, _) in study_runs.items()}
    assert tables["one"] == tables["two"] == tables["dask"]
    rows = list(csv.DictReader(tables["one"].splitlines()))
    assert [int(r["index"]) for r in rows] == list(range(10))
    summary = study_runs["one"][1]
    assert 0 < summary["failures"] < 10  # the study has both outcomes
    assert {r["index"] for r in rows if r["success"] == "False"} == {str(i) for i in summary["failed_indices"]}


def test_failure_files_replay_the_failure(study_runs):
    from twabr_drake.model.params import load_params
    from twabr_drake.model.sensors import SensorNoise
    from twabr_drake.simulation.closed_loop import design

    directory, summary = study_runs["one"]
    rows = {int(r["index"]): r for r in csv.DictReader((directory / "samples.csv").open())}
    index = summary["failed_indices"][0]
    path = directory / f"fail_{index:04d}.yaml"
    assert f"noise seed {rows[index]['seed']}" in path.read_text()
    # The Python diagram, the robot file, the nominal gains: the same run as the study's C++ loop.
    nominal = load_params()
    options = LoopOptions(controller="observer", noise=SensorNoise(), delay=True, seed=int(rows[index]["seed"]))
    result = simulate_closed_loop(load_params(path), options, float(rows[index]["theta0"]), duration=6.0,
                                  gains=design(nominal, options))
    assert (result.metrics["fell"] or result.metrics["settling_time"] is None)
    assert str(result.metrics["fell"]) == rows[index]["fell"]
    if not result.metrics["fell"]:
        assert result.metrics["max_abs_theta"] == pytest.approx(float(rows[index]["max_abs_theta"]), abs=1e-6)


def test_a_failure_file_replays_from_the_command_line(study_runs):
    """The command in a failure file's header: the same run, the study's figures."""
    import json
    import shlex

    from conftest import run_cli

    directory, summary = study_runs["one"]
    rows = {int(r["index"]): r for r in csv.DictReader((directory / "samples.csv").open())}
    index = summary["failed_indices"][0]
    path = directory / f"fail_{index:04d}.yaml"
    command = next(line for line in path.read_text().splitlines() if line.startswith("# replay: "))
    args = shlex.split(command.removeprefix("# replay: "))[2:]  # after "twabr simulate"
    proc = run_cli("simulate", *args, "--json")
    out = json.loads(proc.stdout)
    # a failed sample replays as a failure: exit 4 if it fell, 5 if it did not settle
    assert proc.returncode == (4 if rows[index]["fell"] == "True" else 5), proc.stderr
    assert out["designed_on"] == "nominal"
    assert str(out["fell"]) == rows[index]["fell"]
    assert out["max_abs_theta"] == pytest.approx(float(rows[index]["max_abs_theta"]), abs=1e-6)


def test_roa_bound_against_direct_simulations(params):
    # Bisection on the C++ loop; the bound checked on the Python diagram just inside and just outside.
    tolerance = 2e-3
    config = rb.make_config(params, LoopOptions(controller="pole"))
    lo, hi = tilt_range(lambda th: rb.recovers(config, params, 0, th), tolerance)
    assert 0.2 < hi < 1.5 and lo == pytest.approx(-hi, abs=tolerance)  # the model is symmetric in theta

    def python_recovers(theta0):  # from the logs: never past pi/2, |theta| < 0.01 rad over the last 5 s of 15 s
        run = simulate_closed_loop(params, LoopOptions(controller="pole"), theta0, duration=RECOVERY_TIME)
        theta = run.logs["state"][THETA]
        last = run.t >= RECOVERY_TIME - RECOVERY_HOLD - 1e-9
        return (not run.metrics["fell"] and run.t[-1] >= RECOVERY_TIME - 1e-9 and np.all(np.abs(theta) < np.pi / 2)
                and bool(np.all(np.abs(theta[last]) < 0.01)))

    assert python_recovers(hi - 1e-4)
    assert not python_recovers(hi + tolerance + 1e-4)


def _metrics(theta, Ts=0.01):
    """step_metrics of a zero-reference run whose tilt is theta(t) on t = 0, Ts, .., 15 s."""
    t = np.arange(0.0, RECOVERY_TIME + Ts / 2, Ts)
    th = theta(t)
    fell = np.abs(th) > np.pi / 2
    if fell.any():  # a run stops at its first sample past the fall angle
        t, th = t[:np.argmax(fell) + 1], th[:np.argmax(fell) + 1]
    state = np.zeros((6, t.size))
    state[THETA] = th
    return step_metrics(t, state, np.zeros((2, t.size)), np.zeros((2, t.size)), np.zeros(2), np.zeros(6), 0.4)


def test_recovery_is_settled_upright_at_the_end_not_a_snapshot():
    """studies/roa.recovered: never past pi/2 in 15 s and |theta| < 0.01 rad over the last 5 s.
    Cases by hand: a decaying tilt recovers; a robot upright at 6 s that falls at about 9 s
    (the old criterion, |theta| < 0.01 rad at 6 s, passed it) does not, nor one that passes
    upright at 6 s and at 15 s but swings to 0.02 rad at 12 s, nor one upright only from 11 s."""
    assert RECOVERY_TIME >= 15.0 and RECOVERY_HOLD >= 5.0
    decaying = _metrics(lambda t: 0.5 * np.exp(-2.0 * t))  # below 0.01 rad from t = ln(50) / 2 = 1.96 s
    assert recovered(decaying) and decaying["upright_time"] == pytest.approx(1.96, abs=0.01)

    def falls_late(t):  # 0.004 rad at 6 s, then diverging at 1.5 1/s: past pi/2 at 6 + ln(392.7) / 1.5 = 9.98 s
        return 0.004 * np.exp(1.5 * (t - 6.0))

    late = _metrics(falls_late)
    assert abs(falls_late(6.0)) < 0.01  # what the 6 s snapshot saw
    assert late["fell"] and not recovered(late)
    swinging = _metrics(lambda t: 0.02 * np.exp(-((t - 12.0) / 0.5) ** 2))  # 0.02 rad at 12 s, ~0 at 6 s and 15 s
    assert not swinging["fell"] and abs(swinging["final_error"][2]) < 0.01 and not recovered(swinging)
    slow = _metrics(lambda t: 0.011 * (t < 11.0))
    assert slow["upright_time"] == pytest.approx(11.0) and not recovered(slow)
    just = _metrics(lambda t: 0.011 * (t < 9.995))  # upright from the 10.00 s sample: the last 5 s
    assert recovered(just)
    short = dict(decaying, t_final=6.0)
    assert not recovered(short)  # a run shorter than the horizon is no recovery


def test_roa_cli_reports_each_controller():
    proc = run_cli("robustness", "--controller", "pole", "--samples", "2", "--uncertainty", "0.1", "--roa",
                   "--roa-controllers", "pole,lqr", "--roa-tolerance", "0.01", "--json", check=True)
    out = json.loads(proc.stdout)["roa"]
    assert set(out) == {"pole", "lqr"}
    for r in out.values():
        assert r["theta0_min_rad"] < 0 < r["theta0_max_rad"] and r["tolerance_rad"] == 0.01
    sampled = out["pole"]["sampled"]
    assert sampled["samples"] == 2 and 0 < sampled["theta0_max_rad_worst"] < 1.5


def test_benchmark_runs():
    """The benchmark runs (its figures are timings: printed, not asserted)."""
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "robustness.py"), "--samples", "2", "--json"],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"ratio", "per_sample_s_old", "per_sample_s_new", "per_sample_s_monte_carlo_simulation"} <= set(out)


def test_sums_of_squares_only_where_the_pitch_plane_model_is_exact(params):
    from twabr_drake.simulation.closed_loop import design
    from twabr_drake.studies.roa import roa_by_controller
    from twabr_drake.studies.roa import sos_tilt_range

    # Pole placement's K differs between the wheels (tilt excites yaw): no certificate is claimed.
    gains = design(params, LoopOptions(controller="pole"))
    assert abs(gains.K[0, 4] - gains.K[1, 4]) > 1e-3
    with pytest.raises(ValueError, match="unequally on the wheels"):
        sos_tilt_range(params, gains)
    out = roa_by_controller(params, LoopOptions(), ["pole"], tolerance=0.05, sos=True)
    assert out["pole"]["sos"]["certified"] is False and "yaw" in out["pole"]["sos"]["reason"]
    out = roa_by_controller(params, LoopOptions(use_observer=True), ["lqr"], tolerance=0.05, sos=True)
    assert out["lqr"]["sos"]["certified"] is False and "12 states" in out["lqr"]["sos"]["reason"]
