"""The board side of the protocol, serving the Leg FMU in real time (``testbench emulate``);
the world it serves and the ``--fault`` specs are in hil/world.py.

It stands in for the drive/encoder board *and* the world around it: the plant FMU of a
scenario (its parameters, initial state and disturbance schedule), stepped on a fixed tick
(default 100 µs) that follows the wall clock. What the board adds to the bare FMU:

- encoders: counts = round(theta * cpr / 2pi), cpr from the host's CONFIGURE frame;
- amplifier: a first-order lag (time constant ``amp_lag_s``) from command to applied torque,
  zero torque whenever disabled, faulted or after the watchdog;
- watchdog: no valid COMMAND within ``watchdog_us`` -> zero torque, WATCHDOG status, until a
  COMMAND with enable arrives;
- answer time: a COMMAND is answered as soon as its frame is decoded, with the state of the
  last completed tick (at most one tick, plus the serve loop's wake-up, before the command
  arrived; more when this process was descheduled in between); the world then steps up to
  the arrival, with the new torque from that tick on. The READING's timestamp is that
  tick's time (the sample time), not the answer's;
- the leg is held at its initial pose (a person holding it) from CONFIGURE until the first
  enabled COMMAND: world time 0 is that command's arrival, so the disturbance schedule lines
  up with the host's step count. A CONFIGURE resets the world.

Fault injection (``--fault``, times in world seconds): ``drop@T`` closes the link at T (the
emulator then waits for its own watchdog and exits); ``stall@T:D`` stops serving for D
seconds; ``corrupt:R`` / ``corrupt@T:R`` flips one byte in a fraction R of its frames;
``glitch@T[:COUNTS]`` adds COUNTS (default 5000) to the pivot encoder for one reading;
``amp@T`` sets the amplifier fault bit at T (zero torque from then on).
After a stall, a ``stall_over`` line lists when the commands of the ``AFTER_STALL_MS`` after
it arrived (ms from its end): a host that makes up the missed periods in a burst shows up
there (testbench/realtime.py, overrun policy).

Output: ``PORT <path>`` first, then one JSON object per line for each thing the hardware
would want a witness for: configure, enabled, disable (a zero-torque disabled command after
running), watchdog, fault injections, and a summary when it stops.
"""

from __future__ import annotations

import json
import logging
import math
import os
import random
import select
import signal
import sys
import time
import tty

import numpy as np

from testbench.errors import InputError, Problem

from . import protocol as p
# the world the board serves and the fault specs (hil/world.py; their names were here)
from .world import _SPEC, TICK_NS, FaultKind, FaultSpec, World  # noqa: F401

_log = logging.getLogger(__name__)

AFTER_STALL_MS = 20.0  # how long after a stall the commands' arrival times are reported


