"""The MCAP logger's bulk path writes the same log as the encoder it replaced.

The same run (tests/test_mcap_log.py's system: odd signal names, NaN/inf/-0/subnormal/max
values, disturbance events in the middle) is logged four ways: by ``G17Logger`` below, the
logger's encoder before the bulk path (``%.17g`` per step, kept here as the reference), per
message (``bulk=False``, what the live view sends), in bulk through ``on_step``, and in bulk
through ``on_block`` with blocks of uneven sizes that cut across chunk and time bounds.
The oracle is the reference file: every message's channel, sequence, log and publish time
must be equal, and its decoded JSON too, key for key and float for float to the bit
(``float.hex``, so -0.0 is not 0.0; a number's text differs: orjson writes the shortest
round-trip text, ``1.0`` where ``%.17g`` wrote ``1``, which JSON readers take as the same
number). The per-message and bulk files must be equal message for message, byte for byte
(the live view promises the file's bytes). Each file must read back through the mcap reader
with CRC checks, chunk indexes and statistics that agree with its messages.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import test_mcap_log
from test_mcap_log import DT_NS, ODD, SPECIAL
from testbench.component import FunctionComponent
from testbench.log.logread import read_log
from testbench.log.mcap_log import McapLogger, _number, _template
from testbench.observer import Event, Recorder, RunInfo, on_block
from testbench.system import System

N = 1500
# test_mcap_log's edge values at its steps 10-12 and again mid-run (inside a later chunk);
# here the plant's state ignores a non-finite torque, so the rest of the run stays finite
# and both the finite (fast) and the non-finite (slow) formatting are exercised
SPECIAL_AT = {**SPECIAL, **{k + 700: v for k, v in SPECIAL.items()}}


def make_system() -> System:
    state = {"theta": 0.0, "omega": 0.0, "k": 0}

    def plant(t: float, u: np.ndarray) -> list[float]:
        tau, d1 = (x if np.isfinite(x) else 0.0 for x in u)
        state["omega"] += 1e-3 * (tau + d1 - 0.3 * state["omega"])
        state["theta"] += 1e-3 * state["omega"]
        state["k"] += 1
        special = SPECIAL_AT.get(state["k"])
        if special is not None:
            return special
        return [state["theta"] + 0.1, state["theta"] / 3, state["omega"], np.sin(t) / 7]

    ctrl = FunctionComponent("controller", ["theta1", ODD], ["tau"],
                             lambda t, u: [-20.0 * u[0] - 0.1 * u[1]])
    leg = FunctionComponent("plant", ["tau", "d1"], ["theta1", "theta2", "omega1", "omega2"],
                            plant, y0=[0.1, 0.0, 0.0, 0.0])
    return System([ctrl, leg],
                  ["plant.theta1 -> controller.theta1", f"plant.theta2 -> controller.{ODD}",
                   "controller.tau -> plant.tau"], externals=["plant.d1"])


def run(system: System, observers, n: int = N) -> None:
    test_mcap_log.run(system, observers, n=n)


def exact(value):
    """Decoded JSON with every number as its float's exact bits (hex), null as None."""
    if isinstance(value, dict):
        return {k: exact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [exact(v) for v in value]
    if isinstance(value, float):
        return value.hex()
    return value


def decoded(body: bytes):
    return repr(exact(json.loads(body, parse_int=float)))


def messages(path: Path) -> list[tuple[str, int, int, int, str]]:
    """(topic, sequence, log time, publish time, decoded body) of every message, file order."""
    with open(path, "rb") as f:
        return [(ch.topic, m.sequence, m.log_time, m.publish_time, decoded(m.data))
                for _, ch, m in make_reader(f, validate_crcs=True).iter_messages(
                    log_time_order=False)]


def summary(path: Path):
    with open(path, "rb") as f:
        return make_reader(f, validate_crcs=True).get_summary()


def check_valid(path: Path) -> None:
    """Indexes and statistics agree with the messages (what an indexed reader relies on)."""
    s = summary(path)
    msgs = messages(path)
    assert s.statistics.message_count == len(msgs)
    per_topic: dict[str, int] = {}
    for topic, *_ in msgs:
        per_topic[topic] = per_topic.get(topic, 0) + 1
    assert {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()
            if n} == per_topic
    with open(path, "rb") as f:  # the indexed (seeking) read: chunk and message indexes
        indexed = [(ch.topic, m.log_time, decoded(m.data))
                   for _, ch, m in make_reader(f, validate_crcs=True).iter_messages()]
    assert sorted(indexed) == sorted((t, lt, d) for t, _, lt, _, d in msgs)
    for ci in s.chunk_indexes:
        assert ci.message_start_time <= ci.message_end_time


class G17Logger(McapLogger):
    """The logger's per-step encoder as it was before the bulk path (2026-12-21): one
    ``%.17g`` template per step, ``null`` through ``_number`` when a value is not finite."""

    def __init__(self, path, **kw):
        super().__init__(path, bulk=False, **kw)

    def on_start(self, system, info, bus):
        parts = [(c.inputs, c.outputs) for c in system.components]
        self._g17 = "\0".join(_template(i, o, "%.17g") for i, o in parts)
        self._s = "\0".join(_template(i, o, "%s") for i, o in parts)
        super().on_start(system, info, bus)

    def on_step(self, k, t_ns, bus):
        vals = bus[self._gather].tolist()
        if math.isfinite(sum(vals)):
            text = self._g17 % tuple(vals)
        else:
            text = self._s % tuple(map(_number, vals))
        self._w.add_messages(t_ns, k + 1, self._channels, text.encode().split(b"\0"))
        self._t_last = t_ns


def raw(path: Path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [(ch.topic, m.sequence, m.log_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bulk")
    ref, fast = tmp / "g17.mcap", tmp / "bulk.mcap"
    rec = Recorder()
    run(make_system(), [rec, G17Logger(ref)], n=N)
    run(make_system(), [McapLogger(fast)], n=N)
    return ref, fast, rec


def test_per_message_and_bulk_write_the_same_bytes(both, tmp_path):
    _, fast, _ = both
    per = tmp_path / "per_message.mcap"
    run(make_system(), [McapLogger(per, bulk=False)], n=N)
    assert raw(per) == raw(fast)
    assert any(b"null" in m[3] for m in raw(fast))  # the non-finite steps went through too


def test_bulk_writes_the_same_messages_as_per_message(both):
    ref, fast, _ = both
    a, b = messages(ref), messages(fast)
    assert len(a) == len(b) == 2 * (N + 1) + 3
    assert sorted(a) == sorted(b)  # channel, sequence, log/publish time, decoded body
    # and in the same order within each topic, as a streaming reader meets them
    for topic in {m[0] for m in a}:
        assert [m for m in a if m[0] == topic] == [m for m in b if m[0] == topic]


def test_bulk_file_is_a_valid_indexed_mcap(both):
    ref, fast, _ = both
    for path in (ref, fast):
        check_valid(path)
    sa, sb = summary(ref), summary(fast)
    assert [(c.topic, c.message_encoding, sa.schemas[c.schema_id].data)
            for c in sa.channels.values()] == [
        (c.topic, c.message_encoding, sb.schemas[c.schema_id].data) for c in sb.channels.values()]
    # chunks close after the step that reaches the size or the time bound, as before: the
    # bulk text is shorter, so a chunk holds a few more steps, never more bytes (a hard kill
    # loses at most one open chunk: tests/test_mcap_log.py)
    assert len(sb.chunk_indexes) > 3
    step_bytes: dict[int, int] = {}  # a step's records: 31 bytes of header + body each
    with open(fast, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic != "/events":
                step_bytes[m.sequence] = step_bytes.get(m.sequence, 0) + 31 + len(m.data)
    assert all(c.uncompressed_size < 32 * 1024 + max(step_bytes.values())
               for c in sb.chunk_indexes)
    assert all(c.message_end_time - c.message_start_time <= 250_000_000
               for c in sb.chunk_indexes)


def test_bulk_decodes_to_the_bus(both):
    """Decoded content against the Recorder's copy of the bus (the test_mcap_log oracle)."""
    _, fast, rec = both
    system = make_system()
    log = read_log(fast)
    truth = rec.data[: N + 1].copy()
    truth[~np.isfinite(truth)] = np.nan  # written as null, read back as NaN
    assert np.isfinite(truth).sum() > 0.9 * truth.size
    for name in ("plant.theta1", "plant.omega2", "controller.tau"):
        np.testing.assert_array_equal(log[name], truth[:, system.slot[name]])
    # SPECIAL[10] is the plant's 10th step: sequence number 10; its NaN is JSON null
    with open(fast, "rb") as f:
        body = next(json.loads(m.data) for _, ch, m in make_reader(f).iter_messages()
                    if ch.topic == "/plant" and m.sequence == 10)
    assert SPECIAL[10][0] != SPECIAL[10][0] and body["outputs"]["theta1"] is None


def run_blocks(system, observers, sizes, n: int = N) -> None:
    """The run of test_mcap_log.run, handed to observers in blocks of ``sizes`` (cycled)."""
    bus = system.new_bus()
    for c in system.components:
        bus[system.out_idx[c.name]] = c.start(0)
    info = RunInfo("scenarios/unit.toml", DT_NS, n * DT_NS, {"git": "abc123", "plant": "fmu"},
                   (("unit.toml", b'name = "unit"\n'), ("notes.txt", b"hello")))
    for o in observers:
        o.on_start(system, info, bus)
    rows, ts, k0, i = [], [], 0, 0

    def hand_over():
        nonlocal rows, ts, k0
        if rows:
            for o in observers:
                on_block(o, k0, np.array(ts, dtype=np.int64), np.array(rows))
        k0 += len(rows)
        rows, ts = [], []

    for k in range(n):
        t_ns = k * DT_NS
        bus[system.external_idx] = 0.5 if 100 <= k < 150 else 0.0
        if k in (100, 150):
            hand_over()  # events go after the steps before them
            for o in observers:
                o.on_event(Event(t_ns, "disturbance_start" if k == 100 else "disturbance_end",
                                 "d1", "pulse", {"amplitude": 0.5, "nan": float("nan")}))
        for c in system.components:
            bus[system.out_idx[c.name]] = c.step(t_ns, DT_NS, bus[system.in_idx[c.name]])
        rows.append(bus.copy())
        ts.append((k + 1) * DT_NS)
        if len(rows) >= sizes[i % len(sizes)]:
            hand_over()
            i += 1
    hand_over()
    for o in observers:
        o.on_stop({"outcome": "passed", "max_deviation": 0.25, "criteria": [1, 2]})


@pytest.mark.parametrize("sizes,max_chunk_ns", [((1, 7, 333, 1000),
                                                  250_000_000), ((5000,), 50_000_000)])
def test_on_block_writes_the_same_log(both, tmp_path, sizes, max_chunk_ns):
    ref, _, _ = both
    if max_chunk_ns != 250_000_000:  # the time bound: compare with a per-message run of it
        ref = tmp_path / "ref.mcap"
        run(make_system(), [G17Logger(ref, max_chunk_ns=max_chunk_ns)], n=N)
    path = tmp_path / "blocks.mcap"
    rec = Recorder()
    run_blocks(make_system(), [rec, McapLogger(path, max_chunk_ns=max_chunk_ns)], sizes)
    assert sorted(messages(path)) == sorted(messages(ref))
    check_valid(path)
    # the same chunks as the bulk path's on_step gives (same steps, same bytes)
    same = tmp_path / "steps.mcap"
    run(make_system(), [McapLogger(same, max_chunk_ns=max_chunk_ns)], n=N)
    assert [(c.message_start_time, c.uncompressed_size) for c in summary(path).chunk_indexes] \
        == [(c.message_start_time, c.uncompressed_size) for c in summary(same).chunk_indexes]
    spans = [c.message_end_time - c.message_start_time for c in summary(path).chunk_indexes]
    assert max(spans) <= max_chunk_ns
    # Recorder.on_block kept the same samples as on_step would have
    assert len(rec.t) == N + 1
    np.testing.assert_array_equal(rec.t_ns[: N + 1], np.arange(N + 1) * DT_NS)


def test_default_on_block_falls_back_to_on_step(tmp_path):
    """An observer without on_block gets one on_step per row, k and t as given."""
    seen = []

    class Steps:
        def on_step(self, k, t_ns, bus):
            seen.append((k, t_ns, bus.tolist()))

    rows = np.arange(6.0).reshape(3, 2)
    on_block(Steps(), 4, np.array([5, 6, 8]) * DT_NS, rows)
    assert seen == [(4, 5 * DT_NS, [0.0, 1.0]), (5, 6 * DT_NS, [2.0, 3.0]),
                    (6, 8 * DT_NS, [4.0, 5.0])]


def test_mcap_cli_validates_the_bulk_file(both):
    """The mcap command-line tool (Foxglove's, a Go binary; not on PyPI), when installed."""
    exe = shutil.which("mcap")
    if exe is None:
        pytest.skip("the mcap CLI is not installed (it is not on PyPI; the reader checks above)")
    _, fast, _ = both
    for cmd in (["doctor"], ["info"]):
        out = subprocess.run([exe, *cmd, str(fast)], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr
