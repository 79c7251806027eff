"""A controller whose ``start()`` raises: a run that faults before its first sample
(tests/test_review.py). Scenario: ``[controller] type = "tests.failing_controller:make"``."""

from __future__ import annotations

from testbench.component import FunctionComponent


class _FailsToStart(FunctionComponent):
    def start(self, t0_ns: int):
        raise RuntimeError("the controller's start() failed on purpose")


def make(ctx, params):
    return _FailsToStart(ctx.name, ["theta1", "theta2"], ["tau"], lambda t, u: [0.0])
