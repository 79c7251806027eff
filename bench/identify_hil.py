"""Identify a perturbed leg over the HIL link, redesign μ on it, compare with the nominal design.

    python bench/identify_hil.py [--set plant.M2=8.58]... [--out-dir DIR] [--tick-us 100] [--step S]

In real time over a pty, against `testbench emulate` serving the leg with ``--set`` applied
(the board's world; the host never sees those values):

1. `run scenarios/leg_identify.toml --plant serial:PTY` (60 s) -> hil_identify.mcap;
2. `identify leg hil_identify.mcap --out plant.toml`;
3. `synth leg-mu --set plant.P=...` (the identified leg) -> leg_mu_identified.json;
4. `run scenarios/leg_mu_disturbance.toml --plant serial:PTY` twice, on a fresh emulator each
   time: with the redesigned controller file, then with the committed nominal design. Both
   runs get the identified [plant] values, so both are judged around the same (identified)
   equilibrium; only the controller differs.

Prints each step's outcome, the identified combinations against the emulated leg's truth and
the criteria of both runs. A real-time run on a loaded machine can fault (skipped periods);
that is reported as what it is, not as a result.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TB = [sys.executable, "-m", "testbench.cli"]


def _emulator(scenario: str, sets: list[str], tick_us: float):
    cmd = [*TB, "emulate", "--pty", "--scenario", scenario, "--tick-us", str(tick_us)]
    for s in sets:
        cmd += ["--set", s]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                         text=True)
    line = p.stdout.readline().split()
    if len(line) != 2 or line[0] != "PORT":
        p.terminate()
        raise SystemExit(f"emulator did not print PORT: {line}")
    return p, line[1]


def _tb(*args: str) -> tuple[int, dict]:
    r = subprocess.run([*TB, *args, "--json"], cwd=ROOT, capture_output=True, text=True)
    try:
        return r.returncode, json.loads(r.stdout)
    except json.JSONDecodeError:
        return r.returncode, {"stderr": r.stderr[-2000:]}


def _hil_run(scenario: str, world_sets: list[str], host_sets: list[str], out: Path,
             tick_us: float) -> tuple[int, dict]:
    emu, port = _emulator(scenario, world_sets, tick_us)
    try:
        args = ["run", scenario, "--plant", f"serial:{port}", "--out", str(out)]
        for s in host_sets:
            args += ["--set", s]
        return _tb(*args)
    finally:
        emu.terminate()
        emu.wait(timeout=30)


def _criteria(rep: dict) -> str:
    return "; ".join(f"{c['name']} {'PASS' if c['passed'] else 'FAIL'} ({c.get('value')})"
                     for c in rep.get("criteria", []))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", action="append", default=None, metavar="plant.P=V",
                    help="the emulated leg (default plant.M2=8.58)")
    ap.add_argument("--out-dir", default="runs/identify_hil")
    ap.add_argument("--tick-us", type=float, default=100.0)
    ap.add_argument("--step", type=float, default=None, help="run.step for host and emulator "
                    "(e.g. 0.005 when a loaded machine cannot hold 1 kHz)")
    a = ap.parse_args()
    rate = [f"run.step={a.step!r}"] if a.step else []
    world = (a.set or ["plant.M2=8.58"]) + rate
    d = ROOT / a.out_dir
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    code, rep = _hil_run("scenarios/leg_identify.toml", world, rate, d / "hil_identify.mcap",
                         a.tick_us)
    print(f"1. identification run over the pty: exit {code} ({rep.get('outcome')}); "
          f"{_criteria(rep)}; realtime lost_steps "
          f"{(rep.get('realtime') or {}).get('lost_steps')}")
    if code not in (0, 1):
        print(f"   fault: {rep.get('fault')}")
        return 1
    code, ident = _tb("identify", "leg", str(d / "hil_identify.mcap"), "--out",
                      str(d / "plant.toml"))
    print(f"2. identify: exit {code}")
    if code != 0:
        print(f"   {ident.get('message')}")
        return 1
    from rigs.leg.identify import combos

    truth = combos({s.split("=")[0][len("plant."):]: float(s.split("=")[1]) for s in world
                    if s.startswith("plant.")},
                   ident["theta2_ref_rad"])
    for k, c in ident["combinations"].items():
        print(f"   {k:12s} {c['value']:.6g} ± {c['std']:.2g}  truth {truth[k]:.6g}  "
              f"({100 * (c['value'] / truth[k] - 1):+.3f} %, z = "
              f"{(c['value'] - truth[k]) / c['std']:+.2f})")
    synth = ["synth", "leg-mu", "--out", str(d / "leg_mu_identified.json")]
    for s in ident["sets"]:
        synth += ["--set", s]
    ts = time.perf_counter()
    code, srep = _tb(*synth)
    print(f"3. synth leg-mu on the identified leg: exit {code} in {time.perf_counter() - ts:.0f} s"
          f" (mu {srep.get('mu', srep.get('mu_reduced'))})")
    if code not in (0, 1):
        print(f"   {srep.get('message') or srep.get('stderr')}")
        return 1
    for label, ctl in (("redesigned", str(d / "leg_mu_identified.json")),
                       ("nominal", "controllers/designs/leg_mu.json")):
        code, rep = _hil_run("scenarios/leg_mu_disturbance.toml", world,
                             [*ident["sets"], *rate, f"controller.file={json.dumps(ctl)}"],
                             d / f"hil_mu_{label}.mcap", a.tick_us)
        print(f"4. leg_mu_disturbance, {label} design: exit {code} ({rep.get('outcome')}); "
              f"{_criteria(rep)}; lost_steps {(rep.get('realtime') or {}).get('lost_steps')}")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