class Board:
    """One board on file descriptor ``fd``; ``serve()`` until stopped."""

    def __init__(self, fd: int, world: World, faults: list[FaultSpec], out=sys.stdout,
                 seed: int = 0):
        self.fd = fd
        self.world = world
        self.faults = sorted(faults, key=lambda f: f.at)
        self.out = out
        self.rng = random.Random(seed)
        self.frames = p.FrameReader()
        self.t_boot = time.monotonic_ns()
        self.cpr = (50266, 251327)
        self.watchdog_ns = 20_000_000
        self._reset_state()
        self.stop = False
        self.linked = True
        self.commands = 0
        self.sent = 0
        self.corrupted = 0  # frames sent with a flipped bit (--fault corrupt)
        self.service = np.zeros(1 << 16, dtype=np.int64)
        self.n_service = 0
        self.live = None  # a testbench.live.BoardView (emulate --live)

    def _reset_state(self) -> None:
        self.running = False
        self.t_world0 = 0
        self.enabled = False
        self.cmd = 0.0
        self.status_wd = False
        self.fault_bits = 0
        self.bad_since = False
        self.last_cmd_ns = None
        self.stall_until = 0
        self.after_stall: tuple[int, list[float]] | None = None  # (its end, arrivals ms)
        self.corrupt_rate = 0.0
        self.glitch = 0
        self.pending = list(getattr(self, "faults", []))
        self.dropped_at = None

    def emit(self, event: str, **kw) -> None:
        self.out.write(json.dumps({"event": event, **kw}) + "\n")
        self.out.flush()
        if self.live is not None:
            self.live.event(event, kw)

    def world_ns(self, now: int) -> int:
        return now - self.t_world0 if self.running else 0

    def _target(self) -> float:
        return self.cmd if self.enabled and not self.fault_bits and not self.status_wd else 0.0

    def _tick(self, now: int) -> None:
        if self.running:
            self.world.advance(self.world_ns(now), self._target())
            if self.live is not None and self.live.due():  # one clock read, mostly
                w = self.world
                self.live.sample(self.world_ns(now), (self._target(), float(self.enabled),
                                                      *w.theta, *w.omega, w.applied))
        t = self.world_ns(now) * 1e-9
        while self.running and self.pending and self.pending[0].at <= t:
            f = self.pending.pop(0)
            self.emit("fault_injected", kind=f.kind, t=round(t, 6), arg=f.arg)
            if f.kind == "drop":
                self.linked = False
                self.dropped_at = now
                os.close(self.fd)
            elif f.kind == "stall":
                self.stall_until = now + int(f.arg * 1e9)
                self.after_stall = (self.stall_until, [])
            elif f.kind == "corrupt":
                self.corrupt_rate = f.arg
            elif f.kind == "glitch":
                self.glitch = int(f.arg if f.arg is not None else 5000)
            elif f.kind == "amp":
                self.fault_bits |= p.Fault.AMPLIFIER
        if self.after_stall and now > self.after_stall[0] + AFTER_STALL_MS * 1e6:
            self._stall_over()
        if self.enabled and not self.status_wd and self.last_cmd_ns is not None \
                and now - self.last_cmd_ns > self.watchdog_ns:
            self.status_wd = True
            self.enabled = False
            self.emit("watchdog", t=round(t, 6), since_last_command_ms=round(
                (now - self.last_cmd_ns) / 1e6, 3))

    def _stall_over(self) -> None:
        end, arrivals = self.after_stall
        self.after_stall = None
        self.emit("stall_over", t=round(self.world_ns(end) * 1e-9, 6), window_ms=AFTER_STALL_MS,
                  commands_ms=[round(x, 3) for x in arrivals])

    def _send(self, msg) -> None:
        frame = bytearray(p.encode(msg))
        if self.corrupt_rate and self.rng.random() < self.corrupt_rate:
            i = self.rng.randrange(1, len(frame) - 1)
            frame[i] ^= 1 << self.rng.randrange(8)
            corrupt = 1
        else:
            corrupt = 0
        try:
            os.write(self.fd, frame)
            self.sent += 1
            self.corrupted += corrupt
        except BlockingIOError:
            pass  # nobody reads the port: the frame is lost, as on a wire
        except OSError:
            pass

    def _reading(self, seq: int, now: int) -> p.Reading:
        th = self.world.theta
        c1 = round(th[0] * self.cpr[0] / (2 * math.pi)) + self.glitch
        c2 = round(th[1] * self.cpr[1] / (2 * math.pi))
        self.glitch = 0
        status = (p.Status.ENABLED if self._target() != 0.0 or (self.enabled and not
                  self.fault_bits and not self.status_wd) else 0)
        status |= p.Status.WATCHDOG if self.status_wd else 0
        faults = self.fault_bits | (p.Fault.BAD_FRAME if self.bad_since else 0)
        self.bad_since = False
        return p.Reading(seq, (self.sample_ns(now) // 1000) % (1 << 32), c1, c2, int(status),
                         int(faults), self.world.applied / self.world.kt)

    def sample_ns(self, now: int) -> int:
        """The board time (ns since boot) of the state a reading reports: the end of the
        world's last completed tick while running (a reading answered after this loop was
        descheduled reports the state from before, and must say so: the host's encoder
        check spans sample times), else ``now`` (the held leg's pose is current)."""
        if not self.running:
            return now - self.t_boot
        return self.t_world0 + self.world.k * self.world.tick_ns - self.t_boot

    def handle(self, msg, now: int) -> None:
        if isinstance(msg, p.Configure):
            ok = msg.cpr1 > 0 and msg.cpr2 > 0 and msg.watchdog_us > 0
            if ok:
                self.cpr = (msg.cpr1, msg.cpr2)
                self.watchdog_ns = msg.watchdog_us * 1000
                self._reset_state()
                self.world.reset()
            self.emit("configure", watchdog_ms=self.watchdog_ns / 1e6, cpr=list(self.cpr), ok=ok)
            self._send(p.ConfigAck(msg.seq, self.watchdog_ns // 1000, *self.cpr, ok))
        elif isinstance(msg, p.Command):
            self.commands += 1
            if self.after_stall and now >= self.after_stall[0]:
                self.after_stall[1].append((now - self.after_stall[0]) / 1e6)
            self.last_cmd_ns = now
            was_running = self.running
            if msg.enable:
                if not self.running:
                    self.running = True
                    self.t_world0 = now
                    self.emit("enabled", t=0.0)
                if self.status_wd:
                    self.emit("watchdog_cleared", t=round(self.world_ns(now) * 1e-9, 6))
                self.status_wd = False
                self.enabled = True
                self.cmd = msg.torque
            else:
                if was_running and self.enabled and msg.torque == 0.0:
                    self.emit("disable", t=round(self.world_ns(now) * 1e-9, 6), torque=0.0,
                              seq=msg.seq)
                self.enabled = False
                self.cmd = 0.0
            self._send(self._reading(msg.seq, now))

    def serve(self) -> None:
        while not self.stop:
            now = time.monotonic_ns()
            self._tick(now)
            if not self.linked:
                # the link is gone: the board runs on until its watchdog has zeroed the torque
                if self.status_wd or not self.enabled:
                    return
                time.sleep(1e-4)
                continue
            if now < self.stall_until:
                time.sleep(min(1e-4, (self.stall_until - now) * 1e-9))
                continue
            timeout = 1e-3
            if self.running:  # keep the physics current, so a command is answered at once
                next_tick = self.t_world0 + (self.world.k + 1) * self.world.tick_ns
                timeout = max(0.0, min(timeout, (next_tick - now) * 1e-9))
            try:
                r, _, _ = select.select([self.fd], [], [], timeout)
            except InterruptedError:
                continue
            if not r:
                continue
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                continue
            except OSError:
                data = b""  # EIO: no host has the pty open; wait for the next one
            if not data:
                time.sleep(1e-3)
                continue
            t_read = time.monotonic_ns()
            before = self.frames.bad_frames
            msgs = self.frames.feed(data)
            if self.frames.bad_frames != before:
                self.bad_since = True
            now = time.monotonic_ns()
            # answer first, from the state of the last completed tick (at most one tick plus
            # this loop's wake-up before the command arrived); the loop's next turn (at the
            # next tick boundary) catches the world up, with the new torque from that tick
            # on. No FMU step runs between the frame's arrival and its answer.
            for m in msgs:
                self.handle(m, now)
            if msgs:  # how long the board took to answer, from the bytes' arrival
                self.service[self.n_service % len(self.service)] = time.monotonic_ns() - t_read
                self.n_service += 1

    def summary(self) -> None:
        if self.after_stall:  # stopped within the window: what it saw so far
            self._stall_over()
        sv = self.service[:min(self.n_service, len(self.service))] / 1e3
        service = ({"p50": round(float(np.percentile(sv, 50)), 1),
                    "p99": round(float(np.percentile(sv, 99)), 1),
                    "max": round(float(sv.max()), 1)} if len(sv) else None)
        # bad_frames: frames received from the host that failed their check; corrupted:
        # frames this board sent with a bit flipped on purpose (the host counts those)
        self.emit("summary", service_us=service, commands=self.commands, sent=self.sent,
                  bad_frames=self.frames.bad_frames, corrupted=self.corrupted,
                  world_t=round(self.world.k * self.world.tick_ns * 1e-9, 6),
                  watchdog=self.status_wd, enabled=self.enabled)


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: (master fd, slave fd, slave path). The emulator keeps the slave
    open itself, so a host closing it does not hang the master up between runs."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def main(pty: bool, port: str | None, faults: list[str], scenario: str, sets: list[str],
         tick_us: float, amp_lag_ms: float, protocol: str = "binary",
         hil: str | None = None, cpu: int | None = None, live: str | None = None,
         live_rate: float = 100.0) -> int:
    """Serve until SIGTERM/SIGINT. ``protocol`` "odrive": the ODrive's ASCII protocol
    (hil/odrive_emulator.py), wired as the HIL file ``hil`` says (default hil/leg.toml).
    ``cpu``: pin the serve loop to that CPU (see hil/leg.toml, realtime.cpu). ``live``:
    ``[HOST:]PORT`` to serve the board's side to Foxglove (testbench/live.py, BoardView)."""
    specs = [FaultSpec.parse(f) for f in faults]
    cfg = None
    if protocol == "odrive":
        from .config import load_hil

        cfg = load_hil(hil)
        if any(f.kind == "amp" for f in specs):
            raise InputError(Problem("--fault", "amp", "drop, stall, corrupt or glitch with "
                                     "--protocol odrive (its feedback line carries no fault "
                                     "bits for the host to see)", "amp"))
    elif protocol != "binary":
        raise InputError(Problem("--protocol", "", "'binary' or 'odrive'", repr(protocol)))
    world = World(scenario, sets, int(tick_us * 1000), amp_lag_ms * 1e-3)
    view = None
    if live is not None:  # bound before PORT is printed: a taken port is bad input (exit 2)
        from testbench.live import BoardView, parse_address

        view = BoardView(parse_address(live), live_rate)
        print(f"live: {view.url} (the board's side)", file=sys.stderr, flush=True)
    keep = None
    ser = None
    if pty:
        fd, keep, path = open_pty()
    else:
        import serial
        ser = serial.serial_for_url(port, baudrate=cfg.baud if cfg else 1_000_000, timeout=0)
        fd, path = ser.fileno(), port
        os.set_blocking(fd, False)
    print(f"PORT {path}", flush=True)
    if cfg is not None:
        from .odrive_emulator import OdriveBoard

        board = OdriveBoard(fd, world, specs, cfg)
    else:
        board = Board(fd, world, specs)
    if view is not None:
        board.live = view
        view.start(scenario)

    def stop(signum, frame):
        board.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        from testbench.realtime import enter_realtime
        enter_realtime(55, warn=lambda m: _log.warning("emulator: %s", m),
                       cpu=cpu)
        board.serve()
    finally:
        board.summary()
        if view is not None:
            view.stop({"commands": board.commands, "sent": board.sent})
        world.fmu.close()
        if keep is not None:
            os.close(keep)
    return 0
