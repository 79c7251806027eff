"""The MCAP logger, read back through the real mcap reader.

The oracle for every value is the bus itself: an in-memory ``Recorder`` watches the same run,
and floats must come back bit for bit (``%.17g`` round-trips float64), NaN and inf as JSON
null. The run loop here is a hand-written Gauss-Seidel loop; the real one lives elsewhere.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from testbench.component import FunctionComponent
from testbench.log.logread import read_log
from testbench.log.mcap_log import DEFAULT_MAX_CHUNK_NS, McapLogger
from testbench.observer import Event, Recorder, RunInfo
from testbench.system import System

DT_NS = 1_000_000
N = 400
ODD = "x%d\"q\\"  # a signal name that must be escaped in JSON and in the '%' template
SPECIAL = {  # step -> values the plant emits then: edge cases of float text
    10: [math.nan, 0.5, 1.0, 2.0],
    11: [0.1, math.inf, -math.inf, 2.0],
    12: [-0.0, 5e-324, 1.7976931348623157e308, -2.2250738585072014e-308],
}
SCENARIO = b'name = "unit"\n[plant]\nurl = "fmu:leg.fmu"\n'


def make_system() -> System:
    state = {"theta": 0.0, "omega": 0.0, "k": 0}

    def plant(t: float, u: np.ndarray) -> list[float]:
        tau, d1 = u
        state["omega"] += 1e-3 * (tau + d1 - 0.3 * state["omega"])
        state["theta"] += 1e-3 * state["omega"]
        state["k"] += 1
        special = SPECIAL.get(state["k"])
        if special is not None:
            return special
        return [state["theta"], state["theta"] / 3, state["omega"], math.sin(t) / 7]

    ctrl = FunctionComponent("controller", ["theta1", ODD], ["tau"],
                             lambda t, u: [-20.0 * u[0] - 0.1 * u[1]])
    leg = FunctionComponent("plant", ["tau", "d1"], ["theta1", "theta2", "omega1", "omega2"],
                            plant, y0=[0.1, 0.0, 0.0, 0.0])
    return System([ctrl, leg],
                  ["plant.theta1 -> controller.theta1", f"plant.theta2 -> controller.{ODD}",
                   "controller.tau -> plant.tau"], externals=["plant.d1"])


def run(system: System, observers, n: int = N, finish: bool = True) -> None:
    """A Gauss-Seidel loop in component order, with a disturbance pulse on plant.d1."""
    bus = system.new_bus()
    for c in system.components:
        bus[system.out_idx[c.name]] = c.start(0)
    info = RunInfo("scenarios/unit.toml", DT_NS, n * DT_NS, {"git": "abc123", "plant": "fmu"},
                   (("unit.toml", SCENARIO), ("notes.txt", b"hello")))
    for o in observers:
        o.on_start(system, info, bus)
    for k in range(n):
        t_ns = k * DT_NS
        bus[system.external_idx] = 0.5 if 100 <= k < 150 else 0.0
        if k in (100, 150):
            for o in observers:
                o.on_event(Event(t_ns, "disturbance_start" if k == 100 else "disturbance_end",
                                 "d1", "pulse", {"amplitude": 0.5, "nan": math.nan}))
        for c in system.components:
            bus[system.out_idx[c.name]] = c.step(t_ns, DT_NS, bus[system.in_idx[c.name]])
        for o in observers:
            o.on_step(k, (k + 1) * DT_NS, bus)
    if finish:
        for o in observers:
            o.on_stop({"outcome": "passed", "max_deviation": 0.25, "criteria": [1, 2]})


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    system = make_system()
    rec = Recorder()
    path = tmp_path_factory.mktemp("log") / "deep" / "dir" / "run.mcap"  # parents created
    run(system, [rec, McapLogger(path)])
    return system, rec, path


def messages(path: Path):
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages())


def test_one_message_per_step_per_component_at_k_dt(logged):
    system, rec, path = logged
    msgs = messages(path)
    for c in system.components:
        mine = [m for _, ch, m in msgs if ch.topic == f"/{c.name}"]
        assert len(mine) == N + 1
        times = [m.log_time for m in mine]
        assert times == [k * DT_NS for k in range(N + 1)]  # strictly increasing, k * dt
        assert all(m.publish_time == m.log_time for m in mine)
        assert [m.sequence for m in mine] == list(range(N + 1))
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == len(msgs) == 2 * (N + 1) + 3  # 2 disturbance edges, run_end


def test_values_round_trip_bit_for_bit_and_nonfinite_is_null(logged):
    system, rec, path = logged
    by_topic = {}
    for _, ch, m in messages(path):
        by_topic.setdefault(ch.topic, []).append(json.loads(m.data, parse_int=float))
    seen_null = 0
    for c in system.components:
        for part, names, idx in (("inputs", c.inputs, system.in_idx[c.name]),
                                 ("outputs", c.outputs, system.out_idx[c.name])):
            for j, name in enumerate(names):
                logged_vals = [o[part][name] for o in by_topic[f"/{c.name}"]]
                truth = rec.data[: N + 1, idx[j]]
                for got, want in zip(logged_vals, truth):
                    if math.isfinite(want):
                        assert got is not None
                        assert np.float64(got).tobytes() == want.tobytes()  # -0.0 too
                    else:
                        assert got is None
                        seen_null += 1
    assert seen_null >= 4  # the oracle has NaN and +-inf in it, so the slow path ran


def test_schemas_are_json_schema_and_every_message_validates(logged):
    # jsonschema arrives with FMPy (FMPy -> nbformat -> jsonschema), not as a direct dependency
    Draft7Validator = pytest.importorskip("jsonschema").Draft7Validator
    _, _, path = logged
    validators = {}
    for schema, channel, m in messages(path):
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        if channel.topic not in validators:
            doc = json.loads(schema.data)
            Draft7Validator.check_schema(doc)
            validators[channel.topic] = Draft7Validator(doc)
        validators[channel.topic].validate(json.loads(m.data))
    assert set(validators) == {"/controller", "/plant", "/events"}
    plant = validators["/plant"].schema["properties"]
    assert list(plant["outputs"]["properties"]) == ["theta1", "theta2", "omega1", "omega2"]
    assert plant["inputs"]["properties"]["tau"]["type"] == ["number", "null"]
    assert ODD in validators["/controller"].schema["properties"]["inputs"]["properties"]


def test_events_metadata_and_attachments(logged):
    _, _, path = logged
    events = [json.loads(m.data) for _, ch, m in messages(path) if ch.topic == "/events"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["disturbance_start", "disturbance_end", "run_end"]
    assert events[0]["t_ns"] == 100 * DT_NS and events[0]["data"]["nan"] is None
    assert events[-1]["data"]["max_deviation"] == 0.25
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    assert meta["run"]["git"] == "abc123"
    assert meta["run"]["dt_ns"] == str(DT_NS) and meta["run"]["stop_ns"] == str(N * DT_NS)
    assert meta["run"]["scenario"] == "scenarios/unit.toml"
    assert meta["result"] == {"outcome": "passed", "max_deviation": "0.25",
                              "criteria": "[1,2]"}
    assert attachments["unit.toml"].data == SCENARIO
    assert attachments["unit.toml"].media_type == "application/toml"
    assert attachments["notes.txt"].media_type == "text/plain"


def test_crcs_and_summary_check_out(logged):
    _, _, path = logged
    # the non-seeking reader checks every chunk CRC and the data-section CRC
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(io.BufferedReader(_Unseekable(f)),
                                       validate_crcs=True).iter_messages())
    assert n == 2 * (N + 1) + 3
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.chunk_indexes) >= 1
    assert {c.topic for c in summary.channels.values()} == {"/events", "/controller", "/plant"}


def test_read_log_matches_the_recorder(logged):
    system, rec, path = logged
    log = read_log(path)
    assert log.complete and log.message_count == 2 * (N + 1) + 3
    truth = np.where(np.isinf(rec.data[: N + 1]), np.nan, rec.data[: N + 1])  # inf -> null
    for name in ("plant.theta1", "plant.omega2", "controller.tau"):
        np.testing.assert_array_equal(log[name], truth[:, system.slot[name]])
    plant = log.channels["plant"]
    np.testing.assert_array_equal(plant.t_ns, np.arange(N + 1) * DT_NS)
    np.testing.assert_array_equal(plant.inputs["d1"], truth[:, system.slot["plant.d1"]])
    assert [e.kind for e in log.events][-1] == "run_end"
    assert log.metadata["run"]["plant"] == "fmu"
    assert set(log.attachments) == {"unit.toml", "notes.txt"}


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_every_compression_reads_back(tmp_path, compression):
    system = make_system()
    run(system, [McapLogger(tmp_path / "r.mcap", compression=compression)], n=50)
    with open(tmp_path / "r.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert {c.compression for c in chunks} == {"" if compression == "none" else compression}
    assert read_log(tmp_path / "r.mcap").message_count == 2 * 51 + 1


def test_chunks_also_close_on_time(tmp_path):
    """A small, slow system would take seconds to fill a chunk: the time bound closes it."""
    path = tmp_path / "slow.mcap"
    run(make_system(), [McapLogger(path, chunk_size=10**9, max_chunk_ns=50_000_000)], n=400)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 400 // 50
    assert all(c.message_end_time - c.message_start_time <= 50_000_000 for c in chunks)


def test_on_stop_twice_and_a_broken_file_never_raise(tmp_path, caplog):
    system = make_system()
    log = McapLogger(tmp_path / "r.mcap")
    run(system, [log], n=20)
    log.on_stop({"again": True})  # harmless
    assert read_log(tmp_path / "r.mcap").metadata["result"]["outcome"] == "passed"

    broken = McapLogger(tmp_path / "b.mcap")
    run(make_system(), [broken], n=20, finish=False)
    broken._w._f.close()  # the disk went away under the logger
    broken.on_stop({"outcome": "fault"})
    assert "MCAP log" in caplog.text  # logged as an error


def test_a_run_that_fails_before_start_still_gets_a_log(tmp_path):
    log = McapLogger(tmp_path / "early.mcap")
    log.on_event(Event(0, "fault", "plant", "FMU would not instantiate"))
    log.on_stop({"outcome": "fault"})
    data = read_log(tmp_path / "early.mcap")
    assert [e.kind for e in data.events] == ["fault", "run_end"]
    assert data.metadata == {"result": {"outcome": "fault"}} and data.channels == {}


class _Unseekable(io.RawIOBase):
    """A pipe-like view of a file: make_reader then has to read it front to back."""

    def __init__(self, f):
        self._f = f

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, b) -> int:
        data = self._f.read(len(b))
        b[: len(data)] = data
        return len(data)


def surviving(path: Path) -> tuple[int, str]:
    """Messages a streaming reader gets out of an unfinished file, and why it stopped."""
    n, why = 0, ""
    with open(path, "rb") as f:
        try:
            for _ in make_reader(io.BufferedReader(_Unseekable(f)),
                                 validate_crcs=True).iter_messages(log_time_order=False):
                n += 1
        except Exception as exc:  # the cut-off tail: EndOfFile, or a torn chunk
            why = type(exc).__name__
    return n, why


def test_file_copied_before_finish_keeps_every_complete_chunk(tmp_path):
    path = tmp_path / "r.mcap"
    log = McapLogger(path, chunk_size=8 * 1024)
    run(make_system(), [log], n=1000, finish=False)
    shutil.copy(path, tmp_path / "killed.mcap")  # what a SIGKILL leaves on disk
    written = sum(len(e) // 2 for e in log._w._index.values())  # still in the open chunk
    log.on_stop({})
    n, why = surviving(tmp_path / "killed.mcap")
    total = 2 * 1001 + 2
    assert why == "EndOfFile"  # the reader stops cleanly where the flushed data ends
    assert n == total - written  # everything but the open chunk survived
    data = read_log(tmp_path / "killed.mcap")
    assert not data.complete and data.message_count == n
    assert data.metadata["run"]["git"] == "abc123" and "unit.toml" in data.attachments
    print(f"\ncopy before finish: {n} of {total} messages survive, {written} lost")


def test_hard_kill_loses_well_under_a_second(tmp_path):
    """os._exit in a child: no on_stop, no finally, no buffer flush."""
    path = tmp_path / "killed.mcap"
    steps = 3000  # 3 s at 1 kHz
    code = textwrap.dedent(f"""
        import os, sys
        sys.path[:0] = [{str(Path(__file__).parent)!r}, {os.getcwd()!r}]
        from test_mcap_log import make_system, run
        from testbench.log.mcap_log import DEFAULT_MAX_CHUNK_NS, McapLogger
        run(make_system(), [McapLogger({str(path)!r})], n={steps}, finish=False)
        os._exit(0)
    """)
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)
    n, why = surviving(path)
    per_channel = (n - 2) // 2  # the two disturbance edges are in there too
    lost_ms = (steps + 1 - per_channel) * DT_NS / 1e6
    print(f"\nhard kill after {steps} steps: {n} messages survive, {lost_ms:.0f} ms of data lost")
    assert why == "EndOfFile"
    # at most one open chunk: 32 KiB (~130 steps of this system) or 250 ms, whichever first
    assert lost_ms <= DEFAULT_MAX_CHUNK_NS / 1e6 + 1
    data = read_log(path)
    assert not data.complete and len(data.channels["plant"].t_ns) == per_channel
