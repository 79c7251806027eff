"""The master's public API (testbench/__init__.py ``__all__``) and the README's example
("From Python"), run as written on the Reference FMU VanDerPol.fmu.

Oracle: the README's example runs 20 s of Van der Pol at mu = 1 from (2, 0); x0 stays near
the limit cycle's amplitude, 2.0086 (Strogatz §7.6), and returns near it each period. The
tolerance 0.05: the Reference FMU integrates with its own fixed-step explicit Euler, which
adds O(h) to the amplitude (2.028 at h = 1 ms here); 0.05 is far below the amplitude.
"""

from __future__ import annotations

import re
from pathlib import Path

import testbench
from fmu_refs import ref_fmu

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves():
    for name in testbench.__all__:
        assert getattr(testbench, name) is not None, name


def test_the_readme_example_runs(tmp_path, monkeypatch):
    fmu = ref_fmu(2, "VanDerPol")
    text = (ROOT / "README.md").read_text()
    m = re.search(r"## From Python\n.*?```python\n(.*?)```", text, re.S)
    assert m, "README.md has a 'From Python' section with a python block"
    (tmp_path / "VanDerPol.fmu").symlink_to(fmu)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(m[1], "README.md", "exec"), ns)
    x0 = ns["res"].recorder["vdp.x0"]
    assert ns["res"].outcome == "passed" and len(x0) == 20_001
    assert abs(max(abs(x0)) - 2.0086) < 0.05 and max(x0[-7000:]) > 1.9  # a period ≈ 6.7 s
