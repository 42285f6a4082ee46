"""Issue 23, item 6 (outputs): every output is written to a temporary file and renamed, so an
interruption leaves the old file as it was, never a 0-byte or half-written one."""

import os
import signal
import stat
import subprocess
import sys

import pytest

from conftest import REPO
from twabr_drake.io_paths import atomic_path, atomic_write, write_text_atomic

# Writes half of the new content into the temporary file, says so, and waits to be signalled.
SLOW_WRITER = '''
import sys, time
from twabr_drake.io_paths import atomic_write

with atomic_write(sys.argv[1]) as f:
    f.write("new, half written")
    f.flush()
    print("writing", flush=True)
    time.sleep(60)
    f.write(" and the rest")
'''


def _terminal_signals():
    """In the child, before exec: SIGINT as a terminal gives it (a CI job started in the
    background inherits it ignored, and Python then keeps it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _leftovers(folder, name):
    return [p for p in os.listdir(folder) if p != name]


def test_a_complete_write_replaces_the_file(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old")
    write_text_atomic(target, "new")
    assert target.read_text() == "new" and _leftovers(tmp_path, "out.csv") == []


def test_an_exception_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write("half")
            raise RuntimeError("disk full")
    assert target.read_text() == "old" and _leftovers(tmp_path, "out.csv") == []


def test_a_new_file_gets_the_mode_open_gives_and_an_old_file_keeps_its_own(tmp_path):
    umask = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "new.txt", "x")
        assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o644  # mkstemp alone gives 0600
        os.chmod(tmp_path / "new.txt", 0o640)
        write_text_atomic(tmp_path / "new.txt", "y")
        assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o640
    finally:
        os.umask(umask)


def test_the_temporary_path_keeps_the_suffix(tmp_path):
    """matplotlib picks the format by the suffix: a figure written through atomic_path is a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        fig.savefig(tmp)
    plt.close(fig)
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, -signal.SIGINT)])
def test_a_signal_while_writing_leaves_the_old_file(tmp_path, signum, code):
    target = tmp_path / "anim.html"
    target.write_text("old animation")
    script = tmp_path / "writer.py"
    script.write_text(SLOW_WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(target)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO, preexec_fn=_terminal_signals)
    assert proc.stdout.readline().strip() == "writing"
    assert len(_leftovers(tmp_path, "anim.html")) == 2  # writer.py and the temporary file
    proc.send_signal(signum)
    proc.communicate(timeout=180)  # a hang guard beyond the writer's 60 s: the exit code says what happened
    assert proc.returncode == code  # SIGINT: an uncaught KeyboardInterrupt ends Python by SIGINT again
    assert target.read_text() == "old animation"
    assert _leftovers(tmp_path, "anim.html") == ["writer.py"]


def test_a_study_writes_its_files_atomically(tmp_path, monkeypatch):
    """write_outputs goes through atomic_write: a failure in the middle of samples.csv leaves the old one."""
    import csv

    from twabr_drake.studies import robustness as rb

    (tmp_path / "samples.csv").write_text("old rows")
    real, calls = csv.DictWriter.writerow, []

    def writerow(self, row):
        calls.append(row)
        if len(calls) == 3:  # the header, one row, then the disk is full
            raise OSError(28, "No space left on device")
        return real(self, row)

    monkeypatch.setattr(csv.DictWriter, "writerow", writerow)
    rows = [{"index": i, "seed": 1, "theta0": 0.0, "success": True} for i in range(3)]
    with pytest.raises(OSError, match="No space left"):
        rb.write_outputs(tmp_path, rows, config=None, nominal_source="x")
    assert (tmp_path / "samples.csv").read_text() == "old rows"
    assert sorted(os.listdir(tmp_path)) == ["samples.csv"]


# ---------------------------------------------------------------- the CLI's outputs, killed mid-write

# Runs `twabr ARGS` in this process with WRITER patched to write half of the output, say so, and
# wait: the parent then sends SIGTERM, as a user (or a system shutdown) would mid-write.
HALF_WRITER = '''
import sys, time
PATCH = sys.argv[1]

def stall(path, data):
    with open(path, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data[: len(data) // 2])
    print("writing", flush=True)
    time.sleep(60)

if PATCH == "write_text":
    import pathlib
    pathlib.Path.write_text = lambda self, text, *a, **k: stall(self, text)
elif PATCH == "savefig":
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.figure
    matplotlib.figure.Figure.savefig = lambda self, path, *a, **k: stall(path, b"\\x89PNG half of a figure")
elif PATCH == "safe_dump":
    import yaml
    real = yaml.safe_dump
    def slow_dump(data, stream=None, **k):
        text = real(data, **k)
        if stream is None:
            return text
        stream.write(text[: len(text) // 2])
        stream.flush()
        print("writing", flush=True)
        time.sleep(60)
    yaml.safe_dump = slow_dump
from twabr_drake.cli import main
sys.exit(main(sys.argv[2:]))
'''


@pytest.mark.parametrize("patch, flag, name, args, old", [
    ("write_text", "--animate", "run.html", ["simulate", "--duration", "0.2"], "<html>old animation</html>"),
    ("savefig", "--plot", "run.png", ["simulate", "--duration", "0.2"], "old figure"),
    ("savefig", "--plot", "page.png", ["analyze", "--controller", "lqr", "--duration", "0.5"], "old figure"),
    ("safe_dump", "--output", "gains.yaml", ["design", "--controller", "pole"], "control:\n  controller: pole\n"),
])
def test_sigterm_mid_write_leaves_the_old_output(tmp_path, patch, flag, name, args, old):
    target = tmp_path / name
    target.write_text(old)
    script = tmp_path / "half_writer.py"
    script.write_text(HALF_WRITER)
    proc = subprocess.Popen([sys.executable, str(script), patch, *args, flag, str(target)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, preexec_fn=_terminal_signals)
    line = proc.stdout.readline()
    while line and line.strip() != "writing":
        line = proc.stdout.readline()
    assert line.strip() == "writing", proc.stderr.read()[-2000:]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)  # a hang guard beyond the stall's 60 s: the exit code says what happened
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert target.read_text() == old
    assert sorted(os.listdir(tmp_path)) == sorted([name, "half_writer.py"])
