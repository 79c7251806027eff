"""The ODrive as the HIL plant: its ASCII protocol (pure functions on bytes) and the host side.

Wire format (hil/PROTOCOL.md, section "ODrive"; the ODrive's own ASCII protocol, firmware
0.5.x): one command a line, ``command[*checksum]\\n``; the checksum is the XOR of every byte
before the ``*``, in decimal. The drive answers a line that carried a checksum with a
checksummed reply, ends every reply with ``\\r\\n``, and silently ignores a line whose checksum
is wrong. Per control step the host sends::

    c <knee axis> <motor torque, N·m>     torque setpoint (also feeds the drive's watchdog)
    f <knee axis>                         -> "<pos turns> <vel turns/s>"  (motor encoder)
    f <pivot axis>                        -> "<pos turns> <vel turns/s>"  (pivot encoder)

The knee motor sits behind a ``gear_ratio``:1 belt, so ``motor torque = direction * joint
torque / gear_ratio`` and ``theta2 = direction * motor turns * 2*pi / gear_ratio + offset``.
The pivot encoder is wired into the encoder input of the drive's other axis (no motor on it),
so one request/reply line carries both angles with one timebase (hil/leg.toml explains why).

Lifecycle of :class:`OdrivePlant` (the Component protocol, as :class:`hil.component.HilPlant`,
whose torque-limit / slew-limit / non-finite checks in ``step`` and ``close`` it reuses)::

    start   open the port (HilPlant's), clear errors, read back the encoders' counts
            per revolution (must match [odrive] cpr), set the drive's watchdog, torque
            control mode, read the pose with the axis idle
    step k  (k = 0 first requests closed loop and reads back axisN.current_state)
            the limited joint torque -> ``c``, ``f``, ``f`` in one write; wait for both
            feedback lines; return theta1, theta2 (rad), current (A, commanded), status,
            faults (BAD_FRAME: a feedback line was unreadable, its angle held one step)
    safe_stop  ``c <axis> 0`` and ``w axis<N>.requested_state 1`` (idle), best effort

As HilPlant, the exchange runs on the stepping thread (no reader thread): drop any line
already waiting, write the step's lines, then select + read until both replies are in, through
HilPlant's port I/O, so a serial error becomes a LinkError in the same one place. The round
trip (the write to the last reply decoded) goes into ``realtime_stats()``; ``resends`` stays 0.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass

import numpy as np

from testbench.errors import ComponentError, LinkError

from . import protocol as p
from .component import HilPlant
from .config import HilConfig

MAX_LINE = 256  # the drive's line buffer; a longer line is dropped up to the next end of line
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8
CONTROL_MODE_TORQUE = 1
AXIS_ERROR_WATCHDOG_EXPIRED = 0x800  # firmware 0.5.x AxisError
_EOL = re.compile(rb"[\r\n]")


class OdriveLineError(ValueError):
    """A line that is not what the protocol allows: bad checksum, bad format, not finite.
    ``reply`` is the drive's answer to such a request line (None: the drive stays silent)."""

    def __init__(self, message: str, reply: str | None = None):
        super().__init__(message)
        self.reply = reply


def checksum(body: bytes) -> int:
    c = 0
    for b in body:
        c ^= b
    return c


def encode(text: str, with_checksum: bool = True, eol: bytes = b"\n") -> bytes:
    """One line: ``text[*checksum]`` + ``eol`` (the host ends lines with \\n, the drive \\r\\n)."""
    body = text.encode("ascii")
    return body + (b"*%d" % checksum(body) if with_checksum else b"") + eol


def split_checksum(line: bytes, required: bool) -> tuple[bytes, bool]:
    """(body, had_checksum) of one line without its end-of-line bytes; OdriveLineError when a
    checksum is present and wrong, or absent and ``required``. Comments (``;``) are cut."""
    line = line.split(b";", 1)[0]
    star = line.find(b"*")
    if star < 0:
        if required:
            raise OdriveLineError(f"no checksum on {line[:40]!r}")
        return line.strip(), False
    tail = line[star + 1:].strip()
    if not tail.isdigit() or len(tail) > 3 or int(tail) != checksum(line[:star]):
        raise OdriveLineError(f"bad checksum on {line[:40]!r}")
    return line[:star].strip(), True


