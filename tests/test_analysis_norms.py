"""analyze without python-control: the H-infinity norm through slycot and step_info, against python-control."""

import numpy as np
import pytest

from twabr_drake.analysis.margins import hinf_norm
from twabr_drake.analysis.report import step_info


def _stable_discrete(rng, n, m, p):
    A = rng.normal(size=(n, n))
    A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))


@pytest.mark.parametrize("seed", range(5))
def test_hinf_norm_equals_control_linfnorm(seed):
    import control

    rng = np.random.default_rng(seed)
    A, B, C, D = _stable_discrete(rng, 6 + seed, 2, 2)
    if seed == 0:
        D = np.zeros_like(D)  # the D = 0 branch
    Ts = 0.01
    expected, frequency = control.linfnorm(control.ss(A, B, C, D, Ts))
    got, got_frequency = hinf_norm(A, B, C, D, Ts)
    assert got == pytest.approx(float(expected), rel=1e-9)
    assert got_frequency == pytest.approx(float(frequency), rel=1e-6, abs=1e-9)
    # and independently: no frequency on a fine grid of the unit circle exceeds it
    w = np.linspace(0, np.pi, 4001)
    peak = max(np.linalg.svd(C @ np.linalg.solve(np.exp(1j * x) * np.eye(A.shape[0]) - A, B) + D,
                             compute_uv=False)[0] for x in w)
    assert peak <= got * (1 + 1e-9) and peak >= got * 0.99


def test_disk_margin_of_the_designed_loop_matches_control(params):
    import control

    from twabr_drake.analysis.margins import disk_margin, loop_at_plant_input, observer_feedback
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.options import LoopOptions

    d = design(params, LoopOptions("observer"))
    C = np.eye(6)[[0, 2, 4]]
    loop = loop_at_plant_input(d.A_d, d.B_d, observer_feedback(d.A_d, d.B_d, d.K, d.L, C), d.Ts)
    F = loop.closed_loop()
    peak, _ = control.linfnorm(control.ss(F, loop.B_L, -loop.C_L, np.eye(2) / 2, loop.Ts))
    assert disk_margin(loop).alpha == pytest.approx(1 / float(peak), rel=1e-9)


@pytest.mark.parametrize("case", ["overshoot", "undershoot", "negative", "unsettled"])
def test_step_info_equals_control(case):
    import control

    t = np.arange(0, 10.01, 0.01)
    target = {"negative": -1.5}.get(case, 1.0)
    y = target * (1 - np.exp(-t) * (np.cos(3 * t) + 0.3 * np.sin(3 * t)))
    if case == "undershoot":
        y = y - 0.4 * target * np.sin(np.pi * np.minimum(t, 1.0))
    if case == "unsettled":
        y = y + 0.05 * target * np.sin(t)
    got = step_info(t, y, target)
    expected = control.step_info(y, timepts=t, final_output=target)
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert got[key] == pytest.approx(float(value), rel=1e-12, abs=1e-12, nan_ok=True), key


def test_analyze_imports_no_python_control():
    import subprocess
    import sys

    code = ("import sys, json; from twabr_drake.cli import main; main(['analyze', '--controller', 'observer', "
            "'--json']); print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('control', 'matplotlib'))), file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert proc.stderr.strip().splitlines()[-1] == "[]"


def test_brent_methods_give_scipys_numbers():
    import scipy.optimize

    from twabr_drake.analysis.scalar_search import brentq, minimize_bounded

    functions = [(lambda x: np.cos(x) - x, 0.0, 1.0), (lambda x: x**3 - 2 * x - 5, 2.0, 3.0),
                 (lambda x: np.exp(x) - 10, -1.0, 4.0), (lambda x: np.tanh(50 * (x - 0.3)), 0.0, 1.0)]
    for f, a, b in functions:
        assert brentq(f, a, b, xtol=1e-14) == scipy.optimize.brentq(f, a, b, xtol=1e-14)
    for f, a, b in [(lambda x: (x - 0.7) ** 2 + 0.1 * np.sin(9 * x), 0.0, 2.0), (lambda x: abs(x - 0.25), 0.0, 1.0),
                    (lambda x: -np.exp(-x * x), -1.0, 3.0)]:
        expected = scipy.optimize.minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": 1e-14})
        assert minimize_bounded(f, a, b, xatol=1e-14) == (expected.x, expected.fun)


def test_analyze_imports_no_scipy_optimize():
    # with the gains cached (the first run places them: scipy.signal, and scipy.optimize to check)
    import subprocess
    import sys

    from conftest import run_cli

    run_cli("analyze", "--controller", "observer", "--json", check=True)
    code = ("import sys; from twabr_drake.cli import main; main(['analyze', '--controller', 'observer', '--json']); "
            "print('scipy.optimize' in sys.modules, file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert proc.stderr.strip().splitlines()[-1] == "False"
