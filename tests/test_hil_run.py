"""HIL runs against the emulator, over real pseudo-terminals and real pyserial I/O.

Every test starts ``testbench emulate --pty`` as a process and runs ``testbench run`` (or the
HIL plant directly) against the port it prints. What the hardware saw is asserted from the
emulator's own event lines: the zero-torque disable frame, or its watchdog.

The runs use their own copy of hil/leg.toml with large safe stops (overrun and skip limits)
and watchdogs of 0.2 s (host) and 0.3 s (board) instead of 10 ms / 20 ms
(tests/hil_compare.py ``relax``): this 2-core machine is shared with
other test suites (load averages of 10-28 seen), where a 10 ms stall of either process is
common. The mechanisms under test are the same; only the times are longer. Every assertion
over a pty holds under any scheduling: counts the run makes by construction (every slot ran
or was skipped, one log row and one exchange per step), lower bounds a stall of the board
sets and load only raises, upper bounds one command in flight at a time sets; what depends
on the machine's speed (how many made-up commands fit in 20 ms, lateness) is printed here
and measured in bench/ (hil_realtime.py, hil_stall_policy.py). The faster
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
import re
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
from testbench.log.logread import read_log
from testbench.log.review_hil import clock_stats, stalls

from tests.hil_compare import (CLI, ROOT, SCEN, Emulator, hil_error_and_bound, relax,
                               run_cli)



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
    path = tmp_path / "leg.toml"
    path.write_text(relax((ROOT / "hil/leg.toml").read_text()))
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
    """The board answers nothing for 50 ms from world time 0.5 s (world time starts at step
    0's command, so at host slot time 0.5 s or later): the step whose exchange it holds up
    waits it out (the host watchdog is 0.2 s). With ``burst`` the steps after it start late,
    back to back, until the loop has caught up; with ``skip`` the slots whose period passed
    are not run and the loop goes on in the slot it is in.

    Under any scheduling: the ~49 slots whose deadlines fall inside the stall cannot have
    run on time (a step started in one waits for the board until the stall ends), and they
    are consecutive: one run of lost steps of at least 40 (the held command went out at most
    a period into the stall; a busy machine only adds) over the stall. Every slot ran
    (one log row, one exchange) or was skipped; the runs of lost steps together are the lost
    steps the clock channel counts. The real-time criterion ``max_lost_steps`` judges it:
    with the shipped 0 the run fails it (exit 1, being no fault); with ``burst`` this test
    says up to 2000 (every slot) may be lost, and it passes. With ``skip`` the controller was
    stepped over every skipped slot before the step after it (testbench/realtime_gap.py).

    What the board saw (its ``stall_over`` line: the commands' arrival times in the W = 20 ms
    after the stall): with ``skip`` at most the held command (and its resend, should the
    machine stall too), the step run at once after it, and one per slot deadline inside the
    window (the host sends a command only after the answer to the last, and after that first
    step only at a deadline): W/dt + 3, a bound no load can break (22 seen here). With
    ``burst`` the made-up steps go back to back, as fast as the machine allows: how many fit
    in W (about 50 at ~0.2 ms each, 70 seen here; fewer on a loaded machine, which once
    failed a lower bound of 35 here) is printed, and measured in bench/hil_stall_policy.py."""
    toml = hil_toml.read_text().replace('overrun_policy = "skip"', f'overrun_policy = "{policy}"')
    if policy == "burst":
        toml = relax(toml, max_lost_steps="2000")
    hil_toml.write_text(toml)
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
    # the stall's slots in host time: world time 0 is step 0's command arriving, before step
    # 0 ended, so the stall lies in [0.5, 0.55] s shifted by at most step 0's compute time
    # (bounded by the largest); the run of lost steps over it may have merged with one of
    # the machine's (its first row then only a little late): its length is what is bound
    shift = rt["compute_us"]["max"] * 1e-6
    held = [s for s in found if s.steps >= 40 and s.at_s <= 0.55 + shift
            and s.at_s + s.steps * 1e-3 >= 0.5]
    assert held, found
    lost = clock_stats(data.channels["clock"], 1_000_000)["lost_steps"]
    assert sum(s.steps for s in found) == lost
    # what the channel cannot hold: the last step's figures, and the slots skipped after the
    # last step that ran (a hold-up in the run's last periods: no step follows to log them;
    # 4 such slots once on a loaded CI machine)
    tail = rt["skipped_steps"] - clock_stats(data.channels["clock"], 1_000_000)["skipped_steps"]
    assert tail >= 0 and (tail == 0 or policy == "skip"), (tail, rt)
    assert 0 <= rt["lost_steps"] - tail - lost <= 1
    # every slot ran (one log row, one exchange) or was skipped
    ran = 2000 - rt["skipped_steps"]
    assert len(data.channels["plant"].t_ns) == ran + 1
    assert rt["links"]["plant"]["exchanges"] == ran
    # the real-time criterion, on the run's own count
    [crit] = [c for c in rep["criteria"] if c["name"] == "max_lost_steps"]
    assert crit["value"] == rt["lost_steps"] >= 40
    assert crit["limit"] == (2000 if policy == "burst" else 0)
    assert crit["passed"] == (policy == "burst"), crit
    if policy == "skip":
        assert code == 1 and rep["outcome"] == "criteria_failed", rep
    gap = rt["links"]["controller"]
    [after] = [e for e in emu.events if e["event"] == "stall_over"]
    n = len(after["commands_ms"])
    print(f"{policy}: {n} commands in the {after['window_ms']:g} ms after the stall "
          f"{after['commands_ms']}; {found}; realtime {rt}")
    skipped_before = np.asarray(data.channels["clock"].outputs["skipped"])
    if policy == "skip":
        assert rt["skipped_steps"] >= 40, rt
        # the controller was stepped over each skipped slot that a step followed (a skip
        # into the run's end has none), as many as the log's rows say came before them
        assert gap["replayed_periods"] == int(skipped_before.sum()) <= rt["skipped_steps"]
        assert gap["replayed_periods"] >= 40 and gap["gaps"] >= 1, gap
        assert n <= after["window_ms"] + 3, after
    else:
        assert rt["skipped_steps"] == 0 and gap == {"gaps": 0, "replayed_periods": 0}, rt


def test_consecutive_skipped_periods_stop_the_run_safely(built, hil_toml, tmp_path):
    """A 100 ms stall of the board from 0.5 s, with ``skip_limit = 30``: the step after the
    held one would follow at least ~98 skipped periods (the held command went out at most a
    period into the stall; load only adds), more than 30, so the clock stops the run there
    (or before, should the machine stall the run for 30 ms itself):
    a fault of the clock (exit 3) at the held step that names the limit and the periods
    skipped, the disable frame reaches the board
    and the log is complete. The host watchdog is raised to 0.4 s, so the stall is not a
    lost link."""
    hil_toml.write_text(relax(hil_toml.read_text(), skip_limit="30", host_watchdog_ms="400",
                              board_watchdog_ms="500"))
    assert load_hil(hil_toml).shared.skip_limit == 30 == load_hil(hil_toml).strict.skip_limit
    emu = Emulator("--fault", "stall@0.5:0.1")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    assert code == 3 and rep["fault"]["kind"] == "skip_limit", rep
    assert rep["fault"]["component"] == "clock" and "skip_limit = 30" in rep["fault"]["message"]
    # at the held step of the board's stall, or earlier if the machine itself stalled the
    # run for 30 ms before it (seen at load 50: step 477); never after the board's stall
    assert rep["fault"]["step"] <= 500 + rep["realtime"]["compute_us"]["max"] * 1e-3, rep
    skipped = int(re.search(r"(\d+) consecutive periods", rep["fault"]["message"]).group(1))
    assert skipped >= 30, rep
    assert "disable" in emu.kinds(), emu.events
    log = read_log(tmp_path / "x.mcap")
    assert log.complete
    assert any(e.kind == "fault" and e.data["kind"] == "skip_limit" for e in log.events)


@pytest.mark.parametrize("key, value, expect", [
    ("skip_limit", "0", "an integer > 0, or false"),
    ("max_lost_steps", "-1", "an integer >= 0, or false"),
    ("max_lateness_us", '"fast"', "a number > 0"),
    ("overrun_limit", "false", "an integer > 0"),
])
def test_a_bad_realtime_limit_is_bad_input_naming_the_field(tmp_path, key, value, expect):
    text = (ROOT / "hil/leg.toml").read_text()
    head, strict = text.split("[realtime.strict]")
    strict, shared = strict.split("[realtime.shared]")
    strict, n = re.subn(rf"^{key}\s*=[^#\n]*", f"{key} = {value} ", strict, flags=re.M)
    assert n == 1, key
    toml = tmp_path / "bad.toml"
    toml.write_text(f"{head}[realtime.strict]{strict}[realtime.shared]{shared}")
    field = f"realtime.strict.{key}"
    with pytest.raises(InputError, match=re.escape(field)):
        load_hil(toml)
    code, rep = run_cli("--plant", "serial:/dev/null-never-opened", "--hil", str(toml))
    assert code == 2 and rep["outcome"] == "bad_input", rep
    assert f"{toml}: {field}" in rep["message"] and expect in rep["message"], rep


def test_a_bad_host_setting_is_bad_input(tmp_path):
    toml = tmp_path / "bad.toml"
    toml.write_text((ROOT / "hil/leg.toml").read_text().replace('host = "auto"', 'host = "rt"'))
    code, rep = run_cli("--plant", "serial:/dev/null-never-opened", "--hil", str(toml))
    assert code == 2 and f"{toml}: realtime.host" in rep["message"], rep
    assert "'auto'" in rep["message"] and "'rt'" in rep["message"], rep


def test_the_host_is_calibrated_before_the_run_and_its_limits_reported(built, hil_toml,
                                                                       tmp_path):
    """``host = "auto"``: before step 0 the clock measures its sleep jitter, prints it and
    which limits it can hold, and takes the strict profile exactly when it finds the host
    real-time (testbench/realtime_host.py is_realtime, re-checked here on the figures the
    run reports); the run is judged by that profile's criteria. Which profile this machine
    gets is not asserted: that is the machine's."""
    emu = Emulator()
    try:
        r = subprocess.run([*CLI, "run", SCEN, "--set", "run.stop_time=2", "--plant",
                            f"serial:{emu.port}", "--hil", str(hil_toml), "--json",
                            "--out", str(tmp_path / "x.mcap")],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    finally:
        emu.stop()
    rep = json.loads(r.stdout)
    assert r.returncode in (0, 1) and rep["fault"] is None, rep
    host = rep["realtime"]["host"]
    cal, cfg = host["calibration"], load_hil(hil_toml)
    assert cal["wakeups"] == 300 and cal["period_us"] == 1000.0  # calibration_s = 0.3
    assert 0 <= cal["late_us"]["p50"] <= cal["late_us"]["p99"] <= cal["late_us"]["max"]
    rt = (cal["rt_kernel"] and cal["sched_fifo"] and cal["late_periods"] == 0
          and cal["late_us"]["max"] <= cfg.strict.max_lateness_us + cfg.spin_us)
    assert host["realtime"] == rt and host["profile"] == ("strict" if rt else "shared"), host
    assert rep["realtime"]["profile"] == host["profile"]
    limits = cfg.strict if rt else cfg.shared
    assert host["limits"] == limits.to_json()
    assert rep["realtime"]["overrun_limit"] == limits.overrun_limit
    judged = {c["name"]: c for c in rep["criteria"]}
    for name in ("max_lost_steps", "max_lateness_us", "max_overruns"):
        limit = getattr(limits, name)
        assert (name in judged) == (limit is not None), judged
        if limit is not None:
            assert judged[name]["limit"] == limit
    assert judged["max_lost_steps"]["value"] == rep["realtime"]["lost_steps"]
    assert judged["max_lateness_us"]["value"] == rep["realtime"]["lateness_us"]["max"]
    assert "host timing: 300 sleeps" in r.stderr and f"[realtime.{host['profile']}]" in r.stderr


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


def test_the_encoder_speed_check_spans_the_time_between_the_samples(hil_toml):
    """The case of a 30 s bench run here, faulted at 6 s: a reading held up (the emulator
    descheduled before answering with its last sample) then the next one on time; by their
    arrivals the stall's 0.39 rad move took 1.11 ms (351 rad/s, a "glitch"), by the board's
    sample times 50 ms (7.8 rad/s, under max_speed_rad_s = 50: motion). The check spans the
    samples; the same 0.39 rad between samples 1.11 ms apart is a glitch."""
    cfg = load_hil(hil_toml)
    assert cfg.max_speed_rad_s == 50.0
    plant = HilPlant("plant", "loop://", cfg)  # never opened: no I/O here
    plant._last_theta, plant._last_sample_us = (0.0, 0.0), 1_000_000
    plant._t_theta_ns = time.monotonic_ns()  # arrivals: this reading came "just now"
    assert plant._checked_angles((0.39, 0.0), True, 1_050_000) == (0.39, 0.0)
    with pytest.raises(ComponentError, match=r"0\.3900 rad in 1\.11 ms \(board clock") as e:
        plant._checked_angles((0.78, 0.0), True, 1_051_110)
    assert e.value.kind == "encoder_glitch"
    # the board clock wraps at 2**32 µs: a span across the wrap is still 50 ms
    plant._last_theta, plant._last_sample_us = (0.0, 0.0), (1 << 32) - 20_000
    assert plant._checked_angles((0.39, 0.0), True, 30_000) == (0.39, 0.0)


def test_without_sample_times_the_check_spans_from_the_last_command_sent(hil_toml):
    """The ODrive's feedback has no sample time: the span is bounded from above by the time
    from the previous reading's command being sent (its sample came after) to now, so a
    reading held up on its way can never shrink it. 10 rad over 1 s is motion; 10 rad more
    right after (one period) is a glitch."""
    plant = HilPlant("plant", "loop://", load_hil(hil_toml))
    plant._last_theta, plant._t_theta_ns = (0.0, 0.0), time.monotonic_ns() - 1_000_000_000
    plant._t_sent_ns = time.monotonic_ns()
    assert plant._checked_angles((10.0, 0.0), True) == (10.0, 0.0)
    with pytest.raises(ComponentError, match=r"encoder glitch.*host clock") as e:
        plant._checked_angles((20.0, 0.0), True)
    assert e.value.kind == "encoder_glitch"


def test_the_emulator_stamps_a_reading_with_its_sample_time(built):
    """The emulator answers with the state of its last completed tick. Answering 50 ms after
    that tick (the process was descheduled meanwhile, as under load), the reading says so:
    its timestamp is the tick's board time, not the answer's. Times are given to the board
    here, so nothing depends on scheduling."""
    import io

    from hil.emulator import Board, World, open_pty

    world = World(SCEN, [])
    master, slave, _ = open_pty()
    try:
        board = Board(master, world, [], out=io.StringIO())
        now = board.t_boot + 1_000_000_000
        board.handle(p.Command(1, 0.0, True), now)  # enables: world time 0 is now
        world.advance(10_000_000, 0.0)  # the world is 10 ms on (100 ticks)
        late = now + 60_000_000  # answered 60 ms after the enable: 50 ms after that tick
        board.handle(p.Command(2, 0.0, True), late)
        frames = p.FrameReader()
        got = []
        t_end = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < t_end:
            got += [m for m in frames.feed(os.read(slave, 4096)) if isinstance(m, p.Reading)]
        first, second = got
        assert first.timestamp_us == (now - board.t_boot) // 1000
        assert second.timestamp_us == (now + 10_000_000 - board.t_boot) // 1000  # the tick
        th1 = world.theta[0]
        assert second.count1 == round(th1 * board.cpr[0] / (2 * math.pi))
    finally:
        world.fmu.close()
        os.close(master)
        os.close(slave)


def test_a_descheduled_emulator_answers_with_stamped_samples_and_no_glitch(built, hil_toml):
    """Over a pty: the emulator stopped (SIGSTOP) for 60 ms with a command in flight, then
    continued, as a loaded machine deschedules it. Whatever point of its loop it stopped at,
    its answers carry sample times, so: every reading's timestamp is on the world's 100 µs
    tick grid (an answer time would fall anywhere), the step after the stop sees no encoder
    glitch however the readings' arrivals bunch up, and one span between samples holds the
    stop. The host watchdog (0.2 s) outlasts the stop."""
    import threading

    emu = Emulator()
    plant = HilPlant("plant", emu.port, load_hil(hil_toml))
    stamps = []
    try:
        plant.start(0)
        for k in range(200):
            plant.step(k * 1_000_000, 1_000_000, np.zeros(3))
            stamps.append(plant._last_sample_us)
            time.sleep(0.001)
        emu.proc.send_signal(signal.SIGSTOP)
        cont = threading.Timer(0.06, emu.proc.send_signal, (signal.SIGCONT,))
        cont.start()
        try:
            for k in range(200, 230):
                plant.step(k * 1_000_000, 1_000_000, np.zeros(3))
                stamps.append(plant._last_sample_us)
        finally:
            cont.join()
            emu.proc.send_signal(signal.SIGCONT)
        plant.safe_stop()
    finally:
        plant.close()
        emu.stop()
    d = np.diff(np.asarray(stamps[1:], dtype=np.int64))  # from the first enabled reading on
    assert np.all(d >= 0), d  # samples never go back in time
    off_grid = np.abs(d - 100 * np.round(d / 100))  # ticks of 100 µs, floored to the µs
    assert np.all(off_grid <= 1), d
    # the reading after the stop is the stale sample from before it (a stop in select) or a
    # fresh one from after (a stop at the loop's top): either way one span of samples holds
    # the 60 ms (less 5 ms for the signal's delivery), where arrivals may be 1 ms apart
    assert int(d.max()) >= 55_000, d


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