def _finite(text: bytes) -> float:
    try:
        x = float(text)
    except ValueError:
        raise OdriveLineError(f"not a number: {text[:20]!r}") from None
    if not math.isfinite(x):
        raise OdriveLineError(f"not finite: {text[:20]!r}")
    return x


def parse_feedback(line: bytes, with_checksum: bool = True) -> tuple[float, float]:
    """``b"<pos> <vel>[*cs]"`` (turns, turns/s) -> (pos, vel); anything else OdriveLineError."""
    body, _ = split_checksum(line, with_checksum)
    parts = body.split()
    if len(parts) != 2:
        raise OdriveLineError(f"expected '<pos> <vel>', got {body[:40]!r}")
    return _finite(parts[0]), _finite(parts[1])


def parse_value(line: bytes, with_checksum: bool = True) -> str:
    """The text of a reply to ``r <property>``."""
    body, _ = split_checksum(line, with_checksum)
    try:
        return body.decode("ascii")
    except UnicodeDecodeError:
        raise OdriveLineError(f"not ASCII: {body[:40]!r}") from None


@dataclass(frozen=True)
class Request:
    """One host line as the drive reads it: the command letter(s) and its arguments."""

    op: str  # "c", "f", "u", "r", "w", "sc"
    axis: int | None
    args: tuple[str, ...]
    checksum: bool


_REQ = {"c": 2, "f": 1, "u": 1}


def parse_request(line: bytes) -> Request | None:
    """The drive side. None for an empty line; OdriveLineError for a line the drive ignores
    (``reply`` None: bad checksum) or answers with an error text (``reply`` set)."""
    body, cs = split_checksum(line, False)
    if not body:
        return None
    try:
        words = body.decode("ascii").split()
    except UnicodeDecodeError:
        raise OdriveLineError("not ASCII", "unknown command") from None
    if not words:  # str.split also takes \x1c-\x1f as white space, bytes.strip does not
        return None
    op = words[0]
    if op in _REQ:
        if len(words) != 1 + _REQ[op] or not words[1].isdigit():
            raise OdriveLineError(f"bad {op} line {body[:40]!r}", "invalid command format")
        axis = int(words[1])
        if axis > 1:
            raise OdriveLineError(f"no axis {axis}", f"invalid motor {axis}")
        if op == "c":
            try:
                torque = float(words[2])
            except ValueError:
                raise OdriveLineError(f"bad torque {words[2][:20]!r}",
                                      "invalid command format") from None
            if not math.isfinite(torque):
                raise OdriveLineError(f"torque {words[2][:20]!r}", "invalid command format")
        return Request(op, axis, tuple(words[2:]), cs)
    if op == "r" and len(words) == 2:
        return Request("r", None, (words[1],), cs)
    if op == "w" and len(words) == 3:
        return Request("w", None, (words[1], words[2]), cs)
    if op == "sc" and len(words) == 1:
        return Request("sc", None, (), cs)
    if op in ("r", "w"):
        raise OdriveLineError(f"bad {op} line", "invalid command format")
    raise OdriveLineError(f"unknown command {op[:20]!r}", "unknown command")


