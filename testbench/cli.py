"""The ``testbench`` command line (contract: docs/CLI.md).

Exit codes: 0 passed · 1 a criterion failed · 2 bad input · 3 component fault ·
4 link lost / watchdog · 130 interrupted. With ``--json`` stdout carries exactly one JSON
object whatever the outcome; human text goes to stderr.
"""

from __future__ import annotations

import signal as _signal
import sys

# A signal while the command starts (its imports take seconds on a loaded machine) is noted
# from here on, before any other import, and acted on once main() can report it (exit 130,
# "no log written"). Only when this is the command (the console script, or python -m), not
# when a program or a test imports the module. What comes before this line (the
# interpreter's own start-up, tens of ms) has the interpreter's default handling.
_EARLY: list[int] = []
_EARLY_PREVIOUS: dict = {}


def _note_early(signum, frame) -> None:
    _EARLY.append(signum)


if __name__ == "__main__" or sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] == "testbench":
    for _sig in (_signal.SIGINT, _signal.SIGTERM):
        try:
            if _signal.getsignal(_sig) is not _signal.SIG_IGN:
                _EARLY_PREVIOUS[_sig] = _signal.signal(_sig, _note_early)
        except ValueError:  # not the main thread
            pass

import argparse  # noqa: E402 - after the handlers above
import importlib  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from . import rig as _rig  # noqa: E402
from .errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, BenchError, InputError  # noqa: E402

_log = logging.getLogger(__name__)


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


# ------------------------------------------------------------------------ main
# Verbs whose parser lives beside their code, in a module that imports numpy, scipy, control,
# sympy or matplotlib: that module is imported only when its verb is on the command line, so
# `testbench --help`, `run` and `validate` start without them (bench/cli_startup.py).
# verb -> (module, its function that adds the verb's parsers, the summary `testbench --help`
# shows; tests/test_cli_output.py checks that it is the module's own help text). Each
# registered rig's verbs (Rig.verbs, testbench/rig.py), then the master's.
MASTER_VERBS: dict[str, tuple[str, str, str]] = {
    "montecarlo": ("testbench.montecarlo", "add_parser", "robustness: many runs of a scenario "
                   "with the plant's parameters drawn within ±spread"),
    "review": ("testbench.log.review", "add_parser", "summarise a run log: disturbances, "
               "recovery, settle, sim vs HIL"),
    "recover": ("testbench.log.review", "add_parser", "rewrite a truncated log (kill -9, power "
                "cut) as a valid MCAP file"),
    "info": ("testbench.fmu_info", "add_parser", "describe an FMU: variables, kinds, default "
             "experiment, and what the master does with it"),
    "export-ssp": ("testbench.ssp_write", "add_parser", "write a general-form scenario as an "
                   "SSP package"),
}
LAZY_VERBS: dict[str, tuple[str, str, str]] = {**_rig.verbs(), **MASTER_VERBS}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("testbench")
    except PackageNotFoundError:  # run from a checkout that was never pip-installed
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked (importlib.metadata
    costs every other command tens of ms at start-up)."""

    def __call__(self, parser, namespace, values, option_string=None):
        sys.stdout.write(f"testbench {_version()}\n")
        parser.exit()


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole parser; given ``argv``, only the verb it names is built in full (the other
    lazy verbs are listed by name and summary, without importing their modules)."""
    p = _Parser(prog="testbench", description="FMI co-simulation and HIL testbench for "
                "underactuated legged robots")
    p.add_argument("--version", action=_VersionAction, nargs=0,
                   help="show program's version number and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run a scenario and log it to MCAP")
    r.add_argument("scenario", help="scenario TOML file, or MODEL.fmu to run one FMU alone")
    r.add_argument("--out", help="MCAP log to write (default runs/<name>.mcap)")
    r.add_argument("--plant", help="plant URL: fmu:PATH or serial:PYSERIAL_URL")
    r.add_argument("--hil", help="HIL configuration for a serial: plant (default hil/leg.toml)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value, e.g. plant.M1=17.5 (repeatable)")
    r.add_argument("--stop-time", type=float, metavar="T",
                   help="stop time in s (same as --set run.stop_time=T; for MODEL.fmu: "
                   "instead of its default experiment)")
    r.add_argument("--step", type=float, metavar="H", help="communication step in s "
                   "(same as --set run.step=H)")
    r.add_argument("--json", action="store_true", help=JSON_HELP)
    r.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar or summary; only errors on stderr")
    r.add_argument("--verbose", "-v", action="store_true",
                   help="also print the connection table and progress notes")
    r.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="[HOST:]PORT",
                   help="serve the run as it happens to Foxglove (WebSocket; default "
                   "127.0.0.1:8765, loopback only; another HOST exposes it on that address)")
    r.add_argument("--live-rate", type=float, default=100.0, metavar="HZ",
                   help="with --live: at most HZ messages per second per channel (default "
                   "100; 0: every step). The log still gets every step")
    r.set_defaults(func=cmd_run)

    v = sub.add_parser("validate", help="check scenario files without running them")
    v.add_argument("scenarios", nargs="+", metavar="SCENARIO.toml",
                   help="scenario files to check (all are checked; exit 2 if any is bad)")
    v.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value before checking, as for run (repeatable)")
    v.add_argument("--json", action="store_true", help=JSON_HELP)
    v.add_argument("--verbose", "-v", action="store_true", help="print the connection table")
    v.add_argument("--expand", action="store_true", help="print the system in the general "
                   "form: components and connections (TOML on stdout, or `expanded` in --json)")
    v.set_defaults(func=cmd_validate)

    if argv is None:  # every verb in full (tests, documentation)
        modules = list(dict.fromkeys(m for m, _, _ in LAZY_VERBS.values()))
    else:  # the verb is the first word that is not a flag (the top level takes no values)
        verb = next((a for a in argv if not a.startswith("-")), None)
        modules = [LAZY_VERBS[verb][0]] if verb in LAZY_VERBS else []
    for module in modules:
        adder = next(f for m, f, _ in LAZY_VERBS.values() if m == module)
        getattr(importlib.import_module(module), adder)(sub)
    for name, (_, _, summary) in LAZY_VERBS.items():
        if name not in sub.choices:  # listed in --help; never parsed (its verb was not given)
            sub.add_parser(name, help=summary, add_help=False)
    for leaf in _leaf_parsers(p):
        _add_log_flags(leaf)
    return p


