#!/usr/bin/env python3
"""Mutation testing of the modules in tools/mutation.cfg with mutmut (slow: not in CI).

    python tools/mutation.py                 # every section, one after the other
    python tools/mutation.py protocol driver # some sections
    python tools/mutation.py --jobs 2 --report out/mutation
    python tools/mutation.py driver --incremental  # after new tests: only what they may change

Each section runs in its own copy of the working tree (``--workdir``, default
``/tmp/twabr-mutation/SECTION``), so mutmut's ``mutants/`` folder never appears in
the repository and a run does not see other edits made meanwhile. mutmut is
installed into this interpreter's environment if it is missing. Per section the
script writes ``REPORT/SECTION.json`` (counts and the score) and
``REPORT/SECTION.md`` (every surviving mutant's diff); docs/testing.md explains
the survivors. ``--incremental`` keeps the section's earlier results (mutmut's
cache in ``WORKDIR/mutants``), copies today's tree over it and lets mutmut retest
only what changed: mutants of edited functions, and the survivors of functions
that new tests reach (mutants killed before stay killed, as new tests cannot
revive them; edited test files retest what they reached). The score is killed / (killed + survived), timeouts counted as
killed (a mutant that hangs a test is caught), mutants no selected test reaches
counted as survived.
"""

from __future__ import annotations

import argparse
import configparser
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "tools" / "mutation.cfg"
MUTMUT = "mutmut>=3.8,<4"
KILLED = {"killed", "timeout", "caught by type check", "segfault"}
SURVIVED = {"survived", "no tests"}
MAX_DIFFS = 80  # survivors shown with their diff per section (each `mutmut show` is a process)


def ensure_mutmut():
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print(f"installing {MUTMUT} into {sys.prefix}", flush=True)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", MUTMUT], check=True)


