"""Sweep speed (issue 17 §3 "Sweeps" and "Scale-out"), every number measured in this one run:

1. ``testbench montecarlo scenarios/leg_mu_disturbance.toml --runs N`` on 2 workers (a
   subprocess, as a user runs it: start-up, imports, pool, planning included) against fmpy's
   bare loop (fmi2SetReal / fmi2DoStep / fmi2GetReal on reused ctypes arrays, bench/leg_master.py's
   "bare fmpy loop") over the same N × 50000 plant steps on one core. The bare loop is timed on
   ``--bare-steps`` steps before and as many after the Monte Carlo (the load drifts) and scaled
   to N × 50000: its cost per step is flat. Target (issue 17): ratio < 0.7 at N = 200.
2. The biped's 100-point Poincaré sweep (bench/biped_poincare.py's, with the fixed-point
   refinement), on 2 workers and, with ``--serial``, on 1. Target: < 10 s.
3. The same Monte Carlo (``--dask-runs`` runs) on a dask.distributed LocalCluster of 1 and of 2
   worker processes (one thread each), through ``--scheduler``'s code path
   (testbench.sweep.run_all): the workers' preparation (imports, FMU, controller) and then
   the runs, timed apart; the speed-up and the speed-up per worker of the runs.

    .venv/bin/python bench/sweeps.py [--runs 200] [--bare-steps 1000000] [--dask-runs 20]
        [--serial] [--skip montecarlo,poincare,dask] [--before CHECKOUT [--before-runs 10]] [--json]

``--before CHECKOUT`` (another checkout, e.g. ``git worktree add --detach /tmp/old main`` with
its ``build`` linked to this one's): the Monte Carlo of ``--before-runs`` runs with that
checkout's code and with this one's, interleaved twice, and whether the samples are the same.

The machine is shared: the load average (``uptime``) is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MC_SCENARIO = "scenarios/leg_mu_disturbance.toml"
PC_SCENARIO = "scenarios/biped_poincare.toml"
LEG = ROOT / "build/fmus/Leg.fmu"
DT = 1e-3
STEPS_PER_RUN = 50_000  # leg_mu_disturbance: 50 s at 1 ms


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bare_loop(n: int) -> float:
    """Seconds per step of fmpy's bare co-simulation loop on Leg.fmu (one core): the same
    loop as bench/leg_master.py's "bare fmpy loop"."""
    from leg_master import bare  # bench/ is the script's folder, first on sys.path

    return bare(LEG, n)


def montecarlo_cli(runs: int, workers: int) -> tuple[float, dict]:
    """Wall seconds of the montecarlo command (subprocess) and its JSON report."""
    cmd = [str(ROOT / ".venv/bin/testbench"), "montecarlo", MC_SCENARIO, "--runs", str(runs),
           "--workers", str(workers), "--json", "--quiet"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)}: exit {out.returncode}\n{out.stderr}")
    return wall, json.loads(out.stdout)


def montecarlo_at(root: Path, runs: int) -> tuple[float, list]:
    """The montecarlo command on ``root``'s code (this venv): wall s and samples less wall_s."""
    code = ("import sys; sys.path.insert(0, %r); from testbench.cli import main; "
            "sys.exit(main(['montecarlo', %r, '--runs', %r, '--workers', '2', '--json', "
            "'--quiet']))" % (str(root), MC_SCENARIO, str(runs)))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    samples = json.loads(out.stdout)["samples"]
    return wall, [{k: v for k, v in x.items() if k != "wall_s"} for x in samples]


def montecarlo_dask(runs: int, workers: int) -> tuple[float, float]:
    """Seconds to prepare the workers of a fresh LocalCluster of ``workers`` processes (their
    imports, the checked FMU, the built controller: ``testbench montecarlo --scheduler``'s
    ``prepare``, on every worker at once) and then to run the Monte Carlo on them (cluster
    start-up excluded: a real cluster is already up)."""
    from dask.distributed import Client, LocalCluster

    from testbench.montecarlo import plan, run_one, warm
    from testbench.sweep import run_all

    p = plan(MC_SCENARIO, runs, 0.05)
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        with Client(cluster.scheduler_address) as client:
            t0 = time.perf_counter()
            client.run(lambda: warm(p.jobs[0]))
            t_prep = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_all(run_one, p.jobs, scheduler=cluster.scheduler_address)
        return t_prep, time.perf_counter() - t0


