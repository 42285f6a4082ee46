"""Live telemetry in Rerun (issue 20): a ``--rerun-save`` recording of a 10 s run on the lockstep
emulator holds every channel at every control sample, read back with Rerun's own reader
(``rerun.chunk.RrdReader``) and checked against the run's CSV log (written by another system)."""

import csv
import queue
import re
import threading

import numpy as np
import pytest

pytest.importorskip("rerun")

from conftest import run_cli  # noqa: E402
from twabr_drake.hardware.driver import NO_FAULT, STATUS_NAMES  # noqa: E402
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp  # noqa: E402
from twabr_drake.hardware.run import run_on_robot  # noqa: E402
from twabr_drake.hardware.telemetry import open_recording, read_recording, telemetry_view  # noqa: E402
from twabr_drake.model.params import load_params  # noqa: E402

CHANNELS = {"/state": 6, "/estimate": 6, "/measurement": 3, "/command": 2, "/torque": 2, "/reference": 2,
            "/link": len(STATUS_NAMES)}


def _read_csv(path):
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def test_a_10_s_run_records_every_channel_at_every_sample(tmp_path):
    params = load_params()
    emulator = RobotEmulator(params, EmulatorSettings(max_time=60.0, theta0=0.02))
    lines = queue.Queue()
    thread = threading.Thread(target=serve_tcp, args=(emulator, "127.0.0.1:0", lines.put, True), daemon=True)
    thread.start()
    url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)
    path = tmp_path / "run.rrd"
    recording = open_recording(save=path)
    view = telemetry_view(recording, params, STATUS_NAMES)
    result = run_on_robot(url, params, "observer", duration=10.0, reference=(0.2, 0.0), log_path=tmp_path / "run.csv",
                          lockstep=True, visualize=view)
    recording.flush()
    recording.disconnect()
    thread.join(30)
    assert result.fault == NO_FAULT, result.message
    rows = _read_csv(tmp_path / "run.csv")
    n = len(rows)
    assert n == 1000 and view.telemetry.samples == n

    data = read_recording(path)
    for entity, size in CHANNELS.items():
        channel = data[entity]
        assert channel["sample"] == list(range(n)), entity  # every control sample, once, in order
        values = np.array(channel["Scalars:scalars"], dtype=float)
        assert values.shape == (n, size) and np.all(np.isfinite(values)), entity
    times = np.array(data["/state"]["time"])
    np.testing.assert_allclose(times, np.array([r["t"] for r in rows]) - params.sample_time / 2, atol=1e-9)
    # the same numbers as the CSV log's, sample by sample
    measurement = np.array(data["/measurement"]["Scalars:scalars"])
    np.testing.assert_allclose(measurement, [[r["x"], r["alpha"], r["theta"]] for r in rows], rtol=1e-6, atol=1e-9)
    command = np.array(data["/command"]["Scalars:scalars"])
    np.testing.assert_allclose(command, [[r["command_T_r"], r["command_T_l"]] for r in rows], rtol=1e-6, atol=1e-9)
    link = np.array(data["/link"]["Scalars:scalars"])
    for i, name in enumerate(STATUS_NAMES):
        np.testing.assert_allclose(link[:, i], [r[name] for r in rows], rtol=1e-6, atol=1e-9, err_msg=name)
    reference = np.array(data["/reference"]["Scalars:scalars"])
    assert np.all(reference[-1] == [0.2, 0.0])
    # the 3-D pose: a unit quaternion and the wheel axle's height at every sample
    pose = data["/robot/body"]
    assert pose["sample"] == list(range(n))
    q = np.array(pose["Transform3D:quaternion"], dtype=float).reshape(n, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    translation = np.array(pose["Transform3D:translation"], dtype=float).reshape(n, 3)
    np.testing.assert_allclose(translation[:, 2], params.r)
    assert translation[-1, 0] == pytest.approx(0.2, abs=0.05)  # it drove the 0.2 m of the reference
    assert {"/robot/body/chassis", "/robot/body/wheels"} <= set(data)


def test_simulate_rerun_save(tmp_path):
    path = tmp_path / "sim.rrd"
    out = run_cli("simulate", "--controller", "observer", "--duration", "2", "--ref-x", "0.1",
                  "--rerun-save", str(path))
    # 2 s of a 0.1 m step: still on its way (exit 5, did not settle), which is all a recording needs
    assert out.returncode == 5, out.stderr
    assert "did not settle within 2 s" in out.stderr
    data = read_recording(path)
    for entity, size in CHANNELS.items():
        if entity == "/link":
            assert entity not in data  # no link in a simulation
            continue
        assert data[entity]["sample"] == list(range(200)), entity
        assert np.array(data[entity]["Scalars:scalars"]).shape == (200, size)
    # in a simulation, the state is the truth and the pose the plant's own
    assert len(data["/robot/body"]["sample"]) == 200
