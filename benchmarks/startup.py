"""Start-up time of the ``twabr`` command, as ratios to importing Drake's systems framework.

Runs, interleaved and ``--repeat`` times each (after one warm-up run of each,
which also fills the derivation cache), the wall time of

    baseline:  python -c "import pydrake.systems.framework"
    linearize: twabr linearize --json
    simulate:  twabr simulate --duration 0.1
    analyze:   twabr analyze --controller observer --json

and prints the medians and the ratios ``linearize_ratio``, ``simulate_ratio``
(goal: both <= 3) and ``analyze_ratio`` (goal: <= 4). The commands run as ``python -m twabr_drake.cli`` with the
same interpreter, so the baseline pays the same interpreter start-up.

    python benchmarks/startup.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "baseline": [sys.executable, "-c", "import pydrake.systems.framework"],
    "linearize": [sys.executable, "-m", "twabr_drake.cli", "linearize", "--json"],
    "simulate": [sys.executable, "-m", "twabr_drake.cli", "simulate", "--duration", "0.1"],
    "analyze": [sys.executable, "-m", "twabr_drake.cli", "analyze", "--controller", "observer", "--json"],
}


def wall_time(cmd) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def measure(repeat: int) -> dict:
    for cmd in COMMANDS.values():  # warm-up: file-system caches, the derivation cache
        wall_time(cmd)
    times = {name: [] for name in COMMANDS}
    for _ in range(repeat):
        for name, cmd in COMMANDS.items():
            times[name].append(wall_time(cmd))
    median = {name: statistics.median(t) for name, t in times.items()}
    return {
        "baseline_s": median["baseline"], "linearize_s": median["linearize"], "simulate_s": median["simulate"],
        "analyze_s": median["analyze"],
        "linearize_ratio": median["linearize"] / median["baseline"],
        "simulate_ratio": median["simulate"] / median["baseline"],
        "analyze_ratio": median["analyze"] / median["baseline"],
        "repeat": repeat,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs of each command (default: 7)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat must be >= 1, got {args.repeat}")
    result = measure(args.repeat)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"import pydrake.systems.framework: {result['baseline_s']:.3f} s (median of {args.repeat})")
        for name in ("linearize", "simulate", "analyze"):
            print(f"twabr {name}: {result[name + '_s']:.3f} s = {result[name + '_ratio']:.2f} x baseline")
    return 0


if __name__ == "__main__":
    sys.exit(main())
