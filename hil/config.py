"""The HIL configuration file (``hil/leg.toml``): link, encoders, limits, real time, ODrive.

Every problem in the file is reported at once as :class:`~testbench.errors.InputError`.
``[realtime.strict]`` and ``[realtime.shared]`` hold the limits of a real-time host and of one
that is not (testbench/criteria_realtime.py RealtimeLimits; a limit key in ``[realtime]``
itself sets both, as older files had ``overrun_limit`` there).
Counts become radians here: ``theta = direction * (count - offset) * 2*pi/cpr + zero_pose``;
for the ODrive (``[odrive]``, hil/PROTOCOL.md), turns become radians:
``theta1 = d1 * (turns1 - off1) * 2*pi + zero1`` (pivot encoder) and
``theta2 = d2 * (turns2 - off2) * 2*pi / gear_ratio + zero2`` (knee motor, behind the belt).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from testbench.criteria_realtime import RealtimeLimits
from testbench.errors import InputError, Problem
from testbench.realtime import HOST_SETTINGS, OVERRUN_POLICIES, HostPolicy, OverrunPolicy

DEFAULT_PATH = Path(__file__).resolve().parent / "leg.toml"


@dataclass(frozen=True)
class HilConfig:
    path: str
    protocol: Literal["binary", "odrive"] = "binary"
    baud: int = 1_000_000
    host_watchdog_s: float = 0.010
    board_watchdog_s: float = 0.020
    open_timeout_s: float = 2.0
    cpr: tuple[int, int] = (50266, 251327)
    direction: tuple[int, int] = (1, 1)
    offset_counts: tuple[int, int] = (0, 0)
    zero_pose_rad: tuple[float, float] = (0.0, 0.0)
    max_speed_rad_s: float = 50.0
    torque_limit_nm: float = 13.3
    slew_nm_per_s: float = 5000.0
    # the limits of a real-time host, and of one that is not ([realtime.strict] / [.shared]:
    # safe stops and real-time criteria, testbench/criteria_realtime.py), and which applies:
    # "auto" (a calibration of sleep jitter before the run decides), "realtime" or "shared"
    strict: RealtimeLimits = RealtimeLimits()
    shared: RealtimeLimits = RealtimeLimits(overrun_limit=200, skip_limit=100,
                                            max_lost_steps=0, max_lateness_us=1000.0,
                                            max_overruns=None, host_watchdog_ms=100.0)
    host: str = "auto"
    calibration_s: float = 0.3
    # what the run loop does with the slots a late step ran over (testbench/realtime.py):
    # "skip" them (counted as lost steps) or "burst" (run them back to back to catch up)
    overrun_policy: OverrunPolicy = "skip"
    spin_us: float = 100.0
    cpu: int | None = None  # pin the run loop to this CPU (negative: from the last); None: no
    # [odrive]: the knee motor's axis, the encoder input the pivot encoder is wired to,
    # motor turns per knee turn, counts per revolution (pivot, motor) as set in the drive
    odrive_axis: int = 0
    odrive_pivot_axis: int = 1
    gear_ratio: float = 60.0
    odrive_cpr: tuple[int, int] = (50266, 8192)
    odrive_direction: tuple[int, int] = (1, 1)
    odrive_offset_turns: tuple[float, float] = (0.0, 0.0)
    odrive_checksum: bool = True

    def radians(self, count1: int, count2: int) -> tuple[float, float]:
        c = (count1, count2)
        return tuple(self.direction[i] * (c[i] - self.offset_counts[i]) * 2 * math.pi
                     / self.cpr[i] + self.zero_pose_rad[i] for i in range(2))  # type: ignore

    def odrive_radians(self, pivot_turns: float, motor_turns: float) -> tuple[float, float]:
        """(theta1, theta2) in rad from the ODrive's pivot and knee-motor readings (turns)."""
        d, off, z = self.odrive_direction, self.odrive_offset_turns, self.zero_pose_rad
        return (d[0] * (pivot_turns - off[0]) * 2 * math.pi + z[0],
                d[1] * (motor_turns - off[1]) * 2 * math.pi / self.gear_ratio + z[1])

    def odrive_turns(self, theta1: float, theta2: float) -> tuple[float, float]:
        """The inverse of :meth:`odrive_radians` (the emulator's encoders)."""
        d, off, z = self.odrive_direction, self.odrive_offset_turns, self.zero_pose_rad
        return ((theta1 - z[0]) / (2 * math.pi) * d[0] + off[0],
                (theta2 - z[1]) * self.gear_ratio / (2 * math.pi) * d[1] + off[1])

    def host_policy(self) -> HostPolicy:
        return HostPolicy(self.strict, self.shared, self.host, self.calibration_s,
                          self.host_watchdog_s * 1e3)

    @property
    def resolution_rad(self) -> tuple[float, float]:
        if self.protocol == "odrive":
            return (2 * math.pi / self.odrive_cpr[0],
                    2 * math.pi / (self.odrive_cpr[1] * self.gear_ratio))
        return (2 * math.pi / self.cpr[0], 2 * math.pi / self.cpr[1])


