"""The drive/encoder board's wire protocol: pure functions on bytes (spec: hil/PROTOCOL.md).

A frame on the wire is ``00 | COBS(type, seq, body, crc16) | 00``. COBS removes every zero
byte from the payload, so ``00`` only ever delimits frames and a receiver resynchronises at
the next ``00`` after any garbage. The leading ``00`` flushes whatever partial garbage
preceded the frame; empty frames (``00 00``) are ignored.

Every message type has a fixed length, so a frame whose length does not match its type is
rejected before its fields are read. The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)
over type, seq and body, little-endian on the wire. All integers are little-endian.

:func:`decode` raises only :class:`DecodeError`; :class:`FrameReader` never raises: it counts
bad frames and returns the good ones.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar, Union

MAX_FRAME = 64  # longest COBS-encoded frame body; anything longer is garbage
SEQ_MOD = 1 << 16


class DecodeError(ValueError):
    """A frame could not be decoded: bad COBS, length, type, CRC or value."""


class MsgType(IntEnum):
    COMMAND = 0x01  # host -> board
    READING = 0x02  # board -> host
    CONFIGURE = 0x03  # host -> board
    CONFIG_ACK = 0x04  # board -> host


class Status(IntFlag):
    """Amplifier status bits of a reading."""

    ENABLED = 0x01  # the amplifier is driving the commanded torque
    WATCHDOG = 0x02  # the board's watchdog expired: torque forced to zero until a valid command


class Fault(IntFlag):
    """Fault bits of a reading. Any fault forces zero torque on the board."""

    AMPLIFIER = 0x0001  # amplifier reports a fault (overcurrent, overtemperature, ...)
    ENCODER = 0x0002  # encoder signal lost
    OVERVOLTAGE = 0x0004
    BAD_FRAME = 0x0008  # the board received at least one bad frame since the last reading


@dataclass(frozen=True)
class Command:
    """Torque command: N·m at the transmission output; applied only when ``enable``."""

    seq: int
    torque: float
    enable: bool
    TYPE: ClassVar[MsgType] = MsgType.COMMAND
    FMT: ClassVar[str] = "<fB"


@dataclass(frozen=True)
class Reading:
    """The board's answer to command ``seq``: encoder counts, status and motor current (A)."""

    seq: int
    timestamp_us: int  # board clock, wraps at 2**32
    count1: int  # pivot encoder, int32
    count2: int  # knee encoder, int32
    status: int  # Status bits
    faults: int  # Fault bits
    current: float  # measured motor current, A
    TYPE: ClassVar[MsgType] = MsgType.READING
    FMT: ClassVar[str] = "<IiiBHf"


@dataclass(frozen=True)
class Configure:
    """Board settings: watchdog time and encoder counts per revolution."""

    seq: int
    watchdog_us: int
    cpr1: int
    cpr2: int
    TYPE: ClassVar[MsgType] = MsgType.CONFIGURE
    FMT: ClassVar[str] = "<III"


@dataclass(frozen=True)
class ConfigAck:
    """The settings the board now uses (echoed), ``ok`` False if it refused them."""

    seq: int
    watchdog_us: int
    cpr1: int
    cpr2: int
    ok: bool
    TYPE: ClassVar[MsgType] = MsgType.CONFIG_ACK
    FMT: ClassVar[str] = "<IIIB"


Message = Union[Command, Reading, Configure, ConfigAck]
_CLASSES: dict[int, type] = {c.TYPE: c for c in (Command, Reading, Configure, ConfigAck)}
_HEAD = struct.Struct("<BH")
_CRC = struct.Struct("<H")
_BODY = {t: struct.Struct(c.FMT) for t, c in _CLASSES.items()}
PAYLOAD_LEN = {t: _HEAD.size + s.size + _CRC.size for t, s in _BODY.items()}


def wire_size(cls: type) -> int:
    """Bytes one message of this class takes on the wire (delimiters included)."""
    n = PAYLOAD_LEN[cls.TYPE]
    return n + 1 + (n + 253) // 254 + 1  # COBS overhead: 1 byte, +1 per 254 bytes; + 2 delimiters


# ------------------------------------------------------------------------------ CRC, COBS
def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor);
    crc16(b"123456789") == 0x29B1.

    ``binascii.crc_hqx`` is this CRC's polynomial without reflection, in C; seeded with 0xFFFF
    it is CCITT-FALSE (bench/crc16.py compares it with a table-driven loop in Python)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise DecodeError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise DecodeError("COBS block runs past the end of the frame")
        block = data[i + 1:end]
        if 0 in block:
            raise DecodeError("zero byte inside a COBS frame")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


