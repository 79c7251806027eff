"""SIGINT and SIGTERM at every moment of ``testbench run``: real subprocesses, the real Leg FMU,
the logs read back with ``testbench.log.logread``.

Oracles: ../shared/CLI.md (exit 130 "interrupted"; with ``--json`` one JSON object on stdout
whatever the outcome) and the brief's promise: no traceback, and a readable log, or none and
the message says so. The moment a signal arrives is made certain, not timed: a user controller
(plugged in by import path) writes a marker file when it reaches the phase under test (its
factory runs while the scenario is assembled; its ``start`` while the run starts; a step in
the loop; its ``close`` while the run is being finished) and then lingers there, and the test
sends the signal only once the marker exists. "During imports" is when the process has mapped
numpy's extension module but the factory's marker does not exist yet (checked afterwards).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from testbench.log.logread import read_log

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 300  # start-up imports take seconds on a loaded 2-core machine

USER_MODULE = '''
import time
from pathlib import Path

import numpy as np

TEQ = 1.33470936  # the leg's equilibrium torque at theta1o = 90 deg (run metadata)


class Lingering:
    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, mode, marks):
        self.name, self.mode, self.marks = "controller", mode, Path(marks)

    def _mark(self, what, linger):
        (self.marks / what).touch()
        time.sleep(linger)

    def start(self, t0_ns):
        if self.mode == "start":
            self._mark("start", 3.0)
        return np.array([TEQ])

    def step(self, t_ns, dt_ns, u):
        if self.mode in ("loop", "finish") and t_ns == 200_000_000:
            self._mark("loop", 0.0)
        return np.array([TEQ])

    def safe_stop(self):
        pass

    def close(self):
        if self.mode == "finish":
            self._mark("close", 2.0)


def factory(ctx, params):
    marks = Path(params["marks"])
    (marks / "factory_reached").touch()
    if params["mode"] == "factory":
        (marks / "factory").touch()
        time.sleep(3.0)
    return Lingering(params["mode"], marks)
'''

SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}
# both signals where the two paths differ most (Python's own SIGINT handling during imports;
# the run loop's handlers), one each elsewhere: every process costs seconds of imports
CASES = [("imports", "SIGINT"), ("imports", "SIGTERM"), ("factory", "SIGTERM"),
         ("start", "SIGINT"), ("loop", "SIGINT"), ("loop", "SIGTERM"), ("finish", "SIGTERM")]


def scenario(fmu: Path, mode: str, marks: Path) -> str:
    return textwrap.dedent(f'''\
        [run]
        name = "signal_{mode}"
        plant = "fmu:{fmu}"
        step = 0.001
        stop_time = 100.0

        [controller]
        type = "sigpkg.linger:factory"
        mode = "{mode}"
        marks = "{marks}"

        [[criteria]]
        kind = "no_fault"
        ''')


def _numpy_mapped(pid: int) -> bool:
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory, fmu_path):
    """Every (phase, signal) case, started together; each signalled at its phase."""
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc/PID/maps to see the import phase")
    d = tmp_path_factory.mktemp("signals")
    pkg = d / "pkgs" / "sigpkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "linger.py").write_text(USER_MODULE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(d / "pkgs"), os.environ.get("PYTHONPATH", "")])))
    fmu = fmu_path("Leg")
    cases = {}
    for phase, sname in CASES:
        case = d / f"{phase}_{sname}"
        (case / "marks").mkdir(parents=True)
        sc = case / "scenario.toml"
        sc.write_text(scenario(fmu, phase, case / "marks"))
        p = subprocess.Popen([sys.executable, "-m", "testbench.cli", "run", str(sc),
                              "--json", "--out", str(case / "run.mcap")], cwd=ROOT,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        cases[(phase, sname)] = [p, case, 0]  # process, its directory, signals sent
    results = {}
    sent_at: dict = {}  # when the first signal went out (wall clock, as file times are)
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while len(results) < len(cases):
            assert time.monotonic() < deadline, f"no outcome for {set(cases) - set(results)}"
            for key, entry in cases.items():
                p, case, sent = entry
                if key in results:
                    continue
                phase, sname = key
                # "finish": a first signal in the loop, a second one while close() lingers
                markers = {"imports": [None], "finish": ["loop", "close"]}.get(phase, [phase])
                if sent < len(markers):
                    marker = markers[sent]
                    ready = (_numpy_mapped(p.pid) if marker is None
                             else (case / "marks" / marker).exists())
                    if ready:
                        sent_at.setdefault(key, time.time())
                        p.send_signal(SIGNALS[sname])
                        entry[2] = sent + 1
                    elif p.poll() is not None:
                        results[key] = (p.returncode, *p.communicate(), case, None)
                    continue
                if p.poll() is not None:
                    out, err = p.communicate()
                    results[key] = (p.returncode, out, err, case, sent_at[key])
            time.sleep(0.005)
    finally:
        for p, _, _ in cases.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    return results


def _one_json(stdout: str) -> dict:
    obj, end = json.JSONDecoder().raw_decode(stdout.lstrip())
    assert stdout.lstrip()[end:].strip() == "", stdout
    return obj


@pytest.mark.parametrize("phase, sname", [c for c in CASES if c[0] in ("imports", "factory")])
def test_a_signal_before_the_run_is_130_and_says_no_log_was_written(outcomes, phase, sname):
    rc, out, err, case, sent = outcomes[(phase, sname)]
    assert sent, f"the process ended before reaching {phase}: rc {rc}\n{err}"
    reached = case / "marks" / "factory_reached"
    if phase == "imports":  # the signal came before the scenario was assembled (it is acted
        # on at a clean point after the set-up, so the factory may run after it)
        assert not reached.exists() or reached.stat().st_mtime >= sent
    assert rc == 130, err
    assert "Traceback" not in err
    assert "interrupted before the run started: no log written" in err
    report = _one_json(out)
    assert (report["outcome"], report["exit_code"], report["log"]) == ("interrupted", 130, None)
    assert not (case / "run.mcap").exists()  # no empty file left where a log would be


@pytest.mark.parametrize("phase, sname", [c for c in CASES if c[0] in ("start", "loop", "finish")])
def test_a_signal_during_the_run_is_130_with_a_readable_log(outcomes, phase, sname):
    rc, out, err, case, sent = outcomes[(phase, sname)]
    assert sent, f"the process ended before reaching {phase}: rc {rc}\n{err}"
    assert rc == 130, err
    assert "Traceback" not in err
    report = _one_json(out)
    assert (report["outcome"], report["exit_code"]) == ("interrupted", 130)
    assert report["fault"]["kind"] == "interrupted"
    steps = report["steps"]
    if phase == "start":  # noted during start(), acted on before step 0
        assert steps == 0
    else:  # the marker is written in step 200 (t = 0.2 s); the run is 100,000 steps long
        assert 200 <= steps < 100_000
    log = read_log(report["log"])
    assert log.complete
    (fault,) = [e for e in log.events if e.kind == "fault"]
    assert fault.data["kind"] == "interrupted" and fault.data["step"] == steps
    assert log.metadata["result"]["outcome"] == "interrupted"
    assert len(log.channels["plant"].t_ns) == steps + 1


@pytest.mark.parametrize("sname", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_commands_own_imports_is_noted_and_130(tmp_path, sname, fmu_path):
    """The window before main() runs: the console script's ``from testbench.cli import
    main`` (seconds on a loaded machine). The module notes a signal from its first lines
    when it is the command (argv[0] is ``testbench``); main() then reports it (exit 130, no
    log). Made certain, not timed: the process imports the module as the console script
    does, writes a marker, and only then, with the signal already sent, calls main();
    before the change the signal raised KeyboardInterrupt there (a traceback) or, SIGTERM,
    killed the process (-15)."""
    fmu_path("Leg")
    mark, out = tmp_path / "imported", tmp_path / "run.mcap"
    code = ("import sys, time\n"
            "sys.argv[0] = 'testbench'\n"
            "from testbench.cli import main\n"
            f"open({str(mark)!r}, 'w').close()\n"
            "time.sleep(3)\n"  # the signal comes here, between the import and main()
            "sys.exit(main(sys.argv[1:]))\n")
    p = subprocess.Popen([sys.executable, "-c", code, "run", "scenarios/leg_disturbance.toml",
                          "--json", "--set", "run.stop_time=1", "--out", str(out)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + TIMEOUT_S
    while not mark.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert mark.exists(), p.communicate()[1]
    p.send_signal(getattr(signal, sname))
    stdout, err = p.communicate(timeout=TIMEOUT_S)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted before the run started: no log written" in err
    report = _one_json(stdout)
    assert (report["outcome"], report["exit_code"], report["log"]) == ("interrupted", 130, None)
    assert not out.exists()
