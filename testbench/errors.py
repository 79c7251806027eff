"""Error classes. Each class carries the exit code the CLI returns for it.

Exit codes (../shared/CLI.md): 0 passed, 1 criterion failed, 2 bad input,
3 component fault, 4 link lost / watchdog, 130 interrupted.
"""

from __future__ import annotations

from dataclasses import dataclass

EXIT_PASSED = 0
EXIT_CRITERIA = 1
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
EXIT_LINK = 4
EXIT_INTERRUPTED = 130


class BenchError(Exception):
    """Base of every error the testbench raises on purpose."""

    exit_code: int = EXIT_FAULT
    outcome: str = "fault"


@dataclass(frozen=True)
class Problem:
    """One bad-input finding: where (file, field), what was expected, what was found."""

    file: str
    field: str
    expected: str
    found: str

    def __str__(self) -> str:
        where = f"{self.file}: {self.field}" if self.field else self.file
        return f"{where}: expected {self.expected}, got {self.found}"


class InputError(BenchError, ValueError):
    """Bad input (scenario file, CLI flag, wiring, missing file). Collects every problem."""

    exit_code = EXIT_BAD_INPUT
    outcome = "bad_input"

    def __init__(self, problems: list[Problem] | Problem | str):
        if isinstance(problems, (Problem, str)):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class ComponentError(BenchError, RuntimeError):
    """A component failed during a run (FMU status error, controller exception, NaN)."""

    exit_code = EXIT_FAULT
    outcome = "fault"

    def __init__(self, component: str, message: str, kind: str = "component_fault"):
        self.component = component
        self.kind = kind
        super().__init__(f"{component}: {message}")
        self.message = message


class LinkError(ComponentError):
    """The serial link to hardware dropped, or a reading did not come in time."""

    exit_code = EXIT_LINK
    outcome = "link_lost"

    def __init__(self, component: str, message: str):
        super().__init__(component, message, kind="link_lost")


class Interrupted(BenchError):
    """Ctrl-C or SIGTERM."""

    exit_code = EXIT_INTERRUPTED
    outcome = "interrupted"
