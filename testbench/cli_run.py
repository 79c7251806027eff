"""The master's own verbs, ``testbench run`` and ``testbench validate`` (docs/CLI.md): load a
scenario (a rig's, the general form, an SSP or an FMU alone), assemble it, run it with its
observers or check it, and report in text or ``--json``. :func:`add_parsers` adds both verbs
to the parser testbench/cli.py builds."""

from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import replace
from pathlib import Path

from .cli_base import _finite, emit_json
from .errors import EXIT_BAD_INPUT, InputError

_log = logging.getLogger("testbench.cli")

# ------------------------------------------------------------------------- run
def _load(path: str, sets: list[str]):
    """A leg/biped Scenario, or a GeneralScenario (a general-form file, or an FMU alone)."""
    from .scenario import load_scenario

    if path.lower().endswith((".ssp", ".ssd")) or Path(path).is_dir():  # SSP, general form
        from .ssp import load_ssp

        return load_ssp(path, sets)
    if path.endswith(".fmu"):
        from .fmu_info import single_fmu_doc
        from .general import load_general

        doc, sets = single_fmu_doc(path, None, None, sets)
        return load_general(doc, Path.cwd(), path, sets)
    return load_scenario(path, sets, general=True)


def _assemble(sc, hil: str | None = None, check_only: bool = False):
    """The runnable assembly of a loaded scenario (a general one is built when loaded; a rig
    scenario by its rig, testbench/rig.py); ``check_only``: validate's, whose controller is
    checked but not designed (a rig that offers it)."""
    if getattr(sc, "general", False):
        if hil:
            raise InputError("--hil: a general-form scenario has no serial plant")
        return sc.assembly
    from .rig import assemble

    if check_only:
        return assemble(sc, hil, check_only=True)
    return assemble(sc, hil)


def cmd_run(args) -> int:
    from .log.mcap_log import McapLogger
    from .runner import run

    sets = list(args.set or [])
    for flag, value in (("run.stop_time", args.stop_time), ("run.step", args.step)):
        if value is not None:
            sets.append(f"{flag}={value!r}")
    if args.plant:
        sets.insert(0, f"run.plant={json.dumps(args.plant)}")
    base = {"scenario": args.scenario, "outcome": "bad_input", "exit_code": EXIT_BAD_INPUT,
            "fault": None, "steps": 0, "sim_time_s": 0.0, "wall_s": 0.0,
            "realtime_factor": None, "log": None, "criteria": [], "signals": {},
            "realtime": None}
    try:
        sc = _load(args.scenario, sets)
        if args.plant and getattr(sc, "general", False):
            raise InputError("--plant: a general-form scenario names its FMUs in "
                             "[components]; --plant applies to leg and biped scenarios")
        asm = _assemble(sc, args.hil)
    except InputError as e:
        if args.plant and not any(s.partition("=")[0].strip() == "run.plant"
                                  for s in args.set or []):  # --plant went in as a --set
            e = InputError([replace(p, file="--plant") if (p.file, p.field) == ("--set",
                            "run.plant") else p for p in e.problems])
        return _bad_input(e, args, base)
    _warn(sc.warnings)
    out = Path(args.out) if args.out else Path("runs") / f"{sc.run.name}.mcap"
    args.log_probe = None if out.exists() else out  # an empty file to remove if interrupted
    observers = []
    try:  # the logger opens its file only when the run starts: check that it can, here
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "ab"):
            pass
        # real time: per-message encoding, so that each item of the writer thread stays small
        # (a bulk block is ~50 steps' work at once, and the loop's quiet window waits for one)
        logger = McapLogger(out, bulk=asm.clock is None)
        if asm.clock is not None:  # real time: the log is written by a thread, off the loop
            from .realtime import QueuedObserver

            logger = QueuedObserver(logger)
        observers.append(logger)
    except OSError as e:
        return _bad_input(InputError(f"--out: cannot write {out}: {e.strerror or e}"), args, base)
    if args.live is not None:  # the same channels over Foxglove's WebSocket protocol
        from .live import live_observer, parse_address

        try:
            live = live_observer(parse_address(args.live), args.live_rate)
        except InputError as e:
            return _bad_input(e, args, base)
        observers.append(live)
        print(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)",
              file=sys.stderr, flush=True)
    observers += asm.extra_observers(list(observers))  # e.g. the biped's impact events
    if not args.quiet and sys.stderr.isatty():
        observers.append(_Progress(sc.run.n_steps))
    _log.info("%s", asm.system.connection_table())  # shown with -v
    getattr(args, "release_signals", lambda: None)()  # from here the run loop takes them
    res = run(asm.algorithm, sc.run.n_steps, asm.info, observers, asm.externals, asm.edges,
              asm.evaluate, clock=asm.clock)
    args.log_probe, args.log_done = None, str(out)  # the run has written its log
    for o in observers:
        if isinstance(o, _Progress):
            o.close()
    rec = res.recorder
    signals = {}
    if rec is not None and len(rec.t):
        for name in asm.system.signal_names:
            x = rec[name]
            x = x[~(x != x)]  # drop NaN (encoder before its first sample)
            if len(x):
                signals[name] = {"min": _finite(float(x.min())), "max": _finite(float(x.max())),
                                 "final": _finite(float(x[-1]))}
    report = {**base, "outcome": res.outcome, "exit_code": res.exit_code, "fault": res.fault,
              "steps": res.steps, "sim_time_s": res.sim_time_s, "wall_s": round(res.wall_s, 4),
              "realtime_factor": _finite(round(res.realtime_factor, 2)), "log": str(out),
              "criteria": [r.to_json() for r in res.criteria], "signals": signals,
              "realtime": res.realtime, "warnings": list(sc.warnings),
              "criteria_not_evaluated": [r.name for r in res.criteria if not r.evaluated]}
    if args.json:
        emit_json(report)
    elif not args.quiet:
        _print_run(report, res)
    return res.exit_code


