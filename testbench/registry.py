"""Controller registry: registered names, and ``module:factory`` import paths.

A controller is a factory ``(ControllerContext, parameters) -> Component``. A package makes
one known by name through the entry-point group ``testbench.controllers`` (this project's
``lqr``, ``mu`` and ``hzd`` in pyproject.toml), or at run time with :func:`register`; a
scenario may also name any factory by ``"package.module:factory"``.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .entry_points import entry_points
from .errors import InputError, Problem

GROUP = "testbench.controllers"


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory may know about the scenario it runs in.

    ``plant_params`` the FMU parameter overrides of the scenario (the real leg's values, if
    the scenario states them); ``source`` the scenario file, for error messages; ``rig`` what
    the scenario's rig tells its own controllers, by a key of the rig's choosing (the leg's
    ``theta1o``, the equilibrium angle of link 1 in rad); empty in the general form.
    """

    name: str
    dt_s: float  # the controller's own sample period
    plant_params: Mapping[str, float] = field(default_factory=dict)
    source: str = "<scenario>"
    rig: Mapping[str, Any] = field(default_factory=dict)

    def bad(self, key: str, expected: str, found: Any) -> Problem:
        return Problem(self.source, f"controller.{key}", expected, repr(found))


Factory = Callable[[ControllerContext, dict], Any]
_REGISTERED: dict[str, str] = {}  # by register(), over the entry points


@functools.cache
def _entry_points() -> dict[str, str]:
    return entry_points(GROUP)


def register(name: str, target: str) -> None:
    """Register ``name`` for ``"module:factory"`` (used by plug-in packages)."""
    _REGISTERED[name] = target


def registered() -> tuple[str, ...]:
    return tuple(sorted({**_entry_points(), **_REGISTERED}))


def resolve(type_: str, source: str = "<scenario>") -> Factory:
    """The factory for a registered name or an import path; InputError if neither."""
    target = _REGISTERED.get(type_) or _entry_points().get(type_, type_)
    module, sep, attr = target.partition(":")
    if not sep:
        raise InputError(Problem(source, "controller.type",
                                 f"a registered controller {list(registered())} or 'module:factory'",
                                 repr(type_)))
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise InputError(Problem(source, "controller.type", f"an importable module {module!r}",
                                 f"{type(e).__name__}: {e}")) from None
    factory = getattr(mod, attr, None)
    if not callable(factory):
        raise InputError(Problem(source, "controller.type", f"a callable {attr!r} in {module}",
                                 "nothing by that name" if factory is None else type(factory).__name__))
    return factory
