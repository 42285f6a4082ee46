"""The README's two commands: the main job runs as written; CI runs the test command."""

import re
import shlex
import subprocess
import sys

from conftest import REPO

README = (REPO / "README.md").read_text()
COMMANDS = re.findall(r"```bash\n(.*?)\n```", README, flags=re.S)[:2]


def test_readme_opens_with_the_install_and_test_commands():
    main, tests = COMMANDS
    assert "pip install ." in main and "twabr simulate" in main
    assert "pip install '.[dev]'" in tests and "pytest" in tests
    ci = (REPO / ".ci" / "run").read_text()
    assert tests in ci  # .ci/run runs exactly the README's test command


def test_main_job_runs_as_written(tmp_path):
    main_job = COMMANDS[0].split("&&")[-1].strip()
    args = shlex.split(main_job)
    assert args[0] == "twabr"
    proc = subprocess.run([sys.executable, "-m", "twabr_drake.cli", *args[1:]], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "settling time" in proc.stdout
    assert (tmp_path / "run.png").stat().st_size > 20000
