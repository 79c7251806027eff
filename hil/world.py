"""The world the board emulator (hil/emulator.py) serves: the scenario's plant FMU stepped
on a fixed tick, with the amplifier's first-order lag in front of it (:class:`World`), and the
``--fault`` specs it injects (:class:`FaultSpec`: drop, stall, corrupt, glitch, amp)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np

from testbench.errors import InputError, Problem

FaultKind = Literal["drop", "stall", "corrupt", "glitch", "amp"]
TICK_NS = 100_000  # the world's default physics tick (``emulate --tick-us`` 100)
_SPEC = re.compile(r"^(drop|stall|corrupt|glitch|amp)(?:@([0-9.eE+-]+))?(?::([0-9.eE+-]+))?$")


@dataclass(frozen=True)
class FaultSpec:
    kind: FaultKind
    at: float  # world time, s
    arg: float | None  # stall: duration s; corrupt: rate; glitch: counts

    @classmethod
    def parse(cls, text: str) -> "FaultSpec":
        m = _SPEC.match(text.strip())
        bad = Problem("--fault", text, "drop@T, stall@T:D, corrupt[@T]:R, glitch@T[:COUNTS] "
                      "or amp@T (T >= 0 and D > 0 in s, R in [0, 1])", repr(text))
        if not m:
            raise InputError(bad)
        kind, at, arg = m.group(1), m.group(2), m.group(3)
        try:
            at_f = float(at) if at is not None else 0.0
            arg_f = float(arg) if arg is not None else None
        except ValueError:
            raise InputError(bad) from None
        needs_at = kind != "corrupt"
        if not all(math.isfinite(x) for x in (at_f, arg_f or 0.0)):
            raise InputError(bad)
        if (needs_at and at is None) or at_f < 0 or (
                kind == "stall" and (arg_f is None or arg_f <= 0)) or (
                kind == "corrupt" and (arg_f is None or not 0 <= arg_f <= 1)) or (
                kind in ("drop", "amp") and arg is not None):
            raise InputError(bad)
        return cls(kind, at_f, arg_f)


class World:
    """The scenario's plant FMU on a fixed tick, with the amplifier lag in front of it."""

    def __init__(self, scenario_path: str, sets: list[str], tick_ns: int = TICK_NS,
                 amp_lag_s: float = 2e-4, kt: float = 0.1):
        from plant_models.leg import derive
        from hil.leg_plant import build_plant, physical as _physical
        from testbench.scenario import load_scenario

        sc = load_scenario(scenario_path, sets)
        if sc.run.plant_kind != "fmu":  # the emulator needs the FMU the scenario simulates
            sc = load_scenario(scenario_path, [*sets, 'run.plant="fmu:build/fmus/Leg.fmu"'])
        self.sc = sc
        theta1o = math.radians(sc.run.theta1o_deg)
        th2o, _ = derive.equilibrium(theta1o, _physical(sc.plant_params))
        self._build = lambda: build_plant(sc, theta1o, th2o)
        self.tick_ns = tick_ns
        self.alpha = 1 - math.exp(-tick_ns * 1e-9 / amp_lag_s) if amp_lag_s > 0 else 1.0
        self.kt = kt
        n = sc.run.stop_ns // tick_ns + 1
        self.table = sc.schedule().stream(tick_ns, n)  # a chunk at a time, any length
        self.fmu = None
        self.reset()

    def reset(self) -> None:
        if self.fmu is not None:
            self.fmu.close()
        self.fmu = self._build()
        y = self.fmu.start(0)
        self.theta = (float(y[0]), float(y[1]))
        self.omega = (float(y[2]), float(y[3]))  # the ODrive reports velocities too
        self.k = 0
        self.applied = 0.0
        self._u = np.zeros(len(self.fmu.inputs))

    def advance(self, t_ns: int, target_torque: float) -> None:
        """Step whole ticks up to world time ``t_ns`` with the amplifier chasing the target."""
        while (self.k + 1) * self.tick_ns <= t_ns:
            self.applied += self.alpha * (target_torque - self.applied)
            u = self._u
            u[0] = self.applied
            if self.k < len(self.table):
                u[1:] = self.table[self.k]
            else:
                u[1:] = 0.0
            y = self.fmu.step(self.k * self.tick_ns, self.tick_ns, u)
            self.theta = (float(y[0]), float(y[1]))
            self.omega = (float(y[2]), float(y[3]))
            self.k += 1
