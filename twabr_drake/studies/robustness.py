"""Monte Carlo robustness of a design: how many of the robots one might really have does it balance?

The controller is designed once, on the nominal robot (as on the bench); each
sample is another robot (every uncertain parameter multiplied by a factor
drawn from its distribution), an initial tilt and a sensor-noise seed. A
sample succeeds when the robot does not fall and settles by the end of the
run (the ``settling_time`` of :func:`twabr_drake.simulation.metrics.step_metrics`
exists: |theta| < 0.01 rad and x, alpha inside their bands until the end).

Reported: the success rate with a 95 % Wilson score interval, the
distribution of each figure, the worst samples, and the failure drivers:
Spearman's rank correlation of each parameter factor (and theta0) with the
failure indicator (with the peak tilt ``max_abs_theta`` when all samples
succeed or all fail).

Sample i is drawn from ``numpy.random.default_rng([seed, i])``: it does not
depend on the number of samples, the workers, or where it runs.

The linear controllers (pole, observer, lqr) run on the C++ loop of
:mod:`twabr_drake.simulation.fast_loop`; MPC on the Python diagram of
:func:`~twabr_drake.simulation.closed_loop.simulate_closed_loop` with the
nominal gains.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import yaml

from twabr_drake.controllers.deadband_compensation import check_below_limit
from twabr_drake.controllers.options import control_section
from twabr_drake.errors import InputError, did_you_mean, short_repr
from twabr_drake.io_paths import atomic_write, clear_study_files, write_text_atomic
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.params import PARAM_RANGES, RobotParams
from twabr_drake.model.plant import NUM_STATES, THETA, THETA_DOT
from twabr_drake.model.yaml_input import read_yaml
from twabr_drake.simulation.closed_loop import LoopOptions, design, simulate_closed_loop
from twabr_drake.simulation.fast_loop import simulate_fast_loop
from twabr_drake.simulation.metrics import FELL_ANGLE
from twabr_drake.studies.roa import RECOVERY_TIME, recovered, tilt_range

# Scaled by --uncertainty: the masses, lengths, inertias and frictions (the
# estimates); g and the gear ratio are known.
UNCERTAIN_PARAMS = tuple(k for k in DYNAMIC_PARAMS if k not in ("g", "gamma"))
DISTRIBUTIONS = ("uniform", "normal")
NORMAL_CLIP_SIGMAS = 3.0  # normal factors are clipped to mean +- 3 std
DEFAULT_THETA0 = (-0.1, 0.1)  # rad
Z95 = 1.959963984540054  # standard normal 97.5 % quantile
NUM_WORST = 5
SEED_LIMIT = 2**31 - 1
# The actuator nonidealities a spec may vary (values, not factors) and the keys of a spec file.
NONIDEAL_KEYS = tuple(f.name for f in dataclasses.fields(Nonidealities))
SPEC_KEYS = ("parameters", "theta0", "nonidealities")
DISTRIBUTION_METRICS = ("settling_time", "final_error_x", "final_error_alpha", "final_error_theta",
                        "max_abs_theta", "max_abs_torque", "saturated_fraction")


@dataclasses.dataclass(frozen=True)
class Factor:
    """Distribution of one parameter's factor (multiplies the nominal value).

    ``uniform``: U(a, b), 0 < a <= b. ``normal``: N(a, b^2) (mean a, std b),
    clipped to a +- 3 b, which must stay > 0.
    """

    kind: str
    a: float
    b: float

    def __post_init__(self):
        if self.kind not in DISTRIBUTIONS:
            raise InputError(f"distribution must be one of {DISTRIBUTIONS}, got {self.kind!r}"
                             f"{did_you_mean([self.kind], DISTRIBUTIONS)}")
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            raise InputError(f"{self.kind} factor bounds must be finite, got [{self.a}, {self.b}]")
        if self.kind == "uniform" and not 0 < self.a <= self.b:
            raise InputError(f"uniform factor needs 0 < low <= high, got [{self.a}, {self.b}]")
        if self.kind == "normal" and not (self.b >= 0 and self.a - NORMAL_CLIP_SIGMAS * self.b > 0):
            raise InputError(f"normal factor needs std >= 0 and mean - 3 std > 0, got mean {self.a}, std {self.b}")

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        lo, hi = self.a - NORMAL_CLIP_SIGMAS * self.b, self.a + NORMAL_CLIP_SIGMAS * self.b
        return float(np.clip(rng.normal(self.a, self.b), lo, hi))


@dataclasses.dataclass(frozen=True)
class Spread:
    """Distribution of one actuator nonideality's value itself (N m or rad; its nominal is 0,
    so it is not a factor). ``uniform``: U(a, b), 0 <= a <= b. ``normal``: N(a, b^2) clipped
    to [max(0, a - 3 b), a + 3 b]. Every value it can draw is within the key's range
    (:class:`~twabr_drake.model.actuators.nonideal.Nonidealities`)."""

    name: str
    kind: str
    a: float
    b: float

    def __post_init__(self):
        if self.name not in NONIDEAL_KEYS:
            raise InputError(f"cannot vary nonideality {self.name!r}{did_you_mean([self.name], NONIDEAL_KEYS)}; "
                             f"allowed are {list(NONIDEAL_KEYS)}")
        if self.kind not in DISTRIBUTIONS:
            raise InputError(f"{self.name}: distribution must be one of {DISTRIBUTIONS}, got {self.kind!r}"
                             f"{did_you_mean([self.kind], DISTRIBUTIONS)}")
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            raise InputError(f"{self.name}: bounds must be finite, got [{self.a}, {self.b}]")
        if self.kind == "uniform" and not 0 <= self.a <= self.b:
            raise InputError(f"{self.name}: uniform needs 0 <= low <= high, got [{self.a}, {self.b}]")
        if self.kind == "normal" and not (self.b >= 0 and self.a >= 0):
            raise InputError(f"{self.name}: normal needs mean >= 0 and std >= 0, got mean {self.a}, std {self.b}")
        Nonidealities(**{self.name: self.bounds[1]})  # the largest value it can draw, in the key's range

    @property
    def bounds(self) -> tuple:
        if self.kind == "uniform":
            return self.a, self.b
        return max(0.0, self.a - NORMAL_CLIP_SIGMAS * self.b), self.a + NORMAL_CLIP_SIGMAS * self.b

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return float(np.clip(rng.normal(self.a, self.b), *self.bounds))


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """What varies: parameter factors (name -> Factor), the initial tilt range (rad) and the
    actuator's nonidealities (name -> Spread: ``deadband`` N m, ``backlash`` rad,
    ``coulomb_friction`` N m; a study with any runs sample by sample on the Python loop)."""

    factors: dict
    theta0: tuple = DEFAULT_THETA0
    nonideal: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        unknown = [k for k in self.factors if k not in DYNAMIC_PARAMS]
        if unknown:
            raise InputError(f"cannot vary {unknown}{did_you_mean(unknown, DYNAMIC_PARAMS)}; "
                             f"allowed parameters are {list(DYNAMIC_PARAMS)}")
        lo, hi = self.theta0
        if not (-FELL_ANGLE < lo <= hi < FELL_ANGLE):
            raise InputError(f"theta0 range must satisfy -pi/2 < A <= B < pi/2 rad, got {lo},{hi}")


def uniform_spec(fraction: float, theta0=DEFAULT_THETA0) -> StudySpec:
    """Every parameter of ``UNCERTAIN_PARAMS`` scaled by U(1 - fraction, 1 + fraction)."""
    if not (math.isfinite(fraction) and 0 <= fraction < 1):
        raise InputError(f"uncertainty must be in [0, 1), got {fraction!r}")
    return StudySpec({k: Factor("uniform", 1 - fraction, 1 + fraction) for k in UNCERTAIN_PARAMS}, tuple(theta0))


def load_spec(path, theta0=None) -> StudySpec:
    """A study spec from YAML::

        parameters:            # factor distributions, multiplying the nominal value
          M: {uniform: [0.8, 1.2]}
          l: {normal: [1.0, 0.05]}    # mean, std
        theta0: [-0.1, 0.1]     # rad, optional (``--theta0`` overrides it)
        nonidealities:          # optional: the actuator's, as values (N m, rad), not factors
          deadband: {uniform: [0.0, 0.03]}     # N m
          backlash: {uniform: [0.0, 0.0175]}   # rad (1 deg)
          coulomb_friction: {normal: [0.005, 0.001]}  # N m, clipped at 0 and mean + 3 std

    The file is read as a robot file is (:func:`twabr_drake.model.yaml_input.read_yaml`:
    a small regular UTF-8 file, bounded aliases and depth, no duplicate keys,
    numbers as numbers).
    """
    data = read_yaml(path, "spec file")
    if not isinstance(data, dict) or not isinstance(data.get("parameters"), dict):
        raise InputError(f"{path}: expected a mapping with a 'parameters' mapping")
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise InputError(f"{path}: unknown key(s) {unknown}{did_you_mean(unknown, list(SPEC_KEYS))}; "
                         f"allowed keys are {list(SPEC_KEYS)}")
    factors = {}
    for name, entry in data["parameters"].items():
        if not (isinstance(entry, dict) and len(entry) == 1):
            raise InputError(f"{path}: parameter {name!r} needs one of {{uniform: [low, high]}}, "
                             "{normal: [mean, std]}")
        (kind, bounds), = entry.items()
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(_is_number(v) for v in bounds)):
            raise InputError(f"{path}: parameter {short_repr(name)}: {short_repr(kind)} needs two numbers, "
                             f"got {short_repr(bounds)}")
        try:
            factors[name] = Factor(kind, float(bounds[0]), float(bounds[1]))
        except ValueError as err:
            raise InputError(f"{path}: parameter {name!r}: {err}") from None
    if theta0 is None:
        theta0 = data.get("theta0", DEFAULT_THETA0)
        if not (isinstance(theta0, list | tuple) and len(theta0) == 2 and all(_is_number(v) for v in theta0)):
            raise InputError(f"{path}: theta0 must be two numbers [A, B] (rad), got {short_repr(theta0)}")
    nonideal = _spreads(path, data.get("nonidealities", {}))
    try:
        return StudySpec(factors, (float(theta0[0]), float(theta0[1])), nonideal)
    except ValueError as err:
        raise InputError(f"{path}: {err}") from None


def _spreads(path, section) -> dict:
    """The ``nonidealities:`` mapping of a spec file: name -> Spread."""
    if not isinstance(section, dict):
        raise InputError(f"{path}: nonidealities must be a mapping of {list(NONIDEAL_KEYS)} to "
                         f"{{uniform: [low, high]}} or {{normal: [mean, std]}}, got {short_repr(section)}")
    spreads = {}
    for name, entry in section.items():
        if not (isinstance(entry, dict) and len(entry) == 1):
            raise InputError(f"{path}: nonideality {short_repr(name)} needs one of {{uniform: [low, high]}}, "
                             "{normal: [mean, std]} (values in N m or rad)")
        (kind, bounds), = entry.items()
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(_is_number(v) for v in bounds)):
            raise InputError(f"{path}: nonideality {short_repr(name)}: {short_repr(kind)} needs two numbers, "
                             f"got {short_repr(bounds)}")
        try:
            spreads[name] = Spread(str(name), kind, float(bounds[0]), float(bounds[1]))
        except ValueError as err:
            raise InputError(f"{path}: nonidealities: {err}") from None
    return spreads


def _is_number(value):
    return isinstance(value, int | float) and not isinstance(value, bool)


MAX_REDRAWS = 1000


def make_tasks(spec: StudySpec, samples: int, seed: int, nominal: RobotParams | None = None) -> list[dict]:
    """The samples' draws: factors, theta0 (rad), noise seed; sample i from rng([seed, i]).

    With ``nominal``, factors are drawn again (from the same generator) until the
    sampled robot is a physical one (``check_combination``: e.g. inertias that
    satisfy the triangle inequality): independent scalings can break it."""
    if samples < 1:
        raise InputError(f"samples must be >= 1, got {samples!r}")
    tasks = []
    for i in range(samples):
        rng = np.random.default_rng([seed, i])
        for _ in range(MAX_REDRAWS):
            factors = {k: f.draw(rng) for k, f in spec.factors.items()}
            try:
                if nominal is not None:
                    sampled_params(nominal, factors)
                break
            except ValueError:
                continue
        else:
            raise InputError(f"no physical robot in {MAX_REDRAWS} draws of sample {i}: the spread is too wide")
        theta0 = float(rng.uniform(*spec.theta0)) if spec.theta0[0] < spec.theta0[1] else float(spec.theta0[0])
        task = {"index": i, "factors": factors, "theta0": theta0, "seed": int(rng.integers(0, SEED_LIMIT))}
        if spec.nonideal:  # drawn last: a study without them draws what it drew before
            task["nonideal"] = {k: s.draw(rng) for k, s in spec.nonideal.items()}
        tasks.append(task)
    return tasks


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Everything a worker needs to run a sample (picklable)."""

    nominal: RobotParams
    gains: object  # closed_loop.Design, designed on ``nominal``
    options: LoopOptions  # controller, noise, delay (the seed comes from each task)
    reference: tuple = (0.0, 0.0)
    duration: float = 10.0
    roa: bool = False
    roa_tolerance: float = 1e-3
    roa_theta_dot0: float = 0.0


