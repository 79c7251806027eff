"""The ODrive plant (hil/odrive.py) and its emulator (``emulate --protocol odrive``).

Protocol tests work on bytes alone. Run tests start ``testbench emulate --pty --protocol
odrive`` as a process and talk to it over a real pseudo-terminal through pyserial, as
tests/test_hil_run.py does for the binary board (and, for the same reason, with watchdogs of
0.2 s host / 0.3 s drive on this shared, noisy machine). What the drive saw is asserted from
the emulator's event lines.

Oracles: the checksum example ``r vbus_voltage *93`` is the one printed in the ODrive ASCII
protocol documentation (docs.odriverobotics.com, "Command Format"); the line formats
(``%f``: six decimals, replies ending ``\\r\\n``) are those of the firmware's
ascii_protocol.cpp (0.5.x); the gear arithmetic is the 60:1 belt of hil/leg.toml.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import odrive as o
from hil.component import link_budget_s
from hil.config import load_hil
from testbench.errors import ComponentError, InputError
from testbench.log.logread import read_log

from tests.hil_compare import CLI, ROOT, SCEN, hil_error_and_bound, relax, run_cli
from tests.hil_compare import Emulator as _Emulator



# ---------------------------------------------------------------------- bytes alone
def test_checksum_matches_the_documented_example():
    assert o.checksum(b"r vbus_voltage ") == 93
    assert o.split_checksum(b"r vbus_voltage *93", True) == (b"r vbus_voltage", True)
    with pytest.raises(o.OdriveLineError, match="checksum"):
        o.split_checksum(b"r vbus_voltage *94", True)


def test_host_lines_and_drive_replies():
    line = o.encode(o.torque_text(0, 0.25))
    assert line == b"c 0 0.250000*%d\n" % o.checksum(b"c 0 0.250000")
    assert o.encode("f 1", False) == b"f 1\n"
    reply = o.encode(f"{1.5:f} {-2.25:f}", True, b"\r\n")
    assert reply.endswith(b"\r\n") and reply.startswith(b"1.500000 -2.250000*")
    assert o.parse_feedback(reply.rstrip(b"\r\n")) == (1.5, -2.25)
    assert o.parse_feedback(b"0.000000 0.000000", with_checksum=False) == (0.0, 0.0)
    with pytest.raises(o.OdriveLineError, match="no checksum"):
        o.parse_feedback(b"0.000000 0.000000")  # the host asked with one: the reply has one
    for bad in (b"nan 0.0", b"1.0 inf", b"invalid motor 3", b"1.0", b"1 2 3"):
        with pytest.raises(o.OdriveLineError):
            o.parse_feedback(bad, with_checksum=False)


def test_drive_side_requests():
    r = o.parse_request(o.encode(o.torque_text(1, -0.2)).rstrip())
    assert r == o.Request("c", 1, ("-0.200000",), True)
    assert o.parse_request(b"f 0") == o.Request("f", 0, (), False)
    assert o.parse_request(b"u 0 ; feed") == o.Request("u", 0, (), False)
    assert o.parse_request(b"w axis0.requested_state 1").args == ("axis0.requested_state", "1")
    assert o.parse_request(b"  ") is None
    for line, reply in ((b"f 2", "invalid motor 2"), (b"c 0", "invalid command format"),
                        (b"c 0 nan", "invalid command format"), (b"zz", "unknown command"),
                        (b"c 0 0.1*1", None)):  # a wrong checksum: the drive stays silent
        with pytest.raises(o.OdriveLineError) as e:
            o.parse_request(line)
        assert e.value.reply == reply, line


def test_line_reader_splits_on_cr_and_lf_across_reads_and_drops_overlong_lines():
    rd = o.LineReader()
    assert rd.feed(b"1.0 2.0\r") == [b"1.0 2.0"]
    assert rd.feed(b"\n3.0 4") == []
    assert rd.feed(b".0\r\n") == [b"3.0 4.0"]
    assert rd.feed(b"x" * (o.MAX_LINE + 10)) == [] and rd.bad_lines == 1
    assert rd.feed(b"yyy\nf 0\n") == [b"f 0"]  # the rest of the long line went with it


lines = st.one_of(st.binary(max_size=80),
                  st.text(alphabet="cfuwrs 0123456789.-+eEnaif*;x\t", max_size=40)
                  .map(str.encode))


@settings(max_examples=600, deadline=None)
@given(lines)
def test_garbage_lines_raise_only_the_documented_error(line):
    for parse in (o.parse_request, lambda x: o.parse_feedback(x, True),
                  lambda x: o.parse_feedback(x, False), o.parse_value):
        try:
            parse(line)
        except o.OdriveLineError:
            pass


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=12))
def test_line_reader_never_raises_and_yields_no_line_ends(chunks):
    rd = o.LineReader()
    for c in chunks:
        for line in rd.feed(c):
            assert line and b"\r" not in line and b"\n" not in line


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_feedback_round_trip_within_the_six_decimals(pos, vel):
    wire = o.encode(f"{pos:f} {vel:f}", True, b"\r\n")
    got = o.LineReader().feed(wire)
    assert len(got) == 1
    p2, v2 = o.parse_feedback(got[0])
    assert abs(p2 - pos) <= 5e-7 + 1e-12 * abs(pos) and abs(v2 - vel) <= 5e-7 + 1e-12 * abs(vel)


# ---------------------------------------------------------------------- configuration
def _toml(tmp_path, **subs) -> Path:
    text = (ROOT / "hil/leg.toml").read_text()
    for a, b in subs.values():
        assert a in text, a
        text = text.replace(a, b)
    path = tmp_path / "odrive.toml"
    path.write_text(text)
    return path


ODRIVE = ('protocol = "binary"', 'protocol = "odrive"')


def test_turns_become_radians_through_the_belt(tmp_path):
    cfg = load_hil(_toml(tmp_path, p=ODRIVE))
    assert cfg.protocol == "odrive" and cfg.gear_ratio == 60.0
    # 30 motor turns behind 60:1 are half a knee turn; 0.25 pivot turns a quarter turn
    assert cfg.odrive_radians(0.25, 30.0) == pytest.approx((math.pi / 2, math.pi))
    cfg = replace(cfg, odrive_direction=(-1, -1), odrive_offset_turns=(0.1, 3.0),
                  zero_pose_rad=(math.pi / 2, 0.0))
    th = cfg.odrive_radians(0.1, 3.0 - 15.0)
    assert th == pytest.approx((math.pi / 2, math.pi / 2))
    assert cfg.odrive_turns(*th) == pytest.approx((0.1, 3.0 - 15.0))
    # knee resolution: one motor count through the belt
    assert cfg.resolution_rad[1] == pytest.approx(2 * math.pi / (8192 * 60))


def test_the_pivot_encoder_choice_is_checked(tmp_path):
    path = _toml(tmp_path, p=ODRIVE, q=('pivot_encoder = "axis:1"', 'pivot_encoder = "none"'))
    with pytest.raises(InputError, match=r"odrive\.pivot_encoder: expected 'axis:0' or "
                       r"'axis:1'.*cannot balance without theta1.*got 'none'"):
        load_hil(path)
    path = _toml(tmp_path, p=ODRIVE, q=('pivot_encoder = "axis:1"', 'pivot_encoder = "axis:0"'))
    with pytest.raises(InputError, match=r"odrive\.pivot_encoder: expected the encoder input "
                       r"of the other axis"):
        load_hil(path)
    path = _toml(tmp_path, q=("checksum = true", "checksum = 1"), r=("axis = 0", "axis = 2"))
    with pytest.raises(InputError) as e:
        load_hil(path)
    assert {p.field for p in e.value.problems} == {"odrive.checksum", "odrive.axis"}


def test_link_budget_counts_the_ascii_exchange(tmp_path):
    cfg = load_hil(_toml(tmp_path, p=ODRIVE))
    # "c 0 -0.221667*102\n" 18 + "f 0*118\n" 8 + "f 1*119\n" 8
    # + "-61.000000 -477.464829*NNN\r\n" 28 (motor: 60 turns + 1 ... at 50 rad/s * 60 / 2pi)
    # + "-1.000000 -7.957747*NNN\r\n" 25 (pivot)
    assert o.exchange_bytes(cfg) == 18 + 8 + 8 + 28 + 25
    assert link_budget_s(replace(cfg, baud=115200)) == pytest.approx(87 * 10 / 115200)
    assert o.exchange_bytes(replace(cfg, odrive_checksum=False)) == 87 - 3 * 4 - 2 * 4


def test_115200_baud_ascii_cannot_do_1khz_and_says_so_before_the_run(tmp_path):
    path = _toml(tmp_path, p=ODRIVE, b=("baud = 1000000", "baud = 115200"))
    r = subprocess.run([*CLI, "run", SCEN, "--json", "--quiet", "--plant",
                        "serial:/dev/null-never-opened", "--hil", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    rep = json.loads(r.stdout)
    assert r.returncode == 2 and rep["outcome"] == "bad_input", rep
    msg = rep["message"]
    # 87 bytes * 10 bits / 115200 baud = 7.552 ms: at most 132 Hz
    assert f"{path}: link.baud: expected" in msg, msg
    assert "7.552 ms" in msg and "at most 132 Hz" in msg and "got 115200" in msg, msg
    assert "1 ms (1000 Hz)" in msg and "at least 870000" in msg, msg


# ---------------------------------------------------------------------- over a real pty
def Emulator(hil: Path, *args: str) -> _Emulator:  # noqa: N802  (the ODrive emulator)
    return _Emulator(*args, protocol="odrive", hil=hil)


@pytest.fixture
def hil_toml(tmp_path) -> Path:
    path = _toml(tmp_path, p=ODRIVE)
    path.write_text(relax(path.read_text()))
    return path


@pytest.fixture(scope="module")
def built(fmu_path):
    return fmu_path("Leg")


def test_odrive_run_over_a_pty_matches_simulation_within_derived_bound(built, hil_toml,
                                                                       tmp_path):
    """2 s of leg_settle at 1 kHz (87 B a step fits 1 Mbaud): the HIL log follows the
    simulated one within hil/bound.py's bound, with the ODrive encoders' resolution."""

    sets = ["--set", "run.stop_time=2"]
    code, sim = run_cli(*sets, "--out", str(tmp_path / "sim.mcap"))
    assert code in (0, 1) and sim["fault"] is None, sim
    emu = Emulator(hil_toml)
    code, hil = emu.run(hil_toml, tmp_path / "hil.mcap", *sets)
    assert code in (0, 1) and hil["fault"] is None, hil
    link = hil["realtime"]["links"]["plant"]  # the round trips, read on the stepping thread
    ran = 2000 - hil["realtime"]["skipped_steps"]  # a stall of this machine may skip slots
    assert link["exchanges"] == ran and link["resends"] == 0 and link["bad_frames"] == 0, link
    assert 0 < link["round_trip_us"]["p50"] <= link["round_trip_us"]["max"], link
    assert emu.kinds()[:3] == ["configure", "closed_loop", "enabled"], emu.events
    disable = [e for e in emu.events if e["event"] == "disable"]
    assert len(disable) == 1 and disable[0]["torque"] == 0.0, emu.events
    summary = emu.events[-1]
    assert summary["bad_frames"] == 0 and summary["commands"] >= ran + 1, summary
    a, b = read_log(tmp_path / "sim.mcap"), read_log(tmp_path / "hil.mcap")
    assert b.complete and len(b["plant.theta1"]) == ran + 1
    err, bound = hil_error_and_bound(a, b, hil_toml)
    print(f"max |hil - sim| = {err.max(axis=1)} rad, worst err/bound {(err / bound).max():.3f}"
          f", realtime {hil['realtime']}")
    assert np.all(err <= bound), ((err / bound).max(), err.max(axis=1), bound.max(axis=1))
    assert np.ptp(a["plant.theta2"]) > 0.05
    # the commanded current: motor torque over the torque constant the drive reports ("%f")
    from hil.odrive_emulator import TORQUE_CONSTANT
    kt = float(f"{TORQUE_CONSTANT:f}")
    assert b["plant.current"][-1] == pytest.approx(b["controller.tau"][-1] / 60 / kt, rel=1e-9)


def test_dropped_link_exits_4_and_the_drive_watchdog_fires(built, hil_toml, tmp_path):
    emu = Emulator(hil_toml, "--fault", "drop@0.5")
    try:
        code, rep = run_cli("--set", "run.stop_time=3", "--plant", f"serial:{emu.port}",
                            "--hil", str(hil_toml), "--out", str(tmp_path / "x.mcap"))
        # the dropped drive runs on until its watchdog has zeroed the torque, then exits by
        # itself: wait for that (the host reads on its stepping thread and notices the drop
        # at once, so a SIGTERM here could beat the 0.3 s watchdog)
        emu.proc.wait(timeout=60)
    finally:
        emu.stop()
    assert code == 4 and rep["outcome"] == "link_lost", rep
    assert "watchdog" in emu.kinds(), emu.events  # nothing reaches a dropped drive
    wd = next(e for e in emu.events if e["event"] == "watchdog")
    assert wd["since_last_command_ms"] >= 300
    log = read_log(tmp_path / "x.mcap")
    assert log.complete
    assert any(e.kind == "fault" and e.data["kind"] == "link_lost" for e in log.events)


def test_killed_emulator_is_link_lost(built, hil_toml, tmp_path):
    emu = Emulator(hil_toml)
    try:
        proc = subprocess.Popen([*CLI, "run", SCEN, "--json", "--quiet", "--set",
                                 "run.stop_time=30", "--plant", f"serial:{emu.port}", "--hil",
                                 str(hil_toml), "--out", str(tmp_path / "x.mcap")], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:  # until the emulator says the drive is enabled
            if '"enabled"' in emu.proc.stdout.readline():
                break
        emu.proc.kill()
        out, err = proc.communicate(timeout=30)
    finally:
        emu.stop()
    rep = json.loads(out)
    assert proc.returncode == 4 and rep["outcome"] == "link_lost", (rep, err)
    assert read_log(tmp_path / "x.mcap").complete


def test_encoder_glitch_is_a_fault_and_the_drive_is_idled(built, hil_toml, tmp_path):
    emu = Emulator(hil_toml, "--fault", "glitch@0.3")
    code, rep = emu.run(hil_toml, tmp_path / "x.mcap", "--set", "run.stop_time=2")
    assert code == 3 and rep["fault"]["kind"] == "encoder_glitch", rep
    disable = [e for e in emu.events if e["event"] == "disable"]
    assert disable and disable[0]["torque"] == 0.0, emu.events  # c 0 0, then idle


def test_limits_and_nonfinite_checks_before_sending(built, hil_toml):
    emu = Emulator(hil_toml)
    cfg = load_hil(hil_toml)
    plant = o.OdrivePlant("plant", emu.port, cfg)
    try:
        plant.start(0)
        plant.step(0, 1_000_000, np.array([100.0, 0, 0]))
        assert plant._last_tau == pytest.approx(cfg.slew_nm_per_s * 1e-3)  # slew first
        for k in range(1, 6):
            plant.step(k * 1_000_000, 1_000_000, np.array([100.0, 0, 0]))
        assert plant._last_tau == cfg.torque_limit_nm
        with pytest.raises(ComponentError, match="nan"):
            plant.step(6_000_000, 1_000_000, np.array([math.nan, 0, 0]))
        plant.safe_stop()
        assert plant.stop_acknowledged
    finally:
        plant.close()
        emu.stop()
    summary = emu.events[-1]
    # start's c 0 0, six steps, safe_stop's c 0 0: the nan was never sent
    assert summary["commands"] == 8 and summary["bad_frames"] == 0, summary
    disable = [e for e in emu.events if e["event"] == "disable"]
    assert disable == [{"event": "disable", "t": disable[0]["t"], "torque": 0.0, "seq": 8}]


def test_emulate_refuses_an_amplifier_fault_it_could_not_report(hil_toml):
    r = subprocess.run([*CLI, "emulate", "--pty", "--protocol", "odrive", "--hil",
                        str(hil_toml), "--fault", "amp@1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--fault: amp: expected drop, stall, corrupt or glitch" \
        in r.stderr, r.stderr


def test_hil_zero_refuses_an_odrive_configuration(hil_toml):
    r = subprocess.run([*CLI, "hil", "zero", str(hil_toml), "--port", "loop://"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"{hil_toml}: link.protocol: expected 'binary'" in r.stderr, \
        r.stderr


def test_a_stale_reply_waiting_before_the_write_is_not_taken_as_feedback(tmp_path):
    """Over a real pty whose drive side this test plays: a feedback line already waiting
    when the host writes (a late reply of an earlier exchange) is dropped, and the two
    replies that follow the write are the ones taken (ASCII has no sequence numbers)."""
    import os
    import select
    import threading

    from hil.emulator import open_pty

    master, slave, path = open_pty()
    cfg = load_hil(_toml(tmp_path, p=ODRIVE))
    plant = o.OdrivePlant("plant", path, cfg)
    try:
        plant._open()
        os.write(master, o.encode("9.000000 0.000000", True, b"\r\n"))  # the stale line
        # it has reached the host's side (a pty passes bytes on asynchronously) before the
        # host writes; select only looks, the bytes stay for the host to read
        assert select.select([plant._fd], [], [], 5)[0]

        def drive():  # answer the two f requests of one exchange, after the host's write
            got = b""
            while got.count(b"\n") < 4:  # c, w (idle), f, f
                if select.select([master], [], [], 5)[0]:
                    got += os.read(master, 4096)
            os.write(master, o.encode("0.250000 0.000000", True, b"\r\n")
                     + o.encode("0.125000 0.000000", True, b"\r\n"))

        t = threading.Thread(target=drive, daemon=True)
        t.start()
        motor, pivot = plant._exchange(0.0, False, 5.0)
        t.join(5)
        assert (motor, pivot) == (0.25, 0.125) and plant.bad_frames == 0
    finally:
        plant.close()
        os.close(master)
        os.close(slave)
