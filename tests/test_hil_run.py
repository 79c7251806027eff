"""HIL runs against the emulator, over real pseudo-terminals and real pyserial I/O.

Every test starts ``testbench emulate --pty`` as a process and runs ``testbench run`` (or the
HIL plant directly) against the port it prints. What the hardware saw is asserted from the
emulator's own event lines: the zero-torque disable frame, or its watchdog.

The runs use their own copy of hil/leg.toml with a large overrun limit and watchdogs of
0.2 s (host) and 0.3 s (board) instead of 10 ms / 20 ms: this 2-core machine is shared with
other test suites (load averages of 10-28 seen), where a 10 ms stall of either process is
common. The mechanisms under test are the same; only the times are longer. The faster
exchange (no reader thread, the emulator answering before it steps) did not earn tighter
watchdogs: what stalls a reply under load is the machine, not the testbench (the bare pty
and socketpair echoes of bench/hil_realtime.py, with no testbench code, stall for ms too;
the HIL bench at load 24 saw a 245 ms round trip once, at load 10 a 20 ms one).

Tests marked ``hardware`` need only a board speaking hil/PROTOCOL.md: with ``pytest --port
DEVICE`` they run against that board, else against an emulator (tests/conftest.py).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from hil import protocol as p
from hil.component import HilPlant
from hil.config import load_hil
from testbench.errors import ComponentError, InputError, LinkError
from testbench.logread import read_log
from testbench.review_hil import clock_stats, stalls

from tests.hil_compare import CLI, ROOT, SCEN, Emulator, hil_error_and_bound, run_cli



class Board:
    """What a hardware-capable test talks to: the board at ``--port``, or an emulator
    (``emulator`` set: its event lines witness what the board saw)."""

    def __init__(self, port: str, emulator: Emulator | None):
        self.port = port
        self.emulator = emulator


@pytest.fixture
def board(board_port, request):
    if board_port:
        yield Board(board_port, None)
        return
    request.getfixturevalue("built")
    emu = Emulator()
    try:
        yield Board(emu.port, emu)
    finally:
        emu.stop()


@pytest.fixture
def hil_toml(tmp_path) -> Path:
    text = (ROOT / "hil/leg.toml").read_text()
    for a, b in (("overrun_limit = 10", "overrun_limit = 100000"),
                 ("host_watchdog_ms = 10", "host_watchdog_ms = 200"),
                 ("board_watchdog_ms = 20", "board_watchdog_ms = 300")):
        assert a in text
        text = text.replace(a, b)
    path = tmp_path / "leg.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def built(fmu_path):
    return fmu_path("Leg")


@pytest.mark.parametrize("scenario", [SCEN, "scenarios/leg_mu_settle.toml"])
def test_hil_run_matches_simulation_within_derived_bound(built, hil_toml, tmp_path, scenario):
    """2 s of leg_settle with the LQR, and of leg_mu_settle (the same release) with the μ
    controller: the HIL log follows the simulated one within the bound of hil/bound.py
    (quantisation, one step of latency plus the measured lateness, amplifier lag; the loop of
    each controller), and the realtime stats are in the JSON. The scenario is the same for
    both plants: only --plant changes."""

    sets = ["--set", "run.stop_time=2"]  # settling takes longer: criteria may fail (exit 1)
    code, sim = run_cli(*sets, "--out", str(tmp_path / "sim.mcap"), scenario=scenario)
    assert code in (0, 1) and sim["fault"] is None, sim
    emu = Emulator()
    code, hil = emu.run(hil_toml, tmp_path / "hil.mcap", *sets, scenario=scenario)
    assert code in (0, 1) and hil["fault"] is None, hil
    rt = hil["realtime"]
    assert set(rt) >= {"lateness_us", "overruns", "lost_steps"}
    assert set(rt["lateness_us"]) == {"p50", "p99", "max"}
    a, b = read_log(tmp_path / "sim.mcap"), read_log(tmp_path / "hil.mcap")
    # t0 + every step run logged; a stall of this machine may have skipped some slots
    ran = 2000 - rt["skipped_steps"]
    assert rt["overrun_policy"] == "skip" and hil["steps"] == 2000
    assert b.complete and len(b["plant.theta1"]) == ran + 1
    assert len(b["clock.lateness_us"]) == ran + 1
    logged = json.loads(b.metadata["result"]["realtime"])  # the JSON's figures, in the log
    assert logged["lateness_us"] == rt["lateness_us"] and logged["lost_steps"] == rt["lost_steps"]
    assert logged["links"]["plant"]["exchanges"] == ran == rt["links"]["plant"]["exchanges"]
    err, bound = hil_error_and_bound(a, b, hil_toml, scenario)
    print(f"max |hil - sim| = {err.max(axis=1)} rad, bound max {bound.max(axis=1)} "
          f"median {np.median(bound, axis=1)} rad, worst err/bound {(err / bound).max():.3f}, "
          f"realtime {rt}")
    assert np.all(err <= bound), ((err / bound).max(), err.max(axis=1), bound.max(axis=1))
    # and the run did move: link 2 starts 0.082 rad off
    assert np.ptp(a["plant.theta2"]) > 0.05


def test_link_dropped_exits_4_and_board_watchdog_fires(built, hil_toml, tmp_path):
    emu = Emulator("--fault", "drop@0.5")
    try:
        code, rep = run_cli("--set", "run.stop_time=3", "--plant", f"serial:{emu.port}",
                            "--hil", str(hil_toml), "--out", str(tmp_path / "x.mcap"))
        # the dropped board runs on until its watchdog has zeroed the torque, then exits by
        # itself: wait for that (the host now notices the drop at once, so a SIGTERM here
        # could beat the 0.3 s watchdog)
        emu.proc.wait(timeout=60)
    finally:
        emu.stop()
    assert code == 4 and rep["outcome"] == "link_lost", rep
    assert "watchdog" in emu.kinds(), emu.events  # nothing can reach a dropped board
    log = read_log(tmp_path / "x.mcap")
    assert any(e.kind == "fault" and e.data["kind"] == "link_lost" for e in log.events)


def test_amplifier_fault_exits_3_and_disable_frame_arrives(built, hil_toml, tmp_path):
    emu = Emulator("--fault", "amp@0.3")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=3")
    assert code == 3 and rep["fault"]["kind"] == "amplifier_fault", rep
    assert "disable" in emu.kinds(), emu.events
    log = read_log(tmp_path / "x.mcap")
    assert any(e.kind == "fault" and e.data["kind"] == "amplifier_fault" for e in log.events)


def test_sigterm_exits_130_and_disable_frame_arrives(built, hil_toml, tmp_path):
    emu = Emulator()
    try:
        proc = subprocess.Popen([*CLI, "run", SCEN, "--json", "--quiet", "--set",
                                 "run.stop_time=30", "--plant", f"serial:{emu.port}", "--hil",
                                 str(hil_toml), "--out", str(tmp_path / "x.mcap")], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end:  # until the emulator says the drive is enabled
            line = emu.proc.stdout.readline()
            if '"enabled"' in line:
                break
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        emu.stop()
    rep = json.loads(out)
    assert proc.returncode == 130 and rep["outcome"] == "interrupted", (rep, err)
    assert "disable" in emu.kinds(), emu.events
    assert read_log(tmp_path / "x.mcap").complete


def test_stall_longer_than_host_watchdog_is_link_lost(built, hil_toml, tmp_path):
    emu = Emulator("--fault", "stall@0.3:0.8")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    assert code == 4 and "host watchdog" in rep["fault"]["message"], rep
    # the host's disable frame waited in the stalled board's buffer, or its watchdog fired
    assert {"disable", "watchdog"} & set(emu.kinds()), emu.events


@pytest.mark.parametrize("policy", ["skip", "burst"])
def test_a_stall_of_the_board_is_one_run_of_lost_steps(built, hil_toml, tmp_path, policy):
    """The board answers nothing for 50 ms from 0.5 s (world time starts at step 0's
    command): the step whose exchange it holds up waits it out (the host watchdog is 0.2 s).
    With ``burst`` the steps after it start late, back to back, until the loop has caught
    up; with ``skip`` the slots whose period passed are not run and the loop goes on in the
    slot it is in. ``stalls`` finds that run of lost steps in the log's /clock channel where
    it began, at least 40 ms late (lower bounds only: the command held up was sent at most
    one period into the stall, and a busy machine only adds), and all runs together are the
    lost steps the clock channel counts.

    What the board saw (its ``stall_over`` line: the commands' arrival times in the W = 20 ms
    after the stall): with ``skip`` at most the held command (and its resend, should the
    machine stall too), the step run at once after it, and one per slot deadline inside the
    window (the host sends a command only after the answer to the last, and after that first
    step only at a deadline): W/dt + 3, a bound no load can break (22 seen here); with
    ``burst``, the made-up steps, about 50 at ~0.2 ms each (70 seen here): at least 35 asks
    for 0.5 ms a step or less on average."""
    toml = hil_toml.read_text()
    hil_toml.write_text(toml.replace('overrun_policy = "skip"', f'overrun_policy = "{policy}"'))
    assert load_hil(hil_toml).overrun_policy == policy
    emu = Emulator("--fault", "stall@0.5:0.05")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    assert code in (0, 1) and rep["fault"] is None, rep  # 2 s is too short to settle: may be 1
    assert "fault_injected" in emu.kinds(), emu.events
    rt = rep["realtime"]
    assert rt["overrun_policy"] == policy and rep["steps"] == 2000, rt
    data = read_log(tmp_path / "x.mcap")
    assert data.complete
    found = stalls(data.channels["clock"], 1_000_000)
    [held] = [s for s in found if 0.5 <= s.at_s <= 0.51]
    assert held.late_ms >= 40.0 and held.steps >= 40, found
    lost = clock_stats(data.channels["clock"], 1_000_000)["lost_steps"]
    assert sum(s.steps for s in found) == lost
    assert 0 <= rt["lost_steps"] - lost <= 1  # the last step is not logged
    # every slot ran (one log row, one exchange) or was skipped
    ran = 2000 - rt["skipped_steps"]
    assert len(data.channels["plant"].t_ns) == ran + 1
    assert rt["links"]["plant"]["exchanges"] == ran
    [after] = [e for e in emu.events if e["event"] == "stall_over"]
    n = len(after["commands_ms"])
    print(f"{policy}: {n} commands in the {after['window_ms']:g} ms after the stall "
          f"{after['commands_ms']}; {found}; realtime {rt}")
    if policy == "skip":
        # the run of lost steps is the skipped slots, plus the step run "at once" after them
        # if the machine held it up past one more period before it began (seen once on a
        # loaded CI machine: 48 skipped, 49 lost): that step is lost too, by definition
        # (the slots skipped at this stall: the run's total also counts any skip of a
        # machine stall elsewhere, seen: 49 here plus 1 at 1.098 s)
        clock = data.channels["clock"]
        t_s = np.asarray(clock.t_ns) * 1e-9
        here = int(np.asarray(clock.outputs["skipped"])[(t_s >= 0.5) & (t_s <= 0.6)].sum())
        assert here >= 40, (rt, found)
        assert here <= held.steps <= here + 1, (rt, found, here)
        assert n <= after["window_ms"] + 3, after
    else:
        assert rt["skipped_steps"] == 0 and n >= 35, (rt, after)


def test_encoder_glitch_is_a_fault(built, hil_toml, tmp_path):
    emu = Emulator("--fault", "glitch@0.3")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    assert code == 3 and rep["fault"]["kind"] == "encoder_glitch", rep
    assert "disable" in emu.kinds(), emu.events


@pytest.mark.parametrize("protocol, ms, hz", [
    ("binary", "3.472", 288),  # (13 + 27) bytes * 10 bits / 115200 baud
    ("odrive", "7.552", 132),  # 87 bytes of ASCII a step * 10 / 115200 (test_hil_odrive.py)
])
def test_link_budget_refuses_115200_baud_at_1khz(tmp_path, protocol, ms, hz):
    toml = tmp_path / "slow.toml"
    toml.write_text((ROOT / "hil/leg.toml").read_text().replace("baud = 1000000", "baud = 115200")
                    .replace('protocol = "binary"', f'protocol = "{protocol}"'))
    code, rep = run_cli("--plant", "serial:/dev/null-never-opened", "--hil", str(toml))
    assert code == 2
    assert f"at most {hz} Hz" in rep["message"] and f"{ms} ms" in rep["message"], rep


def test_the_overrun_policy_is_skip_by_default_and_a_bad_one_is_bad_input(tmp_path):
    assert load_hil(ROOT / "hil/leg.toml").overrun_policy == "skip"
    toml = tmp_path / "bad.toml"
    toml.write_text((ROOT / "hil/leg.toml").read_text()
                    .replace('overrun_policy = "skip"', 'overrun_policy = "catch-up"'))
    with pytest.raises(InputError, match=r"realtime\.overrun_policy: expected 'skip'"):
        load_hil(toml)
    code, rep = run_cli("--plant", "serial:/dev/null-never-opened", "--hil", str(toml))
    assert code == 2 and rep["outcome"] == "bad_input", rep
    assert f"{toml}: realtime.overrun_policy" in rep["message"] and "'catch-up'" in rep["message"]


@pytest.mark.hardware
def test_board_answers_every_command_with_its_reading(board, hil_toml):
    """Zero torque, enabled, 200 times: each command is answered by its own reading (the
    plant checks the sequence number), the link figures count every exchange, and the
    disable frame is acknowledged."""
    plant = HilPlant("plant", board.port, load_hil(hil_toml))
    try:
        y0 = plant.start(0)
        assert np.all(np.isfinite(y0))
        for k in range(200):
            y = plant.step(k * 1_000_000, 1_000_000, np.zeros(3))
            assert np.all(np.isfinite(y)) and int(y[4]) & p.Fault.AMPLIFIER == 0
        st = plant.realtime_stats()
        assert st["exchanges"] == 200 and st["window"] == 200
        assert set(st["round_trip_us"]) == {"p50", "p99", "max"}
        assert 0 < st["round_trip_us"]["p50"] <= st["round_trip_us"]["max"]
        plant.safe_stop()
        assert plant.stop_acknowledged
    finally:
        plant.close()
    if board.emulator:  # start's zero command, 200 enabled, the disable; resends counted
        summary = board.emulator.stop()[-1]
        assert summary["commands"] == 202 + plant.resends and summary["bad_frames"] == 0
        assert "disable" in board.emulator.kinds()


@pytest.mark.hardware
def test_nonfinite_command_is_never_sent(board, hil_toml):
    plant = HilPlant("plant", board.port, load_hil(hil_toml))
    try:
        plant.start(0)
        plant.step(0, 1_000_000, np.array([1.3, 0, 0]))
        with pytest.raises(ComponentError, match="nan"):
            plant.step(1_000_000, 1_000_000, np.array([math.nan, 0, 0]))
        plant.safe_stop()
        assert plant.stop_acknowledged
    finally:
        plant.close()
    if board.emulator:  # zero, enabled, disable (and any resend of them): never the NaN
        summary = board.emulator.stop()[-1]
        assert summary["commands"] == 3 + plant.resends and summary["bad_frames"] == 0


@pytest.mark.hardware
def test_torque_and_slew_limits_are_enforced_before_sending(board, hil_toml):
    """Commands the torque limit for 6 ms on a real board, then zero."""
    cfg = load_hil(hil_toml)
    plant = HilPlant("plant", board.port, cfg)
    try:
        plant.start(0)
        plant.step(0, 1_000_000, np.array([100.0, 0, 0]))
        assert plant._last_tau == pytest.approx(cfg.slew_nm_per_s * 1e-3)  # slew first
        for k in range(1, 6):
            plant.step(k * 1_000_000, 1_000_000, np.array([100.0, 0, 0]))
        assert plant._last_tau == cfg.torque_limit_nm
    finally:
        plant.safe_stop()
        plant.close()


def test_the_encoder_speed_check_spans_the_time_since_the_last_reading(hil_toml):
    """A jump too fast for one step but not for the time really gone by since the last
    reading (the machine stalled the run) is motion, not a glitch; right after, it is."""
    plant = HilPlant("plant", "loop://", load_hil(hil_toml))  # never opened: no I/O here
    plant._last_theta, plant._t_theta_ns = (0.0, 0.0), time.monotonic_ns() - 1_000_000_000
    assert plant._checked_angles((10.0, 0.0), True) == (10.0, 0.0)  # 10 rad in 1 s
    with pytest.raises(ComponentError, match="encoder glitch") as e:
        plant._checked_angles((20.0, 0.0), True)  # 10 rad in about one 1 ms step
    assert e.value.kind == "encoder_glitch"


def test_the_run_loop_and_the_emulator_are_pinned_when_asked(built, hil_toml, tmp_path):
    """realtime.cpu in the HIL file pins the run loop, ``emulate --cpu`` the emulator
    (bench/hil_realtime.py uses both); the default pins neither."""
    assert load_hil(ROOT / "hil/leg.toml").cpu is None
    text = hil_toml.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[realtime]\n", '[realtime]\ncpu = "last"\n'))
    with pytest.raises(InputError, match=r"realtime\.cpu: expected a CPU index"):
        load_hil(bad)
    pinned = tmp_path / "pinned.toml"
    pinned.write_text(text.replace("[realtime]\n", "[realtime]\ncpu = -1\n"))
    assert load_hil(pinned).cpu == -1
    emu = Emulator("--cpu", "0")
    code, rep = emu.run(pinned, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    allowed = sorted(os.sched_getaffinity(0))
    assert code in (0, 1) and "enabled" in emu.kinds(), rep
    assert rep["realtime"]["cpu"] == (allowed[-1] if len(allowed) > 1 else None), rep


def test_loop_url_without_a_board_is_link_lost(hil_toml):
    """pyserial's loop:// echoes our own frames back: no reading ever answers."""
    plant = HilPlant("plant", "loop://", load_hil(hil_toml))
    try:
        with pytest.raises(LinkError, match="configure acknowledgement"):
            plant.start(0)
    finally:
        plant.safe_stop()
        plant.close()