# ------------------------------------------------------------------------------ messages
def encode(msg: Message) -> bytes:
    """The frame for ``msg``, delimiters included. ValueError for an unencodable field
    (the host must never send NaN or inf as a torque)."""
    t = msg.TYPE
    if isinstance(msg, Command):
        if not math.isfinite(msg.torque):
            raise ValueError(f"torque must be finite, got {msg.torque}")
        body = (msg.torque, 1 if msg.enable else 0)
    elif isinstance(msg, Reading):
        if not math.isfinite(msg.current):
            raise ValueError(f"current must be finite, got {msg.current}")
        body = (msg.timestamp_us % (1 << 32), msg.count1, msg.count2, msg.status, msg.faults,
                msg.current)
    elif isinstance(msg, Configure):
        body = (msg.watchdog_us, msg.cpr1, msg.cpr2)
    else:
        body = (msg.watchdog_us, msg.cpr1, msg.cpr2, 1 if msg.ok else 0)
    try:
        payload = _HEAD.pack(t, msg.seq % SEQ_MOD) + _BODY[t].pack(*body)
    except struct.error as e:
        raise ValueError(f"{type(msg).__name__}: {e}") from None
    payload += _CRC.pack(crc16(payload))
    return b"\x00" + cobs_encode(payload) + b"\x00"


def decode(frame: bytes) -> Message:
    """Decode one frame body (the bytes between two ``00`` delimiters, exclusive).
    Raises :class:`DecodeError` and nothing else."""
    if len(frame) > MAX_FRAME:
        raise DecodeError(f"frame of {len(frame)} bytes is longer than {MAX_FRAME}")
    payload = cobs_decode(bytes(frame))
    if len(payload) < _HEAD.size + _CRC.size:
        raise DecodeError(f"frame of {len(payload)} bytes is too short")
    t = payload[0]
    cls = _CLASSES.get(t)
    if cls is None:
        raise DecodeError(f"unknown message type 0x{t:02x}")
    if len(payload) != PAYLOAD_LEN[t]:
        raise DecodeError(f"{cls.__name__} frame of {len(payload)} bytes, expected "
                          f"{PAYLOAD_LEN[t]}")
    (crc,) = _CRC.unpack_from(payload, len(payload) - _CRC.size)
    if crc != crc16(payload[:-_CRC.size]):
        raise DecodeError(f"{cls.__name__} frame fails its CRC")
    _, seq = _HEAD.unpack_from(payload)
    fields = _BODY[t].unpack_from(payload, _HEAD.size)
    if cls is Command:
        torque, flags = fields
        if not math.isfinite(torque) or flags > 1:
            raise DecodeError(f"Command with torque {torque} and flags {flags}")
        return Command(seq, torque, bool(flags))
    if cls is Reading:
        if not math.isfinite(fields[-1]):
            raise DecodeError(f"Reading with current {fields[-1]}")
        return Reading(seq, *fields)
    if cls is Configure:
        return Configure(seq, *fields)
    wd, c1, c2, ok = fields
    if ok > 1:
        raise DecodeError(f"ConfigAck with ok = {ok}")
    return ConfigAck(seq, wd, c1, c2, bool(ok))


class FrameReader:
    """Incremental receiver: ``feed(bytes) -> [messages]``. Never raises; ``bad_frames``
    counts what it threw away (bad COBS, CRC, length, type, overlong garbage)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overlong = False
        self.bad_frames = 0
        self.good_frames = 0

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        start = 0
        while True:
            z = data.find(b"\x00", start)
            if z < 0:
                self._buf += data[start:]
                if len(self._buf) > MAX_FRAME:  # no delimiter for too long: drop the garbage
                    self._buf.clear()
                    self._overlong = True
                return out
            self._buf += data[start:z]
            start = z + 1
            if self._overlong:
                self._overlong = False
                self.bad_frames += 1
            elif self._buf:
                try:
                    out.append(decode(self._buf))
                    self.good_frames += 1
                except DecodeError:
                    self.bad_frames += 1
            self._buf.clear()


def seq_after(a: int, b: int) -> int:
    """How many steps sequence number ``b`` is after ``a`` (mod 2**16, in [-32768, 32767])."""
    d = (b - a) % SEQ_MOD
    return d - SEQ_MOD if d >= SEQ_MOD // 2 else d
