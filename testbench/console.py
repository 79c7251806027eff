"""The rich Console every verb prints its tables with.

    from testbench.console import console
    con = console(emoji=False, markup=False)    # any rich.console.Console keyword

rich ends the process itself when stdout's reader goes away (``SystemExit(1)`` from
``Console.on_broken_pipe``); this Console raises ``BrokenPipeError`` instead, so that
``testbench.cli.main`` ends every verb alike: quietly, with exit 141 (docs/CLI.md).
"""

from __future__ import annotations

from rich.console import Console


class _Console(Console):
    def on_broken_pipe(self) -> None:
        self.quiet = True  # nothing more to write: the reader is gone
        raise BrokenPipeError("stdout: the reader closed the pipe")


def console(**kwargs) -> Console:
    """A rich Console (same keywords) whose broken pipe is cli.main's to handle."""
    return _Console(**kwargs)
