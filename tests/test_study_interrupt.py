"""Issue 23, item 5: studies survive interruption.

SIGINT/SIGTERM keep the samples that finished and end every pool worker; Dask errors (a bad
address, no worker, a lost scheduler) are one line with the finished samples kept; a study's
output folder is probed for writing up front and a non-empty one is refused unless
``--overwrite``. Each case runs the real thing: a child process signalled mid-study, a real
``dask scheduler`` killed mid-study.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, wait_for_dask_workers
from twabr_drake.errors import InputError
from twabr_drake.io_paths import clear_study_files, prepare_output_dir

# A study of slow samples in a child process: prints "ready", then one JSON line at the end.
STUDY_SCRIPT = '''
import json, os, sys, time
from twabr_drake.studies.executors import run_tasks

def slow(config, task):
    delay, progress = config
    time.sleep(delay)
    with open(progress, "a") as f:  # the test waits for samples to finish before it strikes
        f.write(f"{task['index']}\\n")
    return {"index": task["index"], "pid": os.getpid()}

if __name__ == "__main__":
    workers, n, delay = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    scheduler = sys.argv[4] if len(sys.argv) > 4 else None
    print("ready", flush=True)
    try:
        rows = run_tasks(slow, (delay, os.environ["PROGRESS"]), [{"index": i} for i in range(n)], workers=workers,
                         progress=bool(os.environ.get("BAR")),
                         partial=True, scheduler=scheduler, scheduler_timeout=float(os.environ.get("TIMEOUT", 10)))
    except ValueError as err:
        print(json.dumps({"input_error": str(err)}), flush=True)
        sys.exit(2)
    print(json.dumps({"n": len(rows), "total": rows.total, "interrupted": rows.interrupted, "error": rows.error,
                      "indices": [r["index"] for r in rows]}), flush=True)
'''
SAMPLES, DELAY = 400, 0.05  # 20 s of samples on 1 worker, 10 s on 2
STRIKE_AFTER = 20  # samples finished before the test sends its signal (or kills the scheduler)


def _start(tmp_path, *args, script_text=STUDY_SCRIPT, **env):
    script = tmp_path / "study.py"
    script.write_text(script_text)
    progress = tmp_path / "progress.txt"
    proc = subprocess.Popen([sys.executable, str(script), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env=dict(os.environ, PROGRESS=str(progress), **env))
    assert proc.stdout.readline().strip() == "ready"
    proc.progress = progress
    return proc


def _wait_for_samples(proc, count=STRIKE_AFTER, timeout=120):
    """Until ``count`` samples have finished (each appends a line), so the strike finds a study under way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.progress.exists() and len(proc.progress.read_text().splitlines()) >= count:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"fewer than {count} samples in {timeout} s")


def _children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_keeps_the_finished_samples_and_ends_every_worker(tmp_path, workers, signum):
    proc = _start(tmp_path, workers, SAMPLES, DELAY)
    _wait_for_samples(proc)
    kids = _children(proc.pid)
    assert len(kids) == (workers if workers > 1 else 0)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    result = json.loads(out.strip().splitlines()[-1])
    assert result["interrupted"] == signal.Signals(signum).name and result["error"] is None
    assert 0 < result["n"] < SAMPLES and result["total"] == SAMPLES
    assert result["indices"] == sorted(result["indices"]) and len(set(result["indices"])) == result["n"]
    deadline = time.monotonic() + 5
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if _alive(k)], "pool workers outlived the study"
    assert "Traceback" not in err, err


def test_without_partial_a_signal_still_ends_the_workers(tmp_path):
    from twabr_drake.studies import executors

    proc = _start(tmp_path, 2, SAMPLES, DELAY, script_text=STUDY_SCRIPT.replace("partial=True", "partial=False"))
    _wait_for_samples(proc)
    kids = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    assert proc.returncode == 128 + signal.SIGTERM
    time.sleep(executors.WORKER_TERM_GRACE)
    assert kids and not [k for k in kids if _alive(k)]


# ---------------------------------------------------------------- Dask

def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_scheduler(tmp_path):
    """A `dask scheduler` this test may kill, and a function to add a `dask worker` to it."""
    pytest.importorskip("distributed")
    dask = str(Path(sys.executable).parent / "dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_TEMPORARY_DIRECTORY=str(tmp_path))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env, "start_new_session": True}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              **quiet)]

    def add_worker():
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1",
                                       "--no-dashboard"], cwd=REPO, **quiet))
        wait_for_dask_workers(address, 2, env)

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.2)
    try:
        yield address, add_worker, procs
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)  # a group this fixture started
            proc.wait(timeout=20)


