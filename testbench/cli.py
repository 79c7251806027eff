"""The ``testbench`` command line (contract: ../shared/CLI.md).

Exit codes: 0 passed · 1 a criterion failed · 2 bad input · 3 component fault ·
4 link lost / watchdog · 130 interrupted. With ``--json`` stdout carries exactly one JSON
object whatever the outcome; human text goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from .errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, BenchError, InputError


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad flags already; keep its message but name the command."""

    def error(self, message: str):  # noqa: D401
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _json_default(o: Any):
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def emit_json(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, default=_json_default, allow_nan=False) + "\n")


# ------------------------------------------------------------------------- run
def _load(path: str, sets: list[str]):
    from .scenario import load_scenario

    return load_scenario(path, sets)


def cmd_run(args) -> int:
    from .assemble import assemble
    from .mcap_log import McapLogger
    from .runner import run

    sets = list(args.set or [])
    if args.plant:
        sets.insert(0, f"run.plant={json.dumps(args.plant)}")
    base = {"scenario": args.scenario, "outcome": "bad_input", "exit_code": EXIT_BAD_INPUT,
            "fault": None, "steps": 0, "sim_time_s": 0.0, "wall_s": 0.0,
            "realtime_factor": None, "log": None, "criteria": [], "signals": {},
            "realtime": None}
    try:
        sc = _load(args.scenario, sets)
        asm = assemble(sc, args.hil)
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
        logger = McapLogger(out)
        if asm.clock is not None:  # real time: the log is written by a thread, off the loop
            from .realtime import QueuedObserver

            logger = QueuedObserver(logger)
        observers.append(logger)
    except OSError as e:
        return _bad_input(InputError(f"--out: cannot write {out}: {e.strerror or e}"), args, base)
    if hasattr(asm, "extra_observers"):  # e.g. the biped's impact events (assemble_biped)
        observers += asm.extra_observers(list(observers))
    if not args.quiet and sys.stderr.isatty():
        observers.append(_Progress(sc.run.n_steps))
    if not args.quiet and not args.json:
        print(asm.system.connection_table(), file=sys.stderr)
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
    skipped = report["criteria_not_evaluated"]
    note = f": {len(skipped)} of {len(res.criteria)} criteria not evaluated" if skipped else ""
    w(f"{report['scenario']}: {report['outcome']} (exit {report['exit_code']}){note}\n")
    w(f"  {report['steps']} steps, {report['sim_time_s']:.3f} s simulated in "
      f"{report['wall_s']:.2f} s wall ({report['realtime_factor']}x real time)\n")
    for r in res.criteria:
        mark = "PASS" if r.passed else "FAIL" if r.evaluated else "NOT EVALUATED"
        w(f"  [{mark}] {r.name}: {r.message}\n")
    if report["fault"]:
        f = report["fault"]
        w(f"  fault: {f['kind']} in {f['component']} at step {f['step']} (t = {f['t']:.3f} s): "
          f"{f['message']}\n")
    w(f"  log: {report['log']}\n")


def _warn(warnings) -> None:
    for m in warnings:
        print(f"warning: {m}", file=sys.stderr)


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
    from .assemble import assemble
    from .criteria import outside_run

    worst = 0
    results = []
    for path in args.scenarios:
        try:
            asm = assemble(_load(path, list(args.set or [])))
            sc = asm.scenario
            skipped = outside_run(sc.criteria, sc.disturbances, sc.run.stop_time)
            results.append({"scenario": path, "valid": True, "problems": [],
                            "warnings": list(sc.warnings),
                            "criteria_not_evaluated": list(skipped)})
            if not args.json:
                _warn(sc.warnings)
                note = f", {len(skipped)} of them not evaluated in this run" if skipped else ""
                print(f"{path}: ok ({sc.run.n_steps} steps, {len(sc.criteria)} criteria"
                      f"{note})", file=sys.stderr)
                if args.verbose:
                    print(asm.system.connection_table(), file=sys.stderr)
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