def test_hil_zero_records_offsets(built, hil_toml):
    emu = Emulator()
    try:
        r = subprocess.run([*CLI, "hil", "zero", str(hil_toml), "--port", emu.port,
                            "--pose-deg", "90", "0", "--json", "--samples", "10"], cwd=ROOT,
                           capture_output=True, text=True, timeout=30)
    finally:
        emu.stop()
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    cfg = load_hil(hil_toml)
    # the emulator holds the leg at leg_settle's start, theta1 = pi/2 + 1 deg, until enabled;
    # its encoder counts are round(theta * cpr / 2pi)
    assert cfg.offset_counts == tuple(rep["offset_counts"])
    assert cfg.offset_counts[0] == round((math.pi / 2 + math.radians(1.0)) * cfg.cpr[0]
                                         / (2 * math.pi))
    assert cfg.zero_pose_rad == pytest.approx((math.pi / 2, 0.0))
    th = cfg.radians(*cfg.offset_counts)
    assert th == pytest.approx((math.pi / 2, 0.0))


def test_frames_that_answer_nothing_do_not_extend_the_wait(hil_toml):
    """A pty whose other end keeps sending readings that answer nothing (every 0.5 ms): the
    host drops them and its wait still ends at the configure deadline."""
    import threading

    from hil.emulator import open_pty

    master, slave, path = open_pty()
    stop = threading.Event()

    def babble():
        frame = p.encode(p.Reading(12345, 0, 0, 0, 0, 0, 0.0))
        while not stop.is_set():
            try:
                os.write(master, frame)
            except BlockingIOError:
                pass
            stop.wait(0.0005)

    t = threading.Thread(target=babble, daemon=True)
    t.start()
    plant = HilPlant("plant", path, load_hil(hil_toml))
    try:
        with pytest.raises(LinkError, match="configure acknowledgement"):
            plant.start(0)
    finally:
        stop.set()
        t.join()
        plant.close()
        os.close(master)
        os.close(slave)
