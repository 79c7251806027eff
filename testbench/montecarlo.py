"""Monte Carlo robustness check: one scenario, many runs, the plant's parameters drawn at random.

    testbench montecarlo SCENARIO.toml --runs 200 --spread 0.05 [--params M1,M2,...]
        [--seed S] [--design nominal|perturbed] [--workers W | --scheduler ADDRESS]
        [--out-dir DIR] [--set K=V]... [--json]

Each run is the scenario loaded with ``--set plant.P=value`` overrides (``value`` uniform in
``nominal * [1 - spread, 1 + spread]``; nominal = the scenario's [plant] value, else the FMU's
default) and run on the master, as ``testbench run`` would, without an MCAP log unless
``--out-dir`` is given. Default parameters: the ones the scenario's rig names
(``Rig.montecarlo``, testbench/rig.py; the leg's are its masses, inertias and lengths, not g
or n unless named in ``--params``), which also says which FMU parameters are never drawn
(start values, solver step), which angles are measured and past what deviation it has fallen.

Nominal design, perturbed plant: the controller is told the *nominal* parameters
(``assemble(..., design_params=nominal)``), the FMU runs the perturbed ones. A controller that
designs on the plant's parameters (the LQR does, ``model = "plant"``) would otherwise redesign
on the truth, which is no robustness test (``--design perturbed`` does that, for comparison). The perturbed leg starts balanced at its own
equilibrium (θ1o from the scenario, its own θ2o) and the criteria judge it against that
equilibrium, as a real leg of those parameters would be judged. To rerun one sample with
``testbench run``: the μ controller ignores plant parameters, so ``--set plant.P=...`` is the
same run; for the LQR add ``--set controller.model='"nominal"'`` (the paper's values, equal to
the nominal ones when the scenario has no [plant] table).

Each sample also carries ``linear_growth_rad_s``, the growth rate of the controller's linear
loop with that sample's leg (``controllers/linear_loop.py``; for controllers with
``linear()``), and the report counts the legs on which it is positive (``linear_unstable``, and
how many of those fell, ``linear_unstable_fell``): a fall there is the linear loop's
instability, not a pulse or the torque limit.

Each failed run lists the criteria it missed (``missed`` in each sample, ``failed_runs`` in the
report: index, missed, fell_at_s, linear_growth_rad_s); the summary groups the failed runs by
what they missed (``missed_groups``), so "fails" reads as which part of the protocol each leg
did not meet, judged against its own equilibrium.

Exit codes: 0 every run passed, 1 any run failed or faulted, 2 bad input, 130 interrupted.
Runs go over processes (:func:`testbench.sweep.run_all`, the one place that knows the executor); with
``--scheduler`` over a dask.distributed cluster (``pip install -e '.[sweep]'``), whose workers
must import this checkout's packages (install it on each worker). Every job carries absolute
paths, resolved here on the client (the scenario file, the FMU, the logs), so a worker started
in another directory runs the same files; a remote worker needs them at the same paths (a
shared file system). An unreachable or malformed ``--scheduler`` is bad input (exit 2, within
sweep.CONNECT_TIMEOUT_S): nothing ran, and the address is the user's to fix; exit 4 is a plant link
lost during a run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EXIT_BAD_INPUT, EXIT_CRITERIA, EXIT_INTERRUPTED, EXIT_PASSED, InputError, Problem
from .montecarlo_report import _print_summary, summarise
from .rig import MonteCarlo
from .sweep import pool, progress_bar, run_all



@dataclass(frozen=True)
class Job:
    """One run: the scenario with ``sets`` (the user's, then the sample's), the controller told
    ``design``; ``out`` an MCAP path or None."""

    index: int
    scenario: str
    sets: tuple[str, ...]
    params: dict[str, float]
    design: dict[str, float] | None = None
    out: str | None = None


@dataclass(frozen=True)
class Plan:
    scenario: str
    runs: int
    spread: float
    params: tuple[str, ...]
    seed: int
    sets: tuple[str, ...]
    nominal: dict[str, float]  # every FMU Real parameter the controller may be told
    design: str = "nominal"  # what the controller is told: "nominal" or "perturbed"
    jobs: tuple[Job, ...] = field(default=())
    fall_deg: float = math.inf  # the rig's fall (Rig.montecarlo), for the report


def spec(sc) -> MonteCarlo:
    """The Monte Carlo facts of a loaded scenario's rig (none for the general form)."""
    rig = getattr(sc, "rig", None)
    return rig.montecarlo if rig is not None else MonteCarlo()


