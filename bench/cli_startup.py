"""How long the ``testbench`` command takes to start: ``--help``, ``--version``, ``validate``
and one verb's ``--help`` that imports its module, each as a fresh subprocess.

    .venv/bin/python bench/cli_startup.py [--repeat N]

Prints, measured in this run, the median wall time of each command over N runs (default 5)
and which heavy modules (numpy, scipy, control, sympy, matplotlib, fmpy) each imported; for
scale, the bare interpreter (``python -c pass``). Target (issue 18): ``--help`` and
``validate`` under 0.5 s.
"""

from __future__ import annotations

import argparse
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
    ("testbench poincare --help", ["poincare", "--help"], True),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    n = ap.parse_args().repeat
    exe = str(Path(sys.executable).with_name("testbench"))
    for label, argv, ours in COMMANDS:
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            subprocess.run([exe, *argv] if ours else argv, cwd=ROOT, capture_output=True)
            times.append(time.perf_counter() - t0)
        heavy = ""
        if ours:
            r = subprocess.run([sys.executable, "-c", PROBE, *argv], cwd=ROOT,
                               capture_output=True, text=True)
            line = [x for x in r.stderr.splitlines() if x.startswith("HEAVY")]
            heavy = "imports: " + (" ".join(line[-1].split()[1:]) or "none of them") if line \
                else "imports: ?"
        print(f"{label:<55} {statistics.median(times):6.3f} s  {heavy}")


if __name__ == "__main__":
    main()
