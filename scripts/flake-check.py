#!/usr/bin/env python3
"""Runs the test suites many times, optionally under CPU contention, and reports every test that
failed at least once with how often. Not part of CI: it is how a change that touches timing is
checked before it lands (`make flake-check`).

    scripts/flake-check.py                         # each default suite its own number of times
    scripts/flake-check.py --suite crt-node        # crt-node's node tests, 50 times
    scripts/flake-check.py --contention --out bench/results/flake-check.md
    scripts/flake-check.py --suite e2e-slow --runs 3

Contention is a busy loop on every core (`--contention-procs`, default: one per core) for as
long as the runs last, so the tests see a machine with no idle CPU, the way CI's shared host can.

A suite's run is one process (cargo test / pytest); a test "failed" when its own line says so.
A run that failed without naming a test (a crash, a build error, a timeout) counts under
`<suite>: run failed` with its exit code, so nothing is lost silently.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYTEST = str(REPO / ".venv" / "bin" / "pytest")


@dataclass(frozen=True)
class Suite:
    name: str
    command: tuple[str, ...]
    runs: int  # the default number of runs
    parse: str  # "cargo" or "pytest"
    timeout_s: int  # one run's limit


# The fast suites run 20 times by default; the slow ones (the 60 s soak, the closed-loop smoke
# test, a LIBERO render, the model tests' training and export) fewer.
SLOW_PYTHON = ["tests/test_soak.py", "tests/test_vla_eval.py", "sim-bridge/tests/test_libero.py"]
PYTEST_ARGS = (PYTEST, "-q", "-rfE", "-p", "no:cacheprovider")
SUITES = [
    Suite("rust", ("cargo", "test", "--workspace", "--locked"), 20, "cargo", 900),
    Suite("python", (*PYTEST_ARGS, "sim-bridge/tests", "tests", *(f"--ignore={path}" for path in SLOW_PYTHON)),
          20, "pytest", 900),
    Suite("python-slow", (*PYTEST_ARGS, *SLOW_PYTHON), 3, "pytest", 1800),
    Suite("models", (*PYTEST_ARGS, "models/tests"), 5, "pytest", 900),
    # Not in the default set: the crt-node suite alone, for the 50-run check of issue #20's race.
    Suite("crt-node", ("cargo", "test", "--locked", "-p", "crt-node", "--test", "node"), 50, "cargo", 600),
]
DEFAULT = ["rust", "python", "python-slow", "models"]

CARGO_FAILED = re.compile(r"^test (\S+) \.\.\. FAILED$")
CARGO_BINARY = re.compile(r"^\s+Running (?:unittests )?(\S+)")
PYTEST_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)")


def failed_tests(suite: Suite, output: str) -> list[str]:
    """The names of the tests a run's output reports as failed."""
    if suite.parse == "cargo":
        names, binary = [], "?"
        for line in output.splitlines():
            if match := CARGO_BINARY.match(line):
                binary = Path(match.group(1)).parts[-1].split(" ")[0]
            elif match := CARGO_FAILED.match(line):
                names.append(f"{binary}::{match.group(1)}")
        return names
    return [match.group(1) for line in output.splitlines() if (match := PYTEST_FAILED.match(line))]


def start_contention(processes: int) -> list[subprocess.Popen]:
    """One busy loop per process; the caller kills them."""
    loop = "while True: pass"
    return [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(processes)]


def run_once(suite: Suite, log) -> tuple[int, list[str], float]:
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    started = time.monotonic()
    try:
        result = subprocess.run(suite.command, cwd=REPO, env=env, capture_output=True, text=True,
                                timeout=suite.timeout_s)
        code, output = result.returncode, result.stdout + result.stderr
    except subprocess.TimeoutExpired as expired:
        code = 124
        output = (expired.stdout or b"").decode(errors="replace") + (expired.stderr or b"").decode(errors="replace")
    elapsed = time.monotonic() - started
    failed = failed_tests(suite, output)
    if code != 0:
        log.write(f"--- {suite.name}: exit {code} after {elapsed:.0f} s\n{output[-20000:]}\n")
        log.flush()
    if code != 0 and not failed:
        failed = [f"{suite.name}: run failed (exit {code})"]
    return code, failed, elapsed


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True).stdout.strip()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", action="append", choices=[s.name for s in SUITES],
                        help=f"suite to run (repeatable; default: {', '.join(DEFAULT)})")
    parser.add_argument("--runs", type=int, help="runs per suite (default: the suite's own, 20 for the fast ones)")
    parser.add_argument("--contention", action="store_true", help="keep every core busy while the tests run")
    parser.add_argument("--contention-procs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, help="also write the report (markdown) here")
    parser.add_argument("--log", type=Path, default=Path("/tmp/flake-check.log"),
                        help="the output of every failed run (default /tmp/flake-check.log)")
    args = parser.parse_args(argv)
    suites = [s for s in SUITES if s.name in (args.suite or DEFAULT)]

    # Build once first, so no run pays for (or fails on) compilation.
    subprocess.run(["cargo", "build", "--workspace", "--all-targets", "--locked", "-q"], cwd=REPO, check=True)
    commit = git("rev-parse", "--short", "HEAD") + ("+uncommitted" if git("status", "--porcelain", "-uno") else "")
    started_at = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    busy = start_contention(args.contention_procs) if args.contention else []
    rows = []
    failures: Counter[str] = Counter()
    try:
        with args.log.open("w") as log:
            for suite in suites:
                runs = args.runs or suite.runs
                times, bad_runs = [], 0
                for index in range(runs):
                    code, failed, elapsed = run_once(suite, log)
                    times.append(elapsed)
                    bad_runs += code != 0
                    failures.update(failed)
                    status = "ok" if code == 0 else f"FAILED {failed}"
                    print(f"{suite.name} {index + 1}/{runs}: {status} ({elapsed:.0f} s)", flush=True)
                rows.append((suite, runs, bad_runs, min(times), sorted(times)[len(times) // 2], max(times)))
    finally:
        for process in busy:
            process.kill()
            process.wait()

    lines = [
        "# Flake check",
        "",
        f"- started: {started_at}; commit: `{commit}`; machine: {os.cpu_count()} CPUs",
        f"- contention: {f'{args.contention_procs} busy-loop processes' if busy else 'none'}",
        "",
        "| suite | command | runs | failed runs | s per run (min / median / max) |",
        "|---|---|---:|---:|---|",
    ]
    for suite, runs, bad_runs, low, median, high in rows:
        command = " ".join(Path(part).name if part == PYTEST else part for part in suite.command)
        lines.append(f"| {suite.name} | `{command}` | {runs} | {bad_runs} | {low:.0f} / {median:.0f} / {high:.0f} |")
    lines += ["", "Tests that failed at least once:" if failures else "No test failed.", ""]
    lines += [f"- `{name}`: {count}" for name, count in failures.most_common()]
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