def _print_run(report: dict, res) -> None:
    w = sys.stderr.write
    if report["outcome"] == "bad_input" and report["fault"]:  # refused before the first step
        for line in str(report["fault"].get("message") or "").splitlines():
            w(f"error: {line}\n")
    skipped = report["criteria_not_evaluated"]
    note = f": {len(skipped)} of {len(res.criteria)} criteria not evaluated" if skipped else ""
    w(f"{report['scenario']}: {report['outcome']} (exit {report['exit_code']}){note}\n")
    w(f"  {report['steps']} steps, {report['sim_time_s']:.3f} s simulated in "
      f"{report['wall_s']:.2f} s wall ({report['realtime_factor']}x real time)\n")
    for r in res.criteria:
        mark = "PASS" if r.passed else "FAIL" if r.evaluated else "NOT EVALUATED"
        w(f"  [{mark}] {r.name}: {r.message}\n")
    if report["fault"] and report["outcome"] != "bad_input":  # that one said above
        w(f"  fault: {fault_text(report['fault'])}\n")
    w(f"  log: {report['log']}\n")


def fault_text(f: dict) -> str:
    """A run's fault in words, naming only what is known: ``interrupted at step 11643
    (t = 11.643 s)``, ``link_lost in plant at step 3 (t = 0.003 s): ...``, never "None"."""
    out = str(f.get("kind") or "fault")
    if f.get("component"):
        out += f" in {f['component']}"
    if f.get("step") is not None:
        out += f" at step {f['step']}"
    if f.get("t") is not None and math.isfinite(f["t"]):
        out += f" (t = {f['t']:.3f} s)" if f.get("step") is not None else f" at t = {f['t']:.3f} s"
    if f.get("message"):
        out += f": {f['message']}"
    return out


def _warn(warnings) -> None:
    for m in warnings:
        _log.warning("%s", m)


def _bad_input(e: InputError, args, base: dict) -> int:
    for line in str(e).splitlines():
        print(f"error: {line}", file=sys.stderr)
    if getattr(args, "json", False):
        emit_json({**base, "fault": None, "message": str(e)})
    return EXIT_BAD_INPUT


class _Progress:
    """A progress bar on stderr (only when it is a terminal), updated every 500 steps."""

    def __init__(self, n: int):
        from rich.progress import Progress

        self._p = Progress(transient=True)
        self._task = self._p.add_task("simulating", total=n)
        self._p.start()

    def on_start(self, system, info, bus):
        pass

    def on_step(self, k, t_ns, bus):
        if k % 500 == 0:
            self._p.update(self._task, completed=k)

    def on_event(self, event):
        pass

    def on_stop(self, summary):
        self.close()

    def close(self):
        self._p.stop()


# -------------------------------------------------------------------- validate
def cmd_validate(args) -> int:
    from .criteria import outside_run

    worst = 0
    results = []
    for path in args.scenarios:
        try:
            sc = _load(path, list(args.set or []))
            asm = _assemble(sc, check_only=True)
            skipped = outside_run(sc.criteria, sc.disturbances, sc.run.stop_time)
            warnings = list(getattr(sc, "warnings", ()))
            results.append({"scenario": path, "valid": True, "problems": [],
                            "warnings": warnings, "criteria_not_evaluated": list(skipped)})
            if args.expand:
                results[-1]["expanded"] = _expanded(sc, asm)
            if not args.json:
                _warn(warnings)
                note = f", {len(skipped)} of them not evaluated in this run" if skipped else ""
                print(f"{path}: ok ({sc.run.n_steps} steps, {len(sc.criteria)} criteria"
                      f"{note})", file=sys.stderr)
                _log.info("%s", asm.system.connection_table())  # shown with -v
                if args.expand:
                    from .general_expand import to_toml

                    sys.stdout.write(to_toml(results[-1]["expanded"]))
            if getattr(sc, "general", False):  # built, never started: free the components
                for c in asm.system.components:
                    c.close()
        except InputError as e:
            worst = EXIT_BAD_INPUT
            results.append({"scenario": path, "valid": False,
                             "problems": [str(p) for p in e.problems], "warnings": [],
                             "criteria_not_evaluated": []})
            for line in str(e).splitlines():
                print(f"error: {line}", file=sys.stderr)
    if args.json:
        emit_json({"outcome": "passed" if worst == 0 else "bad_input", "exit_code": worst,
                   "scenarios": results})
    return worst


def _expanded(sc, asm) -> dict:
    """The system in the general form (validate --expand): a general scenario's own
    description; for a rig's, the System its assemble built, with its controller."""
    if getattr(sc, "general", False):
        return sc.expanded()
    from .general_expand import expand

    described = {"controller": {"controller": sc.controller.type,
                                "parameters": dict(sc.controller.params)}}
    return expand(asm.system, asm.algorithm, described,
                  {e: 0.0 for e in asm.system.externals}, sc.disturbances)
