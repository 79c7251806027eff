"""What the HIL benches share: a bench copy of hil/leg.toml and a run against the emulator.

``bench_hil_toml`` writes hil/leg.toml with the safe stops of both host profiles (overrun and
skip limits) and both watchdogs raised (host 300 ms, board 400 ms), so a stall is measured
instead of ending the run (the real-time criteria stay as shipped: they judge it), and
optionally the run loop pinned to the last CPU and another overrun policy. ``emulator`` starts
``testbench emulate --pty`` (pinned to CPU 0 when asked) and yields its port; on leaving it
stops the emulator and keeps its stdout (its JSON event lines) in ``.events``.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "testbench.cli"]


def bench_hil_toml(path: Path, pin: bool, policy: str | None = None) -> Path:
    text = (ROOT / "hil/leg.toml").read_text()
    # every profile's safe stops (hil/leg.toml [realtime.strict], [realtime.shared])
    edits = {"overrun_limit": "1000000000", "skip_limit": "1000000000",
             "host_watchdog_ms": "300", "board_watchdog_ms": "400"}
    for key, value in edits.items():
        text, n = re.subn(rf"^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text, flags=re.M)
        assert n, f"hil/leg.toml no longer holds {key}"
    if policy is not None:
        a = 'overrun_policy = "skip"'
        assert a in text, f"hil/leg.toml no longer holds {a!r}"
        text = text.replace(a, f'overrun_policy = "{policy}"')
    if pin:
        text = text.replace("[realtime]\n", "[realtime]\ncpu = -1\n")
    path.write_text(text)
    return path


class Emulator:
    def __init__(self):
        self.port = ""
        self.events: list[dict] = []


@contextlib.contextmanager
def emulator(scenario: str | Path, faults: list[str] = (), pin: bool = True):
    """``testbench emulate --pty --scenario S [--fault F]...`` for the block's duration."""
    emu = Emulator()
    args = [a for f in faults for a in ("--fault", f)] + (["--cpu", "0"] if pin else [])
    proc = subprocess.Popen([*CLI, "emulate", "--pty", "--scenario", str(scenario), *args],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    emu.port = proc.stdout.readline().split()[1]
    try:
        yield emu
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        emu.events = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