def test_a_bad_scheduler_address_is_one_line():
    pytest.importorskip("distributed")
    from twabr_drake.studies.executors import run_tasks

    with pytest.raises(InputError, match="--scheduler 'garbage': cannot connect to a Dask scheduler"):
        run_tasks(max, 0, [{"index": 0}], scheduler="garbage", progress=False)


def test_a_scheduler_without_workers_is_one_line_within_the_timeout(tmp_path, dask_scheduler):
    address, _, _ = dask_scheduler
    start = time.monotonic()
    proc = _start(tmp_path, 1, 10, 0.01, address, TIMEOUT="2")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and time.monotonic() - start < 15
    assert "no Dask worker joined the scheduler within 2 s (--scheduler-timeout)" in json.loads(out)["input_error"]


def test_a_lost_scheduler_keeps_the_finished_samples(tmp_path, dask_scheduler):
    address, add_worker, procs = dask_scheduler
    add_worker()
    proc = _start(tmp_path, 1, SAMPLES, DELAY, address, TIMEOUT="60", BAR="1")
    watch = _StderrWatch(proc.stderr)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and watch.finished(SAMPLES) < STRIKE_AFTER and proc.poll() is None:
        time.sleep(0.05)  # until the client holds finished rows (its progress bar counts them)
    assert STRIKE_AFTER <= watch.finished(SAMPLES) < SAMPLES, watch.text[-2000:]
    os.killpg(procs[0].pid, signal.SIGKILL)  # the scheduler dies mid-study
    out = proc.stdout.read()
    proc.wait(timeout=120)
    err = watch.join()
    result = json.loads(out.strip().splitlines()[-1])
    assert result["error"].startswith(f"--scheduler {address}: lost the Dask scheduler after")
    assert 0 < result["n"] < SAMPLES and f"after {result['n']} of {SAMPLES} samples" in result["error"]
    assert result["n"] >= STRIKE_AFTER
    assert "Traceback" not in err and "ERROR" not in err, err[-3000:]


# ---------------------------------------------------------------- the output folder

def test_the_output_folder_is_probed_up_front(tmp_path):
    with pytest.raises(InputError, match="--output /proc/x: cannot write there"):
        prepare_output_dir("/proc/x")
    new = tmp_path / "new"
    assert prepare_output_dir(new) == new and not new.exists()  # probed, nothing left behind
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "fail_0003.yaml").write_text("x")
    with pytest.raises(InputError, match=r"not empty \(1 entries: fail_0003.yaml\); give --overwrite"):
        prepare_output_dir(tmp_path / "old")
    prepare_output_dir(tmp_path / "old", overwrite=True)


def test_overwrite_removes_only_an_earlier_studys_files(tmp_path):
    for name in ("samples.csv", "summary.json", "fail_0001.yaml", "fail_0042.yaml", "notes.txt"):
        (tmp_path / name).write_text("old")
    removed = clear_study_files(tmp_path)
    assert sorted(p.name for p in removed) == ["fail_0001.yaml", "fail_0042.yaml", "samples.csv", "summary.json"]
    assert os.listdir(tmp_path) == ["notes.txt"]


def test_cli_output_in_proc_is_refused_before_the_study():
    from conftest import run_cli

    start = time.monotonic()
    proc = run_cli("robustness", "--samples", "1000000", "--output", "/proc/x")
    assert proc.returncode == 2 and time.monotonic() - start < 30
    assert proc.stderr.strip() == "twabr robustness: error: --output /proc/x: cannot write there: No such file or directory"


# ---------------------------------------------------------------- twabr robustness, interrupted

# MPC runs sample by sample (about 0.3 s each): a 400-sample study on 2 workers takes a minute, and its
# first chunks finish within seconds, however the executor chunks it (>= 4 chunks per worker).
CLI_SAMPLES = 400
CLI_STUDY = ["robustness", "--controller", "mpc", "--samples", str(CLI_SAMPLES), "--duration", "2", "--seed", "3"]