# ------------------------------------------------------------------ one run
def run_one(job: Job) -> dict[str, Any]:
    """Load, assemble and run one job; a plain dict (it crosses process boundaries).

    ``max_dev_deg``: the largest |θ − θo| over the run per angle (None if infinite or NaN);
    ``final_dev_deg`` the largest over the last second; ``fell_at_s`` the first time either
    of the rig's angles (``Rig.montecarlo``) is more than its ``fall_deg`` from the equilibrium
    (None: never; the FMU has no ground, a fallen robot swings on); ``first``: the plant's outputs and the
    torque at t = 0 (as the components start), e.g. ``plant.com_x``, which is 0 at the
    equilibrium only if the FMU runs the parameters it was given. ``linear_growth_rad_s``: the
    largest growth rate of the controller's linear loop with this sample's leg linearised
    (``controllers/linear_loop.py``; > 0: unstable before any disturbance; None: a controller
    without ``linear()``). Bad input in one sample is that sample's outcome.
    """
    from .fmu_archive import reuse_extractions
    from .rig import assemble
    from .runner import run
    from .scenario import load_scenario

    reuse_extractions()  # the FMU unzipped and loaded once per process, not once per run
    t0 = time.perf_counter()
    base = {"index": job.index, "params": dict(job.params), "outcome": "bad_input",
            "exit_code": EXIT_BAD_INPUT, "fault": None, "criteria": [], "max_dev_deg": {},
            "final_dev_deg": {}, "first": {}, "fell_at_s": None, "linear_growth_rad_s": None,
            "steps": 0, "wall_s": 0.0, "message": None}
    try:
        sc = load_scenario(job.scenario, job.sets)
        asm = assemble(sc, design_params=job.design)
    except InputError as e:
        return {**base, "message": str(e), "wall_s": time.perf_counter() - t0}
    growth = _linear_growth(asm)
    observers = []
    if job.out:
        from .log.mcap_log import McapLogger

        Path(job.out).parent.mkdir(parents=True, exist_ok=True)
        observers.append(McapLogger(Path(job.out)))
    res = run(asm.algorithm, sc.run.n_steps, asm.info, observers, asm.externals, asm.edges,
              asm.evaluate)
    rec = res.recorder
    max_dev, final_dev, first, fell = {}, {}, {}, None
    if rec is not None and len(rec.t):
        first = {s: _num(rec[s][0]) for s in asm.system.signal_names
                 if s.startswith("plant.") or s == "controller.tau"}
        t = np.asarray(rec.t)
        last = t >= t[-1] - 1.0
        mc = spec(sc)
        for s in mc.angles:
            if s in asm.equilibrium and s in asm.system.signal_names:
                d = np.degrees(np.abs(np.asarray(rec[s], float) - asm.equilibrium[s]))
                d = np.where(np.isnan(d), np.inf, d)
                max_dev[s], final_dev[s] = _num(d.max()), _num(d[last].max())
                over = np.flatnonzero(d > mc.fall_deg)
                if over.size and (fell is None or t[over[0]] < fell):
                    fell = float(t[over[0]])
    return {**base, "outcome": res.outcome, "exit_code": res.exit_code, "fault": res.fault,
            "criteria": [{**r.to_json(), "message": r.message} for r in res.criteria],
            "missed": [r.name for r in res.criteria if not r.passed],
            "max_dev_deg": max_dev,
            "final_dev_deg": final_dev, "first": first, "fell_at_s": fell,
            "linear_growth_rad_s": growth, "steps": res.steps,
            "wall_s": round(time.perf_counter() - t0, 3), "log": job.out}


