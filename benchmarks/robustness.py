"""Per-sample cost of a robustness study: the C++ loop against today's simulate_closed_loop.

Both paths run the same samples (observer, 10 s, every uncertain parameter
scaled by U(0.8, 1.2), tilt in [-0.1, 0.1] rad), in this run, at 1 and 2
workers (a process pool; 1 worker is this process):

* old: ``simulate_closed_loop`` per sample (design, build and run the Python diagram),
  as one would script it today;
* new: ``twabr_drake.studies.robustness.run_sample`` (the C++ loop of
  ``simulation/fast_loop.py``, gains designed once);
* Drake's ``MonteCarloSimulation`` over the same C++ diagrams (its Python
  binding has no parallelism argument, so it is serial; it only simulates,
  without the chunked fall check and the metrics of ``run_sample``).

``per_sample_s_old`` and ``per_sample_s_new`` are each path's best over the
worker counts (wall time / samples, pool start-up included); ``ratio`` is
old / new, ``ratio_1w`` and ``ratio_2w`` the same at one worker count. The
workers are forked, so neither path pays the 2.5 s of imports per worker.
Figures are this machine's, at its load (printed: other jobs on the cores
slow the 2-worker runs most).

    python benchmarks/robustness.py [--samples N] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import run_tasks

CONTROLLER = "observer"
UNCERTAINTY = 0.2
DURATION = 10.0  # s
SEED = 1


def old_sample(config, task):
    """The Python path: build and simulate the Python diagram for the sampled robot,
    with the study's gains (designed on the nominal robot, as the C++ path uses)."""
    params = rb.sampled_params(config.nominal, task["factors"])
    result = simulate_closed_loop(params, config.options, task["theta0"], config.reference, config.duration,
                                  gains=config.gains)
    return result.metrics["max_abs_theta"]


def _timed(function, config, tasks, workers):
    start = time.perf_counter()
    run_tasks(function, config, tasks, workers=workers, progress=False)
    return (time.perf_counter() - start) / len(tasks)


def monte_carlo_per_sample(config, tasks):
    """The same C++ diagrams through pydrake's MonteCarloSimulation (serial)."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import MonteCarloSimulation, Simulator

    from twabr_drake.simulation.fast_loop import build_fast_loop

    queue = list(tasks)

    def make_simulator(generator):
        task = queue.pop(0)
        params = rb.sampled_params(config.nominal, task["factors"])
        diagram, plant, _ = build_fast_loop(params, config.gains, CONTROLLER)
        simulator = Simulator(diagram)
        plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()).SetContinuousState(
            rb.initial_state(task["theta0"]))
        simulator.get_mutable_integrator().set_maximum_step_size(config.gains.Ts)
        simulator.get_mutable_integrator().set_target_accuracy(1e-5)
        return simulator

    def output(system, context):
        return 0.0

    start = time.perf_counter()
    MonteCarloSimulation(make_simulator, output, config.duration, len(tasks), RandomGenerator(SEED))
    return (time.perf_counter() - start) / len(tasks)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    nominal = load_params()
    config = rb.make_config(nominal, LoopOptions(controller=CONTROLLER), duration=DURATION)
    tasks = rb.make_tasks(rb.uniform_spec(UNCERTAINTY), args.samples, SEED, nominal)
    rb.run_sample(config, tasks[0])  # warm up: derivation and lambdify caches, shared by forked workers
    old_sample(config, tasks[0])
    out = {"samples": args.samples, "controller": CONTROLLER, "duration_s": DURATION, "cpus": os.cpu_count()}
    for workers in (1, 2):
        out[f"per_sample_s_old_{workers}w"] = _timed(old_sample, config, tasks, workers)
        out[f"per_sample_s_new_{workers}w"] = _timed(rb.run_sample, config, tasks, workers)
    out["per_sample_s_monte_carlo_simulation"] = monte_carlo_per_sample(config, tasks)
    out["per_sample_s_old"] = min(out["per_sample_s_old_1w"], out["per_sample_s_old_2w"])
    out["per_sample_s_new"] = min(out["per_sample_s_new_1w"], out["per_sample_s_new_2w"])
    out["ratio"] = out["per_sample_s_old"] / out["per_sample_s_new"]
    for workers in (1, 2):
        out[f"ratio_{workers}w"] = out[f"per_sample_s_old_{workers}w"] / out[f"per_sample_s_new_{workers}w"]
    out["load_average_1min"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.samples} samples of {CONTROLLER}, {DURATION:g} s, uncertainty {UNCERTAINTY}, on {out['cpus']} CPUs "
          f"(load {out['load_average_1min']:.1f})")
    for workers in (1, 2):
        print(f"  {workers} worker(s): old {out[f'per_sample_s_old_{workers}w'] * 1e3:7.1f} ms/sample, "
              f"new {out[f'per_sample_s_new_{workers}w'] * 1e3:7.1f} ms/sample, "
              f"ratio {out[f'ratio_{workers}w']:.1f}x")
    print(f"  MonteCarloSimulation (serial): {out['per_sample_s_monte_carlo_simulation'] * 1e3:.1f} ms/sample")
    print(f"  ratio old/new (best of each): {out['ratio']:.1f}x")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