class _StderrWatch:
    """Reads a child's stderr in a thread; ``finished()`` is the progress bar's count of finished samples."""

    def __init__(self, stream):
        import threading

        self.text = ""
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for chunk in iter(lambda: stream.read(64), ""):
            self.text += chunk

    def finished(self, total):
        import re

        counts = [int(n) for n in re.findall(rf"(\d+)/{total}\b", self.text)]
        return max(counts, default=0)

    def join(self):
        self._thread.join(timeout=30)
        return self.text


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_cli_study_interrupted_writes_what_finished(tmp_path, signum):
    out_dir = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", *CLI_STUDY, "--workers", "2", "--output",
                             str(out_dir), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO)
    watch = _StderrWatch(proc.stderr)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and watch.finished(CLI_SAMPLES) < 8 and proc.poll() is None:
        time.sleep(0.2)  # until the progress bar shows finished samples
    assert 8 <= watch.finished(CLI_SAMPLES) < CLI_SAMPLES, watch.text[-2000:]
    kids = _children(proc.pid)
    proc.send_signal(signum)
    out = proc.stdout.read()
    proc.wait(timeout=120)
    err = watch.join()
    assert proc.returncode == 128 + signum, err[-2000:]
    summary = json.loads(out)
    assert summary["interrupted"] is True and summary["interrupted_by"] == signal.Signals(signum).name
    assert 8 <= summary["samples"] < CLI_SAMPLES and summary["samples_requested"] == CLI_SAMPLES
    rows = (out_dir / "samples.csv").read_text().strip().splitlines()
    assert len(rows) == summary["samples"] + 1
    assert json.loads((out_dir / "summary.json").read_text())["samples"] == summary["samples"]
    last = err.strip().replace("\r", "\n").splitlines()[-1]
    assert last.startswith(f"twabr robustness: interrupted by {signal.Signals(signum).name} after"), last
    assert "Traceback" not in err
    time.sleep(1.0)
    assert kids and not [k for k in kids if _alive(k)]


def test_cli_bad_scheduler_is_one_line():
    from conftest import run_cli

    proc = run_cli("robustness", "--samples", "2", "--scheduler", "garbage", "--scheduler-timeout", "2")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "--scheduler 'garbage': cannot connect to a Dask scheduler" in proc.stderr


def test_cli_a_second_study_into_one_folder_needs_overwrite(tmp_path):
    from conftest import run_cli

    out_dir = tmp_path / "study"
    out_dir.mkdir()
    (out_dir / "fail_0007.yaml").write_text("an earlier study's failure")
    proc = run_cli("robustness", "--controller", "lqr", "--samples", "2", "--duration", "1", "--output", out_dir)
    assert proc.returncode == 2 and "not empty" in proc.stderr and "--overwrite" in proc.stderr
    proc = run_cli("robustness", "--controller", "lqr", "--samples", "2", "--duration", "1", "--uncertainty", "0",
                   "--output", out_dir, "--overwrite", "--json")
    assert proc.returncode == 0, proc.stderr
    assert not (out_dir / "fail_0007.yaml").exists() and (out_dir / "samples.csv").exists()


def test_cli_scheduler_without_workers_is_one_line(dask_scheduler):
    from conftest import run_cli

    address, _, _ = dask_scheduler
    start = time.monotonic()
    proc = run_cli("robustness", "--samples", "2", "--scheduler", address, "--scheduler-timeout", "2")
    assert proc.returncode == 2 and time.monotonic() - start < 60
    assert proc.stderr.strip().splitlines() == [
        f"twabr robustness: error: --scheduler {address}: no Dask worker joined the scheduler within 2 s "
        "(--scheduler-timeout); start one with: dask worker ADDRESS"]


def test_cli_lost_scheduler_keeps_the_finished_samples(tmp_path, dask_scheduler):
    address, add_worker, procs = dask_scheduler
    add_worker()
    out_dir = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", *CLI_STUDY, "--scheduler", address,
                             "--output", str(out_dir), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)
    watch = _StderrWatch(proc.stderr)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and watch.finished(CLI_SAMPLES) < 8 and proc.poll() is None:
        time.sleep(0.2)
    assert 8 <= watch.finished(CLI_SAMPLES) < CLI_SAMPLES, watch.text[-2000:]
    os.killpg(procs[0].pid, signal.SIGKILL)  # the scheduler dies mid-study
    out = proc.stdout.read()
    proc.wait(timeout=120)
    err = watch.join()
    assert proc.returncode == 1, err[-2000:]
    summary = json.loads(out)
    assert summary["interrupted"] is True and summary["error"].startswith(f"--scheduler {address}: lost the Dask")
    assert 8 <= summary["samples"] < CLI_SAMPLES
    assert len((out_dir / "samples.csv").read_text().strip().splitlines()) == summary["samples"] + 1
    last = err.strip().replace("\r", "\n").splitlines()[-1]
    assert last.startswith(f"twabr robustness: error: --scheduler {address}: lost the Dask scheduler after"), last
    assert "Traceback" not in err and "distributed" not in err, err[-3000:]
