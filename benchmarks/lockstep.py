"""How fast a lockstep link runs: robot time over wall time for an emulator and a
host in lockstep (the emulator in a thread of this process, the host through
``run_on_robot``), beside the same closed loop simulated in the same process;
and the wall time of the CLI pair (two processes, start-up included) against
``python -c "import pydrake.systems.framework"``.

    python benchmarks/lockstep.py [--duration S] [--json]
"""

import argparse
import json
import queue
import re
import threading
import time

from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
from twabr_drake.hardware.driver import NO_FAULT
from twabr_drake.hardware.run import CALIBRATION_TIME, run_on_robot, run_options
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import simulate_closed_loop


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    params = load_params()

    start = time.perf_counter()
    simulate_closed_loop(params, run_options("observer", params, None), theta0=0.02, duration=args.duration)
    simulated = time.perf_counter() - start

    lines = queue.Queue()
    emulator = RobotEmulator(params, EmulatorSettings())
    thread = threading.Thread(target=serve_tcp, args=(emulator, "127.0.0.1:0", lines.put, True), daemon=True)
    thread.start()
    url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)
    start = time.perf_counter()
    result = run_on_robot(url, params, "observer", duration=args.duration, lockstep=True)
    lockstep = time.perf_counter() - start
    thread.join(30)
    assert result.fault == NO_FAULT, result.message  # a run cut short would inflate the factor
    robot_time = result.t_end + CALIBRATION_TIME
    import subprocess
    import sys

    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import pydrake.systems.framework"], check=True)
    baseline = time.perf_counter() - start
    twabr = [sys.executable, "-m", "twabr_drake.cli"]
    start = time.perf_counter()
    emu = subprocess.Popen([*twabr, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--max-time", "600"],
                           stdout=subprocess.PIPE, text=True)
    url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
    subprocess.run([*twabr, "run", "--port", url, "--lockstep", "--duration", str(args.duration), "--json"],
                   check=True, capture_output=True)
    emu.wait(60)
    pair = time.perf_counter() - start
    out = {"robot_time_s": robot_time, "lockstep_wall_s": lockstep, "lockstep_realtime_factor": robot_time / lockstep,
           "simulation_wall_s": simulated, "lockstep_over_simulation": lockstep / simulated, "fault": result.fault,
           "cli_pair_wall_s": pair, "import_pydrake_s": baseline, "cli_pair_over_import": pair / baseline}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"lockstep pair: {robot_time:.1f} s of robot time in {lockstep:.2f} s "
              f"({out['lockstep_realtime_factor']:.1f}x real time); the same loop simulated: {simulated:.2f} s "
              f"(lockstep costs {out['lockstep_over_simulation']:.1f}x the simulation); the CLI pair "
              f"(twabr robot-emulator --lockstep, twabr run --lockstep, start-up included): {pair:.2f} s "
              f"({pair / baseline:.1f}x importing pydrake)")


if __name__ == "__main__":
    main()
