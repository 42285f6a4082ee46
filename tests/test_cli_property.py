"""Property: over random robot files and flag values the CLI exits 0 or 2, with no
traceback, and in bounded time (issue 13). Runs ``twabr_drake.cli.main`` in this
process (a subprocess per example would cost 2 s of start-up each)."""

import time

import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from twabr_drake.cli import main
from twabr_drake.model.params import PARAM_SPECS, packaged_params_path

GOOD = yaml.safe_load(packaged_params_path("balancebug").read_text())
EXAMPLE_TIME_LIMIT = 20.0  # s per example, generous for a loaded 2-core machine

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([0, -1, 1e-300, 1e300, 1e-9, 0.5, 2.0]),
)
values = st.one_of(numbers, st.text(max_size=30), st.booleans(), st.none(), st.lists(numbers, max_size=3))


@st.composite
def robot_texts(draw):
    kind = draw(st.sampled_from(["scaled", "scaled", "scaled", "garbage", "yaml_text", "bytes"]))
    data = dict(GOOD)
    if kind == "scaled":  # plausible robots: every key scaled, some far out of range
        for key in draw(st.lists(st.sampled_from(list(PARAM_SPECS)), max_size=6, unique=True)):
            data[key] = GOOD[key] * draw(st.sampled_from([0.5, 0.9, 1.1, 1.5, 2, 0, 0.1, 10, 1e3, -1]))
        return yaml.safe_dump(data).encode()
    if kind == "garbage":  # any value for some keys, keys missing or extra
        for key in draw(st.lists(st.sampled_from(list(PARAM_SPECS)), max_size=3, unique=True)):
            data[key] = draw(values)
        if draw(st.booleans()):
            data.pop(draw(st.sampled_from(list(PARAM_SPECS))))
        if draw(st.booleans()):
            data[draw(st.text(max_size=8))] = draw(values)
        return yaml.safe_dump(data).encode()
    if kind == "yaml_text":  # one line of the file replaced by any text
        lines = yaml.safe_dump(data).splitlines()
        lines[draw(st.integers(0, len(lines) - 1))] = draw(st.text(max_size=40))
        return "\n".join(lines).encode()
    return draw(st.binary(max_size=200))


number_text = st.one_of(
    st.floats(min_value=-2, max_value=2).map(repr),
    st.floats(min_value=-2, max_value=2).map(lambda v: f"{v:.2e}"),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(min_value=-200, max_value=200).map(lambda v: f"{v:e}"),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.sampled_from(["-1e-1", "-.5", "1e308", "-inf", "nan", "abc", "", "0x10", "1_0"]),
)


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(["linearize", "discretize", "simulate", "simulate"]))
    args = [command]
    if command == "discretize" and draw(st.booleans()):
        args += ["--Ts", draw(number_text)]
    if command in ("linearize", "discretize"):
        args += draw(st.lists(st.sampled_from(["--json", "--rotor=relative", "--equilibrium=downward"]),
                              max_size=2, unique=True))
    if command == "simulate":
        args += ["--controller", draw(st.sampled_from(["pole", "observer", "lqr"]))]
        # short runs keep the example time bounded; bad durations too
        args += ["--duration", draw(st.sampled_from(["0.05", "0.2", "0", "-1e-1", "nan", "1e-300", "abc", "1e9"]))]
        for flag in draw(st.lists(st.sampled_from(["--theta0", "--ref-x", "--ref-alpha", "--seed"]),
                                  max_size=3, unique=True)):
            args += [flag, draw(number_text)]
        args += draw(st.lists(st.sampled_from(["--noise", "--delay", "--json", "--shape-reference",
                                               "--estimator=kalman"]), max_size=3, unique=True))
    return args


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(robot=robot_texts(), argv=command_lines())
def test_cli_exits_0_or_2_without_traceback(tmp_path_factory, capsys, robot, argv):
    path = tmp_path_factory.mktemp("robot") / "robot.yaml"
    path.write_bytes(robot)
    start = time.perf_counter()
    try:
        code = main([*argv, "--params", str(path)])
    except SystemExit as exc:  # argparse: --version, or a bad flag
        code = exc.code
    elapsed = time.perf_counter() - start
    out, err = capsys.readouterr()
    event(f"{argv[0]} exit {code}")
    # simulate: 4 the robot fell over (a tilt of 1.5 rad with 0.4 N m), 5 did not settle
    assert code in ((0, 2, 4, 5) if argv[0] == "simulate" else (0, 2)), (argv, code, err)
    if code == 4:
        assert "fell over" in err
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and len(err) < 600, err
    assert elapsed < EXAMPLE_TIME_LIMIT, (argv, elapsed)
