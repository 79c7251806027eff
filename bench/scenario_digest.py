"""Every scenario's results, as printed, in one JSON: the before/after check of a refactor.

Runs each ``scenarios/*.toml`` with ``testbench run --json``, the biped's Poincaré sweep
and fixed point (``poincare --json``), the gait optimisation (``optimize-gait --json``) and,
with ``--synth``, the μ synthesis (``synth leg-mu --json``), and keeps what a user reads:
outcome, exit code, each criterion's value/limit/passed, each signal's min/max/final, the
fixed point and λ′, the μ values and orders. Wall times, paths and provenance are dropped.

    .venv/bin/python bench/scenario_digest.py > /tmp/before.json
    ... change the code ...
    .venv/bin/python bench/scenario_digest.py > /tmp/after.json
    .venv/bin/python bench/scenario_digest.py --compare /tmp/before.json /tmp/after.json

``--compare`` prints one row per item that differs (or "identical") and exits 1 on any
difference.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTBENCH = str(Path(sys.executable).parent / "testbench")
DROP = {"wall_s", "wall_time_s", "elapsed_s", "log", "out", "version", "provenance",
        "realtime_factor", "duration_s", "time_s", "seconds", "log_bytes", "plot",
        "solver_wall_s"}


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items() if k not in DROP}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def _json(args: list[str]) -> dict:
    p = subprocess.run([TESTBENCH, *args, "--json"], cwd=ROOT, capture_output=True, text=True)
    try:
        out = json.loads(p.stdout)
    except json.JSONDecodeError:
        out = {"stdout": p.stdout[-500:], "stderr": p.stderr[-500:]}
    return {"exit_code": p.returncode, **_clean(out)}


def digest(synth: bool) -> dict:
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for s in sorted((ROOT / "scenarios").glob("*.toml")):
            rel = str(s.relative_to(ROOT))
            out[f"run {rel}"] = _json(["run", rel, "--out", f"{tmp}/{s.stem}.mcap"])
    out["poincare scenarios/biped_poincare.toml"] = _json(["poincare",
                                                           "scenarios/biped_poincare.toml"])
    out["optimize-gait scenarios/biped_poincare.toml"] = _json(
        ["optimize-gait", "scenarios/biped_poincare.toml"])
    if synth:
        out["synth leg-mu"] = _json(["synth", "leg-mu"])
    return out


def _flat(x, prefix=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _flat(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            key = v.get("name", i) if isinstance(v, dict) else i
            yield from _flat(v, f"{prefix}[{key}]")
    else:
        yield prefix, x


def compare(a: Path, b: Path) -> int:
    fa, fb = dict(_flat(json.loads(a.read_text()))), dict(_flat(json.loads(b.read_text())))
    diff = [(k, fa.get(k, "<absent>"), fb.get(k, "<absent>")) for k in sorted(set(fa) | set(fb))
            if fa.get(k, "<absent>") != fb.get(k, "<absent>")]
    for k, x, y in diff:
        print(f"{k}: {x!r} -> {y!r}")
    print("identical" if not diff else f"{len(diff)} values differ of {len(set(fa) | set(fb))}")
    return 1 if diff else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", action="store_true", help="also run synth leg-mu (minutes)")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    a = ap.parse_args()
    if a.compare:
        return compare(*a.compare)
    json.dump(digest(a.synth), sys.stdout, indent=1, sort_keys=True)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
