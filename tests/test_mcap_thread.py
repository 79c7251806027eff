"""The MCAP logger's writer thread (testbench/log/mcap_thread.py) on the compiled loop's blocks.

Oracles: the same logger without the thread (``thread=False``, every block encoded in the
run's thread, what every compiled run did before) writes the file the thread must write, byte
for byte (issue 17 §2: the fast path's log is the same MCAP); the fault path of the brief (a
write that fails is the run's fault, exit 3, never a traceback or a hang; SIGINT is exit 130
with a finished log holding every step the run counts). Write failures are real ones: the
process's file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored, so write(2) fails with EFBIG),
which a disk that fills up also gives as an OSError from the same write.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import test_mcap_block
from testbench import native_build
from testbench.log.logread import read_log
from testbench.log.mcap_log import McapLogger
from testbench.log.mcap_thread import IN_FLIGHT
from testbench.log.mcap_writer import _encode
from testbench.observer import Recorder, RunInfo, on_block
from testbench.rig import assemble
from testbench.runner import run
from testbench.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DT_NS = 1_000_000

pytestmark = pytest.mark.skipif(native_build.library() is None,
                                reason="the compiled loop could not be built (gcc missing?)")


def leg_log(out: Path, engine: str = "native", thread: bool = True,
            sets: tuple[str, ...] = ("run.stop_time=20",), name: str = "leg_disturbance"):
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml", [*sets, f"run.engine={engine}"])
    asm = assemble(sc)
    return run(asm.algorithm, sc.run.n_steps, asm.info, [McapLogger(out, thread=thread)],
               asm.externals, asm.edges, asm.evaluate)


def writer_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("mcap ")]


# ------------------------------------------------------------------ the same bytes
@pytest.mark.parametrize("name", ["leg_disturbance", "leg_mu_disturbance"])
def test_the_thread_writes_the_same_file_byte_for_byte(fmu_path, tmp_path, name):
    """20 s of the leg (the 0.2 N.m pulse's two edges among the blocks, ~310 chunks): the
    thread's file and the run-thread file are one file; the Python path's (on_step) has the
    same messages in the same chunks (its run metadata says engine "python")."""
    fmu_path("Leg")
    files = {}
    for engine, thread in (("native", True), ("native", False), ("python", True)):
        out = tmp_path / f"{engine}_{thread}.mcap"
        res = leg_log(out, engine, thread, name=name)
        assert res.fault is None and res.steps == 20_000
        files[engine, thread] = out.read_bytes()
    assert files["native", True] == files["native", False]
    thread, python = tmp_path / "native_True.mcap", tmp_path / "python_True.mcap"
    assert test_mcap_block.raw(thread) == test_mcap_block.raw(python)
    assert [(c.message_start_time, c.uncompressed_size) for c in
            test_mcap_block.summary(thread).chunk_indexes] == [
        (c.message_start_time, c.uncompressed_size) for c in
        test_mcap_block.summary(python).chunk_indexes]
    assert writer_threads() == []  # every writer thread ended with its run
    path = thread
    with open(path, "rb") as f:  # CRCs checked, summary and indexes agree with the messages
        reader = make_reader(f, validate_crcs=True)
        counts: dict[str, int] = {}
        for _, ch, _ in reader.iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
        stats = reader.get_summary().statistics
    assert counts["/plant"] == counts["/controller"] == counts["/encoder"] == 20_001
    assert stats.message_count == sum(counts.values())
    log = read_log(path)
    assert log.complete and [e.kind for e in log.events].count("disturbance_start") == 1


@pytest.mark.parametrize("sizes,max_chunk_ns", [((1, 7, 333, 1000), 250_000_000),
                                                ((256,), 50_000_000), ((5000,), 20_000_000)])
def test_uneven_blocks_through_the_thread_write_the_same_bytes(tmp_path, sizes, max_chunk_ns):
    """test_mcap_block's system (NaN, inf, -0, subnormal and max values; events between
    blocks; blocks that cut across chunk and time bounds): the thread against the run's
    thread and against the per-step bulk path."""
    paths, loggers = {}, {}
    for how in ("thread", "sync"):
        paths[how] = tmp_path / f"{how}.mcap"
        loggers[how] = McapLogger(paths[how], max_chunk_ns=max_chunk_ns, thread=how == "thread")
        test_mcap_block.run_blocks(test_mcap_block.make_system(), [Recorder(), loggers[how]],
                                   sizes)
    # the writer packs its Chunk Index records itself: as mcap's own record writer does
    w = loggers["thread"]._w
    assert len(w._chunk_indexes) > 3
    assert w._chunk_index_raw == [_encode(c) for c in w._chunk_indexes]
    paths["steps"] = tmp_path / "steps.mcap"
    test_mcap_block.run_blocks(test_mcap_block.make_system(), [
        StepsOnly(McapLogger(paths["steps"], max_chunk_ns=max_chunk_ns))], sizes)
    data = {k: p.read_bytes() for k, p in paths.items()}
    assert data["thread"] == data["sync"] == data["steps"]
    test_mcap_block.check_valid(paths["thread"])
    assert writer_threads() == []


def test_steps_after_blocks_keep_their_order_through_the_thread(tmp_path):
    """Not a path the runner takes (a run is all blocks or all steps), but the logger's
    promise: on_step after on_block goes through the thread too, so the file is the same."""
    system = test_mcap_block.make_system()
    rows = np.random.default_rng(0).standard_normal((700, system.size))
    rows[5, 0], rows[400, 1] = np.nan, np.inf
    t = (np.arange(700, dtype=np.int64) + 1) * DT_NS
    data = {}
    for thread in (True, False):
        path = tmp_path / f"{thread}.mcap"
        log = McapLogger(path, thread=thread)
        log.on_start(system, RunInfo("<t>", DT_NS, 700 * DT_NS), rows[0])
        log.on_block(0, t[:300], rows[:300])
        for k in range(300, 700):
            log.on_step(k, int(t[k]), rows[k])
        log.on_block(700, t[:0], rows[:0])  # an empty block is nothing
        log.on_stop({"outcome": "passed"})
        data[thread] = path.read_bytes()
    assert data[True] == data[False]
    assert len(test_mcap_block.raw(tmp_path / "True.mcap")) == 2 * 701 + 1  # + run_end


def test_a_signal_name_holding_percent_s_is_written_as_it_is(tmp_path):
    """``a%sb`` (``%%s`` in the '%' template) is a name, not a number's place: every path
    writes it as such, and the file reads back with CRCs and lengths intact."""
    from testbench.component import FunctionComponent
    from testbench.system import System

    c = FunctionComponent("c", [], ["a%sb", "y"], lambda t, u: [t * 1e-9, 2.0])
    system = System([c], [])
    rows = np.arange(600.0).reshape(300, 2)
    t = (np.arange(300, dtype=np.int64) + 1) * DT_NS
    bodies = []
    for kw in ({"thread": True}, {"thread": False}, {"bulk": False}):
        path = tmp_path / f"{len(bodies)}.mcap"
        log = McapLogger(path, **kw)
        log.on_start(system, RunInfo("<t>", DT_NS, 300 * DT_NS), np.zeros(2))
        on_block(log, 0, t, rows)
        log.on_stop({"outcome": "passed"})
        test_mcap_block.check_valid(path)
        bodies.append([m[3] for m in test_mcap_block.raw(path) if m[0] == "/c"])
    assert bodies[0] == bodies[1] == bodies[2] and len(bodies[0]) == 301
    assert json.loads(bodies[0][7]) == {"inputs": {}, "outputs": {"a%sb": 12.0, "y": 13.0}}


class StepsOnly:
    """The logger seen through on_step only (no on_block): the per-step bulk path."""

    def __init__(self, logger: McapLogger):
        self.logger = logger

    def on_start(self, system, info, bus):
        self.logger.on_start(system, info, bus)

    def on_step(self, k, t_ns, bus):
        self.logger.on_step(k, t_ns, bus)

    def on_event(self, event):
        self.logger.on_event(event)

    def on_stop(self, summary):
        self.logger.on_stop(summary)


# ------------------------------------------------------------------ a write that fails
LIMITED = textwrap.dedent("""
    import json, resource, signal, sys
    sys.path[:0] = [{tests!r}, {root!r}]
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write(2) then fails with EFBIG
    from test_mcap_thread import leg_log
    from pathlib import Path
    out = []
    for i, thread in enumerate((True, False)):
        path = Path({tmp!r}) / f"limited_{{i}}.mcap"
        limit = {limit}
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        r = leg_log(path, thread=thread, sets=("run.stop_time={stop}",))
        resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY,) * 2)
        out.append(dict(thread=thread, exit_code=r.exit_code, steps=r.steps, fault=r.fault,
                        size=path.stat().st_size))
    import threading
    out.append([t.name for t in threading.enumerate() if t.name.startswith("mcap ")])
    print(json.dumps(out))
