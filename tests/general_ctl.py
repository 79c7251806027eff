"""Python components for the general-form tests (tests/test_general.py), loaded by import path
``tests.general_ctl:FACTORY`` from a scenario file, as a user's own controller module would be.
"""

from __future__ import annotations

import numpy as np

from testbench.errors import InputError


class Integrator:
    """Output: the state x; input: a measurement y. Each step x += dt * gain * (ref - y), and
    the output over the step is the state before the update, so no output depends on the
    input of the same step (``feedthrough = False``): it breaks a loop."""

    inputs = ("y",)
    outputs = ("x",)
    feedthrough = False

    def __init__(self, name: str, gain: float, ref: float, x0: float):
        self.name, self.gain, self.ref, self.x0 = name, gain, ref, x0

    def start(self, t0_ns: int) -> np.ndarray:
        self.x = self.x0
        return np.array([self.x])

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        out = np.array([self.x])
        self.x = self.x + dt_ns * 1e-9 * self.gain * (self.ref - float(u[0]))
        return out

    def safe_stop(self) -> None:
        pass

    def close(self) -> None:
        pass


class Gain(Integrator):
    """y -> k * y in the same step (direct feedthrough, the default); its input states the
    unit ``rad`` (for the unit checks)."""

    feedthrough = True
    units = {"y": "rad", "x": "rad"}

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        return np.array([self.gain * float(u[0])])


def _params(ctx, params: dict, keys: dict[str, float]) -> dict[str, float]:
    unknown = [k for k in params if k not in keys]
    if unknown:
        raise InputError([ctx.bad(k, f"one of {sorted(keys)}", k) for k in unknown])
    return {k: float(params.get(k, v)) for k, v in keys.items()}


def make_integrator(ctx, params: dict) -> Integrator:
    p = _params(ctx, params, {"gain": 1.0, "ref": 1.0, "x0": 0.0})
    return Integrator(ctx.name, p["gain"], p["ref"], p["x0"])


def make_gain(ctx, params: dict) -> Gain:
    p = _params(ctx, params, {"gain": 1.0})
    return Gain(ctx.name, p["gain"], 0.0, 0.0)
