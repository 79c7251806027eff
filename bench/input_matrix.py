"""Every reproduction of issue 18 §2 and §3, run on the current code: bad inputs, signals,
unusable FMUs, damaged logs, HIL kills. Prints one row per case and the tally the issue asks
for: inputs tried, clean exits (the expected code, no traceback, the field or file named),
tracebacks, hangs, and data lost.

    .venv/bin/python bench/input_matrix.py [--only WORD] [--skip-hil] [--timeout S]

``--only WORD`` runs the cases whose group or name contains WORD (e.g. ``log``, ``signal``);
``--skip-hil`` leaves out the cases over the emulator's pty. Each case is a real subprocess
of ``testbench`` with a timeout (a hang is a case that ran out of it). A case's "expected"
is what docs/CLI.md and the brief say: 2 for bad input (naming the file or field), 3 for a
component fault (naming the component), 130 for an interrupt, and for a damaged log what
``recover`` keeps of it. Takes a few minutes (about 70 CLI start-ups); it is an audit, not a
test: tests/test_*.py hold one regression test per class.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
CLI = [sys.executable, "-m", "testbench.cli"]
LEG = "scenarios/leg_disturbance.toml"
SETTLE = "scenarios/leg_settle.toml"
REF = ROOT.parent / "shared" / "fmus"
if not REF.is_dir():  # a git worktree: beside the main checkout
    REF = Path("/work/shared/fmus")
TRACE = "Traceback (most recent call last)"

USER_MODULE = '''
import math
import numpy as np

TEQ = 1.33470936


class Ctl:
    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, mode):
        self.name, self.mode = "controller", mode

    def start(self, t0_ns):
        if self.mode == "start_raises":
            raise RuntimeError("no licence for this controller")
        return np.array([TEQ])

    def step(self, t_ns, dt_ns, u):
        if t_ns >= 100_000_000:
            if self.mode == "nan":
                return np.array([math.nan])
            if self.mode == "inf":
                return np.array([math.inf])
            if self.mode == "none":
                return None
        return np.array([TEQ])

    def safe_stop(self):
        pass

    def close(self):
        pass


def make(ctx, params):
    return Ctl(params.get("mode", "ok"))


def make42(ctx, params):
    return 42
'''


@dataclass
class Row:
    group: str
    name: str
    expected: str
    rc: int | None
    clean: bool
    traceback: bool
    hang: bool
    lost: str = ""
    note: str = ""


@dataclass
class Ran:
    rc: int | None
    out: str
    err: str
    hang: bool
    rss_mb: float
    wall_s: float


def cli(args: list[str], timeout: float, env: dict | None = None, signal_after: float | None
        = None, sig: int = signal.SIGINT, wait_for: Path | None = None) -> Ran:
    """A testbench subprocess; ``signal_after`` s (after ``wait_for`` exists, if given) it
    gets ``sig``. Its peak RSS from wait4."""
    t0 = time.monotonic()
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        p = subprocess.Popen([*CLI, *args], cwd=ROOT, stdout=fo, stderr=fe,
                             env={**os.environ, **(env or {})})
        done: list = []  # (status, rusage) once reaped: only wait4 reaps it (rusage)

        def alive() -> bool:
            if not done:
                pid, status, ru = os.wait4(p.pid, os.WNOHANG)
                if pid:
                    done.append((status, ru))
            return not done

        if signal_after is not None:
            if wait_for is not None:
                while not wait_for.exists() and alive() and time.monotonic() - t0 < timeout:
                    time.sleep(0.01)
            time.sleep(signal_after)
            if alive():
                p.send_signal(sig)
        hang = False
        while alive() and time.monotonic() < t0 + timeout:
            time.sleep(0.02)
        if not done:
            hang = True
            p.kill()
            _, status, ru = os.wait4(p.pid, 0)
            done.append((status, ru))
        status, ru = done[0]
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0), fe.seek(0)
        return Ran(None if hang else p.returncode, fo.read(), fe.read(), hang,
                   ru.ru_maxrss / 1024, time.monotonic() - t0)


def one_json(out: str) -> dict | None:
    lines = [x for x in out.splitlines() if x.strip()]
    try:
        return json.loads(lines[0]) if len(lines) == 1 else None
    except json.JSONDecodeError:
        return None


class Matrix:
    def __init__(self, tmp: Path, timeout: float, only: str | None, hil: bool):
        self.tmp, self.timeout, self.only, self.hil = tmp, timeout, only, hil
        self.rows: list[Row] = []
        (tmp / "harden_ctl.py").write_text(textwrap.dedent(USER_MODULE))
        self.env = {"PYTHONPATH": f"{tmp}{os.pathsep}{ROOT}"}
        self.n = 0
        self.last_doc: dict = {}

    def wanted(self, group: str, name: str) -> bool:
        return self.only is None or self.only in group or self.only in name

    def out(self) -> str:
        self.n += 1
        return str(self.tmp / f"r{self.n}.mcap")

    def expect(self, group: str, name: str, args: list[str], code: int, names: list[str],
               json_out: bool = True, **kw) -> Ran | None:
        """Run; clean = exit ``code``, every string of ``names`` in stderr (or the JSON), no
        traceback, and with --json exactly one JSON object on stdout with that exit_code."""
        if not self.wanted(group, name):
            return None
        argv = [*args, "--json"] if json_out else args
        r = cli(argv, kw.pop("timeout", self.timeout), env=self.env, **kw)
        doc = one_json(r.out) if json_out else None
        self.last_doc = doc or {}
        text = r.err + r.out
        missing = [s for s in names if s not in text]
        ok = (r.rc == code and not missing and TRACE not in r.err
              and (not json_out or (doc is not None and doc.get("exit_code") == code)))
        note = f"missing {missing}" if missing else ""
        if json_out and doc is None:
            note += " no single JSON object on stdout"
        if "None" in r.err and ok:
            note += " 'None' in a message"
        self.rows.append(Row(group, name, str(code), r.rc, ok and "'None'" not in note,
                             TRACE in r.err, r.hang, note=note.strip()))
        return r

    # ------------------------------------------------------------------ §2 inputs
    def huge_values(self) -> None:
        g = "2 huge values"
        for key, field in (("run.stop_time=1e300", "run.stop_time"),
                           ("run.step=1e300", "run.step"),
                           ("disturbance[0].start=1e300", "disturbance[0].start"),
                           ("disturbance[0].duration=1e300", "disturbance[0].duration"),
                           ("run.stop_time=1e9", "run.stop_time"),
                           ("initial.theta2_deg=1e300", "initial.theta2_deg"),
                           ("initial.omega1=1e300", "initial.omega1"),
                           ("run.theta1o_deg=1e300", "run.theta1o_deg"),
                           ("sensors.theta1_noise_std=1e300", "sensors.theta1_noise_std"),
                           ("sensors.theta2_resolution=1e300", "sensors.theta2_resolution"),
                           ("sensors.seed=-1", "sensors.seed"),
                           ("plant.M1=-5", "plant.M1"), ("plant.M1=1e300", "plant.M1"),
                           ("plant.theta1_0=nan", "plant.theta1_0"),
                           ("disturbance[0].amplitude=1e300", "disturbance[0].amplitude"),
                           ("run.step=1e-6", "run.step")):
            self.expect(g, f"run --set {key}", ["run", LEG, "--set", key, "--out",
                                                self.out()], 2, [field])
        if self.wanted(g, "validate --set run.stop_time=1e6"):
            r = cli(["validate", LEG, "--set", "run.stop_time=1e6", "--json"], self.timeout)
            ok = r.rc in (0, 2) and TRACE not in r.err and r.rss_mb < 1000
            self.rows.append(Row(g, "validate --set run.stop_time=1e6", "0 or 2, < 1 GB", r.rc,
                                 ok, TRACE in r.err, r.hang,
                                 note=f"peak RSS {r.rss_mb:.0f} MB, {r.wall_s:.1f} s"))
        if self.wanted(g, "run --set run.stop_time=1e5"):
            out = Path(self.out())
            r = cli(["run", LEG, "--set", "run.stop_time=1e5", "--out", str(out), "--json"],
                    self.timeout, signal_after=3.0, wait_for=out)
            doc = one_json(r.out) or {}
            refused = r.rc == 2 and "run.stop_time" in r.err  # too long to record: a bound
            ok = (r.rc == 130 or refused) and TRACE not in r.err and r.rss_mb < 1000 \
                and doc.get("exit_code") == r.rc
            self.rows.append(Row(g, "run --set run.stop_time=1e5, SIGINT 3 s in",
                                 "130 or 2 (bounded), < 1 GB", r.rc, ok, TRACE in r.err, r.hang,
                                 note=f"peak RSS {r.rss_mb:.0f} MB" + (
                                     "; " + r.err.strip().splitlines()[-1][:80] if refused
                                     else "")))

    def controllers(self) -> None:
        g = "2 controllers"
        self.expect(g, "factory returning 42", ["run", LEG, "--set",
                    'controller.type="harden_ctl:make42"', "--out", self.out()], 2,
                    ["controller.type", "harden_ctl:make42", "42"])
        for mode, said in (("nan", "nan"), ("inf", "inf"), ("none", "None")):
            self.expect(g, f"controller output {mode}", [
                "run", LEG, "--set", 'controller.type="harden_ctl:make"', "--set",
                f'controller.mode="{mode}"', "--set", "run.stop_time=1", "--out", self.out()],
                3, ["controller"])
            fault = self.last_doc.get("fault") or {}
            if self.wanted(g, f"controller output {mode}") and \
                    fault.get("component") != "controller":
                self.rows[-1].clean = False
                self.rows[-1].note += f" fault attributed to {fault.get('component')!r}"

    def signals(self) -> None:
        g = "2 signals"
        for sig in (signal.SIGINT, signal.SIGTERM):
            for after in (0.02, 0.05, 0.1, 0.2, 0.4, 0.8, 1.2, 3.0):
                name = f"{signal.Signals(sig).name} {after:g} s after start"
                if not self.wanted(g, name):
                    continue
                out = Path(self.out())
                r = cli(["run", LEG, "--set", "run.stop_time=5", "--out", str(out), "--json"],
                        self.timeout, signal_after=after, sig=sig)
                doc = one_json(r.out) or {}
                said = "no log" in r.err or out.exists() or doc.get("log")
                readable = True
                if out.exists() and out.stat().st_size:
                    rv = cli(["review", str(out), "--json"], self.timeout)
                    readable = rv.rc in (0, 1, 3) and TRACE not in rv.err
                ok = r.rc == 130 and TRACE not in r.err and doc.get("exit_code") == 130 \
                    and bool(said) and readable
                self.rows.append(Row(g, name, "130", r.rc, ok, TRACE in r.err, r.hang,
                                     note=("log " + ("readable" if readable else "UNREADABLE"))
                                     if out.exists() else "no log, said"))

    def fmus(self) -> None:
        g = "2 unusable FMUs"
        leg = ROOT / "build/fmus/Leg.fmu"
        so = "binaries/linux64/Leg.so"
        variants = {
            "path traversal entry": dict(add=[("../evil.txt", b"x")]),
            "no binary for this platform": dict(drop=("binaries/linux64",),
                                                add=[("binaries/win64/Leg.dll", b"MZ")]),
            "32-bit binary": dict(edit=lambda n, d: d[:4] + b"\x01" + d[5:] if n == so else d),
            "truncated binary": dict(edit=lambda n, d: d[:4096] if n == so else d),
            "no modelDescription.xml": dict(drop=("modelDescription.xml",)),
        }
        for name, kw in variants.items():
            bad = self.tmp / f"{name.replace(' ', '_')}.fmu"
            rewrite(leg, bad, **kw)
            self.expect(g, f"leg --plant {name}", ["run", LEG, "--plant", f"fmu:{bad}",
                                                   "--out", self.out()], 2, [str(bad)])
            self.expect(g, f"run FMU alone: {name}", ["run", str(bad), "--out", self.out()],
                        2, [bad.name])
        text = self.tmp / "text.fmu"
        text.write_text("not a zip")
        self.expect(g, "not a zip", ["run", str(text), "--out", self.out()], 2, ["text.fmu"])
        vdp = REF / "fmi2" / "VanDerPol.fmu"
        if vdp.is_file():
            for key, field in (("mu=1e300", "parameters.mu"), ("mu=nan", "parameters.mu"),
                               ("mu=-inf", "parameters.mu"), ("x0=1e300", "start.x0"),
                               ("x1=-1e300", "start.x1")):
                self.expect(g, f"VanDerPol.fmu --set {key}", [
                    "run", str(vdp), "--set", key, "--stop-time", "1", "--out", self.out()],
                    2, [field])
        biped = ROOT / "build/fmus/Biped.fmu"
        for key in ("theta1d=2", "m=-1"):
            self.expect(g, f"Biped.fmu refuses {key} at initialisation", [
                "run", str(biped), "--set", key, "--stop-time", "0.1", "--out", self.out()], 2,
                ["Biped.fmu", f"Biped.{key.partition('=')[0]}"])
        self.expect(g, "biped walk --set plant.theta1d=2", [
            "run", "scenarios/biped_walk.toml", "--set", "plant.theta1d=2.0", "--out",
            self.out()], 2, ["plant.theta1d"])

    def accepted(self) -> None:
        g = "2 accepted without a word"
        for key, what in (("disturbance[0].start=60", "after"),
                          ("disturbance[2].duration=20", "after"),
                          ("disturbance[1].start=17.5", "overlap")):
            if not self.wanted(g, key):
                continue
            r = cli(["validate", LEG, "--set", key, "--json"], self.timeout)
            doc = one_json(r.out) or {}
            sc = (doc.get("scenarios") or [{}])[0]
            said = r.rc == 2 or bool(sc.get("warnings"))
            self.rows.append(Row(g, f"validate --set {key}", "2 or a warning", r.rc,
                                 said and TRACE not in r.err, TRACE in r.err, r.hang,
                                 note="; ".join(sc.get("warnings") or sc.get("problems")
                                                or [])[:90]))
        self.expect(g, "emulate --fault stall@1:-0.1", ["emulate", "--pty", "--fault",
                    "stall@1:-0.1"], 2, ["stall"], json_out=False)
        g = "2 shortened runs"
        if self.wanted(g, "validate stop_time=3"):
            r = cli(["validate", LEG, "--set", "run.stop_time=3"], self.timeout)
            ok = r.rc == 0 and "not evaluated" in r.err
            self.rows.append(Row(g, "validate --set run.stop_time=3", "0, says not evaluated",
                                 r.rc, ok, TRACE in r.err, r.hang, note=r.err.strip()[-90:]))
        if self.wanted(g, "run stop_time=3"):
            r = cli(["run", LEG, "--set", "run.stop_time=3", "--json", "--out", self.out()],
                    self.timeout)
            doc = one_json(r.out) or {}
            ok = doc.get("outcome") != "passed" and len(doc.get("criteria_not_evaluated",
                                                               [])) == 3
            self.rows.append(Row(g, "run --set run.stop_time=3", "not 'passed', 3 not "
                                 "evaluated", r.rc, ok, TRACE in r.err, r.hang,
                                 note=f"{doc.get('outcome')}: {doc.get('criteria_not_evaluated')}"))

    # ------------------------------------------------------------------ §3 logs
    def logs(self) -> None:
        from mcap.reader import make_reader

        g = "3 logs"
        if not any(self.wanted(g, n) for n in ("flip", "zero", "magic", "unwritable",
                                                "step 0", "kill")):
            return
        sim = self.tmp / "sim.mcap"
        r = cli(["run", LEG, "--out", str(sim), "--quiet"], self.timeout * 2)
        with open(sim, "rb") as f:
            total = make_reader(f).get_summary().statistics.message_count
        data = sim.read_bytes()
        first_chunk = data.index(b"\x06", 8 + 9)  # the first Chunk record (opcode 6)
        cases = {}
        flip = bytearray(data)
        flip[first_chunk + 9 + 40 + 3 + 100] ^= 0xFF
        cases["one flipped byte in the first chunk"] = flip
        zero = bytearray(data)
        zero[len(data) // 2:len(data) // 2 + 20_000] = bytes(20_000)
        cases["20 kB zeroed in the middle"] = zero
        cases["last magic byte missing"] = bytearray(data[:-1])
        for name, damaged in cases.items():
            if not self.wanted(g, name):
                continue
            bad, fixed = self.tmp / "damaged.mcap", self.tmp / "fixed.mcap"
            bad.write_bytes(bytes(damaged))
            fixed.unlink(missing_ok=True)
            rr = cli(["recover", str(bad), str(fixed), "--json"], self.timeout)
            doc = one_json(rr.out) or {}
            kept = doc.get("messages", 0)
            rv = cli(["review", str(bad), "--json"], self.timeout)
            rdoc = one_json(rv.out) or {}
            ok = rr.rc == 0 and TRACE not in rr.err + rv.err and rv.rc in (0, 1) \
                and rdoc.get("complete") is False and kept >= 0.95 * total
            self.rows.append(Row(g, name, "recover keeps the rest; review reads it, "
                                 "complete false", rr.rc, ok, TRACE in rr.err + rv.err,
                                 rr.hang or rv.hang, lost=f"{total - kept} of {total} messages",
                                 note=f"review exit {rv.rc}, complete={rdoc.get('complete')}"))
        for target in ("/proc/x.mcap", str(self.tmp), "/dev/full", str(self.tmp / ("n" * 300))):
            self.expect(g, f"recover to unwritable {target[:24]}...", ["recover", str(sim),
                        target], 2, ["cannot write"])
        self.step0()
        self.killed(total)

    def step0(self) -> None:
        g = "3 logs"
        cases = {
            "serial:/dev/nonexistent": ["--plant", "serial:/dev/nonexistent"],
            "serial:loop://": ["--plant", "serial:loop://"],
            "controller start() raises": ["--set", 'controller.type="harden_ctl:make"',
                                          "--set", 'controller.mode="start_raises"'],
        }
        for name, extra in cases.items():
            name = f"fault at step 0 ({name}), then review"
            if not self.wanted(g, name):
                continue
            out = Path(self.out())
            r = cli(["run", SETTLE, *extra, "--out", str(out), "--json"], self.timeout,
                    env=self.env)
            doc = one_json(r.out) or {}
            if not out.exists():
                ok = r.rc == 2 and TRACE not in r.err
                self.rows.append(Row(g, name, "bad input (no log) or a log review shows",
                                     r.rc, ok, TRACE in r.err, r.hang, note="no log (exit 2)"))
                continue
            rv = cli(["review", str(out), "--json"], self.timeout)
            rdoc = one_json(rv.out) or {}
            shows = bool(rdoc.get("faults")) or "fault" in rv.err
            ok = r.rc in (2, 3, 4) and rv.rc in (0, 1, 2, 3, 4) and shows and \
                TRACE not in r.err + rv.err
            self.rows.append(Row(g, name, "review shows the fault", r.rc, ok,
                                 TRACE in r.err + rv.err, r.hang or rv.hang,
                                 note=f"run {doc.get('outcome')}, review exit {rv.rc}"))

    def killed(self, total: int) -> None:
        g = "3 logs"
        for sig in (signal.SIGKILL, signal.SIGINT, signal.SIGTERM):
            name = f"{signal.Signals(sig).name} mid-run, recover, review"
            if not self.wanted(g, name):
                continue
            out, fixed = Path(self.out()), self.tmp / "killed_fixed.mcap"
            r = cli(["run", LEG, "--out", str(out), "--quiet"], self.timeout,
                    signal_after=2.0, sig=sig, wait_for=out)
            fixed.unlink(missing_ok=True)
            rr = cli(["recover", str(out), str(fixed), "--json"], self.timeout)
            rv = cli(["review", str(fixed), "--json"], self.timeout)
            rdoc = one_json(rv.out) or {}
            warned = "times decrease" in rv.err
            ok = rr.rc == 0 and not warned and TRACE not in rr.err + rv.err
            self.rows.append(Row(g, name, "recovered, no time warning", r.rc, ok,
                                 TRACE in rr.err + rv.err, r.hang or rr.hang,
                                 lost=f"log ends at {rdoc.get('duration_s')} s of 50",
                                 note="warned" if warned else ""))

    # ------------------------------------------------------------------ HIL
    def hil_cases(self) -> None:
        if not self.hil:
            return
        from tests.hil_compare import Emulator, relax

        g = "3 HIL"
        hil = self.tmp / "leg.toml"
        hil.write_text(relax((ROOT / "hil/leg.toml").read_text()))
        if self.wanted(g, "corrupt"):
            emu = Emulator("--fault", "corrupt@0.5:0.05")
            try:
                r = cli(["run", SETTLE, "--plant", f"serial:{emu.port}", "--hil", str(hil),
                         "--out", self.out(), "--json", "--set", "run.stop_time=2"],
                        self.timeout)
            finally:
                events = emu.stop()
            summ = [e for e in events if e.get("event") == "summary"]
            s = summ[-1] if summ else {}
            ok = s.get("corrupted", 0) > 0 and TRACE not in r.err
            self.rows.append(Row(g, "emulate --fault corrupt@0.5:0.05: counts", "corrupted > 0",
                                 r.rc, ok, TRACE in r.err, r.hang,
                                 note=f"corrupted {s.get('corrupted')}, bad_frames "
                                      f"{s.get('bad_frames')}, run {(one_json(r.out) or {}).get('outcome')}"))
        if self.wanted(g, "kill -9"):
            out, fixed = Path(self.out()), self.tmp / "hil_fixed.mcap"
            emu = Emulator()
            try:
                r = cli(["run", SETTLE, "--plant", f"serial:{emu.port}", "--hil", str(hil),
                         "--out", str(out), "--quiet", "--set", "run.stop_time=60"],
                        self.timeout, signal_after=4.0, sig=signal.SIGKILL, wait_for=out)
            finally:
                events = emu.stop()
            commands = ([e for e in events if e.get("event") == "summary"] or [{}])[-1].get(
                "commands", 0)
            rr = cli(["recover", str(out), str(fixed), "--json"], self.timeout)
            doc = one_json(rr.out) or {}
            steps = (doc.get("per_topic") or {}).get("/plant", 1) - 1
            ok = rr.rc == 0 and TRACE not in rr.err and commands - steps < 500
            self.rows.append(Row(g, "kill -9 of a HIL run, recover", "rest recovered", r.rc, ok,
                                 TRACE in rr.err, r.hang,
                                 lost=f"{commands - steps} of {commands} steps "
                                      f"({commands - steps} ms)"))


def rewrite(src: Path, dst: Path, edit=None, drop=(), add=()) -> Path:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zi.read(item.filename)
            zo.writestr(item, edit(item.filename, data) if edit else data)
        for name, data in add:
            zo.writestr(name, data)
    return dst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help="run only the cases whose group or name contains this")
    ap.add_argument("--skip-hil", action="store_true", help="leave out the HIL cases")
    ap.add_argument("--timeout", type=float, default=180.0, help="s per command (a hang)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="input_matrix_") as d:
        m = Matrix(Path(d), a.timeout, a.only, not a.skip_hil)
        t0 = time.monotonic()
        for part in (m.huge_values, m.controllers, m.signals, m.fmus, m.accepted, m.logs,
                     m.hil_cases):
            part()
        rows = m.rows
    print(f"| group | case | expected | exit | clean | traceback | hang | data lost | note |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r.group} | {r.name} | {r.expected} | {r.rc} | {'yes' if r.clean else 'NO'}"
              f" | {'YES' if r.traceback else ''} | {'YES' if r.hang else ''} | {r.lost} | "
              f"{r.note} |")
    bad2 = [r for r in rows if r.expected == "2"]
    print(f"\ninputs tried {len(rows)}; clean {sum(r.clean for r in rows)} (of the "
          f"{len(bad2)} bad inputs, {sum(r.clean for r in bad2)} clean exit 2); tracebacks "
          f"{sum(r.traceback for r in rows)}; hangs {sum(r.hang for r in rows)}; not clean "
          f"{sum(not r.clean for r in rows)}; {time.monotonic() - t0:.0f} s")
    return 0 if all(r.clean for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