class LineReader:
    """Bytes -> complete lines (without end-of-line bytes). ``\\r`` and ``\\n`` both end a
    line, empty lines are dropped, a line longer than MAX_LINE is dropped and counted."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._skip = False
        self.bad_lines = 0

    def feed(self, data: bytes) -> list[bytes]:
        out = []
        start = 0
        for m in _EOL.finditer(data):
            self._take(data[start:m.start()])
            if not self._skip and self._buf:
                out.append(bytes(self._buf))
            self._buf.clear()
            self._skip = False
            start = m.end()
        self._take(data[start:])
        return out

    def _take(self, chunk: bytes) -> None:
        if self._skip:
            return
        self._buf += chunk
        if len(self._buf) > MAX_LINE:
            self._buf.clear()
            self._skip = True
            self.bad_lines += 1


def torque_text(axis: int, motor_torque: float) -> str:
    return f"c {axis} {motor_torque:.6f}"


def exchange_bytes(cfg: HilConfig) -> int:
    """Bytes on the line per control step at the worst case: the ``c`` line at the torque
    limit, two ``f`` lines, and their replies with the position within one joint turn of the
    offsets and the velocity at ``encoders.max_speed_rad_s`` (``%f``: 6 decimals)."""
    cs = cfg.odrive_checksum
    k, piv = cfg.odrive_axis, cfg.odrive_pivot_axis
    tau = -cfg.torque_limit_nm / cfg.gear_ratio
    n = len(encode(torque_text(k, tau), cs)) + len(encode(f"f {k}", cs)) \
        + len(encode(f"f {piv}", cs))
    per_turn = (1.0, cfg.gear_ratio)  # turns of each encoder per joint turn
    for i in range(2):
        pos = -(abs(cfg.odrive_offset_turns[i]) + per_turn[i])
        vel = -cfg.max_speed_rad_s / (2 * math.pi) * per_turn[i]
        reply = f"{pos:f} {vel:f}"
        n += len(reply) + (len(f"*{255}") if cs else 0) + 2  # "\r\n"
    return n


class OdrivePlant(HilPlant):
    """The knee motor's ODrive behind ``url``; same bus outputs and units as HilPlant:
    theta1, theta2 (rad), current (A: the commanded motor torque / the drive's torque
    constant; the feedback line carries no current), status, faults (hil/PROTOCOL.md bits)."""

    def __init__(self, name: str, url: str, cfg: HilConfig,
                 inputs: tuple[str, ...] = ("tau_knee", "d1", "d2")):
        super().__init__(name, url, cfg, inputs)
        self._replies: list[bytes] = []
        self._lines = LineReader()
        self._fb: list[tuple[float, float] | None] = [None, None]  # (knee motor, pivot)
        self._kt = 1.0
        self._enabled = False
        self._bad_since = False
        self._bad_feedback = 0  # feedback lines that did not parse (checksum, format)

    # ------------------------------------------------------------------ the line I/O
    # As HilPlant: on the stepping thread, through HilPlant._read_some / _send (the posix
    # fast path, and the one place a serial error becomes a LinkError).
    def _drain(self) -> None:
        """Drop every line already received: stale replies of an earlier session, or the
        tail of an exchange a corrupted end of line split into one line too many. ASCII
        has no sequence numbers, so a reply is matched by its place after the write."""
        while data := self._read_some(time.monotonic_ns()):  # a deadline of now: no wait
            self._feed(data)
        self._replies.clear()

    def _feed(self, data: bytes) -> None:
        self._replies += self._lines.feed(data)
        self.bad_frames = self._lines.bad_lines + self._bad_feedback

    def _write(self, lines: list[str]) -> int:
        """One write of ``lines``; returns its time (monotonic ns), for the round trip."""
        cs = self.cfg.odrive_checksum
        self._drain()
        frame = b"".join(encode(t, cs) for t in lines)
        t = time.monotonic_ns()
        self._send(frame)
        return t

    def _take(self, n: int, timeout: float, what: str) -> list[bytes]:
        """The next ``n`` lines within ``timeout`` s, or a LinkError (the host watchdog)."""
        deadline = time.monotonic_ns() + int(timeout * 1e9)
        replies = self._replies
        while len(replies) < n:
            data = self._read_some(deadline)
            if data:
                self._feed(data)
            if len(replies) < n and time.monotonic_ns() >= deadline:  # also on a busy line
                raise LinkError(self.name, f"{self.url}: no {what} within "
                                f"{timeout * 1e3:.1f} ms (watchdog)")
        out, self._replies[:n] = self._replies[:n], []
        return out

    def _query(self, prop: str) -> str:
        self._write([f"r {prop}"])
        line = self._take(1, self.cfg.open_timeout_s, f"reply to 'r {prop}'")[0]
        try:
            return parse_value(line, self.cfg.odrive_checksum)
        except OdriveLineError as e:
            raise LinkError(self.name, f"{self.url}: unreadable reply to 'r {prop}': {e}") \
                from None

    def _number(self, prop: str) -> float:
        text = self._query(prop)
        try:
            return float(text)
        except ValueError:
            raise ComponentError(self.name, f"'r {prop}' answered {text!r}, not a number "
                                 "(wrong firmware, or not an ODrive?)",
                                 kind="configure_refused") from None

    # ------------------------------------------------------------------ the exchange
    def _exchange(self, torque: float, enable: bool, timeout: float, timed: bool = False):
        """Called by HilPlant.step (torque already limited, N·m at the knee; ``timed``: its
        round trip goes into realtime_stats), safe_stop and start. ASCII carries no sequence
        numbers, so nothing is resent: both feedback lines arrive within ``timeout`` or the
        link is lost."""
        c = self.cfg
        k = c.odrive_axis
        query = []
        if enable:
            cmd = [torque_text(k, c.odrive_direction[1] * torque / c.gear_ratio)]
            if not self._enabled:  # the first step: closed loop now, not at start(), whose
                # return may be long before the first step (the drive's watchdog runs)
                cmd.insert(0, f"w axis{k}.requested_state {AXIS_STATE_CLOSED_LOOP}")
                query = [f"r axis{k}.current_state"]
        else:
            cmd = [f"c {k} 0", f"w axis{k}.requested_state {AXIS_STATE_IDLE}"]
            self._enabled = False
        t_sent = self._write([*cmd, f"f {k}", f"f {c.odrive_pivot_axis}", *query])
        lines = self._take(2 + len(query), timeout, "feedback for both encoders")
        self._t_sent_ns = t_sent  # the encoder check's bound (HilPlant._checked_angles)
        if timed:
            self._round_trip(t_sent)
        if query:
            try:
                state = parse_value(lines[2], c.odrive_checksum)
            except OdriveLineError as e:
                state = str(e)
            if state.strip() != str(AXIS_STATE_CLOSED_LOOP):
                raise ComponentError(self.name, f"axis{k} did not enter closed loop (current "
                                     f"state {state!r}; calibrated? axis{k}.error?)",
                                     kind="amplifier_fault")
            self._enabled = True
        for i, line in enumerate(lines[:2]):
            try:
                self._fb[i] = parse_feedback(line, c.odrive_checksum)
            except OdriveLineError as e:
                self._bad_feedback += 1
                self.bad_frames = self._lines.bad_lines + self._bad_feedback
                self._bad_since = True
                if self._fb[i] is None:
                    raise LinkError(self.name, f"{self.url}: unreadable feedback: {e}") \
                        from None
        return self._fb[0][0], self._fb[1][0]

    def _convert(self, r, check_speed: bool = True) -> np.ndarray:
        motor_turns, pivot_turns = r
        th = self._checked_angles(self.cfg.odrive_radians(pivot_turns, motor_turns), check_speed)
        y = self._y
        y[0], y[1] = th
        y[2] = self._last_tau / self.cfg.gear_ratio / self._kt if self._enabled else 0.0
        y[3] = p.Status.ENABLED if self._enabled else 0
        y[4] = p.Fault.BAD_FRAME if self._bad_since else 0
        self._bad_since = False
        return y

    def start(self, t0_ns: int) -> np.ndarray:
        c = self.cfg
        k, piv = c.odrive_axis, c.odrive_pivot_axis
        self._open()  # HilPlant's: the posix fast path, low-latency mode
        # sc clears old errors; twice, because the first line may be glued to a half line an
        # earlier session left in the drive's buffer (its checksum then fails: ignored)
        self._write(["sc", "sc", f"w axis{k}.config.watchdog_timeout {c.board_watchdog_s:g}",
                     f"w axis{k}.config.enable_watchdog 1",
                     f"w axis{k}.controller.config.control_mode {CONTROL_MODE_TORQUE}"])
        cpr = (round(self._number(f"axis{piv}.encoder.config.cpr")),
               round(self._number(f"axis{k}.encoder.config.cpr")))
        wd = self._number(f"axis{k}.config.watchdog_timeout")
        if cpr != c.odrive_cpr or not math.isclose(wd, c.board_watchdog_s, rel_tol=1e-3):
            raise ComponentError(self.name, f"drive configuration {cpr} counts/rev, watchdog "
                                 f"{wd:g} s; {c.path} wants odrive.cpr = {list(c.odrive_cpr)}"
                                 f", link.board_watchdog_ms = {c.board_watchdog_s * 1e3:g}",
                                 kind="configure_refused")
        self._kt = self._number(f"axis{k}.motor.config.torque_constant") or 1.0
        err = self._number(f"axis{k}.error")
        if err:
            raise ComponentError(self.name, f"axis{k}.error = 0x{int(err):x} after clearing "
                                 "errors", kind="amplifier_fault")
        y0 = self._convert(self._exchange(0.0, False, c.open_timeout_s), check_speed=False)
        return y0.copy()

    def sample_counts(self, n: int) -> list[tuple[int, int]]:
        raise ComponentError(self.name, "hil zero speaks the binary protocol only; set "
                             "odrive.offset_turns from 'f' readings", kind="unsupported")