# ------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="testbench", description="FMI co-simulation and HIL testbench for "
                "underactuated legged robots")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run a scenario and log it to MCAP")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", help="MCAP log to write (default runs/<name>.mcap)")
    r.add_argument("--plant", help="plant URL: fmu:PATH or serial:PYSERIAL_URL")
    r.add_argument("--hil", help="HIL configuration for a serial: plant (default hil/leg.toml)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value, e.g. plant.M1=17.5 (repeatable)")
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    r.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    r.set_defaults(func=cmd_run)

    v = sub.add_parser("validate", help="check scenario files without running them")
    v.add_argument("scenarios", nargs="+", metavar="SCENARIO.toml")
    v.add_argument("--set", action="append", metavar="KEY=VALUE")
    v.add_argument("--json", action="store_true")
    v.add_argument("--verbose", "-v", action="store_true", help="print the connection table")
    v.set_defaults(func=cmd_validate)

    from hil import commands as hil_commands  # emulate, hil zero

    hil_commands.add_parsers(sub)

    try:
        from . import analyze
    except ImportError:  # analyze needs the sympy model; keep the rest of the CLI usable
        analyze = None
    if analyze is not None and hasattr(analyze, "add_parser"):
        analyze.add_parser(sub)

    from . import poincare  # biped: testbench poincare

    poincare.add_parser(sub)
    from . import biped_plots, optimize_gait  # biped: testbench biped-plots, optimize-gait

    biped_plots.add_parser(sub)
    optimize_gait.add_parser(sub)

    from . import montecarlo  # testbench montecarlo

    montecarlo.add_parser(sub)
    from . import review  # review and recover

    review.add_parser(sub)
    from controllers import mu_synthesis  # testbench synth leg-mu

    mu_synthesis.add_parser(sub)
    return p


class _Deferred:
    """SIGINT and SIGTERM only noted while a command sets up (imports, loading, assembling).

    A KeyboardInterrupt raised inside an import can leave a module half-imported (numpy then
    refuses to load again, and a later import fails with an ImportError traceback), so a
    signal is acted on at :meth:`release`, a clean point: it raises KeyboardInterrupt there. A
    second signal raises at once, for a set-up that hangs. An ignored signal (a background
    job's SIGINT) stays ignored.
    """

    def __init__(self):
        import signal

        self.noted: list[int] = []
        self.previous: dict = {}

        def handler(signum, frame):
            if self.noted:
                raise KeyboardInterrupt
            self.noted.append(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self.previous[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread
                pass

    def release(self, act: bool = True) -> None:
        """Restore the handlers; raise KeyboardInterrupt if a signal came meanwhile."""
        import signal

        for sig, h in self.previous.items():
            signal.signal(sig, h)
        self.previous = {}
        if act and self.noted:
            self.noted = []
            raise KeyboardInterrupt


def _terminate_as_interrupt() -> None:
    """SIGTERM takes Ctrl-C's path (KeyboardInterrupt, exit 130) from here on; a run
    installs its own handlers for both (testbench/runner.py) while it runs."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (main() called from a thread)
        pass


def _interrupted(args, argv: list[str] | None) -> int:
    """Report an interrupt that came outside a run: what was (or was not) written."""
    probe = getattr(args, "log_probe", None)
    done = getattr(args, "log_done", None)
    if probe is not None:  # the empty file that checked --out was writable: not a log
        try:
            if probe.stat().st_size == 0:
                probe.unlink()
        except OSError:
            pass
    if done:
        message = f"interrupted after the run: its log {done} is complete"
    elif args is None or getattr(args, "command", None) == "run":
        message = "interrupted before the run started: no log written"
    else:
        message = f"interrupted ({args.command})"
    print(message, file=sys.stderr)
    wants_json = getattr(args, "json", False) if args is not None else \
        "--json" in (sys.argv[1:] if argv is None else argv)
    if wants_json:
        emit_json({"outcome": "interrupted", "exit_code": EXIT_INTERRUPTED, "log": done,
                   "message": message})
    return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
    _terminate_as_interrupt()
    deferred = _Deferred()  # `run` releases it just before its loop, `validate` at its end
    args = None
    try:
        parser = build_parser()  # imports the verbs' modules: seconds, a signal may come
        args = parser.parse_args(argv)
        if args.command in ("run", "validate"):
            args.release_signals = deferred.release
        else:
            deferred.release()
    except KeyboardInterrupt:
        deferred.release(act=False)
        return _interrupted(args, argv)
    try:
        code = args.func(args)
        deferred.release(act=False)  # the command finished and reported what it did
    except InputError as e:
        for line in str(e).splitlines():
            print(f"error: {line}", file=sys.stderr)
        if getattr(args, "json", False):
            emit_json({"outcome": "bad_input", "exit_code": EXIT_BAD_INPUT, "message": str(e)})
        code = EXIT_BAD_INPUT
    except KeyboardInterrupt:  # before or after a run (a run reports its own interrupt)
        deferred.release(act=False)
        code = _interrupted(args, argv)
    except BenchError as e:
        print(f"error: {e}", file=sys.stderr)
        code = e.exit_code
    return code


if __name__ == "__main__":
    sys.exit(main())