_KEYS = {
    ("link", "protocol"): ("protocol", str), ("link", "baud"): ("baud", int),
    ("link", "host_watchdog_ms"): ("host_watchdog_s", 1e-3),
    ("link", "board_watchdog_ms"): ("board_watchdog_s", 1e-3),
    ("link", "open_timeout_s"): ("open_timeout_s", 1.0),
    ("encoders", "cpr"): ("cpr", "ints"), ("encoders", "direction"): ("direction", "dirs"),
    ("encoders", "offset_counts"): ("offset_counts", "ints0"),
    ("encoders", "zero_pose_rad"): ("zero_pose_rad", "floats"),
    ("encoders", "max_speed_rad_s"): ("max_speed_rad_s", 1.0),
    ("limits", "torque_nm"): ("torque_limit_nm", 1.0),
    ("limits", "slew_nm_per_s"): ("slew_nm_per_s", 1.0),
    ("realtime", "host"): ("host", "host"),
    ("realtime", "calibration_s"): ("calibration_s", 1.0),
    ("realtime", "overrun_policy"): ("overrun_policy", "policy"),
    ("realtime", "spin_us"): ("spin_us", 1.0),
    ("realtime", "cpu"): ("cpu", "cpu"),
    ("odrive", "axis"): ("odrive_axis", "axis"),
    ("odrive", "pivot_encoder"): ("odrive_pivot_axis", "pivot"),
    ("odrive", "gear_ratio"): ("gear_ratio", 1.0),
    ("odrive", "cpr"): ("odrive_cpr", "ints"),
    ("odrive", "direction"): ("odrive_direction", "dirs"),
    ("odrive", "offset_turns"): ("odrive_offset_turns", "floats"),
    ("odrive", "checksum"): ("odrive_checksum", bool),
}
# [realtime.strict] / [realtime.shared] (and [realtime] itself, for both): the limits
_LIMITS = {"overrun_limit": "count", "skip_limit": "count_off", "max_lost_steps": "n_off",
           "max_lateness_us": "us_off", "max_overruns": "n_off", "host_watchdog_ms": "ms_off"}
_LIMIT_EXPECT = {"count": "an integer > 0", "count_off": "an integer > 0, or false (no limit)",
                 "n_off": "an integer >= 0, or false (not judged)",
                 "us_off": "a number > 0 (µs), or false (not judged)",
                 "ms_off": "a number > 0 (ms), or false (link.host_watchdog_ms)"}
