"""The ``twabr`` command line (entry point ``twabr_drake.cli:main``; also ``python -m
twabr_drake.cli``): one module per command, the shared flags in :mod:`twabr_drake.cli.common`,
the parser in :mod:`twabr_drake.cli.commands`.

Every sub-command takes ``--params FILE`` (default: the packaged BalanceBug) and
prints a readable report, or one JSON object on stdout with ``--json``. Bad
input is one line on stderr and exit code 2.

Ctrl-C at any moment is exit code 130 and one line on stderr. This module imports
nothing heavy, so :func:`main` starts within milliseconds of Python: it makes a Ctrl-C
during the seconds of imports that follow (Drake, SciPy, the command modules) an exit
130 of one line (a KeyboardInterrupt there gave a traceback, or, inside an extension
module, "ImportError: initialization failed"), then lets the commands handle it as a
KeyboardInterrupt. The names of :mod:`twabr_drake.cli.commands` (``build_parser``,
``cmd_run``, ``EXIT_FAULT``, ...) are this package's too, imported on first use.
"""

from __future__ import annotations

import _signal  # the C functions: signal.signal's Python wrapper could itself be interrupted
import importlib
import os
import sys

EXIT_INTERRUPTED = 130
_COMMANDS = "twabr_drake.cli.commands"


def _exit_interrupted(signum, frame):
    """SIGINT while nothing is to be cleaned up (the imports, the exit): one line, exit 130."""
    try:
        os.write(2, b"twabr: interrupted\n")
    finally:
        os._exit(EXIT_INTERRUPTED)


def _guard(on: bool) -> None:
    """``on``: a Ctrl-C exits 130 at once with one line, if SIGINT is Python's default (a shell's
    Ctrl-C; not when it is ignored, as a background job's, or handled by a caller); off: back to
    Python's default, a KeyboardInterrupt the commands catch."""
    handler = _signal.getsignal(_signal.SIGINT)
    if on and handler is _signal.default_int_handler:
        _signal.signal(_signal.SIGINT, _exit_interrupted)
    elif not on and handler is _exit_interrupted:
        _signal.signal(_signal.SIGINT, _signal.default_int_handler)


def main(argv=None):
    """The ``twabr`` command: its exit code (0, 2 bad input, 3 fault, 130 Ctrl-C, ...). ``argv``
    None: the process's own arguments, and a Ctrl-C after the command, during Python's exit,
    exits 130 too."""
    _guard(True)
    try:
        commands = importlib.import_module(_COMMANDS)
    finally:
        _guard(False)
    code = commands.main(argv)
    if argv is None:  # the process's command (not a caller's main([...])): what is left is Python's exit
        try:
            sys.stdout.flush()  # before the exit's own flush, which a Ctrl-C may then no longer interrupt
        except (BrokenPipeError, ValueError):
            pass
        _guard(True)
    return code


def __getattr__(name):
    """The names of :mod:`twabr_drake.cli.commands` (``build_parser``, ``cmd_run``, ...)."""
    if name.startswith("__"):
        raise AttributeError(name)
    try:
        return getattr(importlib.import_module(_COMMANDS), name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
