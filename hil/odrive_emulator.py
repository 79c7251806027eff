"""The ODrive side of ``testbench emulate --protocol odrive``: the drive's ASCII protocol in
front of the same World (the scenario's Leg FMU on a fixed tick) that the binary board serves.

What it models of the drive (firmware 0.5.x, hil/PROTOCOL.md "ODrive"):

- the knee motor on axis ``odrive.axis`` behind a ``gear_ratio``:1 belt: joint torque =
  direction * motor torque * gear_ratio; the pivot encoder on the other axis's encoder input;
  positions in turns quantised to the encoders' counts per revolution (``[odrive] cpr``),
  velocities in turns/s; all from the HIL file given to ``emulate --hil``;
- ``c``, ``f``, ``u``, ``r``/``w`` of the few properties the host uses, ``sc``; a line with a
  wrong checksum is ignored, a reply carries a checksum iff its request did;
- the watchdog (``axisN.config.watchdog_timeout``, ``enable_watchdog``): no ``c``/``u`` for
  the knee axis within the timeout in closed loop -> zero torque, axis idle, axis error
  WATCHDOG_TIMER_EXPIRED until ``sc``;
- the leg is held at its initial pose until the first ``c`` in closed loop (world time 0);
  a closed-loop request after a session starts a fresh world.

Events on stdout as for the binary board: configure, closed_loop, enabled, disable (idle
requested after running; ``torque`` is the last motor torque command), watchdog, faults,
summary.
"""

from __future__ import annotations

import math
import os
import sys

from .config import HilConfig
from .emulator import Board, World
from .odrive import (AXIS_ERROR_WATCHDOG_EXPIRED, AXIS_STATE_CLOSED_LOOP, AXIS_STATE_IDLE,
                     LineReader, OdriveLineError, encode, parse_request)

TORQUE_CONSTANT = 8.27 / 270  # N·m/A, a 270 KV motor (the drive's rule: 8.27 / KV)
_FAR = 1 << 62  # ns: watchdog off


class _Requests:
    """The drive's line parser: bytes -> Requests, or OdriveLineErrors to answer or drop."""

    def __init__(self) -> None:
        self.lines = LineReader()
        self.bad_frames = 0

    def feed(self, data: bytes) -> list:
        out = []
        for line in self.lines.feed(data):
            try:
                r = parse_request(line)
            except OdriveLineError as e:
                self.bad_frames += 1
                r = e
            if r is not None:
                out.append(r)
        self.bad_frames += self.lines.bad_lines
        self.lines.bad_lines = 0
        return out