_PIVOT = re.compile(r"^axis:([01])$")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_hil(path: str | Path | None = None) -> HilConfig:
    path = Path(path) if path else DEFAULT_PATH
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as e:
        raise InputError(Problem(src, "", "a readable HIL configuration", e.strerror or str(e)))
    except tomllib.TOMLDecodeError as e:
        raise InputError(Problem(src, "", "valid TOML", str(e)))
    problems: list[Problem] = []
    kw = {}
    for section, table in raw.items():
        if not isinstance(table, dict):
            problems.append(Problem(src, section, "a [table]", repr(table)))
            continue
        for key, v in table.items():
            spec = _KEYS.get((section, key))
            field = f"{section}.{key}"
            if section == "realtime" and (key in _LIMITS or key in ("strict", "shared")):
                continue  # _limits, below
            if spec is None:
                known = sorted([f"{s}.{k}" for s, k in _KEYS]
                               + [f"realtime.{k}" for k in (*_LIMITS, "strict", "shared")])
                problems.append(Problem(src, field, f"one of {known}", "an unknown key"))
                continue
            name, kind = spec
            if kind is str:
                if v not in ("binary", "odrive"):
                    problems.append(Problem(src, field, "'binary' or 'odrive'", repr(v)))
                    continue
            elif kind is bool:
                if not isinstance(v, bool):
                    problems.append(Problem(src, field, "true or false", repr(v)))
                    continue
            elif kind == "host":
                if v not in HOST_SETTINGS:
                    problems.append(Problem(src, field, "'auto' (calibrate before the run), "
                                            "'realtime' or 'shared'", repr(v)))
                    continue
            elif kind == "policy":
                if v not in OVERRUN_POLICIES:
                    problems.append(Problem(src, field, "'skip' (missed periods are not run) "
                                            "or 'burst' (they are run back to back)", repr(v)))
                    continue
            elif kind == "axis":
                if v not in (0, 1) or isinstance(v, bool):
                    problems.append(Problem(src, field, "an ODrive axis, 0 or 1", repr(v)))
                    continue
            elif kind == "pivot":
                m = _PIVOT.match(v) if isinstance(v, str) else None
                if m is None:
                    problems.append(Problem(
                        src, field, "'axis:0' or 'axis:1' (the ODrive encoder input the pivot "
                        "encoder is wired to; the leg cannot balance without theta1)", repr(v)))
                    continue
                v = int(m.group(1))
            elif kind == "cpu":
                if not isinstance(v, int) or isinstance(v, bool):
                    problems.append(Problem(src, field, "a CPU index (negative: counted from "
                                            "the last CPU)", repr(v)))
                    continue
            elif kind is int:
                if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                    problems.append(Problem(src, field, "an integer > 0", repr(v)))
                    continue
            elif isinstance(kind, float):
                if not _num(v) or v <= 0:
                    problems.append(Problem(src, field, "a number > 0", repr(v)))
                    continue
                v = float(v) * kind
            else:
                ok = isinstance(v, list) and len(v) == 2
                if kind == "ints":
                    ok = ok and all(isinstance(x, int) and not isinstance(x, bool) and x > 0
                                    for x in v)
                elif kind == "ints0":
                    ok = ok and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
                elif kind == "dirs":
                    ok = ok and all(x in (1, -1) and not isinstance(x, bool) for x in v)
                else:
                    ok = ok and all(_num(x) for x in v)
                if not ok:
                    expect = {"ints": "two integers > 0", "ints0": "two integers",
                              "dirs": "two of +1 / -1", "floats": "two numbers"}[kind]
                    problems.append(Problem(src, field, expect, repr(v)))
                    continue
                v = tuple(float(x) for x in v) if kind == "floats" else tuple(int(x) for x in v)
            kw[name] = v
    rt = raw.get("realtime", {})
    if isinstance(rt, dict):
        common = _limits(src, "realtime", {k: v for k, v in rt.items() if k in _LIMITS},
                         problems)
        for name in ("strict", "shared"):
            sub = rt.get(name, {})
            if not isinstance(sub, dict):
                problems.append(Problem(src, f"realtime.{name}", "a [table]", repr(sub)))
                continue
            own = _limits(src, f"realtime.{name}", sub, problems)
            kw[name] = replace(HilConfig.__dataclass_fields__[name].default,
                               **(common | own))
    if kw.get("odrive_axis", 0) == kw.get("odrive_pivot_axis", 1):
        problems.append(Problem(src, "odrive.pivot_encoder", "the encoder input of the other "
                                "axis than odrive.axis (that one reads the knee motor)",
                                f"'axis:{kw.get('odrive_pivot_axis', 1)}'"))
    if problems:
        raise InputError(problems)
    return HilConfig(src, **kw)


def _limits(src: str, prefix: str, table: dict, problems: list[Problem]) -> dict:
    """The limit keys of ``table`` (``prefix``: its place in the file), checked."""
    out = {}
    for key, v in table.items():
        kind = _LIMITS.get(key)
        field = f"{prefix}.{key}"
        if kind is None:
            problems.append(Problem(src, field, f"one of {sorted(_LIMITS)}", "an unknown key"))
            continue
        if v is False and kind != "count":
            out[key] = None
            continue
        whole = isinstance(v, int) and not isinstance(v, bool)
        ok = {"count": whole and v > 0, "count_off": whole and v > 0,
              "n_off": whole and v >= 0, "us_off": _num(v) and v > 0,
              "ms_off": _num(v) and v > 0}[kind]
        if not ok:
            problems.append(Problem(src, field, _LIMIT_EXPECT[kind], repr(v)))
            continue
        out[key] = float(v) if kind in ("us_off", "ms_off") else int(v)
    return out


def write_offsets(path: str | Path, offsets: tuple[int, int], pose: tuple[float, float]) -> None:
    """Rewrite ``offset_counts`` and ``zero_pose_rad`` in place, keeping the file's comments."""
    path = Path(path)
    text = path.read_text()
    for key, value in (("offset_counts", f"[{offsets[0]}, {offsets[1]}]"),
                       ("zero_pose_rad", f"[{pose[0]!r}, {pose[1]!r}]")):
        pattern = re.compile(rf"^(\s*{key}\s*=\s*)\[[^\]]*\]", re.M)
        if pattern.search(text):
            text = pattern.sub(lambda m: m.group(1) + value, text, count=1)
        elif "[encoders]" in text:
            text = text.replace("[encoders]", f"[encoders]\n{key} = {value}", 1)
        else:
            text += f"\n[encoders]\n{key} = {value}\n"
    path.write_text(text)
    load_hil(path)  # what we wrote must read back
