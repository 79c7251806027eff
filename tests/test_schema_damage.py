"""A log with no summary and a damaged Schema record keeps the channel that used it (issue 18,
section 3): ``recover`` keeps its messages (the channel without a schema, said in
``schema_lost``) and ``review`` decodes them without it (field names from the messages).

Real files: a run of the Leg FMU (channels /events and /Leg), cut before its summary as a
killed run leaves it, then its /Leg Schema record damaged three ways: a string length that
runs past the record (the record does not parse), its opcode overwritten (no record starts
there), and its JSON broken (it parses, but is no schema). Oracle: the intact file read with
the mcap reader; every message of /Leg must come back byte for byte.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]
OP_SCHEMA, OP_DATA_END = 3, 15


@pytest.fixture(scope="module")
def run_log(tmp_path_factory, fmu_path) -> Path:
    out = tmp_path_factory.mktemp("schema") / "leg.mcap"
    r = subprocess.run([*CLI, "run", str(fmu_path("Leg")), "--stop-time", "0.5", "--out",
                        str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def messages(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [(m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()
                if ch.topic == topic]


def damaged(src: Path, how: str, dst: Path) -> Path:
    """``src`` without its summary (cut at Data End), the /Leg Schema record damaged."""
    data = bytearray(src.read_bytes())
    pos, schema_at, end = 8, None, None
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == OP_SCHEMA:
            name_len = struct.unpack_from("<I", data, pos + 9 + 2)[0]
            if data[pos + 15:pos + 15 + name_len] == b"Leg":
                schema_at = pos
        if op == OP_DATA_END:
            end = pos
            break
        pos += 9 + length
    assert schema_at is not None and end is not None
    body = data[:end]
    if how == "length":
        struct.pack_into("<I", body, schema_at + 11, 0xFFFFFF00)
    elif how == "opcode":
        body[schema_at] = 0x63
    else:  # "json"
        j = body.index(b'"properties"', schema_at)
        body[j:j + 5] = b"\x00\xff\x00{["
    dst.write_bytes(bytes(body))
    return dst


def cli_json(*args: str) -> tuple[int, dict]:
    r = subprocess.run([*CLI, *args, "--json"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert "Traceback" not in r.stderr, r.stderr
    return r.returncode, json.loads(r.stdout.splitlines()[-1])


@pytest.mark.parametrize("how", ["length", "opcode", "json"])
def test_recover_keeps_the_channel_whose_schema_is_damaged(how, run_log, tmp_path):
    want = messages(run_log, "/Leg")
    assert len(want) > 100
    src = damaged(run_log, how, tmp_path / f"broken_{how}.mcap")
    code, rep = cli_json("recover", str(src), str(tmp_path / "fixed.mcap"))
    assert code == 0, rep
    assert rep["per_topic"].get("/Leg") == len(want)
    assert rep["orphan_messages"] == 0
    if how != "json":  # the record is gone: recover says the channel lost its schema
        assert "/Leg" in rep["schema_lost"]
    assert messages(tmp_path / "fixed.mcap", "/Leg") == want


@pytest.mark.parametrize("how", ["length", "opcode", "json"])
def test_review_decodes_the_channel_without_its_schema(how, run_log, tmp_path):
    n = len(messages(run_log, "/Leg"))
    src = damaged(run_log, how, tmp_path / f"broken_{how}.mcap")
    _, fixed = cli_json("recover", str(src), str(tmp_path / "fixed.mcap"))
    for path in (src, tmp_path / "fixed.mcap"):
        code, rep = cli_json("review", str(path))
        assert rep["outcome"] != "bad_input", rep
        assert "/Leg" in rep["schema_lost"], rep["warnings"]
        assert rep["samples"] == n
        assert any("/Leg" in w and "decoded without it" in w for w in rep["warnings"])
        # the values: the signal table of the damaged log equals the intact log's
        _, got = cli_json("review", str(path), "--signals", "Leg.theta1")
        _, ref = cli_json("review", str(run_log), "--signals", "Leg.theta1")
        strip = {k: v for k, v in ref["signals"]["Leg.theta1"].items() if k != "unit"}
        assert {k: v for k, v in got["signals"]["Leg.theta1"].items() if k != "unit"} == strip
        assert got["signals"]["Leg.theta1"]["unit"] is None  # units were in the lost schema
