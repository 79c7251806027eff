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


def test_crc_check_value():
    assert p.crc16(b"123456789") == 0x29B1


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