JSON_HELP = ("print one JSON object on stdout whatever the outcome (with outcome and "
             "exit_code; ../shared/CLI.md); human text goes to stderr")


def _leaf_parsers(p: argparse.ArgumentParser):
    """Every parser that takes a verb's own flags (the ones without sub-verbs)."""
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield p
    for a in subs:
        for child in dict.fromkeys(a.choices.values()):
            if child.add_help:  # a placeholder for an unbuilt verb has nothing to add to
                yield from _leaf_parsers(child)


def _add_log_flags(p: argparse.ArgumentParser) -> None:
    """-v / -q on every verb (those that define their own keep theirs): the logging level."""
    taken = p._option_string_actions
    if "--verbose" not in taken and "-v" not in taken:
        p.add_argument("--verbose", "-v", action="store_true",
                       help="more on stderr: connection tables, progress notes")
    if "--quiet" not in taken and "-q" not in taken:
        p.add_argument("--quiet", "-q", action="store_true", help="only errors on stderr")
    elif "-q" not in taken and "--quiet" in taken:
        p._option_string_actions["-q"] = taken["--quiet"]
        taken["--quiet"].option_strings.append("-q")


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time (tests swap it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


class _Format(logging.Formatter):
    """``warning: ...`` / ``error: ...``, as the CLI has always printed; info, and messages
    that carry their own level (``extra={"plain": True}``: an FMU's ``[Warning]``), as they are."""

    def format(self, record: logging.LogRecord) -> str:
        msg = super().format(record)
        if record.levelno <= logging.INFO or getattr(record, "plain", False):
            return msg
        return f"{record.levelname.lower()}: {msg}"


def setup_logging(verbose: bool = False, quiet: bool = False) -> None:
    """Route warnings (ours, through ``logging``, and ``warnings.warn``) to stderr, at the
    level -v / -q choose: INFO with -v, ERROR with -q, else WARNING."""
    root = logging.getLogger()
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        h = _StderrHandler()
        h.setFormatter(_Format("%(message)s"))
        root.addHandler(h)
    root.setLevel(logging.ERROR if quiet else logging.INFO if verbose else logging.WARNING)
    logging.captureWarnings(True)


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

        self.noted: list[int] = list(_EARLY)  # a signal during the command's imports
        _EARLY.clear()
        self.previous: dict = {}

        def handler(signum, frame):
            if self.noted:
                raise KeyboardInterrupt
            self.noted.append(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    was = signal.signal(sig, handler)
                    # the early noting handler stands in for the one it replaced
                    self.previous[sig] = _EARLY_PREVIOUS.pop(sig, was) if was is _note_early \
                        else was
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
        now = signal.getsignal(signal.SIGTERM)
        if now is _note_early and _EARLY_PREVIOUS.get(signal.SIGTERM) is signal.SIG_DFL:
            _EARLY_PREVIOUS[signal.SIGTERM] = handler  # what the early note gives way to
        elif now is signal.SIG_DFL:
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


#: stdout's reader went away (``testbench info X.fmu | head -1``): 128 + SIGPIPE, the status
#: the shell reports for a tool that SIGPIPE ended, without a traceback
EXIT_BROKEN_PIPE = 141


def _stdout_gone() -> int:
    """The reader of stdout closed it. Point stdout at /dev/null, so that the interpreter's
    flush at exit finds no pipe to fail on either, and end with EXIT_BROKEN_PIPE."""
    import os

    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError, AttributeError):  # stdout replaced (tests), or closed
        pass
    return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    """The command line (docs/CLI.md). Whatever the verb, a reader that closes stdout early
    (``| head``) ends it quietly with EXIT_BROKEN_PIPE."""
    try:
        try:
            code = _main(argv)
        except SystemExit:  # --help, --version, a usage error: flushed here too
            sys.stdout.flush()
            raise
        sys.stdout.flush()  # what a pipe still buffers: a closed reader shows here
    except BrokenPipeError:
        return _stdout_gone()
    return code


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    _terminate_as_interrupt()
    deferred = _Deferred()  # `run` releases it just before its loop, `validate` at its end
    args = None
    try:
        parser = build_parser(argv)  # imports the verb's module: a signal may come meanwhile
        args = parser.parse_args(argv)
        if args.command in ("run", "validate"):
            args.release_signals = deferred.release
        else:
            deferred.release()
    except KeyboardInterrupt:
        deferred.release(act=False)
        return _interrupted(args, argv)
    except SystemExit:  # --help, --version, a usage error
        deferred.release(act=False)
        raise
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    setup_logging(getattr(args, "verbose", False), getattr(args, "quiet", False))
    try:
        return _dispatch(args, deferred, argv)
    finally:  # called in-process (tests, scripts): leave logging as it was
        root.setLevel(level)
        for h in root.handlers[:]:
            if h not in handlers:
                root.removeHandler(h)
        logging.captureWarnings(False)


def _dispatch(args: argparse.Namespace, deferred: _Deferred, argv: list[str]) -> int:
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
    finally:
        deferred.release(act=False)  # idempotent: the handlers as they were
    return code


if __name__ == "__main__":
    sys.exit(main())
