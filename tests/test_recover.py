"""``testbench recover`` and ``review`` on broken logs, and the Foxglove check of every log.

Oracles: the full (finished) log, read through ``mcap.reader.make_reader`` with CRC checks,
whose messages a recovered prefix must reproduce byte for byte; the logger's own message
indexes (record offsets) for what a cut at a given byte leaves whole; jsonschema's Draft 7
meta-schema for the schemas. The kill -9 test kills a real ``testbench run`` subprocess.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from testbench.log import review, review_read
from testbench.cli import main
from testbench.log.recover import recover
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


# ------------------------------------------------------------------ damage, not only a tear
def chunk_records(path: Path) -> list[tuple[int, int, int]]:
    """(offset, end, messages) of every chunk record, from the intact file's summary (chunk
    index) and message indexes: the oracle for what a damaged byte range takes with it."""
    return [(start, start + length, len(offs)) for start, length, offs in chunk_spans(path)]


def _damage(data: bytearray, case: str, chunks: list[tuple[int, int, int]]) -> tuple[
        bytearray, list[tuple[int, int]]]:
    """The damaged bytes and the byte ranges that were damaged (or cut)."""
    if case == "flip_in_first_chunk":
        at = chunks[0][0] + 9 + 40 + 3 + 100  # inside its lz4 data
        data[at] ^= 0xFF
        return data, [(at, at + 1)]
    if case == "zero_20kB_in_the_middle":
        at = len(data) // 2
        data[at:at + 20_000] = bytes(20_000)
        return data, [(at, at + 20_000)]
    if case == "chunk_length_field":
        start = chunks[len(chunks) // 3][0]
        data[start + 1:start + 9] = (123456789).to_bytes(8, "little")  # a length that lies
        return data, [(start, start + 9)]
    if case == "flip_then_cut":  # no summary to help: the walk resynchronises by itself
        at = chunks[2][0] + 9 + 40 + 3 + 50
        data[at] ^= 0x55
        cut = chunks[-5][0] + 100
        return data[:cut], [(at, at + 1), (cut, len(data))]
    if case == "channel_records_zeroed":  # the data section lost its channels: the summary
        start, end = chunks[0][0] - 400, chunks[0][0]   # has them
        data[start:end] = bytes(end - start)
        return data, [(start, end)]
    raise AssertionError(case)


DAMAGE = ["flip_in_first_chunk", "zero_20kB_in_the_middle", "chunk_length_field",
          "flip_then_cut", "channel_records_zeroed"]


@pytest.mark.parametrize("case", DAMAGE)
def test_recover_skips_damage_and_keeps_everything_else(tmp_path, case):
    """A damaged chunk costs its own messages only: recover keeps every message of every
    chunk the damage does not touch (byte for byte, in order), says per channel what it
    lost and when, and review's reader reads the damaged file as recover does."""
    full = tmp_path / "full.mcap"
    write_steps(full, edge_system(), 3000, chunk_size=4096)
    chunks = chunk_records(full)
    data, hit = _damage(bytearray(full.read_bytes()), case, chunks)
    broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    broken.write_bytes(bytes(data))
    rec = recover(broken, fixed)
    everything, got = all_messages(full), all_messages(fixed)
    # oracle: the messages of the chunks that overlap a damaged (or cut) range
    lost_bound = sum(n for a, b, n in chunks if any(a < y and x < b for x, y in hit))
    kept_bound = sum(len(v) for v in everything.values()) - lost_bound
    assert rec.messages >= kept_bound, (rec.stopped, rec.damaged)
    assert rec.damaged, "the damage must be reported"
    missing = {}
    for topic, msgs in everything.items():
        mine = got.get(topic, [])
        it = iter(msgs)
        assert all(m in it for m in mine), topic  # a subsequence of the original, in order
        have = set(mine)
        missing[topic] = [m[0] for m in msgs if m not in have]
    # every lost message lies inside a reported span of its channel
    for topic, times in missing.items():
        spans = [g["lost"][topic] for g in rec.damaged if topic in g["lost"]]
        for t in times:
            if case == "flip_then_cut" and t > (rec.last_ns or 0):
                continue  # after the tear: the stopped reason says so
            assert any((x["from_s"] is None or x["from_s"] <= t * 1e-9 + 1e-12) and
                       (x["to_s"] is None or t * 1e-9 <= x["to_s"] + 1e-12) for x in spans), \
                (topic, t, spans)
        exact = [x for x in spans if x["exact"]]
        if exact and len(exact) == len(spans) and case != "flip_then_cut":
            assert sum(x["messages"] for x in exact) == len(times), topic
    if rec.lost is not None:  # the summary survived: per-topic totals against it
        assert rec.lost == {t: len(v) for t, v in missing.items() if v}
    assert foxglove_problems(fixed, stride=25) == []
    log = review_read.read(broken)
    assert log.data.message_count == rec.messages and log.damaged
    report = review.summarize(*review.load(broken))
    assert any("the log is damaged" in w for w in report["warnings"])
    assert not any("decrease" in w for w in report["warnings"])


