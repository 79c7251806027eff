"""Controller registry: the master's (testbench/registry.py), re-exported where controllers
have always imported it. This project's controllers are registered by name through the
entry-point group ``testbench.controllers`` in pyproject.toml (lqr, mu, hzd)."""

from __future__ import annotations

from testbench.registry import ControllerContext, Factory, register, registered, resolve

__all__ = ["ControllerContext", "Factory", "register", "registered", "resolve"]
