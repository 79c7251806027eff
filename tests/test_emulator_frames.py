"""The emulator's frame counts (``testbench emulate`` summary line), over a real pty.

``bad_frames`` counts the frames the board *received* that failed their check (COBS,
CRC, length, type); ``corrupted`` counts the frames it *sent* with a bit flipped on purpose
(``--fault corrupt:R``), which the host counts as its own ``bad_frames``
(``realtime.links.plant.bad_frames`` of ``testbench run --json``). Before, a corrupt run
showed ``bad_frames: 0`` on the board and nothing else, which read as "the fault did
nothing". Oracle for the host's count: each flipped bit spoils its own frame, or splits it
in two bad pieces when it makes a zero byte (COBS delimiter), so the host sees between one
and two bad frames per corrupted frame it read (the last reply may go unread).
"""

from __future__ import annotations

import serial

from hil import protocol as p
from tests.hil_compare import ROOT, Emulator, relax



def test_the_board_counts_the_bad_frames_it_receives(fmu_path):
    fmu_path("Leg")
    emu = Emulator()
    garbage = [b"\x05\x01\x02\x03\x04\x00",  # a COBS frame whose CRC fails
               b"\x02\xff\x00",  # too short to be a message
               b"\x01" * 10 + b"\x00"]  # zeros encoded, no valid type
    try:
        with serial.serial_for_url(emu.port, timeout=5) as port:
            for g in garbage:
                port.write(g)
            port.write(p.encode(p.Configure(1, 300_000, 4096, 4096)))
            reader = p.FrameReader()
            got = []
            while not got:  # the ack comes after the board has read all that came before
                chunk = port.read(64)
                assert chunk, "no configure acknowledgement"
                got = reader.feed(chunk)
    finally:
        events = emu.stop()
    summary = [e for e in events if e["event"] == "summary"][-1]
    assert isinstance(got[0], p.ConfigAck)
    assert summary["bad_frames"] == len(garbage) and summary["corrupted"] == 0


def test_a_corrupt_fault_is_counted_by_the_board_and_the_host(fmu_path, tmp_path):
    fmu_path("Leg")
    hil = tmp_path / "leg.toml"  # every safe stop of both host profiles, the watchdogs
    hil.write_text(relax((ROOT / "hil/leg.toml").read_text()))
    emu = Emulator("--fault", "corrupt:0.05")
    code, rep = emu.run(hil, tmp_path / "corrupt.mcap", "--set", "run.stop_time=3")
    summary = [e for e in emu.events if e["event"] == "summary"][-1]
    assert rep["realtime"], rep
    host = rep["realtime"]["links"]["plant"]["bad_frames"]
    assert summary["corrupted"] >= 1 and summary["bad_frames"] == 0
    assert summary["corrupted"] - 1 <= host <= 2 * summary["corrupted"], (summary, host)
