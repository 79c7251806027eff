"""A generic discrete PID controller on one signal: u = -(kp e + ki ∫e + kd ė), e = y - ref.

For systems of any FMUs (the general form, testbench/general.py):
``controller = "controllers.pid:make_pid"`` (by import path: not a registered name).
Inputs ``y`` (the measurement) and ``ydot`` (its rate, when the plant gives one; leave it
unconnected and it holds 0, then set ``kd`` to 0 or the derivative is not used); output
``u``, clipped to ``±limit``. It samples at t and holds u over its step (direct feedthrough,
like any sampled controller); the integral is the forward-Euler sum at the controller's step.

Parameters: ``kp``, ``ki``, ``kd`` (default 0), ``ref`` (default 0), ``limit`` (default inf).
"""

from __future__ import annotations

import math

import numpy as np

from testbench.errors import InputError

from .registry import ControllerContext

KEYS = {"kp": 0.0, "ki": 0.0, "kd": 0.0, "ref": 0.0, "limit": math.inf}


class Pid:
    inputs = ("y", "ydot")
    outputs = ("u",)

    def __init__(self, name: str, dt_s: float, kp: float, ki: float, kd: float, ref: float,
                 limit: float):
        self.name, self.dt = name, dt_s
        self.kp, self.ki, self.kd, self.ref, self.limit = kp, ki, kd, ref, limit
        self._u = np.zeros(1)

    def start(self, t0_ns: int) -> np.ndarray:
        self._integral = 0.0
        return np.zeros(1)

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        e = float(u[0]) - self.ref
        self._integral += e * self.dt
        v = -(self.kp * e + self.ki * self._integral + self.kd * float(u[1]))
        self._u[0] = min(max(v, -self.limit), self.limit)
        return self._u

    def safe_stop(self) -> None:
        self._u[0] = 0.0

    def close(self) -> None:
        pass


def make_pid(ctx: ControllerContext, params: dict) -> Pid:
    problems = [ctx.bad(k, f"one of {sorted(KEYS)}", k) for k in params if k not in KEYS]
    vals = dict(KEYS)
    for k, v in params.items():
        if k in KEYS:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                problems.append(ctx.bad(k, "a number", v))
            else:
                vals[k] = float(v)
    if vals["limit"] <= 0:
        problems.append(ctx.bad("limit", "a number > 0", vals["limit"]))
    if problems:
        raise InputError(problems)
    return Pid(ctx.name, ctx.dt_s, **vals)
