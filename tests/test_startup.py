"""Fast start: the cached derivation, the cached placement, lazy imports, the start-up benchmark."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO

from twabr_drake.model import derivation, dynamics

HEAVY = ("sympy", "scipy.signal", "scipy.optimize", "control", "matplotlib")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TWABR_CACHE_DIR", str(tmp_path))
    dynamics.numeric_dynamics.cache_clear()
    yield tmp_path
    dynamics.numeric_dynamics.cache_clear()


def random_arguments(seed):
    rng = np.random.default_rng(seed)
    return [*rng.uniform(-2, 2, 7), *rng.uniform(0.01, 2, len(derivation.DYNAMIC_PARAMS))]


@pytest.mark.parametrize("rotor", ["lab", "relative"])
def test_cached_code_is_the_derivation(cache, rotor):
    for module in ("math", "numpy"):
        cold = dynamics.numeric_dynamics(rotor, module)
        dynamics.numeric_dynamics.cache_clear()
        warm = dynamics.numeric_dynamics(rotor, module)  # read back from the file
        direct = derivation.numeric_dynamics(rotor, module)
        for seed in range(5):
            args = random_arguments(seed)
            assert np.allclose(warm(*args), direct(*args), rtol=1e-13, atol=0)
            assert np.allclose(cold(*args), direct(*args), rtol=1e-13, atol=0)
    assert len(list(cache.glob(f"dynamics_{rotor}_*.py"))) == 2


def test_a_changed_derivation_is_not_served_a_stale_cache(cache, tmp_path, monkeypatch):
    args = random_arguments(0)
    want = derivation.numeric_dynamics("lab", "math")(*args)
    # a stale entry under the current key (e.g. written by another version): refused by its header
    key = dynamics.derivation_key()
    dynamics.cache_path("lab", "math", key).write_text(
        "# twabr-drake derivation stale\ndef _lambdifygenerated(*a):\n    return [0.0, 0.0, 0.0]\n")
    assert np.allclose(dynamics.numeric_dynamics("lab", "math")(*args), want)
    # a changed derivation source has another key and another file
    changed = tmp_path / "derivation.py"
    changed.write_bytes(derivation.__loader__.get_data(derivation.__file__) + b"\n# changed\n")
    monkeypatch.setattr(dynamics, "_SOURCES", (changed,))
    assert dynamics.derivation_key() != key
    dynamics.numeric_dynamics.cache_clear()
    assert np.allclose(dynamics.numeric_dynamics("lab", "math")(*args), want)
    assert dynamics.cache_path("lab", "math", dynamics.derivation_key()).exists()


def test_a_corrupt_placement_cache_entry_is_replaced(cache, params):
    from twabr_drake.analysis.discretize import discretize
    from twabr_drake.analysis.linearize import linearize
    from twabr_drake.controllers import pole as pp

    A_d, B_d = discretize(*linearize(params), params.sample_time)
    K = pp.place_discrete(A_d, B_d, pp.DEFAULT_POLES, params.sample_time)
    (entry,) = cache.glob("place_*.npy")
    np.save(entry, np.zeros_like(K))  # a wrong gain under the right name
    again = pp.place_discrete(A_d, B_d, pp.DEFAULT_POLES, params.sample_time)
    z = np.exp(np.array(pp.DEFAULT_POLES) * params.sample_time)
    assert np.allclose(np.sort(np.linalg.eigvals(A_d - B_d @ again).real), np.sort(z), atol=1e-9)
    entry.write_bytes(b"not a numpy file")
    assert np.allclose(pp.place_discrete(A_d, B_d, pp.DEFAULT_POLES, params.sample_time), again)


@pytest.mark.parametrize("argv", [["linearize", "--json"], ["simulate", "--duration", "0.1"]], ids=lambda a: a[0])
def test_commands_do_not_import_the_heavy_modules(argv):
    code = ("import sys, contextlib, io\nfrom twabr_drake.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    main({argv!r})\n"
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    for _ in range(2):  # the first run may fill the caches
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
        assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def test_startup_benchmark_reports_its_ratios():
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "startup.py"), "--repeat", "1", "--json"],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"linearize_ratio", "simulate_ratio"} <= set(out)
    print("startup ratios:", out)
