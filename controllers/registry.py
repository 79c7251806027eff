"""Controller registry: registered names, and ``module:factory`` import paths."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from testbench.errors import InputError, Problem


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory may know about the scenario it runs in.

    ``theta1o`` is the equilibrium angle of link 1 (rad); ``plant_params`` the FMU parameter
    overrides of the scenario (the real leg's values, if the scenario states them);
    ``source`` the scenario file, for error messages.
    """

    name: str
    dt_s: float  # the controller's own sample period
    theta1o: float
    plant_params: Mapping[str, float] = field(default_factory=dict)
    source: str = "<scenario>"

    def bad(self, key: str, expected: str, found: Any) -> Problem:
        return Problem(self.source, f"controller.{key}", expected, repr(found))


Factory = Callable[[ControllerContext, dict], Any]
_REGISTRY: dict[str, str] = {
    "lqr": "controllers.lqr:make_lqr",
    "mu": "controllers.mu:make_mu",
    "hzd": "controllers.hzd:make_hzd",
}


def register(name: str, target: str) -> None:
    """Register ``name`` for ``"module:factory"`` (used by plug-in packages)."""
    _REGISTRY[name] = target


def registered() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def resolve(type_: str, source: str = "<scenario>") -> Factory:
    """The factory for a registered name or an import path; InputError if neither."""
    target = _REGISTRY.get(type_, type_)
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
