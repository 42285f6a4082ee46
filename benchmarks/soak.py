"""Soak: a long real-time run of `twabr run` against `twabr robot-emulator`, both ends --realtime.

    python benchmarks/soak.py --mode host --duration 300 --json
    ../shared/tools/under-load -- python benchmarks/soak.py --mode onboard --duration 300

``--mode host``: the host computes the torque (`twabr run --controller observer`) against the
Python emulator; ``--mode onboard``: the firmware core with the generated observer
(`robot-emulator --firmware --controller-dir`) and `twabr run --onboard`. Both processes ask for
SCHED_FIFO and locked memory (`--realtime`: root, CAP_SYS_NICE or chrt; each says in one line
what it got). Every second from the first armed sample on the resident memory of both is sampled
(/proc/PID/status VmRSS; the start, imports and all, is not sampled: on a busy machine it takes
seconds, which an 8 s soak's first third would count as growth).

Reported (``--json``): the run's exit code, its message and stalls, the lines both ends printed
about real-time priority, the largest tilt of the truth, and each process's memory: first
and last minute's medians and the growth between them (flat: under GROWTH_LIMIT_MB).
Exit 0 when the run exited 0, the robot stayed upright and memory stayed flat.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TWABR = [sys.executable, "-m", "twabr_drake.cli"]
GROWTH_LIMIT_MB = 20.0  # a leak of a frame per tick (30 B at 100 Hz) grows 0.9 MB in 5 min; allocator noise stays < 5
UPRIGHT = 0.2  # rad


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _median(values):
    values = sorted(v for v in values if v is not None)
    return values[len(values) // 2] if values else None


def memory_summary(samples: list) -> dict:
    """First and last minute's medians (MB) and the growth between them."""
    if not samples:
        return {"first_mb": None, "last_mb": None, "growth_mb": None}
    t0, t1 = samples[0][0], samples[-1][0]
    window = min(60.0, (t1 - t0) / 3)
    first = _median([m for t, m in samples if t - t0 <= window])
    last = _median([m for t, m in samples if t1 - t <= window])
    return {"first_mb": first, "last_mb": last, "growth_mb": None if None in (first, last) else last - first}


def _armed(truth: Path) -> bool:
    """Whether the emulator's truth log has an armed row yet (its last line's ``armed`` column)."""
    try:
        with open(truth, "rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4096))
            last = f.read().decode(errors="replace").strip().splitlines()[-1].split(",")
    except (OSError, IndexError):
        return False
    return "armed" in header and len(last) == len(header) and last[header.index("armed")] == "1"


def soak(mode: str, duration: float, folder: Path) -> dict:
    emulator = [*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--realtime", "--max-time", str(duration + 120),
                "--truth", str(folder / "truth.csv")]
    run = [*TWABR, "run", "--realtime", "--duration", str(duration), "--json", "--ref-x", "0.3"]
    if mode == "onboard":
        subprocess.run([*TWABR, "codegen", "--controller", "observer", "--precision", "single", "--output",
                        str(folder / "gen")], check=True, capture_output=True)
        emulator += ["--firmware", "--controller-dir", str(folder / "gen")]
        run += ["--onboard"]
    else:
        run += ["--controller", "observer"]
    emu = subprocess.Popen(emulator, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    emu_lines = []
    url = None
    for line in emu.stdout:
        emu_lines.append(line.rstrip())
        m = re.search(r"listening on (socket://\S+)", line)
        if m:
            url = m.group(1)
            break
    if url is None:
        raise RuntimeError("the emulator did not start: " + "\n".join(emu_lines))
    host = subprocess.Popen([*run, "--port", url], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    memory = {"emulator": [], "run": []}
    start = time.monotonic()
    armed = False
    while host.poll() is None:
        now = time.monotonic() - start
        # memory is sampled from the first armed second on: the start (imports, a busy machine's
        # seconds of them) is not a leak
        armed = armed or _armed(folder / "truth.csv")
        if armed:
            memory["emulator"].append((now, rss_mb(emu.pid)))
            memory["run"].append((now, rss_mb(host.pid)))
        time.sleep(1.0)
    out, err = host.communicate()
    try:  # the emulator ends with its session (a holding robot after --run-out)
        emu_out, _ = emu.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        emu.kill()
        emu_out, _ = emu.communicate()
    emu_lines += emu_out.splitlines()
    report = json.loads(out) if out.strip() else {}
    try:
        with open(folder / "truth.csv") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        rows = []
    armed = [abs(float(r["theta"])) for r in rows if r["armed"] == "1"]
    return {
        "mode": mode, "duration_s": duration, "exit_code": host.returncode, "message": report.get("message"),
        "t_end": report.get("t_end"), "stalls": report.get("stalls"), "max_lag_s": report.get("max_lag_s"),
        "max_abs_theta_truth": max(armed) if armed else None,
        "realtime": [line for line in err.splitlines() + emu_lines if "real-time" in line],
        "memory": {name: memory_summary(samples) for name, samples in memory.items()},
        "emulator_summary": next((line for line in emu_lines if "the robot " in line), None),
        "run_stderr_tail": err[-2000:],
    }


def verdict(result: dict) -> bool:
    mem_ok = all(m["growth_mb"] is not None and m["growth_mb"] < GROWTH_LIMIT_MB for m in result["memory"].values())
    upright = result["max_abs_theta_truth"] is not None and result["max_abs_theta_truth"] < UPRIGHT
    return result["exit_code"] == 0 and upright and mem_ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=["host", "onboard"], default="host")
    p.add_argument("--duration", type=float, default=300.0, help="s of the run (default 300)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="twabr-soak-") as folder:
        result = soak(args.mode, args.duration, Path(folder))
    result["ok"] = verdict(result)
    if args.json:
        print(json.dumps(result))
    else:
        mem = ", ".join(f"{k} {v['first_mb']:.0f} -> {v['last_mb']:.0f} MB" for k, v in result["memory"].items()
                        if v["first_mb"] is not None)
        print(f"soak {args.mode} {args.duration:g} s: exit {result['exit_code']} ({result['message']}), "
              f"max |theta| {result['max_abs_theta_truth']}, memory {mem}: {'ok' if result['ok'] else 'FAILED'}")
        for line in result["realtime"]:
            print(f"  {line}")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
