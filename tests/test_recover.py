"""``testbench recover`` and ``review`` on broken logs, and the Foxglove check of every log.

Oracles: the full (finished) log, read through ``mcap.reader.make_reader`` with CRC checks,
whose messages a recovered prefix must reproduce byte for byte; the logger's own message
indexes (record offsets) for what a cut at a given byte leaves whole; jsonschema's Draft 7
meta-schema for the schemas. The kill -9 test kills a real ``testbench run`` subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from testbench import review, review_read
from testbench.cli import main
from testbench.recover import recover
from test_review import edge_system, foreign_mcap, leg_run, passed_what_it_covers, write_steps

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the Foxglove check
def foxglove_problems(path: Path, stride: int = 1) -> list[str]:
    """What Foxglove would trip on: a summary it cannot read, a schema that is not valid for
    its encoding, a message its schema rejects (every ``stride``-th message of a channel is
    validated: jsonschema costs ~90 us a message), log times that go backwards on a channel
    (every message; component channels: one message per step, so strictly increasing)."""
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            return ["no summary section"]
        validators = {}
        for sid, s in summary.schemas.items():
            if s.encoding != "jsonschema":
                problems.append(f"schema {s.name}: encoding {s.encoding!r}, not jsonschema")
                continue
            try:
                obj = json.loads(s.data)
                jsonschema.Draft7Validator.check_schema(obj)
                validators[sid] = jsonschema.Draft7Validator(obj)
            except (ValueError, jsonschema.SchemaError) as e:
                problems.append(f"schema {s.name}: {type(e).__name__}: {e}")
        for c in summary.channels.values():
            if c.message_encoding != "json":
                problems.append(f"{c.topic}: message encoding {c.message_encoding!r}")
        last: dict[str, int] = {}
        seen: dict[str, int] = defaultdict(int)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            v = validators.get(schema.id if schema else -1)
            seen[channel.topic] += 1
            if v is not None and (seen[channel.topic] - 1) % stride == 0:
                for err in v.iter_errors(json.loads(msg.data)):
                    problems.append(f"{channel.topic} at {msg.log_time}: {err.message}")
                    break
            prev = last.get(channel.topic)
            strict = channel.topic != "/events"  # several events may share an instant
            if prev is not None and (msg.log_time < prev or (strict and msg.log_time == prev)):
                problems.append(f"{channel.topic}: log time {msg.log_time} after {prev}")
            last[channel.topic] = msg.log_time
            if len(problems) > 20:
                break
        stats = summary.statistics
        if stats is not None and stats.message_count != sum(
                stats.channel_message_counts.values()):
            problems.append("statistics: message counts disagree")
    return problems


def all_messages(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """topic -> [(log_time, sequence, body)] in file order, through the real reader."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        for _, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out[c.topic].append((m.log_time, m.sequence, m.data))
    return dict(out)


@pytest.fixture(scope="module")
def sim(fmu_path, tmp_path_factory):
    fmu_path("Leg")
    out = tmp_path_factory.mktemp("recover") / "sim.mcap"
    assert passed_what_it_covers(leg_run(out))
    return out


def test_a_real_run_log_is_foxglove_clean(sim):
    assert foxglove_problems(sim, stride=7) == []


def test_the_check_catches_a_bad_schema_and_time_going_back(tmp_path):
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        good = w.register_schema("ok", "jsonschema", json.dumps(
            {"type": "object", "properties": {"x": {"type": "number"}}}).encode())
        broken = w.register_schema("broken", "jsonschema", b'{"type": "object",')
        a = w.register_channel("/a", "json", good)
        w.register_channel("/b", "json", broken)
        for t in (10, 20, 15):
            w.add_message(a, t, b'{"x": 1}', t)
        w.add_message(a, 30, b'{"x": "one"}', 30)
        w.finish()
    problems = foxglove_problems(path)
    assert any("broken" in p for p in problems)
    assert any("log time 15 after 20" in p for p in problems)
    assert any("'one' is not of type 'number'" in p for p in problems)


# ------------------------------------------------------------------ recover
def test_recover_a_complete_log_rewrites_everything(sim, tmp_path):
    fixed = tmp_path / "fixed.mcap"
    rec = recover(sim, fixed)
    assert rec.complete and rec.unverified == 0
    full = all_messages(sim)
    assert all_messages(fixed) == full
    assert rec.messages == sum(len(v) for v in full.values())
    assert rec.last_ns == max(t for v in full.values() for t, _, _ in v)
    assert foxglove_problems(fixed, stride=50) == []
    a, b = review_read.read(sim).data, review_read.read(fixed).data
    assert b.metadata["run"] == a.metadata["run"] and b.attachments == a.attachments
    assert json.loads(b.metadata["recovered"]["complete"]) is True