""")


@pytest.mark.parametrize("stop,limit", [(3.0, 150_000), (0.25, 40_000)],
                         ids=["seen_by_the_next_block", "seen_after_the_last_block"])
def test_a_write_failing_in_the_writer_thread_is_the_runs_fault(fmu_path, tmp_path, stop,
                                                                limit):
    """The file may not grow past ``limit`` bytes: the writer thread's chunk write fails.
    3 s: the failure is raised by the next block's hand-over; 0.25 s (one block of 250
    steps): by the runner's sync after the last block. Either way the run's fault, exit 3,
    as without the thread; the file holds what was written before (readable up to there)."""
    fmu_path("Leg")
    code = LIMITED.format(tests=str(Path(__file__).parent), root=str(ROOT), tmp=str(tmp_path),
                          limit=limit, stop=stop)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    *runs, threads = json.loads(r.stdout.strip().splitlines()[-1])
    assert threads == []  # no writer thread left behind
    n = round(stop * 1000)
    for res in runs:
        assert res["exit_code"] == 3, res
        f = res["fault"]
        assert (f["kind"], f["component"]) == ("component_fault", "master")
        assert "File too large" in f["message"]
        assert 0 <= res["steps"] <= n and res["size"] <= limit
    threaded, sync = runs
    assert threaded["fault"]["message"] == sync["fault"]["message"]
    if stop * 1000 <= 256:  # one block: the run thread's failure counts up to its start;
        assert sync["steps"] == 0 and threaded["steps"] == n  # the sync after it, every step
    else:  # the thread's error is seen IN_FLIGHT blocks later than the run thread's
        assert threaded["steps"] == sync["steps"] + IN_FLIGHT * 256
    # the same bytes reached the file up to the limit, with or without the thread
    files = [(tmp_path / f"limited_{i}.mcap").read_bytes() for i in range(2)]
    assert files[0] == files[1]
    log = read_log(tmp_path / "limited_0.mcap")  # and they read back: a torn log, from t0 on
    t = log.channels["plant"].t_ns
    assert not log.complete and len(t) > 0
    np.testing.assert_array_equal(t, np.arange(len(t)) * DT_NS)


def test_a_full_disk_on_the_cli_is_exit_3_without_a_traceback(fmu_path, tmp_path):
    """``testbench run`` with the file-size limit: one JSON object, exit 3, the fault named."""
    fmu_path("Leg")
    out = tmp_path / "full.mcap"
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (150000, resource.RLIM_INFINITY)); "
            "from testbench.cli import main; sys.exit(main())")
    r = subprocess.run([sys.executable, "-c", code, "run", "scenarios/leg_disturbance.toml",
                        "--set", "run.stop_time=5", "--json", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    rep = json.loads(r.stdout)
    assert rep["outcome"] == "fault" and rep["fault"]["component"] == "master"
    assert "File too large" in rep["fault"]["message"] and rep["steps"] < 5000
    assert out.stat().st_size <= 150_000


# ------------------------------------------------------------------ SIGINT
def test_sigint_with_blocks_in_flight_is_130_with_every_counted_step_logged(fmu_path, tmp_path):
    """The signal comes while the writer thread is writing (the log has passed 400 kB, ~2 s of
    the leg): exit 130, the log finished, every step the run counts in it and none beyond."""
    fmu_path("Leg")
    out = tmp_path / "int.mcap"
    p = subprocess.Popen([sys.executable, "-m", "testbench.cli", "run",
                          "scenarios/leg_disturbance.toml", "--json", "--out", str(out)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (out.exists() and out.stat().st_size > 400_000):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, "the log never grew"
            time.sleep(0.005)
        p.send_signal(signal.SIGINT)
        stdout, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    rep = json.loads(stdout)
    steps = rep["steps"]
    assert rep["outcome"] == "interrupted" and 1000 < steps < 50_000
    log = read_log(out)
    assert log.complete and log.metadata["result"]["outcome"] == "interrupted"
    for ch in ("encoder", "controller", "plant"):
        t = log.channels[ch].t_ns
        np.testing.assert_array_equal(t, np.arange(steps + 1) * DT_NS)
    (fault,) = [e for e in log.events if e.kind == "fault"]
    assert fault.t_ns == steps * DT_NS and os.path.getsize(out) > 400_000
