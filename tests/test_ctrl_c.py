"""Issue 31, item 5: Ctrl-C at any moment exits 130 with one line. During the first seconds
of `twabr identify`, `codegen` or `design --auto` (the imports) it gave "ImportError:
initialization failed" or a KeyboardInterrupt traceback.

The child gets SIGINT as a terminal gives it (a background CI job inherits it ignored, and
Python keeps it ignored: see tests/test_atomic_outputs.py). The delays are counted from the
moment the child runs its first line of twabr code, ``import twabr_drake.cli`` (which imports
nothing heavy): before it, Python's own start-up (its ``site`` module, and the editable
install's import finder, up to 0.1 s on a loaded machine) runs no code of the program, and a
SIGINT there gets Python's own KeyboardInterrupt traceback whatever the program does. The
real entry points (the ``twabr`` script of ``twabr_drake.cli:main``, ``python -m
twabr_drake.cli``) are signalled too, once Python has started.
"""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO

# The child: import the package (its first twabr line), say so, then run the command as the entry point does.
LAUNCH = ("import sys\nimport twabr_drake.cli as cli\nprint('up', flush=True)\nsys.argv[0] = 'twabr'\n"
          "sys.exit(cli.main())\n")
DELAYS = (0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0, 1.5)  # s after the child's first twabr line
# a search that runs for tens of seconds on any machine (the BalanceBug's default --auto ends within 4 s on a
# quiet one: signalled there, it had already finished)
LONG_AUTO = ["design", "--params", "nxtway_gs", "--controller", "lqr", "--auto", "--duration", "20"]


def _search_report(line: str) -> bool:
    """design --auto's one line when Ctrl-C stops its search (issue 30): the best so far and why."""
    return line.startswith("design --auto was interrupted (Ctrl-C) after ")


def _terminal_signals():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _log(tmp_path):
    """A tiny, valid simulate log (identify reads it after its imports)."""
    path = tmp_path / "log.csv"
    rows = ["t,meas_x,meas_alpha,meas_theta,torque_T_r,torque_T_l"]
    rows += [f"{0.01 * k!r},0.0,0.0,0.0,0.0,0.0" for k in range(400)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _commands(tmp_path):
    return {"identify": ["identify", "--log", str(_log(tmp_path))],
            "codegen": ["codegen", "--output", str(tmp_path / "gen")],
            "design --auto": LONG_AUTO}


def _interrupt(cmd, delay, wait_for_up=True):
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            preexec_fn=_terminal_signals)
    try:
        if wait_for_up:
            assert proc.stdout.readline().strip() == "up", proc.stderr.read()[-2000:]
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, err


@pytest.mark.parametrize("name", ["identify", "codegen", "design --auto"])
def test_ctrl_c_at_any_moment_of_the_start_exits_130_in_one_line(tmp_path, name):
    args = _commands(tmp_path)[name]
    for delay in DELAYS:
        code, out, err = _interrupt([sys.executable, "-c", LAUNCH, *args], delay)
        if code in (0, -signal.SIGINT) and not err.strip() and out.strip():
            # the command had done its work and said so (a quiet machine's codegen ends within 1.5 s of the
            # import): the Ctrl-C came after it, or during the interpreter's teardown, after Python restored
            # SIGINT's default, and ended it as it ends any program (a shell reports 130); nothing to clean up
            continue
        lines = err.strip().splitlines()
        # one line, after what the command said before it (design --auto's progress line, once imported)
        said = [line for line in lines[:-1] if not (name == "design --auto" and line.startswith("design --auto: "))]
        assert code == 130 and lines and not said, (name, delay, code, err[-3000:])
        assert lines[-1] in ("twabr: interrupted", f"twabr {name.split()[0]}: interrupted") or \
            _search_report(lines[-1]), (name, delay, err)
        assert "Traceback" not in err and "ImportError" not in err


def test_the_entry_points_exit_130_in_one_line(tmp_path):
    """``twabr`` (the console script of twabr_drake.cli:main, where installed) and ``python -m
    twabr_drake.cli``, signalled during the imports (0.3 s: past Python's own start-up) and later,
    mid-command (the NXTway-GS's LQR --auto runs for tens of seconds)."""
    script = shutil.which("twabr", path=os.path.dirname(sys.executable))
    entries = [[sys.executable, "-m", "twabr_drake.cli"]] + ([[script]] if script else [])
    for entry in entries:
        for delay in (0.3, 4.0):
            code, _, err = _interrupt([*entry, *LONG_AUTO], delay, wait_for_up=False)
            lines = err.strip().splitlines()
            # the interrupt's one line, after what the command said before it (design --auto's progress)
            assert code == 130 and (lines[-1] in ("twabr: interrupted", "twabr design: interrupted") or
                                    _search_report(lines[-1])), (entry, delay, code, err[-3000:])
            assert all(line.startswith("design --auto: ") for line in lines[:-1]), (entry, delay, err[-3000:])
            assert "Traceback" not in err


def test_a_caller_of_main_keeps_its_own_sigint(tmp_path):
    """main([...]) in a caller's process (tests, scripts) leaves SIGINT as it found it."""
    code = ("import signal, sys\nfrom twabr_drake.cli import main\n"
            "before = signal.getsignal(signal.SIGINT)\n"
            "assert main(['design', '--controller', 'pole', '--json']) == 0\n"
            "assert signal.getsignal(signal.SIGINT) is before is signal.default_int_handler\n"
            "print('kept')\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300,
                         preexec_fn=_terminal_signals)
    assert run.returncode == 0 and run.stdout.strip().endswith("kept"), run.stderr[-2000:]


def test_an_interrupt_inside_a_lazy_import_is_an_interrupt_not_a_bug():
    """pybind11 turns a KeyboardInterrupt in an extension's import into "ImportError:
    initialization failed", the KeyboardInterrupt its cause: exit 130 and one line, not the
    'internal error' of a bug."""
    code = ("import sys\nimport twabr_drake.cli as cli\n"
            "def lazy(args):\n"
            "    try:\n        raise KeyboardInterrupt\n"
            "    except KeyboardInterrupt as err:\n"
            "        raise ImportError('initialization failed') from err\n"
            "cli.cmd_plot = lazy\n"
            "sys.exit(cli.main(['plot', 'x.csv', '--output', '/tmp/twabr_ctrl_c_x.png']))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert run.returncode == 130, run.stderr[-2000:]
    assert run.stderr.strip().splitlines() == ["twabr plot: interrupted"]
