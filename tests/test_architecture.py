"""The package's architecture, checked (issue 17): one folder adds a controller,
no controller's name outside ``controllers/``, layers import one way, no circles, function-local imports say why."""

import ast
import io
import json
import os
import textwrap
import tokenize
from pathlib import Path

import numpy as np

from conftest import REPO, run_cli

PACKAGE = REPO / "twabr_drake"
NAMES = {"pole", "observer", "lqr", "lqi", "mpc"}

TOY = '''
"""A toy controller: K = gain * ones, for the architecture test."""
import dataclasses

import numpy as np

from twabr_drake.controllers.registry import ControllerSpec, register
from twabr_drake.controllers.settings import number, setting
from twabr_drake.controllers.state_feedback import PolePlacementController


@dataclasses.dataclass(frozen=True)
class ToySettings:
    """gain : every entry of K, N m per state unit."""

    gain: float = setting(0.25, help="every entry of K", unit="N m per state unit", key="toy_gain",
                          flag="--toy-gain", metavar="G", parse=number(-10, 10))


def design(model, settings, options):
    return {"K": np.full((2, 6), settings.gain), "N": np.zeros((2, 2))}


def system(params, design, options):
    return PolePlacementController(design.K, design.N, design.Ts)


register(ControllerSpec("toy", "a toy: K = gain * ones", ToySettings, design, system))
'''


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool):
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module
            for alias in node.names:
                yield f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name


def test_one_folder_adds_a_controller_with_its_own_setting(tmp_path):
    folder = tmp_path / "plugins" / "toy"
    folder.mkdir(parents=True)
    (folder / "__init__.py").write_text(textwrap.dedent(TOY))
    env = {"TWABR_CONTROLLERS_PATH": str(tmp_path / "plugins")}
    for command in ("design", "simulate", "analyze", "robustness", "run"):
        out = run_cli(command, "--help", env=env, check=True).stdout
        assert "toy" in out and "--toy-gain" in out, command
    robot = tmp_path / "robot.yaml"
    robot.write_text((REPO / "models" / "balancebug.yaml").read_text() + "\ncontrol:\n  toy_gain: 0.5\n")
    from_file = json.loads(run_cli("design", "--params", robot, "--controller", "toy", "--json", env=env,
                                   check=True).stdout)
    np.testing.assert_array_equal(from_file["K"], np.full((2, 6), 0.5))
    from_flag = json.loads(run_cli("design", "--params", robot, "--controller", "toy", "--toy-gain", "0.75",
                                   "--json", env=env, check=True).stdout)
    np.testing.assert_array_equal(from_flag["K"], np.full((2, 6), 0.75))
    bad = run_cli("design", "--params", robot, "--controller", "toy", "--toy-gain", "11", env=env)
    assert bad.returncode == 2 and "--toy-gain" in bad.stderr
    # simulate takes it too, and its reference check judges the toy's K (unstable: refused)
    sim = run_cli("simulate", "--params", robot, "--controller", "toy", "--duration", "0.5", env=env)
    assert sim.returncode == 2 and "not stable" in sim.stderr, sim.stderr
    written = tmp_path / "g.yaml"
    run_cli("design", "--params", robot, "--controller", "toy", "--toy-gain", "0.125", "--output", written,
            env=env, check=True)
    assert "toy_gain: 0.125" in written.read_text()


def test_no_controller_name_outside_controllers():
    found = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "controllers":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in NAMES:
                found.append(f"{rel}:{node.lineno} {node.value!r}")
    assert not found, found


def test_layers_import_one_way():
    rules = {"model": ("controllers", "estimation", "simulation", "studies", "hardware", "cli", "reporting"),
             "estimation": ("controllers", "simulation", "studies", "hardware", "cli", "reporting"),
             "analysis": ("controllers", "simulation", "studies", "hardware", "cli")}
    bad = []
    for layer, forbidden in rules.items():
        for path in (PACKAGE / layer).rglob("*.py"):
            for name in _imports(path, top_level_only=False):
                if any(name.startswith(f"twabr_drake.{f}") for f in forbidden):
                    bad.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not bad, bad


def test_no_import_circles():
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {m: {n for n in _imports(p, top_level_only=True) if n in modules and n != m}
             for m, p in modules.items()}
    # a package's __init__ runs before its submodules: an import of a.b imports a too
    for m in graph:
        graph[m] |= {".".join(n.split(".")[:k]) for n in set(graph[m]) for k in range(2, n.count(".") + 1)
                     if ".".join(n.split(".")[:k]) in modules and ".".join(n.split(".")[:k]) != m
                     and not m.startswith(".".join(n.split(".")[:k]) + ".")}
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n] if n in stack else [m, n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_every_package_is_installed():
    """A non-editable install (CI's) has every package folder: pyproject.toml lists them all."""
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for p in PACKAGE.rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)


def _comment_lines(source: str) -> set:
    return {tok.start[0] for tok in tokenize.generate_tokens(io.StringIO(source).readline)
            if tok.type == tokenize.COMMENT}


def test_function_local_imports_say_why():
    """Issue 17 item 3: an import inside a function is there for a reason (start-up, an optional
    dependency, a slow module only one path needs, an import cycle) and says so: a comment on its
    line (the first line of a multi-line import) or a comment line just above it."""
    bare = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = path.read_text()
        lines = source.splitlines()
        comments = _comment_lines(source)
        for node in ast.walk(ast.parse(source)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    above = lines[sub.lineno - 2].strip() if sub.lineno > 1 else ""
                    if sub.lineno not in comments and not above.startswith("#"):
                        bare.append(f"{path.relative_to(PACKAGE)}:{sub.lineno} {lines[sub.lineno - 1].strip()}")
    assert not bare, "function-local imports without a reason comment:\n" + "\n".join(sorted(set(bare)))