def warm(job: Job) -> None:
    """Load what every run of ``job``'s scenario needs, in this process (before a pool forks:
    testbench.sweep.pool): the modules, the checked FMU, the built controller. Bad input is
    left for the runs to report."""
    from .fmu_archive import reuse_extractions
    from .rig import assemble
    from .scenario import load_scenario

    reuse_extractions()
    try:
        _linear_growth(assemble(load_scenario(job.scenario, job.sets), design_params=job.design))
    except InputError:
        pass


def _linear_growth(asm) -> float | None:
    """The loop's growth rate on this run's plant, rad/s, when its rig diagnoses one
    (``Rig.sweep``; the leg's: rigs/leg/assemble.py, ``controllers/linear_loop.py``)."""
    from .rig import load

    rig = getattr(asm.scenario, "rig", None)
    if rig is None or rig.sweep is None:
        return None
    return load(rig.sweep)(asm)


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


# ------------------------------------------------------------------ planning
def plan(scenario: str, runs: int, spread: float, params: Sequence[str] | None = None,
         seed: int = 0, sets: Sequence[str] = (), out_dir: str | None = None,
         design: str = "nominal") -> Plan:
    """Check the inputs (one InputError listing every problem) and draw the samples.

    ``design``: "nominal" (the controller is told the nominal parameters: a robustness test)
    or "perturbed" (told each run's own, as ``testbench run --set plant.P=...`` does: the
    controller redesigned on the truth, for comparison)."""
    from .scenario import _fmu_parameters, load_scenario

    problems = []
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        problems.append(Problem("--runs", "", "a whole number >= 1", repr(runs)))
    if not (isinstance(spread, (int, float)) and 0.0 < spread < 1.0):
        problems.append(Problem("--spread", "", "a fraction in (0, 1), e.g. 0.05 for ±5 %",
                                repr(spread)))
    if design not in ("nominal", "perturbed"):
        problems.append(Problem("--design", "", "'nominal' or 'perturbed'", repr(design)))
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        problems.append(Problem("--seed", "", "a whole number >= 0", repr(seed)))
    try:
        sc = load_scenario(scenario, list(sets))
    except InputError as e:
        raise InputError(problems + e.problems) from None
    if sc.run.plant_kind != "fmu" or sc.run.plant_path is None:
        problems.append(Problem(scenario, "run.plant", "an fmu: plant (a Monte Carlo runs "
                                "in simulation)", repr(sc.run.plant)))
        raise InputError(problems)
    if not sc.rig.nominal_design and design == "nominal":
        problems.append(Problem(scenario, "controller.type", "a leg controller (the "
                                f"{sc.rig.name}'s assembly cannot keep its controller on the "
                                "nominal parameters yet; --design perturbed runs it)",
                                repr(sc.controller.type)))
    fmu, mc = sc.run.plant_path, spec(sc)
    reals = {k: v for k, v in _fmu_real_starts(str(fmu), fmu.stat().st_mtime_ns).items()
             if k not in mc.fixed}
    known = _fmu_parameters(str(fmu), fmu.stat().st_mtime_ns)
    names = tuple(params) if params else tuple(p for p in mc.params if p in reals)
    if not names:
        problems.append(Problem("--params", "", f"parameter names of {fmu.name}: "
                                + ", ".join(reals), "none given and none of its rig's "
                                "defaults (" + (", ".join(mc.params) or "none") +
                                ") in this FMU"))
    for p in names:
        if p not in reals:
            kind = ("the initial state or the solver step" if p in mc.fixed else
                    f"a {known[p]} parameter" if p in known else "no parameter")
            problems.append(Problem("--params", p, f"a Real parameter of {fmu.name}: "
                                    + ", ".join(reals), f"{p!r} ({kind})"))
    if len(set(names)) != len(names):
        problems.append(Problem("--params", "", "each parameter once", ",".join(names)))
    if out_dir is not None:
        try:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            problems.append(Problem("--out-dir", "", "a writable directory",
                                    f"{out_dir!r}: {e.strerror or e}"))
    if problems:
        raise InputError(problems)
    nominal = {k: float(sc.plant_params.get(k, v)) for k, v in reals.items()}
    # absolute paths, resolved here: a worker in another directory (a dask worker) runs the
    # same scenario and FMU and writes the logs where the user asked
    base = str(Path(scenario).absolute())
    pinned = tuple(sets) + (f"run.plant={json.dumps('fmu:' + str(fmu.absolute()))}",)
    rng = np.random.default_rng(seed)
    draws = rng.uniform(-spread, spread, size=(runs, len(names)))
    jobs = []
    width = len(str(runs - 1))
    for i, row in enumerate(draws):
        values = {p: nominal[p] * (1.0 + float(u)) for p, u in zip(names, row)}
        out = (str(Path(out_dir).absolute() / f"{sc.run.name}_{i:0{width}d}.mcap")
               if out_dir else None)
        jobs.append(Job(i, base, pinned + tuple(f"plant.{p}={v!r}" for p, v in values.items()),
                        values, dict(nominal) if design == "nominal" else None, out))
    return Plan(scenario, runs, float(spread), names, seed, tuple(sets), nominal, design,
                tuple(jobs), mc.fall_deg)


