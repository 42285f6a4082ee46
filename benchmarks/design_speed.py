"""Wall time of ``twabr design --controller observer --auto --maneuver 1,1.5708``: today's path and the new one.

Both run in this process, through the CLI's own entry point (the same flags,
the same output, printed to a buffer), after one warm-up run that imports
everything and fills the gains cache (a user's second ``design`` finds it):

* old: every ``--auto`` candidate simulated on its own on the Python diagram
  (``studies.autotune.USE_BATCH = False``) and the package versions of the
  gains-cache key looked up in the package metadata and the robot linearized
  for every design, as before (``twabr_drake.cache.package_version`` and
  ``analysis.linear_model`` without their memory);
* new: the candidates of each stage of the search on the batch simulator
  together, the versions looked up and the robot linearized once per process.

``ratio`` = old / new wall time (goal: >= 3), ``cpu_ratio`` the same in CPU
seconds of this process (which other jobs on the cores do not inflate); ``same_choice``: both chose the same
design (the same scale, settling time and gains); ``same_verdicts``: how many
of the candidates both judged alike (the two integrators differ by about 1e-6,
so a candidate at the edge of a band can settle one sample apart).

    python benchmarks/design_speed.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import io
import json
import os
import statistics
import sys
import time

from twabr_drake import cache
from twabr_drake.analysis import linear_model
from twabr_drake.studies import autotune

COMMAND = ["design", "--controller", "observer", "--auto", "--maneuver", "1,1.5708", "--json"]


def run_design(batch: bool, extra=()) -> tuple[float, dict, float]:
    """(wall time s, the command's JSON, CPU time s) of one run, old (batch False) or new path."""
    from twabr_drake.cli import main

    remembered = cache.package_version, linear_model._linear_model
    autotune.USE_BATCH = batch
    if not batch:  # as before: a metadata look-up and a linearization per design
        cache.package_version = importlib.metadata.version
        linear_model._linear_model = linear_model._linear_model.__wrapped__
    out = io.StringIO()
    try:
        start, cpu = time.perf_counter(), time.process_time()
        with contextlib.redirect_stdout(out):
            code = main(COMMAND + list(extra))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    finally:
        autotune.USE_BATCH = True
        cache.package_version, linear_model._linear_model = remembered
    if code not in (0, None):
        raise RuntimeError(f"twabr {' '.join(COMMAND)} exited {code}")
    return wall, json.loads(out.getvalue()), cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="timed runs of each path (default 1)")
    parser.add_argument("--params", default=None, help="robot file or packaged robot (default: the BalanceBug)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    extra = [] if args.params is None else ["--params", args.params]
    run_design(True, extra)  # warm-up: imports, derivation and gains caches
    old, new, old_cpu, new_cpu = [], [], [], []
    for _ in range(args.repeat):  # interleaved, so a change of load hits both
        t, old_json, c = run_design(False, extra)
        old.append(t)
        old_cpu.append(c)
        t, new_json, c = run_design(True, extra)
        new.append(t)
        new_cpu.append(c)
    o, n = statistics.median(old), statistics.median(new)
    oc, nc = statistics.median(old_cpu), statistics.median(new_cpu)
    result = {"old_s": o, "new_s": n, "ratio": o / n, "old_cpu_s": oc, "new_cpu_s": nc, "cpu_ratio": oc / nc,
              "repeat": args.repeat,
              "same_choice": all(old_json["auto"][k] == new_json["auto"][k] for k in ("scale", "settling_time"))
              and old_json.get("K") == new_json.get("K"),
              "same_verdicts": sum(a["ok"] == b["ok"]
                                   for a, b in zip(old_json["auto"]["tried"], new_json["auto"]["tried"])),
              "candidates": len(new_json["auto"]["tried"]),
              "best_scale_old": old_json["auto"]["scale"], "best_scale_new": new_json["auto"]["scale"],
              "settling_time_old": old_json["auto"]["settling_time"],
              "settling_time_new": new_json["auto"]["settling_time"],
              "load_average_1min": os.getloadavg()[0], "command": "twabr " + " ".join(COMMAND + extra)}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"twabr {' '.join(COMMAND)} (load {result['load_average_1min']:.1f})")
        print(f"  old (candidates one by one, metadata per design): {o:.2f} s")
        print(f"  new (candidates on the batch simulator):           {n:.2f} s")
        print(f"  CPU time: old {oc:.2f} s, new {nc:.2f} s, ratio {result['cpu_ratio']:.1f}x")
        print(f"  ratio {result['ratio']:.1f}x; same choice: {result['same_choice']}; same verdict on "
              f"{result['same_verdicts']} of {result['candidates']} candidates")
    return 0


if __name__ == "__main__":
    sys.exit(main())