def poincare(workers: int) -> tuple[float, list, float]:
    """Wall seconds, the fixed points, and this process's CPU seconds (all of the sweep's
    CPU when ``workers == 1``: on a loaded machine the wall time counts the others' work)."""
    from rigs.biped.poincare import load_setup, sweep

    s = load_setup(PC_SCENARIO, [], {"points": 100})
    t0, c0 = time.perf_counter(), time.process_time()
    r = sweep(s, workers=workers)
    return (time.perf_counter() - t0, [(f["omega"], f["slope"]) for f in r["fixed_points"]],
            time.process_time() - c0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--bare-steps", type=int, default=1_000_000)
    ap.add_argument("--dask-runs", type=int, default=20)
    ap.add_argument("--serial", action="store_true", help="also the Poincaré sweep on 1 worker")
    ap.add_argument("--skip", default="", help="comma-separated: montecarlo, poincare, dask")
    ap.add_argument("--before", type=Path, help="an older checkout to compare with")
    ap.add_argument("--before-runs", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    skip = {x.strip() for x in a.skip.split(",") if x.strip()}
    out: dict = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                 "load_before": load()}
    say = (lambda *_: None) if a.json else print
    say(f"load average before: {out['load_before']}")
    if "montecarlo" not in skip:
        steps = a.runs * STEPS_PER_RUN
        b1 = bare_loop(a.bare_steps)
        wall, rep = montecarlo_cli(a.runs, 2)
        b2 = bare_loop(a.bare_steps)
        per_step = (b1 + b2) / 2
        bare_s = per_step * steps
        out["montecarlo"] = {"runs": a.runs, "plant_steps": steps, "wall_s": round(wall, 2),
                             "report_wall_s": rep["wall_s"], "passed": rep["passed"],
                             "bare_us_per_step": [round(b1 * 1e6, 3), round(b2 * 1e6, 3)],
                             "bare_s": round(bare_s, 2), "ratio": round(wall / bare_s, 3)}
        say(f"montecarlo {MC_SCENARIO} --runs {a.runs} --workers 2: {wall:.1f} s wall "
            f"({rep['passed']}/{a.runs} passed; report wall_s {rep['wall_s']})")
        say(f"fmpy bare loop, one core: {b1 * 1e6:.2f} / {b2 * 1e6:.2f} µs/step (before/after) "
            f"-> {bare_s:.1f} s for the same {steps:.3g} plant steps")
        say(f"  ratio montecarlo / bare loop: {wall / bare_s:.3f} (target < 0.7)")
    if "poincare" not in skip:
        w2, fp2, _ = poincare(2)
        out["poincare"] = {"points": 100, "workers_2_s": round(w2, 2), "fixed_points": fp2}
        say(f"poincare {PC_SCENARIO}, 100 points + refinement, 2 workers: {w2:.1f} s "
            f"(target < 10 s); fixed points {fp2}")
        if a.serial:
            w1, fp1, c1 = poincare(1)
            out["poincare"].update(workers_1_s=round(w1, 2), workers_1_cpu_s=round(c1, 2),
                                   same=fp1 == fp2)
            say(f"  1 worker: {w1:.1f} s wall, {c1:.1f} s CPU (speed-up {w1 / w2:.2f}); same "
                f"fixed points: {fp1 == fp2}")
    if "dask" not in skip:
        p1, d1 = montecarlo_dask(a.dask_runs, 1)
        p2, d2 = montecarlo_dask(a.dask_runs, 2)
        out["dask"] = {"runs": a.dask_runs, "workers_1_s": round(d1, 2),
                       "workers_2_s": round(d2, 2), "prepare_1_s": round(p1, 2),
                       "prepare_2_s": round(p2, 2), "speedup": round(d1 / d2, 3),
                       "per_worker": round(d1 / d2 / 2, 3)}
        say(f"dask LocalCluster, montecarlo --runs {a.dask_runs}: workers prepared in "
            f"{p1:.1f} s (1) / {p2:.1f} s (2); then the runs: 1 worker {d1:.1f} s, 2 workers "
            f"{d2:.1f} s: speed-up {d1 / d2:.2f} ({d1 / d2 / 2:.2f} per worker)")
    if a.before is not None:
        walls: dict = {"before": [], "after": []}
        seen = []
        for _ in range(2):
            for name, root in (("before", a.before.resolve()), ("after", ROOT)):
                w, samples = montecarlo_at(root, a.before_runs)
                walls[name].append(round(w, 1))
                seen.append(samples)
        same = all(x == seen[0] for x in seen)
        out["before_after"] = {"runs": a.before_runs, **walls, "same_samples": same}
        say(f"montecarlo --runs {a.before_runs}, interleaved: before {walls['before']} s, "
            f"after {walls['after']} s; same samples: {same}")
    out["load_after"] = load()
    say(f"load average after: {out['load_after']}")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
