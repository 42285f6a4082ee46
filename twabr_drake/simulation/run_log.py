"""``twabr simulate --log FILE.csv``: every control sample of a simulated run.

One row per sample t_k = k Ts (the last logged sample, which has no command
yet, is left out). At t_k: the true state, the measurement the controller's
side sees (quantized and noisy with ``--noise``), the estimate (with an
observer), the command the controller computed at t_k before the torque limit
and the torque applied (after the limit, and with ``--excite`` the dither),
both held until t_(k+1), and for MPC the solve of t_k.
"""

from __future__ import annotations

import csv

import numpy as np

from twabr_drake.model.plant import INPUT_NAMES, MEASUREMENT_NAMES, STATE_NAMES

MPC_COLUMNS = ("mpc_status", "mpc_iterations", "mpc_solve_time_s", "mpc_fallback", "mpc_max_slack")
# The columns ``simulate --log`` and ``run --log`` share, with the same meaning: t (s), the measured
# x, alpha, theta, the controller's command and the torque after the limit (and est_* with an observer).
# A run's row is written half a period after its sample t_k (its t is t_k + Ts / 2), a simulation's at t_k.
SHARED_COLUMNS = ("t", *(f"meas_{n}" for n in MEASUREMENT_NAMES), *(f"command_{n}" for n in INPUT_NAMES),
                  *(f"torque_{n}" for n in INPUT_NAMES))


def log_columns(logs) -> list:
    """The CSV header for a run's logs."""
    columns = ["t", *STATE_NAMES, *(f"meas_{n}" for n in MEASUREMENT_NAMES)]
    if "estimate" in logs:
        columns += [f"est_{n}" for n in STATE_NAMES]
    columns += [f"command_{n}" for n in INPUT_NAMES] + [f"torque_{n}" for n in INPUT_NAMES]
    if "status" in logs:
        columns += list(MPC_COLUMNS)
    return columns


FINGERPRINT_COLUMN = "robot_fingerprint"  # the last column, when the robot is known (twabr identify checks it)


def fingerprint_value(fingerprint: str) -> int:
    """A robot's fingerprint (12 hex digits, ``RobotConfig.fingerprint()``) as the log's number: the
    integer it spells (48 bits: exact as a float, so every CSV reader keeps it)."""
    return int(fingerprint, 16)


def write_run_log(result, path, fingerprint: str | None = None) -> int:
    """Write ``result`` (a SimulationResult) to ``path`` as CSV; returns the number of rows.
    ``fingerprint``: the simulated robot's (``RobotConfig.fingerprint()``), written in a last
    column ``robot_fingerprint`` (see :func:`fingerprint_value`)."""
    logs, n = result.logs, len(result.t) - 1
    blocks = [result.t[None, :n], logs["state"][:, :n], logs["measurement"][:, :n]]
    if "estimate" in logs:
        blocks.append(logs["estimate"][:, :n])
    # logged at t_(k+1): the command computed at t_k and held over (t_k, t_(k+1)]
    torque = logs["torque"]
    if getattr(result.loop.plant, "reports_applied_torque", False):  # a plant with a torque dither (--excite)
        torque = logs["plant_status"]  # the torque applied: the limited command plus the dither
    blocks += [logs["command"][:, 1:n + 1], torque[:, 1:n + 1]]
    if "status" in logs:
        blocks.append(logs["status"][:, 1:n + 1])
    rows = np.vstack(blocks).T
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        if fingerprint is None:
            writer.writerow(log_columns(logs))
            writer.writerows(rows.tolist())
        else:
            value = fingerprint_value(fingerprint)
            writer.writerow([*log_columns(logs), FINGERPRINT_COLUMN])
            writer.writerows(row + [value] for row in rows.tolist())
    return n
