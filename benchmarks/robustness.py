"""Per-sample cost of a robustness study: the batch simulator against today's C++ fast loop.

The same samples (observer, 10 s, every uncertain parameter scaled by
U(0.8, 1.2), tilt in [-0.1, 0.1] rad, the nominal design), in this run:

* new: ``twabr_drake.studies.robustness.run_samples`` (the study's path: the
  batch simulator of :mod:`twabr_drake.studies.batch`, all samples of a chunk
  advanced together, one chunk per worker), through ``run_tasks`` at 1 and 2 workers;
* old: ``twabr_drake.studies.robustness.run_sample`` per sample (the C++ loop of
  ``simulation/fast_loop.py``, the study's path before), through ``run_tasks`` at 1 and 2 workers;
* python: ``simulate_closed_loop`` per sample (the Python diagram), on the first
  ``--python-samples`` samples, 1 worker;
* Drake's ``MonteCarloSimulation`` over the fast loop's diagrams on the same
  first samples (its Python binding has no parallelism argument, so it is serial).

``per_sample_s_new`` and ``per_sample_s_old`` are each path's best over the
worker counts (wall time / samples, pool start-up included); ``ratio`` is
old / new, ``ratio_1w`` and ``ratio_2w`` the same at one worker count.
``per_sample_cpu_s_old`` / ``_new`` and ``cpu_ratio``: CPU seconds of this
process per sample at 1 worker, which other jobs on the cores do not inflate
(the wall-clock figures are this machine's at its load, printed).
``agreement``: the batch's success, fall and settling time against the fast
loop's, sample for sample.

    python benchmarks/robustness.py [--samples N] [--python-samples M] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from twabr_drake.controllers.options import LoopOptions
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import simulate_closed_loop
from twabr_drake.studies import batch
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import run_tasks

CONTROLLER = "observer"
UNCERTAINTY = 0.2
DURATION = 10.0  # s
SEED = 1


def old_sample(config, task):
    """The fast loop (the study's path before): the sample's row."""
    params = rb.sampled_params(config.nominal, task["factors"])
    return rb.sample_row(task, params, rb.run_loop(config, params, task["seed"], rb.initial_state(task["theta0"]),
                                                   config.reference, config.duration))


def python_sample(config, task):
    """The Python diagram, with the study's gains (designed on the nominal robot)."""
    params = rb.sampled_params(config.nominal, task["factors"])
    return simulate_closed_loop(params, config.options, task["theta0"], config.reference, config.duration,
                                gains=config.gains).metrics


def _timed(run):
    wall, cpu = time.perf_counter(), time.process_time()
    out = run()
    return time.perf_counter() - wall, time.process_time() - cpu, out


def monte_carlo_per_sample(config, tasks):
    """The fast loop's diagrams through pydrake's MonteCarloSimulation (serial)."""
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


def agreement(old, new) -> dict:
    """How the batch's figures compare with the fast loop's, sample for sample."""
    def success(m):
        return m["settling_time"] is not None and not m["fell"]

    both = [(o, n) for o, n in zip(old, new) if o["settling_time"] is not None and n["settling_time"] is not None]
    return {
        "same_success": sum(success(o) == success(n) for o, n in zip(old, new)),
        "same_fell": sum(o["fell"] == n["fell"] for o, n in zip(old, new)),
        "same_settling_time": sum(o["settling_time"] == n["settling_time"] for o, n in zip(old, new)),
        "max_settling_time_difference_s": max((abs(o["settling_time"] - n["settling_time"]) for o, n in both),
                                              default=0.0),
        "max_peak_tilt_difference_rad": max(abs(o["max_abs_theta"] - n["max_abs_theta"]) for o, n in zip(old, new)),
        "samples": len(old),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--python-samples", type=int, default=10)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    nominal = load_params()
    config = rb.make_config(nominal, LoopOptions(controller=CONTROLLER), duration=DURATION)
    tasks = rb.make_tasks(rb.uniform_spec(UNCERTAINTY), args.samples, SEED, nominal)
    old_sample(config, tasks[0])  # warm up: derivation and lambdify caches, shared by forked workers
    rb.run_samples(config, tasks[:2])
    python_sample(config, tasks[0])
    out = {"samples": args.samples, "controller": CONTROLLER, "duration_s": DURATION, "cpus": os.cpu_count(),
           "substeps": batch.default_substeps(config.gains)}
    for workers in (1, 2):
        wall, cpu, old = _timed(lambda: run_tasks(old_sample, config, tasks, workers=workers, progress=False))
        out[f"per_sample_s_old_{workers}w"] = wall / len(tasks)
        if workers == 1:
            out["per_sample_cpu_s_old"] = cpu / len(tasks)
            old_metrics = list(old)
        wall, cpu, new = _timed(lambda: run_tasks(rb.run_samples, config, tasks, workers=workers, progress=False))
        out[f"per_sample_s_new_{workers}w"] = wall / len(tasks)
        if workers == 1:
            out["per_sample_cpu_s_new"] = cpu / len(tasks)
            new_metrics = list(new)
    subset = tasks[:max(1, min(args.python_samples, len(tasks)))]
    wall, _, _ = _timed(lambda: run_tasks(python_sample, config, subset, workers=1, progress=False))
    out["per_sample_s_python"] = wall / len(subset)
    out["per_sample_s_monte_carlo_simulation"] = monte_carlo_per_sample(config, subset)
    out["per_sample_s_old"] = min(out["per_sample_s_old_1w"], out["per_sample_s_old_2w"])
    out["per_sample_s_new"] = min(out["per_sample_s_new_1w"], out["per_sample_s_new_2w"])
    out["ratio"] = out["per_sample_s_old"] / out["per_sample_s_new"]
    for workers in (1, 2):
        out[f"ratio_{workers}w"] = out[f"per_sample_s_old_{workers}w"] / out[f"per_sample_s_new_{workers}w"]
    out["cpu_ratio"] = out["per_sample_cpu_s_old"] / out["per_sample_cpu_s_new"]
    out["agreement"] = agreement(old_metrics, new_metrics)
    out["load_average_1min"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.samples} samples of {CONTROLLER}, {DURATION:g} s, uncertainty {UNCERTAINTY}, on {out['cpus']} CPUs "
          f"(load {out['load_average_1min']:.1f}); batch: RK4, {out['substeps']} steps per period")
    for workers in (1, 2):
        print(f"  {workers} worker(s): fast loop {out[f'per_sample_s_old_{workers}w'] * 1e3:7.2f} ms/sample, "
              f"batch {out[f'per_sample_s_new_{workers}w'] * 1e3:7.2f} ms/sample, "
              f"ratio {out[f'ratio_{workers}w']:.1f}x")
    print(f"  CPU time at 1 worker: fast loop {out['per_sample_cpu_s_old'] * 1e3:.2f} ms/sample, "
          f"batch {out['per_sample_cpu_s_new'] * 1e3:.2f} ms/sample, ratio {out['cpu_ratio']:.1f}x")
    print(f"  Python diagram: {out['per_sample_s_python'] * 1e3:.1f} ms/sample; "
          f"MonteCarloSimulation (serial): {out['per_sample_s_monte_carlo_simulation'] * 1e3:.1f} ms/sample")
    print(f"  ratio fast loop / batch (best of each): {out['ratio']:.1f}x")
    a = out["agreement"]
    print(f"  agreement: same success {a['same_success']}/{a['samples']}, same settling time "
          f"{a['same_settling_time']}/{a['samples']} (largest difference {a['max_settling_time_difference_s']:.3g} s)")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