def make_config(nominal: RobotParams, options: LoopOptions, reference=(0.0, 0.0), duration: float = 10.0,
                roa: bool = False, roa_tolerance: float = 1e-3, roa_theta_dot0: float = 0.0) -> StudyConfig:
    """Design the controller on the nominal robot, once."""
    if not (math.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    check_below_limit(options.deadband_compensation, nominal.torque_limit)  # before any sample runs
    return StudyConfig(nominal, design(nominal, options), options, tuple(float(v) for v in reference),
                       float(duration), roa, roa_tolerance, roa_theta_dot0)


def sampled_params(nominal: RobotParams, factors: dict) -> RobotParams:
    return nominal.replace(**{k: getattr(nominal, k) * f for k, f in factors.items()})


def run_loop(config: StudyConfig, params: RobotParams, seed: int, initial_state, reference, duration,
             nonideal: dict | None = None) -> dict:
    """One closed-loop run of the nominal design on robot ``params``: the figures of ``step_metrics``
    (and ``limit_cycle`` with ``nonideal``: {name: value} of the actuator's nonidealities, which run
    on the Python loop: the C++ loop has none)."""
    options = config.options
    if nonideal:
        looped = dataclasses.replace(options, seed=seed, nonideal=Nonidealities(**nonideal))
        result = simulate_closed_loop(params, looped, reference=reference, duration=duration,
                                      initial_state=initial_state, gains=config.gains)
        return {**result.metrics, "limit_cycle": result.extra["limit_cycle"]}
    # the all-C++ loop where the controller has a C++ block (its plant takes the torque: not an actuator's command,
    # nonidealities or a deadband compensation)
    if options.spec.fast_block is not None and not options.python_loop_only:
        run = simulate_fast_loop(params, config.gains, options.controller, reference=reference, duration=duration,
                                 noise=options.noise, delay=options.delay, seed=seed,
                                 use_observer=options.use_observer, initial_state=initial_state,
                                 rotor=options.rotor)
        return run.metrics
    result = simulate_closed_loop(params, dataclasses.replace(options, seed=seed), reference=reference,
                                  duration=duration, initial_state=initial_state, gains=config.gains)
    return result.metrics


def initial_state(theta0, theta_dot0=0.0):
    x0 = np.zeros(NUM_STATES)
    x0[THETA], x0[THETA_DOT] = theta0, theta_dot0
    return x0


def run_sample(config: StudyConfig, task: dict) -> dict:
    """One row: index, seed, theta0, the sampled parameter values, the metrics (and the sample's ROA)."""
    params = sampled_params(config.nominal, task["factors"])
    nonideal = task.get("nonideal")
    m = run_loop(config, params, task["seed"], initial_state(task["theta0"]), config.reference, config.duration,
                 nonideal)
    row = sample_row(task, params, m)
    if config.roa:
        lo, hi = tilt_range(lambda th: recovers(config, params, task["seed"], th, config.roa_theta_dot0, nonideal),
                            config.roa_tolerance)
        row.update(roa_theta0_min=lo, roa_theta0_max=hi)
    return row


def run_samples(config: StudyConfig, tasks: list) -> list[dict]:
    """The rows of :func:`run_sample` for a chunk of tasks: on the batch simulator
    (:mod:`twabr_drake.studies.batch`, all the chunk's samples together) when the
    controller has a linear law, else one by one. Batched (``executors.run_chunk``)."""
    from twabr_drake.studies import batch  # start-up: studies.batch loads only for batched runs

    if batch.runs_on_batch(config.options) and not any(task.get("nonideal") for task in tasks):
        return batch.sample_rows(config, tasks)
    return [run_sample(config, task) for task in tasks]


def _on_batch(config: StudyConfig) -> bool:
    """Big chunks only where the batch simulator runs them (sample by sample, e.g. MPC, a chunk
    is no faster for being big, and an interrupted study keeps only its finished chunks)."""
    from twabr_drake.studies import batch  # start-up: studies.batch loads only for batched runs

    return batch.runs_on_batch(config.options)


run_samples.batched = _on_batch  # executors: takes a chunk; big chunks when _on_batch(config)


def sample_row(task: dict, params: RobotParams, m: dict) -> dict:
    """The row of a sample from its task, its robot and the figures of its run."""
    settled = m["settling_time"] is not None
    row = {"index": task["index"], "seed": task["seed"], "theta0": task["theta0"]}
    row.update({k: getattr(params, k) for k in task["factors"]})
    row.update(task.get("nonideal", {}))
    row.update(success=bool(settled and not m["fell"]), fell=m["fell"], settled=settled,
               settling_time=m["settling_time"], final_error_x=m["final_error"][0],
               final_error_alpha=m["final_error"][1], final_error_theta=m["final_error"][2],
               max_abs_theta=m["max_abs_theta"], max_abs_torque=m["max_abs_torque"],
               saturated_fraction=m["saturated_fraction"])
    if "nonideal" in task:  # the tilt's limit cycle (rad; None: none), what a nonideality leaves
        cycle = m.get("limit_cycle")
        row["limit_cycle_amplitude_theta"] = None if cycle is None else cycle["amplitude_theta"]
    return row


def recovers(config: StudyConfig, params: RobotParams, seed: int, theta0: float, theta_dot0: float = 0.0,
             nonideal: dict | None = None) -> bool:
    """Recovery from tilt ``theta0`` (rad) and rate ``theta_dot0`` (rad/s) with zero reference
    (:func:`twabr_drake.studies.roa.recovered`: never past the fall angle, and upright,
    |theta| < 0.01 rad, for the last ``RECOVERY_HOLD`` s of ``RECOVERY_TIME``)."""
    m = run_loop(config, params, seed, initial_state(theta0, theta_dot0), (0.0, 0.0), RECOVERY_TIME, nonideal)
    return recovered(m)


# ---------------------------------------------------------------- summary

def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for z = 1.96)."""
    if n < 1:
        raise InputError(f"need at least one sample, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _distribution(values):
    values = np.array([v for v in values if v is not None], dtype=float)
    if values.size == 0:
        return {"count": 0}
    q = np.percentile(values, [0, 5, 50, 95, 100])
    return {"count": int(values.size), "min": q[0], "p05": q[1], "median": q[2], "p95": q[3], "max": q[4],
            "mean": float(np.mean(values))}


def drivers(rows: list[dict], names) -> tuple[str, list[dict]]:
    """Spearman rank correlation of each varied parameter (and theta0) with the failure
    indicator, or with ``max_abs_theta`` if all samples succeed or all fail;
    sorted by |rho|. Returns (target, [{parameter, spearman_rho, p_value}])."""
    from scipy.stats import spearmanr  # scipy.stats: slow to import; only for the drivers' ranking

    failed = np.array([not r["success"] for r in rows], dtype=float)
    if 0 < failed.sum() < len(rows):
        target, y = "failure", failed
    else:
        target, y = "max_abs_theta", np.array([r["max_abs_theta"] for r in rows], dtype=float)
    out = []
    if len(rows) >= 3 and np.ptp(y) > 0:
        for name in (*names, "theta0"):
            x = np.array([r[name] for r in rows], dtype=float)
            if np.ptp(x) == 0:
                continue
            rho, p = spearmanr(x, y)
            out.append({"parameter": name, "spearman_rho": float(rho), "p_value": float(p)})
    out.sort(key=lambda d: -abs(d["spearman_rho"]))
    return target, out


def summarize(rows: list[dict], spec: StudySpec) -> dict:
    """The study's report (the JSON of ``twabr robustness``).

    ``rows`` may be a :class:`~twabr_drake.studies.executors.TaskRows` of an
    interrupted study: the report is then of the samples that finished, and says
    so (``"interrupted": true``, ``samples_requested``, the signal or the
    executor's error). With no finished sample the rates are ``null``."""
    n = len(rows)
    successes = sum(r["success"] for r in rows)
    lo, hi = wilson_interval(successes, n) if n else (None, None)
    failed = [r for r in rows if not r["success"]]
    worst = sorted(rows, key=lambda r: (r["success"], -r["max_abs_theta"]))[:NUM_WORST]
    target, ranked = drivers(rows, [*spec.factors, *spec.nonideal]) if n else ("failure", [])
    summary = {
        "samples": n, "successes": successes, "success_rate": successes / n if n else None,
        "success_rate_ci95": [lo, hi] if n else None, "ci_method": "wilson",
        "failures": len(failed), "failed_indices": [r["index"] for r in failed],
        "worst": worst, "drivers": ranked, "drivers_target": target, "drivers_method": "spearman",
        "metrics": {k: _distribution(r[k] for r in rows) for k in DISTRIBUTION_METRICS},
        "varied": {k: dataclasses.asdict(f) for k, f in spec.factors.items()}, "theta0_range": list(spec.theta0),
    }
    if spec.nonideal:  # values, not factors: N m (deadband, coulomb_friction), rad (backlash)
        summary["varied_nonidealities"] = {k: {"kind": s.kind, "a": s.a, "b": s.b}
                                           for k, s in spec.nonideal.items()}
        summary["metrics"]["limit_cycle_amplitude_theta"] = _distribution(
            r.get("limit_cycle_amplitude_theta") for r in rows)
    summary.update(interruption(rows))
    return summary


def interruption(rows) -> dict:
    """``interrupted`` (bool), and for an unfinished study ``samples_requested``,
    ``interrupted_by`` (the signal) or ``error`` (one line)."""
    total = getattr(rows, "total", len(rows))
    signal_name, error = getattr(rows, "interrupted", None), getattr(rows, "error", None)
    out = {"interrupted": signal_name is not None or error is not None}
    if out["interrupted"]:
        out["samples_requested"] = total
        if signal_name is not None:
            out["interrupted_by"] = signal_name
        if error is not None:
            out["error"] = error
    return out


# ---------------------------------------------------------------- files

def replay_command(path, config: StudyConfig, row: dict) -> str:
    """The ``twabr simulate`` command that runs sample ``row`` again."""
    o = config.options
    flags = [f"--controller {o.controller}", f"--estimator {o.estimator}", f"--rotor {o.rotor}"]
    flags += ["--observer"] if o.use_observer else []
    flags += ["--noise"] if o.noise is not None else []
    flags += ["--delay"] if o.delay else []
    return (f"twabr simulate --params {path} {' '.join(flags)} --seed {row['seed']} --theta0 {row['theta0']!r} "
            f"--ref-x {config.reference[0]!r} --ref-alpha {config.reference[1]!r} --duration {config.duration!r}")


def write_outputs(directory, rows: list[dict], config: StudyConfig, nominal_source: str,
                  overwrite: bool = False) -> list[Path]:
    """``DIR/samples.csv`` (one row per sample) and ``DIR/fail_NNNN.yaml`` per failure.

    Each failure file is the sampled robot with every lab key (so ``--params``
    loads it); its header holds what else the replay needs: the nominal robot
    the gains were designed on, theta0, the noise seed, the loop options.
    Every file is written atomically (:func:`twabr_drake.io_paths.atomic_write`).
    ``overwrite``: an earlier study's files in ``DIR`` are removed first, so two
    studies never mix their failure files. Returns the failure files.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if overwrite:
        clear_study_files(directory)
    columns = list(rows[0]) if rows else ["index", "seed", "theta0"]
    with atomic_write(directory / "samples.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row[k] is None else (repr(row[k]) if isinstance(row[k], float) else row[k])
                             for k in columns})
    o = config.options
    files = []
    for row in rows:
        if row["success"]:
            continue
        path = directory / f"fail_{row['index']:04d}.yaml"
        robot = dataclasses.asdict(config.nominal)
        robot.update({k: row[k] for k in robot if k in row})
        header = "\n".join([
            f"# twabr robustness, sample {row['index']}: failed (fell: {row['fell']}, "
            f"max |theta| {row['max_abs_theta']:.6g} rad)",
            f"# gains designed on the nominal robot {nominal_source}; controller {o.controller}, "
            f"estimator {o.estimator}, noise {o.noise is not None}, delay {o.delay}",
            f"# theta0 {row['theta0']!r} rad, noise seed {row['seed']}, reference {list(config.reference)}, "
            f"duration {config.duration} s",
            f"# replay: {replay_command(path, config, row)}",
        ])
        body = {k: robot[k] for k in PARAM_RANGES}
        body["nominal"] = dataclasses.asdict(config.nominal)  # the gains are designed on it, as in the study
        body["control"] = control_section(o)
        if o.noise is not None:
            body["sensors"] = dataclasses.asdict(o.noise)
        nonideal = {k: row[k] for k in NONIDEAL_KEYS if k in row}
        if nonideal:  # the sample's nonidealities: simulate --params reads them from actuator:
            body["actuator"] = nonideal
        write_text_atomic(path, header + "\n" + yaml.safe_dump(body, sort_keys=False))
        files.append(path)
    return files


def _json_value(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def write_summary(directory, summary: dict) -> Path:
    """``DIR/summary.json``: the study's report (as ``--json`` prints it), written atomically."""
    path = Path(directory) / "summary.json"
    return write_text_atomic(path, json.dumps(summary, default=_json_value, indent=1) + "\n")
