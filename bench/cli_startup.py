"""How long the ``testbench`` command takes to start: ``--help``, ``--version``, ``validate``
(of an LQR and a μ scenario) and one verb's ``--help`` that imports its module, each as a
fresh subprocess.

    .venv/bin/python bench/cli_startup.py [--repeat N] [--top K]

Prints, measured in this run, per command the median wall time over N runs (default 5), the
median CPU time (user + system of the child: what the command costs, less sensitive than the
wall time to other work on a shared machine), which heavy modules (numpy, scipy, control,
sympy, matplotlib, fmpy) it imported, and with ``--top K`` (default 6) its K costliest
top-level imports from ``python -X importtime`` (cumulative µs). For scale, the bare
interpreter (``python -c pass``). Target (issue 18): ``--help`` and ``validate`` under 0.5 s.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("numpy", "scipy", "control", "sympy", "matplotlib", "fmpy")
PROBE = ("import sys; sys.argv = ['testbench', *sys.argv[1:]]\n"
         "try:\n    from testbench.cli import main; code = main(sys.argv[1:])\n"
         "except SystemExit as e:\n    code = e.code\n"
         f"print('HEAVY', *[m for m in {HEAVY!r} if m in sys.modules], file=sys.stderr)\n")

COMMANDS = [
    ("python -c pass", [sys.executable, "-c", "pass"], False),
    ("testbench --help", ["--help"], True),
    ("testbench --version", ["--version"], True),
    ("testbench validate scenarios/leg_disturbance.toml",
     ["validate", "scenarios/leg_disturbance.toml"], True),
    ("testbench validate scenarios/leg_mu_disturbance.toml",
     ["validate", "scenarios/leg_mu_disturbance.toml"], True),
    ("testbench poincare --help", ["poincare", "--help"], True),
]
_LINE = re.compile(r"import time:\s+(\d+) \|\s+(\d+) \| (\s*)(\S+)")


def timed(argv: list[str]) -> tuple[float, float]:
    """(wall s, child CPU s) of one run."""
    before = os.times()
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, capture_output=True)
    wall = time.perf_counter() - t0
    after = os.times()
    return wall, (after.children_user - before.children_user
                  + after.children_system - before.children_system)


def top_imports(argv: list[str], k: int) -> str:
    """The k top-level imports (no indent in -X importtime) with the largest cumulative time."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c", PROBE, *argv], cwd=ROOT,
                       capture_output=True, text=True)
    rows = [(int(m[2]), m[4]) for m in map(_LINE.match, r.stderr.splitlines())
            if m and m[3] == ""]
    rows.sort(reverse=True)
    return ", ".join(f"{name} {us / 1e3:.0f} ms" for us, name in rows[:k])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--top", type=int, default=6)
    args = ap.parse_args()
    exe = str(Path(sys.executable).with_name("testbench"))
    print(f"{'command':<56} {'wall':>7} {'cpu':>7}")
    for label, argv, ours in COMMANDS:
        runs = [timed([exe, *argv] if ours else argv) for _ in range(args.repeat)]
        wall = statistics.median(r[0] for r in runs)
        cpu = statistics.median(r[1] for r in runs)
        extra = ""
        if ours:
            r = subprocess.run([sys.executable, "-c", PROBE, *argv], cwd=ROOT,
                               capture_output=True, text=True)
            line = [x for x in r.stderr.splitlines() if x.startswith("HEAVY")]
            extra = "imports: " + (" ".join(line[-1].split()[1:]) or "none of them") if line \
                else "imports: ?"
        print(f"{label:<56} {wall:6.3f}s {cpu:6.3f}s  {extra}")
        if ours and args.top:
            print(f"{'':<8}top: {top_imports(argv, args.top)}")


if __name__ == "__main__":
    main()