def _fmu_real_starts(path: str, mtime_ns: int) -> dict[str, float]:
    from fmpy import read_model_description

    md = read_model_description(path, validate=False)
    return {v.name: float(v.start) for v in md.modelVariables
            if v.causality == "parameter" and v.type == "Real" and v.start is not None}


# ------------------------------------------------------------------ CLI
def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("montecarlo", help="robustness: many runs of a scenario with the "
                              "plant's parameters drawn within ±spread",
                              description="Run a scenario many times with the FMU's masses, "
                              "inertias and lengths drawn uniformly within ±spread of nominal; "
                              "the controller is designed on the nominal parameters.")
    p.add_argument("scenario", help="scenario TOML file (an fmu: plant)")
    p.add_argument("--runs", type=int, default=200, help="number of runs (default 200)")
    p.add_argument("--spread", type=float, default=0.05,
                   help="relative half-width of the uniform draw (default 0.05 = ±5 %%)")
    p.add_argument("--params", help="comma-separated FMU parameters to perturb (default: "
                   "its rig's, for the leg L1,Lc1x,Lc1y,Lc2,M1,M2,I1,I2,Im)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--design", choices=("nominal", "perturbed"), default="nominal",
                   help="parameters the controller is told: nominal (default, the robustness "
                   "test) or each run's perturbed ones (a controller that knows the truth)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (default os.cpu_count())")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a dask.distributed scheduler instead, e.g. tcp://host:8786 "
                   "(pip install -e '.[sweep]'; its workers must import this checkout)")
    p.add_argument("--out-dir", help="keep an MCAP log of every run here (default: no logs)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value in every run (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=cmd_montecarlo)
    return p


def cmd_montecarlo(args) -> int:
    from .cli_base import emit_json

    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise InputError(Problem("--workers", "", "a whole number >= 1", repr(workers)))
    names = [s.strip() for s in args.params.split(",")] if args.params else None
    if names is not None and not all(names):
        raise InputError(Problem("--params", "", "comma-separated parameter names",
                                 repr(args.params)))
    p = plan(args.scenario, args.runs, args.spread, names, args.seed, list(args.set or []),
             args.out_dir, args.design)
    t0 = time.perf_counter()
    prepare = lambda: warm(p.jobs[0])  # noqa: E731
    if args.scheduler is None and workers > 1 and len(p.jobs) > 1:
        pool(workers, prepare)  # forked before the progress bar's thread starts
    bar = progress_bar(len(p.jobs), "monte carlo", args.quiet)
    try:
        samples = run_all(run_one, p.jobs, workers, args.scheduler, bar, prepare)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        if args.json:
            emit_json({"scenario": p.scenario, "outcome": "interrupted",
                       "exit_code": EXIT_INTERRUPTED})
        return EXIT_INTERRUPTED
    finally:
        if bar is not None:
            bar.close()
    rep = summarise(p, samples, time.perf_counter() - t0)
    code = EXIT_PASSED if rep["passed"] == rep["runs"] else EXIT_CRITERIA
    rep = {"outcome": "passed" if code == EXIT_PASSED else "criteria_failed",
           "exit_code": code, **rep}
    if args.json:
        emit_json(rep)
    elif not args.quiet:
        _print_summary(rep)
    return code


__all__ = ["Job", "Plan", "plan", "run_one", "summarise", "add_parser", "spec"]
