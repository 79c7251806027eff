"""The leg's own scenario keys: ``[run] theta1o_deg``, ``[initial]`` and ``[sensors]``.

Parsed once by the scenario loader (testbench/scenario.py calls :func:`parse` with the raw
TOML, ``--set`` already applied, and its :class:`~testbench.fields.Checker`); the values land
in ``Scenario.sections`` (``sc.initial``, ``sc.sensors``, ``sc.run.theta1o_deg``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from testbench.fields import Checker, Table, show

RUN_KEYS = ("theta1o_deg",)
INITIAL_KEYS = ("theta1_deg", "theta2_deg", "omega1", "omega2")
SENSOR_KEYS = ("theta1_resolution", "theta2_resolution", "theta1_noise_std",
               "theta2_noise_std", "seed")
MAX_OFFSET_DEG = 180.0  # initial.theta*_deg: at most half a turn either way
# [sensors], rad: the coarsest encoder counts once a turn (a coarser step reads every pose as
# 0), and noise whose standard deviation passes half a turn makes any pose read as any other
MAX_RESOLUTION_RAD = 2 * math.pi
MAX_NOISE_STD_RAD = math.pi


@dataclass(frozen=True)
class InitialOffsets:
    """Offsets of the initial state from equilibrium (deg, deg, rad/s, rad/s)."""

    theta1_deg: float = 0.0
    theta2_deg: float = 0.0
    omega1: float = 0.0
    omega2: float = 0.0


@dataclass(frozen=True)
class SensorConfig:
    """Encoder model: quantisation step and Gaussian noise (rad; 0 = none)."""

    theta1_resolution: float = 0.0
    theta2_resolution: float = 0.0
    theta1_noise_std: float = 0.0
    theta2_noise_std: float = 0.0
    seed: int = 0


def parse(raw: dict[str, Any], c: Checker) -> dict[str, Any] | None:
    """{"run": {"theta1o_deg": ...}, "initial": InitialOffsets, "sensors": SensorConfig},
    or None when a value is bad (each problem is in ``c``)."""
    run = raw.get("run", {})
    run_t = Table(c, run if isinstance(run, dict) else {}, "run",
                  missing_ok=not isinstance(run, dict))
    theta1o = run_t.number("theta1o_deg", 90.0)
    if theta1o is not None and abs(theta1o) > MAX_OFFSET_DEG:  # 1e300 deg is no pose
        c.bad(run_t.field("theta1o_deg"), f"an angle within ±{MAX_OFFSET_DEG:g}° (half a "
              "turn either way: beyond, it is the same pose)", show(theta1o))
        theta1o = None
    ini = c.table(raw.get("initial", {}), "initial", INITIAL_KEYS)
    # an offset beyond half a turn is the same leg pose as one inside it (and 1e300 deg
    # is no pose at all); velocities need only be finite
    initial = InitialOffsets(*(_offset(ini, k) for k in INITIAL_KEYS))
    sen = c.table(raw.get("sensors", {}), "sensors", SENSOR_KEYS)
    sensors = SensorConfig(*(_sensor(sen, k) for k in SENSOR_KEYS[:4]),
                           seed=sen.integer("seed", 0, ge=0))
    if theta1o is None:
        return None
    return {"run": {"theta1o_deg": theta1o}, "initial": initial, "sensors": sensors}


def _sensor(t: Table, key: str) -> float:
    """A resolution or noise std (rad), 0 (none) up to its bound (the constants above)."""
    if key.endswith("_resolution"):
        bound, why = MAX_RESOLUTION_RAD, "one count per turn"
    else:
        bound, why = MAX_NOISE_STD_RAD, "half a turn"
    v = t.number(key, 0.0, ge=0.0)
    if v is not None and v > bound:
        t.checker.bad(t.field(key), f"a number in [0, {bound:.6g}] rad (at most {why}: "
                      "beyond, the reading says nothing about the angle)", show(v))
        return 0.0
    return 0.0 if v is None else v


def _offset(t: Table, key: str) -> float:
    v = t.number(key, 0.0)
    if v is not None and key.endswith("_deg") and abs(v) > MAX_OFFSET_DEG:
        t.checker.bad(t.field(key), f"an angle offset within ±{MAX_OFFSET_DEG:g}° (half a "
                      "turn either way: beyond, it is the same pose)", show(v))
        return 0.0
    return 0.0 if v is None else v
