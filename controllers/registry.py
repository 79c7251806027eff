"""Controller registry: the master's (testbench/registry.py), re-exported where controllers
have always imported it. This project's controllers are registered by name through the
entry-point group ``testbench.controllers`` in pyproject.toml (lqr, mu, hzd)."""

from __future__ import annotations

from testbench.registry import ControllerContext, Factory, register, registered, resolve

__all__ = ["ControllerContext", "Factory", "register", "registered", "resolve", "theta1o_of"]


def theta1o_of(ctx: ControllerContext) -> float:
    """The leg's equilibrium angle of link 1 (rad), which the leg rig puts in ``ctx.rig``
    (rigs/leg/assemble.py); 0 where no rig gives one (the general form)."""
    return float(ctx.rig.get("theta1o", 0.0))