def test_a_flipped_byte_in_the_first_chunk_of_a_real_run(sim, tmp_path, capsys):
    """The issue's case: one byte of the first chunk of a real run's log. Recover keeps
    all but that chunk (the real reader's count of the intact file, minus the chunk's
    messages from its message indexes) and says so, in text and in --json."""
    data = bytearray(sim.read_bytes())
    chunks = chunk_records(sim)
    data[chunks[0][0] + 9 + 40 + 3 + 200] ^= 0x01
    broken = tmp_path / "flip.mcap"
    broken.write_bytes(bytes(data))
    total = sum(len(v) for v in all_messages(sim).values())
    assert main(["recover", str(broken), str(tmp_path / "a.mcap"), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["messages"] == total - chunks[0][2]
    assert rec["complete"] and not rec["intact"] and len(rec["damaged"]) == 1
    lost = rec["damaged"][0]["lost"]
    assert sum(x["messages"] for x in lost.values()) == chunks[0][2]
    assert all(x["exact"] and x["from_s"] == 0.0 for x in lost.values())
    assert main(["recover", str(broken), str(tmp_path / "b.mcap")]) == 0
    out = capsys.readouterr().out
    assert "damaged: bytes" in out and "fails its size or CRC check" in out
    code, rep, err = review_json(capsys, str(broken))
    assert code == 0 and "the log is damaged" in err and rep["damaged"]


def review_json(capsys, *argv: str):
    code = main(["review", *argv, "--json"])
    cap = capsys.readouterr()
    return code, json.loads(cap.out), cap.err


# ------------------------------------------------------------------ the footer, the order
def test_a_file_missing_its_last_magic_byte_is_not_complete(sim, tmp_path):
    broken = tmp_path / "short.mcap"
    broken.write_bytes(sim.read_bytes()[:-1])
    rec = recover(broken, tmp_path / "fixed.mcap")
    assert not rec.complete and "magic" in rec.stopped
    assert all_messages(tmp_path / "fixed.mcap") == all_messages(sim)
    assert not review_read.read(broken).data.complete


def test_a_recovered_log_reviews_without_an_order_warning(sim, tmp_path):
    """mcap's Writer puts channel records inside its first chunk, so that chunk takes the
    record-by-record path and the others the fast one: the pieces must join in file order
    (they used to be joined fast-first, which read as 'log times decrease')."""
    for cut in (None, sim.stat().st_size // 3):
        src = sim
        if cut:
            src = tmp_path / "cut.mcap"
            src.write_bytes(sim.read_bytes()[:cut])
        fixed = tmp_path / f"fixed{cut}.mcap"
        recover(src, fixed)
        log = review_read.read(fixed)
        assert log.unordered == []
        t = log.data.channels["plant"].t_ns
        assert (np.diff(t) > 0).all()


# ------------------------------------------------------------------ targets it cannot write
@pytest.mark.parametrize("target", ["/proc/x.mcap", "DIR", "/dev/full", "LONG"])
def test_recover_to_an_unwritable_target_is_bad_input(sim, tmp_path, target):
    if target == "DIR":
        target = str(tmp_path)
    elif target == "LONG":
        target = str(tmp_path / ("x" * 300 + ".mcap"))
    elif not Path(target).parent.exists():
        pytest.skip(f"{target}: no such directory on this system")
    for json_flag in ([], ["--json"]):
        r = subprocess.run([sys.executable, "-m", "testbench.cli", "recover", str(sim), target,
                            *json_flag], cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and "cannot write" in r.stderr + r.stdout
        if json_flag:
            out = json.loads(r.stdout)
            assert out["exit_code"] == 2 and out["outcome"] == "bad_input"
    if target == "/dev/full":
        assert Path("/dev/full").exists() and not Path("/dev/full").is_file()


# ------------------------------------------------------------------ kill -9 of a HIL run
def test_kill_9_of_a_hil_run_loses_at_most_the_open_chunk(fmu_path, tmp_path):
    """A HIL run against ``testbench emulate --pty``, killed with SIGKILL mid-chunk: the
    emulator counted every command the host sent (one per executed step), the recovered
    log has one plant message per logged step (plus t0). What is lost is the chunk that
    was open (testbench.log.mcap_log: at most DEFAULT_CHUNK_SIZE bytes of records, or
    DEFAULT_MAX_CHUNK_NS of log time, whichever closes it first) and whatever the log
    writer thread (realtime.QueuedObserver) had not taken yet; the test allows two
    chunks' worth of steps for both. Measured here: 20-63 steps of a ~200-step chunk."""
    from testbench.log.mcap_log import DEFAULT_CHUNK_SIZE, DEFAULT_MAX_CHUNK_NS

    from tests.hil_compare import CLI, SCEN, Emulator

    fmu_path("Leg")
    hil = tmp_path / "leg.toml"
    text = (ROOT / "hil/leg.toml").read_text()
    for a, b in (("overrun_limit = 10", "overrun_limit = 100000"),  # as tests/test_hil_run
                 ("host_watchdog_ms = 10", "host_watchdog_ms = 200"),
                 ("board_watchdog_ms = 20", "board_watchdog_ms = 300")):
        text = text.replace(a, b)
    hil.write_text(text)
    log, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    emu = Emulator()
    try:
        proc = subprocess.Popen([*CLI, "run", SCEN, "--plant", f"serial:{emu.port}", "--hil",
                                 str(hil), "--out", str(log), "--quiet", "--set",
                                 "run.stop_time=120"], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.stat().st_size > 300_000:  # ~2000 steps written
                break
            time.sleep(0.01)
        time.sleep(0.1)  # into the next chunk
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        events = emu.stop()
    assert proc.returncode == -signal.SIGKILL
    commands = [e for e in events if e["event"] == "summary"][-1]["commands"]
    rec = recover(log, fixed)
    assert not rec.complete and not rec.damaged
    steps = rec.per_topic["/plant"] - 1  # the t0 sample is not a step
    lost = commands - steps
    # the chunk bound in steps: the record bytes of one step of this log, measured on it
    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
    per_step = sum(ci.uncompressed_size for ci in summary.chunk_indexes) / steps
    chunk_steps = min(math.ceil(DEFAULT_CHUNK_SIZE / per_step), DEFAULT_MAX_CHUNK_NS // 1_000_000)
    print(f"HIL kill -9: {commands} commands, {steps} steps logged, {lost} lost "
          f"(one chunk = {chunk_steps} steps)")
    assert 0 <= lost <= 2 * chunk_steps + 1
    assert foxglove_problems(fixed, stride=50) == []
    rep = review.summarize(*review.load(log))
    assert not rep["complete"] and rep["samples"] == steps + 1
