"""hil/protocol.py on bytes alone, fuzzed with hypothesis.

Oracles: the CRC check value 0x29B1 is the published CRC-16/CCITT-FALSE check for "123456789"
(reveng catalogue); COBS vectors are those of Cheshire & Baker (1999), Table/examples.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import protocol as p

seqs = st.integers(0, 65535)
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
i32 = st.integers(-(2**31), 2**31 - 1)
u32 = st.integers(0, 2**32 - 1)
messages = st.one_of(
    st.builds(p.Command, seqs, f32, st.booleans()),
    st.builds(p.Reading, seqs, u32, i32, i32, st.integers(0, 255), st.integers(0, 65535), f32),
    st.builds(p.Configure, seqs, u32, u32, u32),
    st.builds(p.ConfigAck, seqs, u32, u32, u32, st.booleans()),
)


def _crc_ccitt_false_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE from its definition (poly 0x1021, init 0xFFFF, MSB first, no final
    xor), one bit at a time: the oracle for hil.protocol.crc16, which uses binascii.crc_hqx."""
    c = 0xFFFF
    for b in data:
        c ^= b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else c << 1
            c &= 0xFFFF
    return c


def test_crc_check_value():
    assert p.crc16(b"123456789") == 0x29B1
    assert _crc_ccitt_false_bitwise(b"123456789") == 0x29B1
    assert p.crc16(b"") == 0xFFFF  # init, no final xor


@given(st.binary(max_size=300))
def test_crc_is_the_stated_variant(data):
    assert p.crc16(data) == _crc_ccitt_false_bitwise(data)


# Frames encoded by the table-driven crc16 this module had before it used binascii.crc_hqx
# (commit 277368b), byte for byte: a board flashed then still talks to us.
OLD_FRAMES = [
    (p.Command(7, 0.25, True), "00030107010106803e01486200"),
    (p.Reading(65535, 123456, -2000, 4096, 3, 12, -1.5),
     "000702ffff40e2010530f8ffff02100103030c010105c0bfc08b00"),
    (p.Configure(1, 1000, 4096, 250), "0003030103e803010102100102fa010103096c00"),
    (p.ConfigAck(2, 1000, 4096, 250, False), "0003040203e803010102100102fa01010103902f00"),
]


@pytest.mark.parametrize("msg, frame", OLD_FRAMES, ids=lambda x: type(x).__name__)
def test_frames_from_before_the_crc_change_decode(msg, frame):
    raw = bytes.fromhex(frame)
    assert p.decode(raw[1:-1]) == msg
    assert p.encode(msg) == raw


@pytest.mark.parametrize("raw, enc", [
    (b"\x00", b"\x01\x01"), (b"\x00\x00", b"\x01\x01\x01"), (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"), (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
])
def test_cobs_vectors(raw, enc):
    assert p.cobs_encode(raw) == enc
    assert p.cobs_decode(enc) == raw


@given(st.binary(max_size=600))
def test_cobs_roundtrip_has_no_zero(data):
    enc = p.cobs_encode(data)
    assert 0 not in enc
    assert p.cobs_decode(enc) == data


@given(messages)
def test_roundtrip(msg):
    frame = p.encode(msg)
    assert len(frame) == p.wire_size(type(msg))
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    assert p.decode(frame[1:-1]) == msg


@settings(max_examples=500)
@given(st.binary(max_size=200))
def test_decode_raises_only_decode_error(data):
    try:
        p.decode(data)
    except p.DecodeError:
        pass


@given(messages, st.integers(0, 26), st.integers(0, 7))
def test_any_bit_flip_is_caught(msg, pos, bit):
    frame = bytearray(p.encode(msg))
    body = frame[1:-1]
    pos %= len(body)
    body[pos] ^= 1 << bit
    if 0 in body:  # the flip made a delimiter: the reader sees two short frames
        return
    with pytest.raises(p.DecodeError):
        p.decode(bytes(body))


@settings(max_examples=300)
@given(st.binary(max_size=300), st.lists(messages, min_size=1, max_size=4),
       st.lists(st.integers(1, 40), max_size=6))
def test_reader_resyncs_after_any_garbage(garbage, msgs, cuts):
    stream = garbage + b"".join(p.encode(m) for m in msgs)
    reader = p.FrameReader()
    got = []
    i = 0
    for c in cuts:  # feed in arbitrary pieces: frames may straddle reads
        got += reader.feed(stream[i:i + c])
        i += c
    got += reader.feed(stream[i:])
    # garbage may itself contain a valid frame (astronomically unlikely, but legal): the
    # real frames are the last len(msgs) decoded, in order
    assert got[len(got) - len(msgs):] == msgs


@given(st.binary(max_size=2000))
def test_reader_never_raises_and_bounds_memory(data):
    reader = p.FrameReader()
    reader.feed(data)
    assert len(reader._buf) <= p.MAX_FRAME


def test_nan_torque_is_never_encoded():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            p.encode(p.Command(0, bad, True))


def test_nan_on_the_wire_is_rejected():
    import struct
    payload = struct.pack("<BHfB", 1, 7, math.nan, 1)
    payload += struct.pack("<H", p.crc16(payload))
    with pytest.raises(p.DecodeError, match="torque"):
        p.decode(p.cobs_encode(payload))


def test_seq_after_wraps():
    assert p.seq_after(65535, 0) == 1
    assert p.seq_after(0, 65535) == -1
    assert p.seq_after(10, 13) == 3
