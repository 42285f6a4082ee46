"""A run is a result (issue 20): ``twabr run`` reports ``simulate``'s figures and draws ``--plot``;
``twabr plot --compare`` lays a run over the simulation of the same maneuver."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, run_cli
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.hardware.run_metrics import METRIC_KEYS, StepMetrics
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import simulate_closed_loop
from twabr_drake.simulation.metrics import step_metrics

TWABR = [sys.executable, "-m", "twabr_drake.cli"]


@pytest.mark.parametrize("reference, theta0", [((0.5, 1.0), 0.05), ((0.0, 0.0), 0.0), ((0.3, 0.0), 0.4)])
def test_streaming_metrics_equal_the_simulations(reference, theta0):
    """StepMetrics, one sample at a time, against simulation.metrics.step_metrics on whole arrays."""
    params = load_params()
    result = simulate_closed_loop(params, LoopOptions("observer"), theta0=theta0, reference=reference, duration=4.0)
    t, state, torque, command = (result.t, result.logs["state"], result.logs["torque"], result.logs["command"])
    expected = step_metrics(t, state, torque, command, reference, state[:, 0], params.torque_limit)
    streaming = StepMetrics(reference, params.torque_limit)
    for k in range(t.size):
        streaming.add(t[k], state[:, k], torque[:, k], command[:, k])
    got = streaming.metrics()
    assert set(got) == set(METRIC_KEYS)
    for key in METRIC_KEYS:
        if expected[key] is None or isinstance(expected[key], bool):
            assert got[key] == expected[key], key
        else:
            np.testing.assert_allclose(got[key], expected[key], rtol=1e-12, atol=1e-15, err_msg=key)


def _emulator():
    emu = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--max-time", "120"],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
    return emu, url


def test_run_reports_the_simulate_figures_and_plots(tmp_path):
    emu, url = _emulator()
    try:
        out = run_cli("run", "--port", url, "--lockstep", "--duration", "4", "--ref-x", "0.3", "--json",
                      "--log", tmp_path / "run.csv", "--plot", tmp_path / "run.png", check=True)
    finally:
        emu.wait(60)
    report = json.loads(out.stdout)
    for key in ("settling_time", "final_error", "max_abs_theta", "max_abs_torque", "saturated_fraction"):
        assert key in report, key
    assert report["fault"] == 0 and report["fell"] is False
    assert abs(report["final_error"][0]) < 0.05 and report["max_abs_theta"] < 0.2
    assert (tmp_path / "run.png").stat().st_size > 10_000
    # the figures are the log's: the largest |theta| and |torque| of the rows
    import csv

    with open(tmp_path / "run.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    armed = [r for r in rows if r["armed"] == 1]
    assert report["max_abs_theta"] == pytest.approx(max(abs(r["theta"]) for r in rows), rel=1e-9)
    assert report["max_abs_torque"] <= max(max(abs(r["sent_T_r"]), abs(r["sent_T_l"])) for r in armed) + 1e-12


def test_plot_compare_overlays_a_run_and_its_simulation(tmp_path):
    from twabr_drake.hardware.identify import read_log
    from twabr_drake.reporting.identify_plot import plot_logs

    emu, url = _emulator()
    try:
        run_cli("run", "--port", url, "--lockstep", "--duration", "3", "--ref-x", "0.2", "--log",
                tmp_path / "run.csv", check=True)
    finally:
        emu.wait(60)
    run_cli("simulate", "--controller", "observer", "--duration", "3", "--ref-x", "0.2", "--theta0", "0.02",
            "--noise", "--log", tmp_path / "sim.csv", check=True)
    out = run_cli("plot", tmp_path / "run.csv", "--compare", tmp_path / "sim.csv", "--output", tmp_path / "cmp.png",
                  check=True)
    assert "cmp.png" in out.stdout and (tmp_path / "cmp.png").stat().st_size > 10_000
    fig = plot_logs(tmp_path / "run.csv", tmp_path / "again.png", compare=tmp_path / "sim.csv")
    run, sim = read_log(tmp_path / "run.csv"), read_log(tmp_path / "sim.csv")
    x_axis = fig.axes[0]
    lines = {line.get_label(): line for line in x_axis.get_lines()}
    run_x, sim_x = lines["x, run.csv"], lines["x, sim.csv"]
    armed = run["armed"] == 1
    first = int(np.argmax(armed))
    np.testing.assert_array_equal(run_x.get_ydata(), run["x"][first:])  # the run's measured x, as logged
    np.testing.assert_allclose(run_x.get_xdata(), run["t"][first:] - 0.005)  # on its samples t_k
    np.testing.assert_array_equal(sim_x.get_ydata(), sim["meas_x"])  # the simulation's measured x
    assert sim_x.get_linestyle() == "--"
    torque_axis = fig.axes[3]
    labels = [line.get_label() for line in torque_axis.get_lines()]
    assert {"T_r, run.csv", "T_l, run.csv", "T_r, sim.csv", "T_l, sim.csv"} <= set(labels)
    # the two runs end at the same place: the figure lays the same maneuver over itself
    assert run_x.get_ydata()[-1] == pytest.approx(sim_x.get_ydata()[-1], abs=0.03)


def test_simulate_and_run_logs_share_their_columns(tmp_path):
    from twabr_drake.simulation.run_log import SHARED_COLUMNS

    emu, url = _emulator()
    try:
        run_cli("run", "--port", url, "--lockstep", "--duration", "1", "--log", tmp_path / "run.csv", check=True)
    finally:
        emu.wait(60)
    run_cli("simulate", "--controller", "observer", "--duration", "1", "--log", tmp_path / "sim.csv", check=True)
    import csv

    headers = {}
    for name in ("run", "sim"):
        with open(tmp_path / f"{name}.csv") as f:
            headers[name] = next(csv.reader(f))
    for column in (*SHARED_COLUMNS, *(f"est_{s}" for s in ("x", "v", "alpha", "alpha_dot", "theta", "theta_dot"))):
        assert column in headers["run"] and column in headers["sim"], column
