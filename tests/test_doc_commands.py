"""The documentation's commands run as written (issue 29).

Every fenced shell block of README.md, firmware/README.md and docs/*.md that runs ``twabr``
is run here, in a temporary folder, twice in the same folder (a user repeats a command: the
second run must replace its own outputs, not refuse them). What the text cannot give a test
is substituted, and only that:

- the install line (``python3 -m venv ... pip install .``) is tests/test_readme.py's: its
  ``twabr`` command runs here without the install;
- ``my_robot.yaml`` is the packaged BalanceBug's file (the template firmware/README.md's
  step 1 names), ``my_gains.yaml`` the gains step 2 writes (made here if a block needs it and
  does not write it);
- a robot: ``/dev/ttyUSB0`` is an emulated robot (``twabr robot-emulator --lockstep``, the
  run given ``--lockstep``); a fixed TCP port (5555) is a free one; ``PORT`` after
  ``--listen 127.0.0.1:0`` is the port the emulator printed;
- time: a pair that runs in real time is run in lockstep (both ends), so the test judges the
  command, not the machine's speed (tests/test_link_processes.py runs the real-time pair);
  a lockstep run keeps its duration, a real-time one is cut to REALTIME_DURATION.

Each command must exit 0 (EXPECTED_EXIT names the exceptions and why).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO

DOCS = [REPO / "README.md", REPO / "firmware" / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHELL_LANGUAGES = {"", "bash", "sh", "shell", "console"}
REALTIME_DURATION = 5.0  # s: a real-time run's --duration, run in lockstep here
COMMAND_TIMEOUT = 600  # s: a hang guard, far beyond any command's time under load
LISTEN_TIMEOUT = 120  # s: the emulator's "listening on" line, under load
# (doc, first words) -> exit codes the text leads a user to expect, and why
EXPECTED_EXIT = {
    "check-robot": {0, 1},  # the README's stand is wired wrong on purpose: check-robot finds it (exit 1)
}
FENCE = re.compile(r"^```(\w*)\n(.*?)^\s*```", re.S | re.M)


def doc_blocks():
    """(doc name, line, [commands]) of each fenced shell block that runs twabr."""
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for m in FENCE.finditer(text):
            lang, body = m.groups()
            if lang not in SHELL_LANGUAGES:
                continue
            body = re.sub(r"\\\n\s*", " ", body)  # continuation lines
            commands = []
            for line in body.splitlines():
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                words = shlex.split(line, comments=True)
                if words and words[-1] == "&":  # in the background: robot-emulator always is, here
                    words = words[:-1]
                if "twabr" in words:
                    commands.append(words[words.index("twabr"):])  # after `pip install . &&`: its command
            if commands:
                out.append((str(doc.relative_to(REPO)), text[:m.start()].count("\n") + 1, commands))
    return out


BLOCKS = doc_blocks()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flag_value(words, flag):
    return words[words.index(flag) + 1] if flag in words else None


class Shell:
    """Runs one block's commands as a user would, with the module docstring's substitutions."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.background = []
        self.port = None  # the last emulator's port
        self.fixed_ports = {}
        self.transcript = []

    def twabr(self, words):
        return [sys.executable, "-m", "twabr_drake.cli", *words[1:]]

    def _port(self, text: str) -> str:
        for fixed in re.findall(r"127\.0\.0\.1:(\d+)", text):
            if fixed != "0":
                self.fixed_ports.setdefault(fixed, str(free_port()))
                text = text.replace(f"127.0.0.1:{fixed}", f"127.0.0.1:{self.fixed_ports[fixed]}")
        return text.replace("127.0.0.1:PORT", f"127.0.0.1:{self.port}")

    def start_emulator(self, words, lockstep: bool):
        words = [self._port(w) for w in words]
        if lockstep and "--lockstep" not in words:
            words.append("--lockstep")
        proc = subprocess.Popen(self.twabr(words), cwd=self.folder, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        deadline = time.monotonic() + LISTEN_TIMEOUT
        seen = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            m = re.search(r"listening on socket://[\d.]+:(\d+)", line)
            if m:
                self.port = m.group(1)
                self.background.append((words, proc))
                self.transcript.append(" ".join(words) + " &")
                return
        proc.kill()
        raise AssertionError(f"{' '.join(words)}: no 'listening on' line; it printed:\n{''.join(seen)}")

    def run(self, words, lockstep: bool):
        words = [self._port(w) for w in words]
        if "/dev/ttyUSB0" in words:  # the robot of the docs: an emulated one
            self.start_emulator(["twabr", "robot-emulator", "--listen", "127.0.0.1:0"], lockstep=True)
            words = [f"socket://127.0.0.1:{self.port}" if w == "/dev/ttyUSB0" else w for w in words]
            lockstep = True
        if lockstep and words[1] in ("run", "check-robot") and "--lockstep" not in words:
            words.append("--lockstep")
        if words[1] == "run" and flag_value(words, "--duration") and not self.block_lockstep:
            i = words.index("--duration") + 1
            words[i] = f"{min(float(words[i]), REALTIME_DURATION):g}"
        self.transcript.append(" ".join(words))
        proc = subprocess.run(self.twabr(words), cwd=self.folder, capture_output=True, text=True,
                              timeout=COMMAND_TIMEOUT)
        allowed = EXPECTED_EXIT.get(words[1], {0})
        assert proc.returncode in allowed, (f"`{' '.join(words)}` exited {proc.returncode} (expected "
                                            f"{sorted(allowed)}):\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
        return proc

    def finish(self):
        """The emulators end with their session (or are stopped: a real-time one serves on)."""
        for words, proc in self.background:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.terminate()
                proc.wait(timeout=30)
        self.background = []

    def block(self, commands):
        # a block whose run is lockstep, or whose robot is emulated in lockstep, stays so
        self.block_lockstep = any("--lockstep" in c for c in commands)
        lockstep = True  # every pair in lockstep (the module docstring)
        try:
            for words in commands:
                if words[1] == "robot-emulator":
                    self.start_emulator(words, lockstep)
                else:
                    self.run(words, lockstep)
        finally:
            self.finish()


def prepare(folder: Path, commands):
    if any(flag_value(c, "--params") == "my_robot.yaml" for c in commands):
        shutil.copy(REPO / "models" / "balancebug.yaml", folder / "my_robot.yaml")
    writes_gains = any("design" in c and flag_value(c, "--output") == "my_gains.yaml" for c in commands)
    if any("my_gains.yaml" in c for c in commands) and not writes_gains:
        subprocess.run([sys.executable, "-m", "twabr_drake.cli", "design", "--params", "my_robot.yaml",
                        "--controller", "observer", "--output", "my_gains.yaml"], cwd=folder, check=True,
                       capture_output=True, timeout=COMMAND_TIMEOUT)
    # a block that reads what an earlier block of its page wrote (gen/ for the emulator, the logs)
    needs_gen = any(flag_value(c, "--controller-dir") == "gen/" for c in commands)
    if needs_gen and not any(c[1] == "codegen" for c in commands):
        subprocess.run([sys.executable, "-m", "twabr_drake.cli", "codegen", "--controller", "observer",
                        "--precision", "single", "--output", "gen/"], cwd=folder, check=True, capture_output=True,
                       timeout=COMMAND_TIMEOUT)


def test_the_docs_have_the_blocks_this_test_knows():
    names = {doc for doc, _, _ in BLOCKS}
    assert {"README.md", "firmware/README.md"} <= names
    assert sum(len(c) for _, _, c in BLOCKS) >= 20  # the commands counted when this test was written: 32


@pytest.mark.parametrize("doc, line, commands", BLOCKS, ids=[f"{d}:{n}" for d, n, _ in BLOCKS])
def test_documented_commands_run_as_written(tmp_path, doc, line, commands):
    prepare(tmp_path, commands)
    shell = Shell(tmp_path)
    for attempt in (1, 2):  # twice in one folder: a user repeats a command
        shell.block(commands)
    print(f"{doc}:{line}:\n  " + "\n  ".join(shell.transcript))
