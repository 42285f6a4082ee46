"""``docs/api.md``'s example runs as written, and the public API's names resolve."""

import contextlib
import io
import os
import re

import numpy as np
import pytest

from conftest import REPO, run_cli


def test_the_api_example_runs(tmp_path):
    text = (REPO / "docs" / "api.md").read_text()
    shell = re.findall(r"```bash\n(.*?)```", text, re.S)[0].split()
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    assert shell[:2] == ["twabr", "design"]
    run_cli(*[tmp_path / a if a == "g.yaml" else a for a in shell[1:]], check=True)
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with contextlib.redirect_stdout(out):
            namespace = {}
            exec(compile(code, "docs/api.md", "exec"), namespace)
    finally:
        os.chdir(cwd)
    error = float(re.search(r"after 10 s: ([\d.]+) m", out.getvalue()).group(1))
    # Independently: the sampled loop's frequency response from x_r to x at 0.5 rad/s,
    # C (zI - (A_d - B_d K))^-1 B_d N (the estimator is not excited by the reference),
    # gives the steady error amplitude 0.2 |1 - G|; the run matches it, and stays up.
    import twabr_drake as tw

    d = tw.design(namespace["robot"].params, namespace["options"])
    Ts = d.Ts
    z = np.exp(1j * 0.5 * Ts)
    G = (np.linalg.solve(z * np.eye(6) - (d.A_d - d.B_d @ d.K), d.B_d @ d.N))[0, 0]
    assert error == pytest.approx(0.2 * abs(1 - G), rel=0.05), (error, 0.2 * abs(1 - G))
    assert np.max(np.abs(namespace["log"].data()[4][namespace["t"] > 1.0])) < 0.2


def test_the_public_api_resolves():
    import twabr_drake as tw

    for name in tw.__all__:
        assert getattr(tw, name) is not None, name
    with pytest.raises(AttributeError):
        tw.no_such_name


def test_set_initial_state_refuses_another_subsystems_context():
    import twabr_drake as tw
    from twabr_drake.errors import InputError

    params = tw.load_robot().params
    loop = tw.build_closed_loop(params, tw.LoopOptions("observer"))
    context = loop.diagram.CreateDefaultContext()
    controller_context = loop.controller.GetMyContextFromRoot(context)
    with pytest.raises(InputError, match="root context"):
        tw.set_initial_state(loop.plant, controller_context, np.zeros(6))
    tw.set_initial_state(loop.plant, loop.plant.GetMyMutableContextFromRoot(context), [0, 0, 0, 0, 0.1, 0])
    assert loop.plant.GetOutputPort("state").Eval(loop.plant.GetMyContextFromRoot(context))[4] == 0.1
