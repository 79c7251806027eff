"""What the binary-board and the ODrive pty tests share: the emulator process, the CLI run,
and the sim-versus-HIL check.

The HIL row at t_{k+1} is the pose at ~t_k; the sim row at t_k is the state at t_k (row 0 =
t0). Rows are paired by time: a HIL run with the ``skip`` overrun policy has no rows for the
slots it skipped. The bound is ``hil.bound.hil_bound_series`` (quantisation of both encoder
paths + one step of latency, with the per-step lateness and compute time the run logged, the
periods skipped before a step as more of its age, and the emulator's one tick of reading
age); the loop is the one the run closed: the scenario's controller (LQR or μ, its
``linear()``, 1 kHz at θ1o = 90°) with the linearised leg.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCEN = "scenarios/leg_settle.toml"  # starts 1 deg / -4.7 deg off equilibrium
CLI = [sys.executable, "-m", "testbench.cli"]


def relax(text: str, **keys) -> str:
    """hil/leg.toml's text with the safe stops (both host profiles) and the watchdogs raised
    for a shared, loaded test machine: host 200 ms, board 300 ms, 100000 consecutive
    overruns or skipped periods; ``keys`` set more (``key=value`` TOML text, every line of
    that key, in whichever table)."""
    keys = {"overrun_limit": "100000", "skip_limit": "100000", "host_watchdog_ms": "200",
            "board_watchdog_ms": "300", **keys}
    for key, value in keys.items():
        text, n = re.subn(rf"^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text, flags=re.M)
        assert n, f"hil/leg.toml has no {key}"
    return text


class Emulator:
    """`testbench emulate --pty` serving SCEN (``protocol``/``hil`` for the ODrive); its
    stdout event lines, read at ``stop``, witness what the board saw."""

    def __init__(self, *args: str, protocol: str | None = None, hil: Path | None = None):
        extra = (["--protocol", protocol] if protocol else []) + (["--hil", str(hil)] if hil
                                                                    else [])
        self.proc = subprocess.Popen([*CLI, "emulate", "--pty", *extra, "--scenario", SCEN,
                                      *args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("PORT "), line + self.proc.stderr.read()
        self.port = line.split(None, 1)[1].strip()
        self.events: list[dict] = []

    def stop(self) -> list[dict]:
        if self.proc.returncode is not None and self.events:
            return self.events  # stopped already
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=10)
        self.events = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
        return self.events

    def kinds(self) -> list[str]:
        return [e["event"] for e in self.events]

    def run(self, hil: Path, out: Path, *args: str, scenario: str = SCEN) -> tuple[int, dict]:
        """`testbench run SCENARIO --plant serial:<this pty> --hil HIL --out OUT ARGS`, then
        stop (always, so the board's events are read): (exit code, the run's JSON object).
        SCENARIO must start the leg where SCEN, which the emulator serves, does."""
        try:
            return run_cli(*args, "--plant", f"serial:{self.port}", "--hil", str(hil),
                           "--out", str(out), scenario=scenario)
        finally:
            self.stop()


def run_cli(*args: str, timeout: float = 60, scenario: str = SCEN) -> tuple[int, dict]:
    """`testbench run SCENARIO --json --quiet ARGS`: (exit code, the JSON object)."""
    r = subprocess.run([*CLI, "run", scenario, "--json", "--quiet", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    return r.returncode, json.loads(r.stdout)


def hil_error_and_bound(sim, hil_log, hil_toml,
                        scenario: str = SCEN) -> tuple[np.ndarray, np.ndarray]:
    """(|θ_hil − θ_sim|, bound), each 2 × n, from two logs read with ``read_log``; the loop
    is ``scenario``'s controller (as assembled for the run) with the linearised leg."""
    from hil.bound import hil_bound_series
    from hil.config import load_hil
    from rigs.leg.assemble import assemble
    from testbench.scenario import load_scenario

    a, b = sim, hil_log
    dt_ns = 1_000_000
    t_hil = b.channels["plant"].t_ns[1:]
    assert np.array_equal(a.channels["plant"].t_ns, np.arange(len(a["plant.theta1"])) * dt_ns)
    at = t_hil // dt_ns - 1  # the sim row at t_k for the HIL row at t_{k+1}
    th_sim = np.stack([a["plant.theta1"][at], a["plant.theta2"][at]])
    th_hil = np.stack([b["plant.theta1"][1:], b["plant.theta2"][1:]])
    dtheta = np.maximum(np.abs(np.diff(th_sim, prepend=th_sim[:, :1])),
                        np.abs(np.diff(th_hil, prepend=th_hil[:, :1])))
    u = b["controller.tau"][1:]
    du = np.abs(np.diff(u, prepend=u[0]))
    clock = b.channels["clock"].outputs
    skipped = clock["skipped"][1:] if "skipped" in clock else 0.0
    delay = (b["clock.lateness_us"][1:] + b["clock.compute_us"][1:]) * 1e-6 + skipped * 1e-3
    cfg = load_hil(hil_toml)
    controller = assemble(load_scenario(str(ROOT / scenario), [])).system.component("controller")
    bound = hil_bound_series(controller, 1e-3, (0.000125, 0.000025), cfg.resolution_rad,
                             dtheta, du, delay, 2e-4)
    return np.abs(th_hil - th_sim), bound
