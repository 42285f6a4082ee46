"""MPC solve latency on a closed-loop replay, against plain OSQP in the same process.

    python benchmarks/mpc_latency.py [--json] [--horizons 20 100] [--duration 5] [--traction]

1. Runs the default closed loop (MPC, 1 m / pi/2 step from a 0.1 rad tilt) and
   records the state at every sample.
2. For each horizon N, replays those states through every backend (``daqp``:
   the condensed QP; ``osqp``; ``drake``) and, as the baseline, the very same
   sparse QP matrices solved by plain ``osqp`` with a persistent, warm-started
   workspace, updating only the initial-state bounds (no Drake, no wrapper).
   Times are wall-clock per sample around the whole call (update + solve +
   reading the input). All solve the lab's QP (torque box, soft tilt and speed
   bounds); ``--traction`` adds the wheels' traction bound to every one.
3. Times ``twabr simulate --controller mpc --duration 10``'s simulation
   (real-time factor).

Goals on a 2-core machine: daqp median <= 0.15x plain OSQP at N = 20 and 100;
osqp backend median <= 1.5x plain OSQP and < 0.5 ms at N = 20; the closed loop
faster than 20x real time.
"""

import argparse
import json
import time

import numpy as np
import osqp

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.mpc import INITIAL_STATE, BACKENDS, MpcProblem, MpcSettings, _qp_matrices, make_problem
from twabr_drake.model.traction import traction_bound
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop

REFERENCE = (1.0, np.pi / 2)


def replay_states(params, duration):
    run = simulate_closed_loop(params, LoopOptions("mpc"), theta0=0.1, reference=REFERENCE, duration=duration)
    return run.logs["state"].T


def time_backend(problem, states):
    times, iterations = [], []
    for x in states:
        start = time.perf_counter()
        sol = problem.solve(x, REFERENCE)
        times.append(time.perf_counter() - start)
        iterations.append(sol.iterations)
    return np.array(times), np.array(iterations)


def time_plain_osqp(problem, states):
    """The same QP (matrices taken from the program) in a bare OSQP workspace."""
    problem.qp_matrices(np.zeros(6), REFERENCE)  # program's costs at this reference
    P, q, A, lo, hi, rows = _qp_matrices(problem.prog)
    r = rows[INITIAL_STATE]
    s = problem.settings
    solver = osqp.OSQP()
    solver.setup(P, q, A, lo, hi, eps_abs=s.eps, eps_rel=s.eps, max_iter=s.max_iter, polishing=False,
                 warm_starting=True, verbose=False, adaptive_rho_interval=25, check_termination=s.check_termination)
    u_index = problem._u0_index
    times = []
    for x in states:
        start = time.perf_counter()
        lo[r] = x
        hi[r] = x
        solver.update(l=lo, u=hi)
        result = solver.solve(raise_error=False)
        result.x[u_index]
        times.append(time.perf_counter() - start)
    return np.array(times)


def stats(t):
    return float(np.median(t)), float(np.percentile(t, 99)), float(np.max(t))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 100])
    parser.add_argument("--duration", type=float, default=5.0, help="replay length, s")
    parser.add_argument("--traction", action="store_true", help="every QP with the wheels' traction bound")
    args = parser.parse_args(argv)

    params = load_params()
    A, B = linearize(params)
    A_d, B_d = discretize(A, B, params.sample_time)
    traction = traction_bound(params, A, B) if args.traction else None
    states = replay_states(params, args.duration)
    backends = [b for b in BACKENDS if b != "daqp" or _have_daqp()]
    results = []
    for N in args.horizons:
        row = {"N": N, "samples": len(states), "traction": bool(args.traction)}
        # the baseline first and last, so a drift in the machine's load shows
        plain = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(horizon=N, backend="osqp"), traction=traction)
        first = time_plain_osqp(plain, states)
        for backend in backends:
            problem = make_problem(A_d, B_d, params.torque_limit, MpcSettings(horizon=N, backend=backend), traction)
            times, iterations = time_backend(problem, states)
            med, p99, mx = stats(times)
            row.update({f"{backend}_median_s": med, f"{backend}_p99_s": p99, f"{backend}_max_s": mx,
                        f"{backend}_iterations_median": float(np.median(iterations))})
        plain_times = np.concatenate([first, time_plain_osqp(plain, states)])
        med, p99, mx = stats(plain_times)
        row.update(plain_osqp_median_s=med, plain_osqp_p99_s=p99, plain_osqp_max_s=mx)
        for backend in backends:
            row[f"ratio_{backend}_to_plain"] = row[f"{backend}_median_s"] / row["plain_osqp_median_s"]
        results.append(row)

    loop = simulate_closed_loop(params, LoopOptions("mpc"), 0.0, REFERENCE, 10.0)
    closed_loop = {"duration_s": 10.0, "sim_wall_time_s": loop.extra["sim_wall_time_s"],
                   "realtime_factor": loop.extra["realtime_factor"]}
    if args.json:
        print(json.dumps({"results": results, "closed_loop": closed_loop, "reference": list(REFERENCE)}))
        return
    print(f"MPC latency on a {args.duration:g} s closed-loop replay ({len(states)} samples), ms per sample"
          + (", with the traction bound" if args.traction else ""))
    print(f"{'N':>4} {'backend':>11} {'median':>8} {'p99':>8} {'max':>8} {'/plain':>7}")
    for r in results:
        for name in backends + ["plain_osqp"]:
            ratio = r.get(f"ratio_{name}_to_plain", 1.0)
            print(f"{r['N']:>4} {name:>11} {1e3 * r[f'{name}_median_s']:>8.3f} {1e3 * r[f'{name}_p99_s']:>8.3f}"
                  f" {1e3 * r[f'{name}_max_s']:>8.3f} {ratio:>7.3f}")
    print(f"closed loop, 10 s with MPC (N = 20): {closed_loop['sim_wall_time_s']:.2f} s wall, "
          f"{closed_loop['realtime_factor']:.1f}x real time")


def _have_daqp():
    import importlib.util

    return importlib.util.find_spec("daqp") is not None


if __name__ == "__main__":
    main()
