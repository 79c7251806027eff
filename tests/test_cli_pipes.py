"""A reader that closes stdout early (``testbench info X.fmu | head -1``) ends every printing
verb quietly (issue 18, section 5): exit 141 (128 + SIGPIPE, what the shell reports for a
tool SIGPIPE ended; testbench.cli.EXIT_BROKEN_PIPE; 0 for what argparse prints), no traceback, nothing about the pipe on
stderr.

The pipe's reading end is closed before the command starts, so its first write to stdout
fails whatever the scheduling (no race with a reader that has not yet gone). Real
subprocesses, the real Leg FMU and a real log it wrote.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]
EXIT_BROKEN_PIPE = 141


def closed_stdout(*args: str) -> tuple[int, str]:
    """Run the CLI with stdout a pipe nobody reads any more; (exit code, stderr)."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([*CLI, *args], cwd=ROOT, stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=300)
    finally:
        os.close(w)
    return p.returncode, p.stderr


@pytest.fixture(scope="module")
def leg_log(tmp_path_factory, fmu_path) -> Path:
    out = tmp_path_factory.mktemp("pipes") / "leg.mcap"
    r = subprocess.run([*CLI, "run", str(fmu_path("Leg")), "--stop-time", "0.5", "--out",
                        str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def _argv(case: str, leg: Path, log: Path, tmp: Path) -> list[str]:
    return {
        "help": ["--help"],
        "verb help": ["run", "--help"],
        "version": ["--version"],
        "info": ["info", str(leg)],
        "info json": ["info", str(leg), "--json"],
        "validate expand": ["validate", "--expand", "scenarios/general_leg.toml"],
        "validate json": ["validate", "--json", "scenarios/leg_disturbance.toml"],
        "review": ["review", str(log)],
        "review signals": ["review", str(log), "--signals", "Leg.theta1,Leg.theta2"],
        "review csv": ["review", str(log), "--signals", "Leg.theta1", "--csv", "/dev/stdout"],
        "run json": ["run", str(leg), "--stop-time", "0.01", "--json", "--out",
                     str(tmp / "run.mcap")],
        "recover json": ["recover", str(log), str(tmp / "fixed.mcap"), "--json"],
        "bad input json": ["validate", "--json", "no/such/file.toml"],
    }[case]


@pytest.mark.parametrize("case", ["help", "verb help", "version", "info", "info json",
                                  "validate expand", "validate json", "review",
                                  "review signals", "review csv", "run json", "recover json",
                                  "bad input json"])
def test_a_closed_stdout_ends_the_verb_quietly(case, fmu_path, leg_log, tmp_path):
    code, err = closed_stdout(*_argv(case, fmu_path("Leg"), leg_log, tmp_path))
    # argparse prints --help and --version itself and drops an OSError on the write (its
    # _print_message), then exits 0: both codes are the convention's (issue 18)
    expected = {0, EXIT_BROKEN_PIPE} if case in ("help", "verb help", "version") else \
        {EXIT_BROKEN_PIPE}
    assert code in expected, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "Broken pipe" not in err and "BrokenPipe" not in err, err
