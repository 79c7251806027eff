"""What every ``testbench`` verb shares (testbench/cli.py builds the parser and
dispatches): one JSON object on stdout (:func:`emit_json`), warnings and errors on stderr
through ``logging`` (:func:`setup_logging`), SIGINT/SIGTERM held while a command sets up
(:class:`_Deferred`) and reported as exit 130 (:func:`_interrupted`), and a reader that
closed stdout ending the command quietly (:data:`EXIT_BROKEN_PIPE`)."""

from __future__ import annotations

import json
import logging
import math
import sys
from typing import Any

from .errors import EXIT_INTERRUPTED

JSON_HELP = ("print one JSON object on stdout whatever the outcome (with outcome and "
             "exit_code; ../shared/CLI.md); human text goes to stderr")



def _json_default(o: Any):
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def emit_json(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, default=_json_default, allow_nan=False) + "\n")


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


# A signal while the command starts (its imports take seconds on a loaded machine) is noted
# from testbench/cli.py's first lines, when that module is the command (the console script,
# or python -m; not a program or a test importing it), and acted on by _Deferred, once main()
# can report it (exit 130, "no log written"). What comes before (the interpreter's own
# start-up, tens of ms) keeps the interpreter's default handling.
_EARLY: list[int] = []
_EARLY_PREVIOUS: dict = {}


def _note_early(signum, frame) -> None:
    _EARLY.append(signum)


def is_the_command(argv0: str) -> bool:
    """Whether this process is the ``testbench`` console script."""
    return argv0.replace("\\", "/").rsplit("/", 1)[-1] == "testbench"


def note_signals_early() -> None:
    """From now until main() starts: SIGINT and SIGTERM are noted (see above)."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                _EARLY_PREVIOUS[sig] = signal.signal(sig, _note_early)
        except ValueError:  # not the main thread
            pass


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
