"""``design --auto`` shows its progress and stops at ``--max-time`` or Ctrl-C with what it found
(issue 30): the stop's logic in virtual time, one real Ctrl-C."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import REPO, run_cli

from twabr_drake.controllers.options import LoopOptions
from twabr_drake.studies import autotune
from twabr_drake.studies.search_progress import Progress


class Clock:
    """Virtual time: stands still until a test moves it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_a_deadline_in_the_first_stage_reports_the_best_so_far(params):
    calls = []

    def clock():  # the deadline passes 50 looks into the grid's batch run (600 periods)
        calls.append(None)
        return 0.0 if len(calls) < 50 else 11.0
    progress = Progress(max_time=10.0, show=False, clock=clock)
    with pytest.raises(autotune.SearchIncomplete) as stop:
        autotune.autotune(params, LoopOptions("pole"), (0.5, 0.0), 0.02, 6.0, scales=(0.4, 0.8), progress=progress)
    assert stop.value.why == "max-time"
    assert stop.value.best is None and stop.value.tried == []  # the grid's batch had not finished
    assert "reached --max-time after 0 pole candidate(s) with none accepted; no candidate had finished" in \
        str(stop.value)


def test_a_stop_before_the_delay_check_accepts_nothing_and_says_why(params, monkeypatch):
    clock = Clock()
    progress = Progress(max_time=10.0, show=False, clock=clock)
    checks = autotune._delay_check

    def late(*args, **kwargs):
        clock.now = 11.0  # the deadline passes as the delay check starts
        return checks(*args, **kwargs)
    monkeypatch.setattr(autotune, "_delay_check", late)
    with pytest.raises(autotune.SearchIncomplete) as stop:
        autotune.autotune(params, LoopOptions("pole"), (0.5, 0.0), 0.02, 6.0, scales=(0.4, 0.8), progress=progress)
    tried = stop.value.tried
    assert tried and not any(t.ok for t in tried)
    assert stop.value.best.reason == "the search stopped before its delay check"
    assert "not accepted: the search stopped before its delay check" in str(stop.value)
    assert stop.value.best.metrics["settling_time"] == min(
        t.metrics["settling_time"] for t in tried if t.metrics and t.metrics["settling_time"] is not None)


def test_a_stop_after_a_finished_tier_keeps_that_tiers_design(params, monkeypatch):
    # tier by tier (LQR's R x1, x4, ...): the deadline passes once a tier has an accepted design; its
    # best (delay-checked) is the result, marked stopped, and no later tier ran
    clock = Clock()
    progress = Progress(max_time=10.0, show=False, clock=clock)
    monkeypatch.setattr(autotune, "TIERS_TOGETHER", False)
    checks = autotune._delay_check

    def then_late(params, passed, *args, **kwargs):
        out = checks(params, passed, *args, **kwargs)
        if any(t.ok for t in passed):
            clock.now = 11.0  # the deadline passes once a tier has an accepted design
        return out
    monkeypatch.setattr(autotune, "_delay_check", then_late)
    result = autotune.autotune(params, LoopOptions("lqr"), (0.5, 0.5), 0.02, 6.0, scales=(0.5, 2.0),
                               progress=progress)
    assert result.stopped == "max-time"
    assert result.best.ok and result.best.checked
    assert result.tried[-1].tier == result.best.tier != "R x64"


def test_max_time_on_the_command_line_exits_1_with_the_best_so_far(tmp_path):
    gains = tmp_path / "g.yaml"
    proc = run_cli("design", "--controller", "lqr", "--auto", "--ref-x", 1, "--max-time", "0.001", "--output", gains,
                   "--json")
    assert proc.returncode == 1, proc.stderr
    assert "design --auto reached --max-time after" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1  # no bar on a pipe
    out = json.loads(proc.stdout)
    assert out["auto"]["stopped"] == "max-time" and out["auto"]["accepted"] is False
    assert not gains.exists()
    bad = run_cli("design", "--auto", "--max-time", "-1")
    assert bad.returncode == 2 and "--max-time" in bad.stderr


def test_ctrl_c_stops_the_search_with_a_report():
    """A real Ctrl-C during a search (the bar forced on, on a pipe): exit 130 and the stop's line."""
    proc = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "design", "--params", "nxtway_gs",
                             "--controller", "lqr", "--auto", "--progress", "--duration", "20"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    chunks = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while "candidates" not in "".join(chunks) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert "design --auto lqr" in "".join(chunks), "".join(chunks)  # the bar shows
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    err = "".join(chunks)
    assert proc.returncode == 130, err
    assert "design --auto was interrupted (Ctrl-C) after" in err


def test_a_stepper_design_is_screened_on_the_servo_and_confirmed_on_the_stepper(tmp_path):
    """A stepper robot's --auto: candidates whose maneuver needs more than the pull-out torque fail with
    that reason (a weak motor: 0.3 x the BalanceBug's curve; the reference check's margin catches most
    before the screen), and the chosen design performs the maneuver
    on the full stepper model without losing a step (simulate --gains, as a user checks it)."""
    import yaml

    data = yaml.safe_load((REPO / "models" / "balancebug_stepper.yaml").read_text())
    data["actuator"]["pullout_torque"] = [[w, 0.3 * t] for w, t in data["actuator"]["pullout_torque"]]
    robot, gains = tmp_path / "weak_stepper.yaml", tmp_path / "g.yaml"
    robot.write_text(yaml.safe_dump(data))
    proc = run_cli("design", "--params", robot, "--controller", "pole", "--auto", "--ref-x", 0.5, "--ref-alpha", 0,
                   "--output", gains, "--json", timeout=600)
    assert proc.returncode == 0, proc.stderr
    auto = json.loads(proc.stdout)["auto"]
    assert any("pull-out" in t["reason"] for t in auto["tried"])  # the reference check's or the screen's
    out = json.loads(run_cli("simulate", "--params", robot, "--gains", gains, "--controller", "pole", "--theta0", 0,
                             "--ref-x", 0.5, "--ref-alpha", 0, "--json", check=True).stdout)
    assert not out["fell"] and out["lost_steps"] == 0
    assert out["settling_time"] == pytest.approx(auto["settling_time"], abs=1e-9)  # the confirmed run's figure
