"""``twabr design --auto`` on actuator robots: every controller, its wall and CPU time, and a check of
what it wrote with ``twabr simulate --gains`` (issue 30's "done when").

Robots: the packaged ``balancebug_stepper`` and ``nxtway_gs_motor``, and two written from the docs
(``tests/data/hoverboard_dc.yaml``: 8 kg, 0.085 m hub wheels, 36 V DC hub motors;
``tests/data/small_stepper.yaml``: 0.35 kg, 42 mm wheels, NEMA 8 steppers). The step is the main
job's (1 m, a quarter turn) except where :data:`STEPS` and :data:`DURATIONS` say why not.

Each row: ``design --auto`` (its own process, as a user runs it), then ``simulate --gains`` of the
same step: upright, within 1 mm and 1 mrad, no step lost, the command within its limit.

    python benchmarks/auto_actuators.py [--robots NAME,...] [--controllers NAME,...] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROBOTS = {"balancebug_stepper": "balancebug_stepper", "nxtway_gs_motor": "nxtway_gs_motor",
          "hoverboard_dc": str(REPO / "tests" / "data" / "hoverboard_dc.yaml"),
          "small_stepper": str(REPO / "tests" / "data" / "small_stepper.yaml")}
CONTROLLERS = ("pole", "observer", "lqr", "lqi", "mpc")
MAIN_STEP = (1.0, 1.5708)  # m, rad
# Where the main job's step is beyond a controller on a robot: the NXTway-GS's full-state pole placement
# (as the torque NXTway-GS, issue 22: no pole design keeps the torque limit and the 3 dB disk margin on 1 m);
# the small stepper's LQR and MPC (its 18 mN m motors: every 1 m candidate either exceeds the command limit
# in the reference check or has not settled within 1 mm after 10 s)
STEPS = {("nxtway_gs_motor", "pole"): (0.5, 1.5708), ("small_stepper", "lqr"): (0.5, 0.7854),
         ("small_stepper", "mpc"): (0.5, 0.7854)}
# s: the LQR's drive mode creeps to within 1 mm only after 10 s (as the torque NXTway-GS's LQR)
DURATIONS = {("balancebug_stepper", "lqr"): 20.0, ("nxtway_gs_motor", "lqr"): 20.0}


def _cli(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "twabr_drake.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def row(robot: str, controller: str, folder: Path) -> dict:
    step = STEPS.get((robot, controller), MAIN_STEP)
    duration = DURATIONS.get((robot, controller), 10.0)
    gains = folder / f"{robot}_{controller}.yaml"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    proc = _cli("design", "--params", ROBOTS[robot], "--controller", controller, "--auto", "--ref-x", step[0],
                "--ref-alpha", step[1], "--duration", duration, "--output", gains, "--json")
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = {"robot": robot, "controller": controller, "step": list(step), "duration": duration, "wall_s": round(wall, 1),
           "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1),
           "designed": proc.returncode == 0}
    if proc.returncode != 0:
        out["error"] = proc.stderr.strip().splitlines()[-1][:300]
        return out
    auto = json.loads(proc.stdout)["auto"]
    out.update(candidates=len(auto["tried"]), settling_s=auto["settling_time"], tier=auto["tier"])
    sim = _cli("simulate", "--params", ROBOTS[robot], "--gains", gains, "--controller", controller, "--theta0", 0,
               "--ref-x", step[0], "--ref-alpha", step[1], "--duration", duration, "--json")
    m = json.loads(sim.stdout) if sim.returncode == 0 else {}
    out["simulated"] = bool(m) and not m["fell"] and abs(m["final_error"][0]) < 1e-3 and \
        abs(m["final_error"][1]) < 1e-3 and m.get("lost_steps", 0) == 0
    out["max_abs_command"] = m.get("max_abs_torque")
    out["command_unit"] = m.get("command_unit", "N m")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default=",".join(ROBOTS))
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot in args.robots.split(","):
            for controller in args.controllers.split(","):
                rows.append(row(robot, controller, Path(tmp)))
                r = rows[-1]
                if not args.json:
                    verdict = "ok" if r["designed"] and r.get("simulated") else "FAILED"
                    detail = (f"{r['candidates']} candidates, settles {r['settling_s']:.2f} s, max |command| "
                              f"{r['max_abs_command']:.4g} {r['command_unit']}") if r["designed"] else r["error"]
                    print(f"{robot:19} {controller:9} step {r['step'][0]:g} m {r['step'][1]:g} rad, {r['duration']:g} s: "
                          f"{r['wall_s']:6.1f} s wall {r['cpu_s']:6.1f} s CPU  {verdict}  {detail}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0 if all(r["designed"] and r.get("simulated") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