class OdriveBoard(Board):
    def __init__(self, fd: int, world: World, faults, cfg: HilConfig, out=sys.stdout,
                 seed: int = 0):
        self.cfg = cfg
        self.knee, self.pivot = cfg.odrive_axis, cfg.odrive_pivot_axis
        self.wd_enabled = False
        self.wd_timeout_s = 0.0
        self.control_mode = 0
        super().__init__(fd, world, faults, out, seed)
        self.frames = _Requests()
        self.watchdog_ns = _FAR

    def _reset_state(self) -> None:
        super()._reset_state()
        self.axis_error = 0

    def _target(self) -> float:
        if not self.enabled or self.fault_bits or self.status_wd:
            return 0.0
        return self.cfg.odrive_direction[1] * self.cmd * self.cfg.gear_ratio

    def _send(self, data: bytes) -> None:  # noqa: D102 - bytes here, a message on the board
        frame = bytearray(data)
        if self.corrupt_rate and self.rng.random() < self.corrupt_rate:
            i = self.rng.randrange(0, len(frame) - 1)
            frame[i] ^= 1 << self.rng.randrange(8)
            corrupt = 1
        else:
            corrupt = 0
        try:
            os.write(self.fd, frame)
            self.sent += 1
            self.corrupted += corrupt  # the summary's count of what it spoiled on purpose
        except OSError:
            pass  # nobody reads the port: the reply is lost, as on a wire

    def _respond(self, text: str, cs: bool) -> None:
        self._send(encode(text, cs, b"\r\n"))

    def _feedback(self, axis: int) -> str:
        th, om = self.world.theta, self.world.omega
        t1, t2 = self.cfg.odrive_turns(*th)
        d, ratio = self.cfg.odrive_direction, self.cfg.gear_ratio
        cpr = self.cfg.odrive_cpr
        if axis == self.pivot:
            pos = round(t1 * cpr[0] + self.glitch) / cpr[0]
            vel = d[0] * om[0] / (2 * math.pi)
            self.glitch = 0
        else:
            pos = round(t2 * cpr[1]) / cpr[1]
            vel = d[1] * om[1] * ratio / (2 * math.pi)
        return f"{pos:f} {vel:f}"

    def _error(self) -> int:
        return self.axis_error | (AXIS_ERROR_WATCHDOG_EXPIRED if self.status_wd else 0)

    def _read(self, prop: str) -> str | None:
        k, piv = f"axis{self.knee}.", f"axis{self.pivot}."
        values = {
            k + "encoder.config.cpr": self.cfg.odrive_cpr[1],
            piv + "encoder.config.cpr": self.cfg.odrive_cpr[0],
            k + "config.watchdog_timeout": f"{self.wd_timeout_s:f}",
            k + "config.enable_watchdog": int(self.wd_enabled),
            k + "motor.config.torque_constant": f"{TORQUE_CONSTANT:f}",
            k + "controller.config.control_mode": self.control_mode,
            k + "error": self._error(), piv + "error": 0,
            k + "current_state": AXIS_STATE_CLOSED_LOOP if self.enabled else AXIS_STATE_IDLE,
            piv + "current_state": AXIS_STATE_IDLE,
        }
        v = values.get(prop)
        return None if v is None else str(v)

    def _write(self, prop: str, value: str, now: int) -> bool:
        k = f"axis{self.knee}."
        try:
            x = float({"true": "1", "false": "0"}.get(value.lower(), value))
        except ValueError:
            return False
        t = round(self.world_ns(now) * 1e-9, 6)
        if prop == k + "config.watchdog_timeout" and x > 0:
            self.wd_timeout_s = x
            self.watchdog_ns = round(x * 1e9) if self.wd_enabled else _FAR
            self.emit("configure", watchdog_ms=x * 1e3, cpr=list(self.cfg.odrive_cpr), ok=True)
        elif prop == k + "config.enable_watchdog" and x in (0, 1):
            self.wd_enabled = bool(x)
            self.watchdog_ns = round(self.wd_timeout_s * 1e9) if x and self.wd_timeout_s \
                else _FAR
        elif prop == k + "controller.config.control_mode":
            self.control_mode = int(x)
        elif prop == k + "requested_state" and x == AXIS_STATE_CLOSED_LOOP:
            if self._error():
                return True  # the drive refuses closed loop with an error latched
            if self.running or self.world.k:  # a new session: a fresh world
                self._reset_state()
                self.world.reset()
            self.enabled = True
            self.last_cmd_ns = now  # entering closed loop feeds the watchdog
            self.emit("closed_loop", t=t)
        elif prop == k + "requested_state" and x == AXIS_STATE_IDLE:
            if self.running and self.enabled:
                self.emit("disable", t=t, torque=self.cmd, seq=self.commands)
            self.enabled = False
        else:
            return False
        return True

    def handle(self, msg, now: int) -> None:
        if isinstance(msg, OdriveLineError):
            if msg.reply is not None:  # a bad checksum is dropped without a word
                self._respond(msg.reply, False)
            return
        cs = msg.checksum
        if msg.op in ("c", "u") and msg.axis == self.knee:
            self.last_cmd_ns = now
            if msg.op == "c":
                self.commands += 1
                self.cmd = float(msg.args[0])
                if self.enabled and not self.running:
                    self.running = True
                    self.t_world0 = now
                    self.emit("enabled", t=0.0)
        elif msg.op == "f":
            # a drive's encoder estimate is always current, and its feedback carries no
            # sample time: after this process was descheduled, catch the world up to the
            # request first (the host's encoder check assumes a sample after the request)
            w = self.world
            if self.running and self.world_ns(now) - w.k * w.tick_ns > 2 * w.tick_ns:
                w.advance(self.world_ns(now), self._target())
            self._respond(self._feedback(msg.axis), cs)
        elif msg.op == "r":
            v = self._read(msg.args[0])
            self._respond("invalid property" if v is None else v, cs)
        elif msg.op == "w":
            if not self._write(msg.args[0], msg.args[1], now):
                self._respond("invalid property", cs)
        elif msg.op == "sc":
            if self.status_wd:
                self.emit("watchdog_cleared", t=round(self.world_ns(now) * 1e-9, 6))
            self.status_wd = False
            self.axis_error = 0
