"""The ``testbench`` command line (contract: docs/CLI.md): the parser, with each verb's own
flags added by the module that implements it (the rigs' verbs and the master's lazy ones
imported only when named), and :func:`main`, which dispatches and turns every error into its
exit code. ``run`` and ``validate`` are in testbench/cli_run.py, what all verbs share (JSON
on stdout, logging, signals, a closed stdout) in testbench/cli_base.py.

Exit codes: 0 passed · 1 a criterion failed · 2 bad input · 3 component fault ·
4 link lost / watchdog · 130 interrupted. With ``--json`` stdout carries exactly one JSON
object whatever the outcome; human text goes to stderr.
"""

from __future__ import annotations

import sys

from . import cli_base as _base  # stdlib only: it notes a signal from here on (below)

if __name__ == "__main__" or _base.is_the_command(sys.argv[0]):
    _base.note_signals_early()  # the imports below take seconds on a loaded machine

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402

from . import rig as _rig  # noqa: E402
# the verbs' shared parts and the run/validate verbs, re-exported: their names were cli's
from .cli_base import (EXIT_BROKEN_PIPE, JSON_HELP, _Deferred, _finite,  # noqa: F401,E402
                       _Format, _interrupted, _json_default, _StderrHandler, _stdout_gone,
                       _terminate_as_interrupt, emit_json, setup_logging)
from .cli_run import (_assemble, _bad_input, _expanded, _load, _print_run,  # noqa: F401,E402
                      _Progress, _warn, cmd_run, cmd_validate, fault_text)
from .errors import EXIT_BAD_INPUT, BenchError, InputError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad flags already; keep its message but name the command."""

    def error(self, message: str):  # noqa: D401
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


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
