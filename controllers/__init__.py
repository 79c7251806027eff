"""Python controller modules. A scenario names its controller by a registered name
(``type = "lqr"``) or by import path (``type = "package.module:factory"``).

A factory is called as ``factory(context, params)`` and returns a Component with inputs
``theta1``, ``theta2`` (measured encoder angles, rad) and output ``tau`` (knee torque
command, N·m). It raises :class:`testbench.errors.InputError` for bad parameters.
"""

from .registry import ControllerContext, register, resolve

__all__ = ["ControllerContext", "register", "resolve"]