def copy_tree(dest: Path, keep: bool = False, rev: str | None = None):
    """The repository's tracked and new (not ignored) files, as they are now, or as
    commit ``rev`` has them (a shared working tree may hold others' unfinished edits);
    ``keep``: over the folder's earlier copy, keeping mutmut's cache in it."""
    if dest.exists() and not keep:
        shutil.rmtree(dest)
    if rev:
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", rev], cwd=REPO, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return
    files = subprocess.run(["git", "ls-files", "-c", "-o", "--exclude-standard", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def setup_cfg(file: str, tests: list[str], deselect: list[str] = (), timeout_multiplier: float = 15.0) -> str:
    lines = ["[mutmut]", "source_paths = twabr_drake", f"only_mutate = {file}",
             f"timeout_multiplier = {timeout_multiplier:g}",
             "pytest_add_cli_args_test_selection =", *(f"    {t}" for t in tests),
             "pytest_add_cli_args =", "    -p", "    no:cacheprovider", "    -o", "    addopts=", "    -q",
             *(line for test in deselect for line in ("    --deselect", f"    {test}")),
             "also_copy =", "    models/", "    docs/", "    README.md", "    benchmarks/", "    firmware/", ""]
    return "\n".join(lines)


def mutmut(workdir: Path, *args, capture=False):
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONHASHSEED": "0"}
    return subprocess.run(["nice", "-n", "19", sys.executable, "-m", "mutmut", *args], cwd=workdir, env=env,
                          check=False, text=True, capture_output=capture)


def run_section(name: str, section, jobs: int, workdir: Path, report: Path, report_only: bool = False,
                incremental: bool = False, rev: str | None = None, timeout_multiplier: float = 15.0) -> dict:
    file = section["file"]
    tests = section["tests"].split()
    deselect = section.get("deselect", "").split()
    patterns = section.get("mutants", "").split()
    start = time.monotonic()
    if not report_only:
        copy_tree(workdir, keep=incremental and (workdir / "mutants").is_dir(), rev=rev)
        (workdir / "setup.cfg").write_text(setup_cfg(file, tests, deselect, timeout_multiplier))
        mutmut(workdir, "run", "--max-children", str(jobs), *patterns)
    elapsed = time.monotonic() - start
    listing = mutmut(workdir, "results", "--all", "true", capture=True).stdout
    status = {}
    for line in listing.splitlines():
        key, sep, value = line.strip().rpartition(": ")
        if sep and "__mutmut_" in key:
            status[key] = value
    if patterns:
        import fnmatch
        status = {k: v for k, v in status.items() if any(fnmatch.fnmatchcase(k, p) for p in patterns)}
    counts = {}
    for value in status.values():
        counts[value] = counts.get(value, 0) + 1
    killed = sum(n for s, n in counts.items() if s in KILLED)
    survived = sorted(k for k, v in status.items() if v in SURVIVED)
    tested = killed + len(survived)
    pending = sum(n for s, n in counts.items() if s not in KILLED | SURVIVED)
    result = {"section": name, "file": file, "tests": tests, "deselect": deselect, "mutants": patterns or ["*"],
              "counts": counts,
              "killed": killed, "survived": len(survived), "score": killed / tested if tested else None, "not_run": pending,
              "wall_time_s": round(elapsed, 1),
              "commit": subprocess.run(["git", "rev-parse", "--short", rev or "HEAD"], cwd=REPO, capture_output=True,
                                       text=True).stdout.strip() + ("" if rev else " (working tree)")}
    report.mkdir(parents=True, exist_ok=True)
    (report / f"{name}.json").write_text(json.dumps({**result, "survivors": survived}, indent=1) + "\n")
    with open(report / f"{name}.md", "w") as out:
        out.write(f"# {file}: {killed} killed, {len(survived)} survived ({counts})\n\n")
        for i, key in enumerate(survived):
            if i >= MAX_DIFFS:
                out.write(f"## {key} ({status[key]})\n\n")
                continue
            diff = mutmut(workdir, "show", key, capture=True).stdout
            out.write(f"## {key} ({status[key]})\n\n```diff\n{diff.strip()}\n```\n\n")
    score = "n/a" if result["score"] is None else f"{100 * result['score']:.1f} %"
    print(f"{name}: {file}: score {score} ({killed} killed, {len(survived)} survived; {counts}) "
          f"in {elapsed:.0f} s; survivors in {report / (name + '.md')}", flush=True)
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sections", nargs="*", help="sections of tools/mutation.cfg (default: all)")
    parser.add_argument("--jobs", type=int, default=1, help="mutants tested at once (default 1)")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/twabr-mutation"))
    parser.add_argument("--report", type=Path, default=REPO / "out" / "mutation")
    parser.add_argument("--report-only", action="store_true",
                        help="only report on the mutants already run in --workdir (an interrupted run)")
    parser.add_argument("--incremental", action="store_true",
                        help="keep the earlier results in --workdir: retest only what changed since (new tests, "
                             "edited code)")
    parser.add_argument("--rev", help="mutate this commit's tree (e.g. HEAD) instead of the working tree")
    parser.add_argument("--timeout-multiplier", type=float, default=15.0,
                        help="a mutant times out after this many times its tests' usual CPU time (x2), default 15 "
                             "(mutmut's); on a loaded machine survivors time out spuriously: use 200")
    args = parser.parse_args(argv)
    config = configparser.ConfigParser()
    config.read(CONFIG, encoding="utf-8")
    names = args.sections or config.sections()
    unknown = [n for n in names if n not in config]
    if unknown:
        parser.error(f"unknown sections {unknown}; tools/mutation.cfg has {config.sections()}")
    ensure_mutmut()
    results = [run_section(n, config[n], args.jobs, args.workdir / n, args.report, args.report_only, args.incremental,
                           args.rev, args.timeout_multiplier)
               for n in names]
    print(json.dumps([{k: r[k] for k in ("section", "score", "killed", "survived")} for r in results]))


if __name__ == "__main__":
    main()
