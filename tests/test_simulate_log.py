"""``twabr simulate --log``, the richer figure, and the exit code of a fall."""

import csv
import json

import numpy as np
from conftest import run_cli

STATES = ["x", "v", "alpha", "alpha_dot", "theta", "theta_dot"]


def read(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_log_columns_and_their_meaning(tmp_path, params):
    log, png = tmp_path / "run.csv", tmp_path / "run.png"
    proc = run_cli("simulate", "--controller", "observer", "--noise", "--ref-x", "0.5", "--duration", "2",
                   "--log", log, "--plot", png, "--json")
    assert proc.returncode == 5, proc.stderr  # 2 s do not settle the step: exit 5, the log and figure written
    out = json.loads(proc.stdout)
    header, data = read(log)
    assert header == ["t", *STATES, "meas_x", "meas_alpha", "meas_theta", *(f"est_{s}" for s in STATES),
                      "command_T_r", "command_T_l", "torque_T_r", "torque_T_l", "robot_fingerprint"]
    col = {name: data[:, i] for i, name in enumerate(header)}
    from twabr_drake.model.robot_file import load_robot

    # the robot's fingerprint, the integer its 12 hex digits spell, on every row (issue 31: identify checks it)
    assert np.all(col["robot_fingerprint"] == int(load_robot().fingerprint(), 16))
    assert len(data) == 200 == out["log_rows"] and np.allclose(np.diff(col["t"]), params.sample_time)
    # row k: the command computed at t_k from the estimate at t_k, u = -K xi + N r
    K, N = np.array(out["K"]), np.array(out["N"])
    xi = np.stack([col[f"est_{s}"] for s in STATES])
    command = -K @ xi + (N @ np.array([0.5, 0.0]))[:, None]
    assert np.allclose(command, np.stack([col["command_T_r"], col["command_T_l"]]), atol=1e-12)
    limit = params.torque_limit
    assert np.allclose(np.clip(command, -limit, limit), np.stack([col["torque_T_r"], col["torque_T_l"]]),
                       atol=1e-12)
    # the measurement is the noisy state: 2 mrad IMU, encoders of 3200 counts per turn
    assert 0.5e-3 < np.std(col["meas_theta"] - col["theta"]) < 4e-3
    assert np.max(np.abs(col["meas_x"] - col["x"])) <= params.r * 2 * np.pi / 3200
    assert png.stat().st_size > 50_000


def test_mpc_log_has_the_solves(tmp_path):
    log = tmp_path / "mpc.csv"
    proc = run_cli("simulate", "--controller", "mpc", "--theta0", "0.1", "--duration", "0.5", "--log", log)
    assert proc.returncode == 5, proc.stderr  # 0.5 s do not settle: exit 5, the log written
    header, data = read(log)
    assert header[-6:] == ["mpc_status", "mpc_iterations", "mpc_solve_time_s", "mpc_fallback", "mpc_max_slack",
                           "robot_fingerprint"]
    assert "est_x" not in header and len(data) == 50
    assert np.all(data[:, header.index("mpc_status")] == 1) and np.all(data[:, header.index("mpc_solve_time_s")] > 0)


def test_a_fall_exits_4_after_the_report(tmp_path):
    proc = run_cli("simulate", "--theta0", "1.3", "--duration", "3", "--json", "--log", tmp_path / "fall.csv")
    assert proc.returncode == 4
    out = json.loads(proc.stdout)
    assert out["fell"] is True and out["t_final"] < 1
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and "fell over" in proc.stderr
    assert abs(read(tmp_path / "fall.csv")[1][-1, 5]) > 1.2
