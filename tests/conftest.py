import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MPLBACKEND", "Agg")
# One fresh cache (derivation code, placed gains) per test session, shared by the CLI subprocesses.
if "TWABR_CACHE_DIR" not in os.environ:
    os.environ["TWABR_CACHE_DIR"] = tempfile.mkdtemp(prefix="twabr-cache-")
    atexit.register(shutil.rmtree, os.environ["TWABR_CACHE_DIR"], ignore_errors=True)


@pytest.fixture(scope="session")
def params():
    from twabr_drake.model.params import load_params
    return load_params()


def run_cli(*args, timeout=300, check=False, env=None):
    """Run the installed ``twabr`` entry point as a user would (``env``: variables to add)."""
    cmd = [sys.executable, "-m", "twabr_drake.cli", *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env=None if env is None else {**os.environ, **env})
    if check and proc.returncode != 0:
        raise AssertionError(f"{cmd} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


# Hypothesis' default 200 ms deadline per example is a wall-clock assertion a busy 2-core
# machine breaks (issue 24): no deadline unless a test sets one.
from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("twabr", deadline=None)
_hypothesis_settings.load_profile("twabr")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: more than 30 s of wall time on the 2-core machine "
                            "(deselect with -m 'not slow')")


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """``pytest -s TEST`` prints the figures a test prints: run it in this process (the
    pyproject's ``-n auto`` would hand it to pytest-xdist's workers, which capture output)."""
    if config.getoption("capture", None) == "no" and getattr(config.option, "numprocesses", None):
        config.option.numprocesses = 0


def wait_for_dask_workers(address, count, env=None, timeout=150):
    """Until ``count`` Dask workers joined the scheduler at ``address``, seen from a fresh process: a
    ``Client`` in a pytest worker's own process, after other tests' Dask clients there, hung for many
    minutes past its timeout (twice, on quiet machines); a subprocess's hang is a TimeoutExpired."""
    code = ("import sys\nfrom distributed import Client\n"
            "with Client(sys.argv[1], timeout=60) as c:\n    c.wait_for_workers(int(sys.argv[2]), timeout=60)\n")
    subprocess.run([sys.executable, "-c", code, address, str(count)], check=True, timeout=timeout, env=env,
                   capture_output=True)


def shared_design(*args, output, timeout=1800):
    """``twabr design ARGS --output OUTPUT --json``, computed once per test run and shared by
    every test and worker that asks for the same ARGS (an --auto design is minutes of CPU): the
    first caller runs it under a file lock in the session's cache, the others wait and copy its
    gains file to their ``output``. Returns the CompletedProcess-like (returncode, stdout, stderr)."""
    import fcntl
    import hashlib
    import json as _json

    key = hashlib.sha256("\0".join(map(str, args)).encode()).hexdigest()[:24]
    folder = Path(os.environ["TWABR_CACHE_DIR"]) / "shared-designs"
    folder.mkdir(parents=True, exist_ok=True)
    result, gains = folder / f"{key}.json", folder / f"{key}.yaml"
    with open(folder / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second worker waits for the first's answer
        if not result.exists():
            proc = run_cli("design", *args, "--output", gains, "--json", timeout=timeout)
            result.write_text(_json.dumps({"returncode": proc.returncode, "stdout": proc.stdout,
                                           "stderr": proc.stderr}))
    done = _json.loads(result.read_text())
    if gains.exists():
        shutil.copy(gains, output)
    return subprocess.CompletedProcess(["twabr", "design", *map(str, args)], done["returncode"], done["stdout"],
                                       done["stderr"])