def test_every_cut_of_a_log_recovers_a_prefix_of_it(tmp_path):
    """Cut a finished log (the real logger, lz4, 4 KiB chunks, 3000 steps) at 16 places,
    one of them in its summary: recover keeps, per channel, a prefix of the full log's
    messages, byte for byte, and review's reader reads exactly as many."""
    sim = tmp_path / "full.mcap"
    write_steps(sim, edge_system(), 3000, chunk_size=4096)
    data = sim.read_bytes()
    full = all_messages(sim)
    counts = []
    cuts = [*range(len(data) // 16, len(data) - 1000, len(data) // 16), len(data) - 60]
    for i, cut in enumerate(cuts):
        broken, fixed = tmp_path / f"cut{i}.mcap", tmp_path / f"fixed{i}.mcap"
        broken.write_bytes(data[:cut])
        rec = recover(broken, fixed)
        got = all_messages(fixed)
        for topic, msgs in got.items():
            assert msgs == full[topic][:len(msgs)], (cut, topic)
        assert rec.messages == sum(len(v) for v in got.values())
        assert rec.unverified == 0  # lz4 chunks: nothing unverified is kept
        assert review_read.read(broken).data.message_count == rec.messages
        counts.append(rec.messages)
    assert counts == sorted(counts) and counts[-1] > counts[0] > 0


def chunk_spans(path: Path) -> list[tuple[int, int, list[int]]]:
    """(chunk record offset, its length, start offsets of its message records within the
    uncompressed chunk data) for each chunk, from the file's own message indexes."""
    spans = []
    with open(path, "rb") as f:
        raw = f.read()
        f.seek(0)
        summary = make_reader(f).get_summary()
    for ci in summary.chunk_indexes:
        starts = []
        for cid, at in ci.message_index_offsets.items():
            n = struct.unpack_from("<I", raw, at + 9 + 2)[0]
            pairs = struct.unpack_from(f"<{n // 8}Q", raw, at + 9 + 6)
            starts += list(pairs[1::2])
        spans.append((ci.chunk_start_offset, ci.chunk_length, sorted(starts)))
    return spans


def test_a_torn_uncompressed_chunk_keeps_its_whole_messages(tmp_path):
    full = tmp_path / "full.mcap"
    write_steps(full, edge_system(), 2000, compression="none", chunk_size=16384)
    data = full.read_bytes()
    start, length, offs = chunk_spans(full)[-2]  # a full-size chunk, not the short last one
    # chunk record: 9 bytes of record header, 40 of chunk fields + compression (""), data
    data_at = start + 9 + 40
    cut = data_at + offs[len(offs) // 2] + 5  # five bytes into a message record
    broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    broken.write_bytes(data[:cut])
    rec = recover(broken, fixed)
    everything = all_messages(full)
    before = sum(len(c[2]) for c in chunk_spans(full)[:-2])
    # the torn chunk's whole message records: those before the one cut into (each record
    # ends where the next starts)
    whole = len(offs) // 2
    assert rec.unverified == whole
    assert rec.messages == before + whole
    got = all_messages(fixed)
    for topic, msgs in got.items():
        assert msgs == everything[topic][:len(msgs)]
    assert foxglove_problems(fixed, stride=10) == []


def test_recover_cli_says_what_it_kept(sim, tmp_path, capsys):
    broken, fixed = tmp_path / "b.mcap", tmp_path / "f.mcap"
    broken.write_bytes(sim.read_bytes()[: sim.stat().st_size // 2])
    assert main(["recover", str(broken), str(fixed)]) == 0
    out = capsys.readouterr().out
    assert main(["recover", str(broken), str(tmp_path / "g.mcap"), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert f"kept {rec['messages']} messages" in out and f"t = {rec['last_s']:.3f} s" in out
    assert not rec["complete"] and "needs" in rec["stopped"]
    assert 5 < rec["last_s"] < 20


def test_recover_works_on_any_mcap_file(tmp_path):
    """recover is a repair, not a testbench-log reader: another tool's file comes through."""
    other, fixed = tmp_path / "other.mcap", tmp_path / "fixed.mcap"
    foreign_mcap(other)
    broken = tmp_path / "cut.mcap"
    broken.write_bytes(other.read_bytes()[:-200])  # summary and footer gone
    rec = recover(broken, fixed)
    assert rec.messages == 50 and rec.per_topic == {"/pose": 50}
    assert all_messages(fixed) == all_messages(other)


@pytest.mark.parametrize("case,message", [
    ("text", "not an MCAP file"), ("empty", "empty file"), ("missing", "no such file"),
    ("same", "the target is the source"), ("nodir", "does not exist")])
def test_recover_bad_input_exits_2(sim, tmp_path, capsys, case, message):
    src, dst = sim, tmp_path / "out.mcap"
    if case == "text":
        src = tmp_path / "notes.txt"
        src.write_text("not a log")
    elif case == "empty":
        src = tmp_path / "empty.mcap"
        src.write_bytes(b"")
    elif case == "missing":
        src = tmp_path / "gone.mcap"
    elif case == "same":
        dst = sim
    else:
        dst = tmp_path / "no" / "such" / "dir.mcap"
    size = sim.stat().st_size
    assert main(["recover", str(src), str(dst)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert sim.stat().st_size == size  # the source is never touched


# ------------------------------------------------------------------ kill -9 of a real run
def test_kill_9_then_review_warns_and_recover_restores(fmu_path, tmp_path):
    fmu_path("Leg")
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "testbench.cli", "run",
                             "scenarios/leg_disturbance.toml", "--out", str(log), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.stat().st_size > 1_500_000:  # ~7 s of the 50 s run
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "review", str(log), "--json"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert "warning: the log is truncated" in r.stderr and not rep["complete"]
    assert rep["outcome"] == "unknown" and 5 < rep["duration_s"] < 50
    fixed = tmp_path / "fixed.mcap"
    rec = recover(log, fixed)
    assert not rec.complete and rec.messages == review_read.read(log).data.message_count
    assert foxglove_problems(fixed, stride=50) == []
    again = review.summarize(*review.load(fixed))
    assert again["complete"] and again["duration_s"] == rep["duration_s"]
    assert again["settle"] == rep["settle"] and again["disturbances"] == rep["disturbances"]
