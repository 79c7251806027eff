"""The ``testbench`` command line as users script it: real subprocesses, the real Leg FMU,
the MCAP logs read back through ``mcap.reader.make_reader`` and ``testbench.log.logread``.

Oracles: the contract in ../shared/CLI.md (exit codes, the fields of ``run --json``, one JSON
object on stdout whatever the outcome), the bad-input message form of DESIGN.md
(``file: field: expected ..., got ...``), the MCAP layout of testbench/log/mcap_log.py (one message
per component channel at t0 and one per completed step, log_time = k * dt_ns), and the
scenario files themselves (step 1 ms, so 3 s is exactly 3000 steps). Every number compared is
an exact integer, or a float that must round-trip bit for bit.

The processes that need no timing (everything but the signal tests) are started together, once
per module, so their start-up (importing scipy and python-control) overlaps.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from testbench.log.logread import read_log

ROOT = Path(__file__).resolve().parents[1]
DISTURBANCE = "scenarios/leg_disturbance.toml"
COMMITTED = ("scenarios/leg_settle.toml", DISTURBANCE, "scenarios/leg_disturbance_link2.toml")
RUN_FIELDS = ("scenario", "outcome", "exit_code", "fault", "steps", "sim_time_s", "wall_s",
              "realtime_factor", "log", "criteria", "signals", "realtime")
FAULT_FIELDS = {"kind", "component", "step", "t", "message"}
DT_NS = 1_000_000  # every scenario here steps at 1 ms
MAGIC = b"\x89MCAP0\r\n"

# A user's controller module, plugged in by import path. It holds the equilibrium torque of
# the leg at theta1o = 90 deg (1.33470936 N.m, the "equilibrium.teq" the run metadata states),
# then misbehaves from t = 1 s as its `mode` parameter says, and records its lifecycle calls.
USER_MODULE = '''
import os
import signal

import numpy as np

TEQ = 1.33470936


class UserController:
    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, name, mode, trace):
        self.name, self.mode, self.trace = name, mode, trace

    def _note(self, what):
        with open(self.trace, "a") as f:
            f.write(what + "\\n")

    def start(self, t0_ns):
        self._note("start")
        return np.array([TEQ])

    def step(self, t_ns, dt_ns, u):
        if t_ns >= 1_000_000_000:
            if self.mode == "raise":
                raise RuntimeError(f"user bug at t = {t_ns} ns")
            if self.mode == "nan":
                return np.array([float("nan")])
            if self.mode == "none":
                return None
        return np.array([TEQ])

    def safe_stop(self):
        self._note("safe_stop")

    def close(self):
        self._note("close")


def forty_two(ctx, params):  # a factory that returns something else than a component
    return 42


def factory(ctx, params):
    if params["mode"] == "sigint":  # Ctrl-C while the scenario is being assembled
        os.kill(os.getpid(), signal.SIGINT)
    return UserController(ctx.name, params["mode"], params["trace"])
'''


def user_scenario(fmu: Path, mode: str, trace: Path) -> str:
    return textwrap.dedent(f'''\
        [run]
        name = "user_{mode}"
        plant = "fmu:{fmu}"
        step = 0.001
        stop_time = 2.0

        [controller]
        type = "mypkg.usermod:factory"
        mode = "{mode}"
        trace = "{trace}"

        [sensors]
        theta1_resolution = 0.000125
        theta2_resolution = 0.000025

        [[criteria]]
        kind = "no_fault"
        ''')


# ------------------------------------------------------------------ bad input cases
BASE = (ROOT / DISTURBANCE).read_text()
STOP_LINE = BASE[: BASE.index("stop_time = 50.0")].count("\n") + 1


def variant(*pairs: str) -> str:
    text = BASE
    for old, new in zip(pairs[::2], pairs[1::2]):
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


# id -> (file text or None for the committed scenario, extra args, stderr message pattern);
# {f} is the scenario path as given on the command line
BAD = {
    "toml_syntax": (variant("stop_time = 50.0", "stop_time = 50.0 ="), [],
                    rf"{{f}}: line {STOP_LINE}, column \d+: expected valid TOML, got \S.*"),
    "unknown_key": (variant("seed = 0\n", "seed = 0\nspeed = 3\n"), [],
                    r"{f}: sensors\.speed: expected one of the keys theta1_resolution, "
                    r"theta2_resolution, theta1_noise_std, theta2_noise_std, seed\b.*, "
                    r"got 'speed'"),
    "wrong_type": (variant("step = 0.001 ", 'step = "fast" '), [],
                   r"{f}: run\.step: expected a number > 0, got 'fast'"),
    "negative_duration": (variant("duration = 1.0", "duration = -0.1"), [],
                          r"{f}: disturbance\[0\]\.duration: expected a number > 0, got -0\.1"),
    "step_not_whole_ns": (variant("step = 0.001 ", "step = 1.5e-10 "), [],
                          r"{f}: run\.step: expected a whole number of nanoseconds, "
                          r"got 1\.5e-10"),
    "missing_fmu": (None, ["--plant", "fmu:/nonexistent.fmu"],
                    r"--plant: run\.plant: expected an existing FMU file \(run `make` or "
                    r"`python -m plant_models\.build` to build it\), got '/nonexistent\.fmu', "
                    r"which is missing"),
    "unknown_controller": (variant('type = "lqr"', 'type = "pid"'), [],
                           r"{f}: controller\.type: expected a registered controller "
                           r"\[[^]]*'lqr'[^]]*\] or 'module:factory', got 'pid'"),
    "set_unknown_key": (None, ["--set", "run.nosuch=1"],
                        r"--set: run\.nosuch: expected one of the keys name, description, "
                        r"plant, step, stop_time, algorithm, rig, engine, theta1o_deg\b.*, got 'nosuch'"),
    "unknown_fmu_parameter": (None, ["--set", "plant.M9=1"],
                              r"--set: plant\.M9: expected a parameter of Leg\.fmu: L1, .*\bM1\b"
                              r".*, got 'M9'"),
    "bad_controller_parameter": (None, ["--set", "controller.q=[1,2]"],
                                 r"--set: controller\.q: expected a list of 4 numbers >= 0, "
                                 r"got \[1, 2\]"),
    # huge values (issue 18): every time is at most 1e9 s, so int64 ns never overflow
    "huge_stop_time": (None, ["--set", "run.stop_time=1e300"],
                       r"--set: run\.stop_time: expected a time of at most 1e\+09 s \(times "
                       r"are whole nanoseconds in 64 bits\), got 1e\+300"),
    "huge_step": (None, ["--set", "run.step=1e300"],
                  r"--set: run\.step: expected a time of at most 1e\+09 s .*, got 1e\+300"),
    "huge_start": (None, ["--set", "disturbance[0].start=1e300"],
                   r"--set: disturbance\[0\]\.start: expected a time of at most 1e\+09 s .*"),
    "huge_duration": (None, ["--set", "disturbance[0].duration=1e300"],
                      r"--set: disturbance\[0\]\.duration: expected a time of at most "
                      r"1e\+09 s .*"),
    # a run too long to record: refused before anything is allocated, with the longest that
    # fits (1 GiB / (8 bytes x (10 bus signals + the time)) - 1 = 12201610 steps of 1 ms)
    "too_long_to_record": (None, ["--set", "run.stop_time=1e5"],
                           r"--set: run\.stop_time: expected a run of at most 12201610 steps "
                           r"\(12201\.6 s at this step: .*1024 MiB\), got 100000000 steps .*"),
    "huge_initial_offset": (None, ["--set", "initial.theta2_deg=1e300"],
                            r"--set: initial\.theta2_deg: expected an angle offset within "
                            r"±180° .*, got 1e\+300"),
    "step_too_short_for_lqr": (None, ["--set", "run.step=1e-6", "--set", "run.stop_time=1"],
                               r"--set: run\.step: expected a controller period of at least "
                               r"1e-05 s for the LQR .*, got 1e-06 s .*"),
    "factory_returns_42": (variant('type = "lqr"', 'type = "mypkg.usermod:forty_two"'), [],
                           r"{f}: controller\.type: expected a factory that returns a "
                           r"Component .*, got mypkg\.usermod:forty_two returned 42 .*"),
}


# ------------------------------------------------------------------ running the CLI
class Batch:
    """Processes started together; ``result(name)`` waits for one of them."""

    def __init__(self):
        self._procs: dict[str, subprocess.Popen] = {}
        self._done: dict[str, tuple[int, str, str]] = {}

    def start(self, name: str, args: list[str], env: dict | None = None) -> None:
        self._procs[name] = subprocess.Popen(
            [sys.executable, "-m", "testbench.cli", *args], cwd=ROOT, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(self, name: str) -> tuple[int, str, str]:
        if name not in self._done:
            p = self._procs[name]
            out, err = p.communicate(timeout=900)
            self._done[name] = (p.returncode, out, err)
        return self._done[name]

    def kill_all(self) -> None:
        for p in self._procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


def user_env(pkg_root: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(pkg_root),
                                                      env.get("PYTHONPATH", "")]))
    return env


@pytest.fixture(scope="module")
def work(tmp_path_factory, fmu_path):
    """Start every timing-free CLI run of this module at once."""
    d = tmp_path_factory.mktemp("cli")
    fmu = fmu_path("Leg")
    pkg = d / "userpkgs" / "mypkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "usermod.py").write_text(USER_MODULE)
    env = user_env(d / "userpkgs")
    b = Batch()
    b.dir, b.fmu = d, fmu

    b.start("run_ok", ["run", DISTURBANCE, "--set", "run.stop_time=3", "--json",
                       "--out", str(d / "ok.mcap")])
    b.paths = {}
    for case, (text, extra, _) in BAD.items():
        path = d / f"{case}.toml"
        if text is None:
            path = Path(DISTURBANCE)
        else:
            path.write_text(text)
        b.paths[case] = str(path)
        b.start(case, ["run", str(path), *extra, "--json", "--out", str(d / f"{case}.mcap")],
                env=env)
    for mode in ("raise", "nan", "none", "sigint"):
        sc = d / f"user_{mode}.toml"
        sc.write_text(user_scenario(fmu, mode, d / f"trace_{mode}.txt"))
        b.start(f"user_{mode}", ["run", str(sc), "--json", "--out", str(d / f"user_{mode}.mcap")],
                env=env)
    b.start("validate_ok", ["validate", *COMMITTED])
    # 1e9 steps: the schedule used to be laid out whole (20 GB, a hang); now refused at once
    b.start("validate_long", ["validate", DISTURBANCE, "--set", "run.stop_time=1e6", "--json"])
    b.start("validate_short", ["validate", DISTURBANCE, "--set", "run.stop_time=3", "--json"])
    b.start("emulate_negative_stall", ["emulate", "--pty", "--fault", "stall@1:-0.1"])
    bad = d / "validate_bad.toml"
    bad.write_text(BAD["negative_duration"][0])
    b.paths["validate_bad"] = str(bad)
    b.start("validate_bad", ["validate", COMMITTED[0], str(bad), "--json"])
    yield b
    b.kill_all()


def one_json(stdout: str) -> dict:
    """stdout holds exactly one JSON object (and nothing else but whitespace)."""
    obj, end = json.JSONDecoder().raw_decode(stdout.lstrip())
    assert stdout.lstrip()[end:].strip() == "", stdout
    assert isinstance(obj, dict)
    return obj


def channel_times(path) -> dict[str, tuple[list[int], list[int]]]:
    """topic -> (log_time list, publish_time list), in file order, via the real reader."""
    out: dict[str, tuple[list[int], list[int]]] = {}
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            lt, pt = out.setdefault(channel.topic, ([], []))
            lt.append(msg.log_time)
            pt.append(msg.publish_time)
    return out


def summary_of(path):
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), os.SEEK_END)
        assert f.read() == MAGIC, "no footer: the log was not finished"
        f.seek(0)
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    return summary, counts


# ------------------------------------------------------------------ (a) a normal run
def test_run_json_has_every_contract_field(work):
    rc, out, err = work.result("run_ok")
    assert rc == 1, err
    assert "Traceback" not in err
    report = one_json(out)
    assert set(RUN_FIELDS) <= set(report)  # CLI.md: fields are extended, never renamed
    assert report["scenario"] == DISTURBANCE
    # 3 s of a 50 s scenario: its three recoveries (pulses from 17 s on) are not evaluated,
    # so the run is not a pass (exit 1), though nothing failed
    assert (report["outcome"], report["exit_code"], report["fault"]) == (
        "criteria_failed", 1, None)
    assert report["steps"] == 3000 and report["sim_time_s"] == 3.0
    assert isinstance(report["wall_s"], float) and report["wall_s"] >= 0
    assert isinstance(report["realtime_factor"], (int, float))
    assert report["log"] == str(work.dir / "ok.mcap")
    assert report["realtime"] is None
    # the pulses start at 17 s and later: in 3 s there is nothing to recover from; those
    # three are reported, as not evaluated, and the two that apply pass
    recoveries = ["recovers_after_0.2Nm_ccw", "recovers_after_0.1Nm_ccw",
                  "recovers_after_0.5Nm_cw"]
    assert [c["name"] for c in report["criteria"]] == [*recoveries, "peak_torque", "no_fault"]
    assert report["criteria_not_evaluated"] == recoveries
    for c in report["criteria"]:
        assert set(c) == {"name", "passed", "value", "limit", "evaluated"}
        assert c["passed"] is c["evaluated"] is (c["name"] not in recoveries)
    assert [c["limit"] for c in report["criteria"][:3]] == [8.0, 5.5, 8.0]  # deadlines, s
    assert report["criteria"][3]["limit"] == 13.3
    assert sum(w.count("it is never applied") for w in report["warnings"]) == 3
    sig = report["signals"]
    assert {"plant.theta1", "plant.theta2", "controller.tau", "encoder.theta1",
            "plant.d1"} <= set(sig)
    for s in sig.values():
        assert set(s) == {"min", "max", "final"} and s["min"] <= s["final"] <= s["max"]

    log = read_log(report["log"])
    # the JSON summary and the log agree bit for bit (%.17g and JSON floats round-trip)
    for name in ("plant.theta1", "controller.tau"):
        x = log[name]
        assert (sig[name]["min"], sig[name]["max"], sig[name]["final"]) == (
            float(x.min()), float(x.max()), float(x[-1]))
    assert max(abs(sig["controller.tau"]["min"]), abs(sig["controller.tau"]["max"])) == \
        report["criteria"][3]["value"]


def test_run_log_has_one_message_per_step_per_component(work):
    rc, out, err = work.result("run_ok")
    assert rc == 1, err
    path = one_json(out)["log"]
    summary, counts = summary_of(path)
    components = ("encoder", "controller", "plant")
    assert {t: counts[t] for t in counts if t != "/events"} == {f"/{c}": 3001
                                                               for c in components}
    for ch in summary.channels.values():
        assert ch.message_encoding == "json"
        assert summary.schemas[ch.schema_id].encoding == "jsonschema"
    times = channel_times(path)
    expect = [k * DT_NS for k in range(3001)]
    for c in components:
        assert times[f"/{c}"] == (expect, expect)  # log_time = publish_time = k * 1e6 ns
    log = read_log(path)
    assert log.complete
    assert [e.kind for e in log.events] == ["criterion"] * 5 + ["run_end"]
    assert log.channels["plant"].inputs["tau_knee"][1:].tolist() == \
        log.channels["controller"].outputs["tau"][1:].tolist()


def test_run_log_metadata_and_attachment(work, fmu_path):
    from fmpy import read_model_description

    rc, out, err = work.result("run_ok")
    assert rc == 1, err
    log = read_log(one_json(out)["log"])
    run = log.metadata["run"]
    assert run["scenario"] == DISTURBANCE and run["scenario.name"] == "leg_disturbance"
    assert run["step_ns"] == run["dt_ns"] == str(DT_NS)
    assert run["stop_ns"] == str(3000 * DT_NS)
    assert run["sets"] == "run.stop_time=3"
    assert run["plant.fmu_guid"] == read_model_description(str(fmu_path("Leg"))).guid
    assert run["plant"] == "fmu:build/fmus/Leg.fmu" and run["controller"] == "lqr"
    rev = run["git_revision"]
    assert rev not in ("", "unknown")
    commit = rev.removesuffix("-dirty").rpartition("-g")[2]  # describe: [tag-N-g]hash
    assert subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"]
                          ).returncode == 0
    for pkg in ("fmpy", "numpy", "mcap"):
        assert run[f"version.{pkg}"] == importlib_metadata.version(pkg)
    assert run["version.testbench"] and run["python"] == ".".join(
        map(str, sys.version_info[:3]))
    assert log.attachments == {"leg_disturbance.toml": (ROOT / DISTURBANCE).read_bytes()}
    result = log.metadata["result"]
    assert (result["outcome"], result["exit_code"], result["steps"]) == (
        "criteria_failed", "1", "3000")


# ------------------------------------------------------------------ (b) bad input
@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exit_2_with_one_message_and_one_json_object(work, case):
    rc, out, err = work.result(case)
    path = work.paths[case]
    pattern = BAD[case][2].replace("{f}", re.escape(path))
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert any(re.fullmatch("error: " + pattern, line) for line in lines), err
    report = one_json(out)
    assert set(RUN_FIELDS) <= set(report)
    assert (report["outcome"], report["exit_code"], report["fault"]) == ("bad_input", 2, None)
    assert report["steps"] == 0 and report["log"] is None
    assert re.search(pattern, report["message"])
    assert not (work.dir / f"{case}.mcap").exists()  # nothing ran, nothing was logged


MANY = variant("duration = 1.0", "duration = -0.1", "step = 0.001 ", 'step = "fast" ',
               "seed = 0\n", "seed = 0\nspeed = 3\n")


def test_every_problem_is_reported_at_once(tmp_path, capsys, monkeypatch):
    from testbench.cli import main

    monkeypatch.chdir(ROOT)
    many = tmp_path / "many.toml"
    many.write_text(MANY)
    rc = main(["run", str(many), "--json", "--set", "plant.M9=1", "--set", "nosuch.x=1"])
    out, err = capsys.readouterr()
    assert rc == 2
    fields = [m[1] for m in re.finditer(r"^error: \S+: (\S+): expected", err, re.M)]
    assert sorted(fields) == ["disturbance[0].duration", "nosuch.x", "plant.M9", "run.step",
                              "sensors.speed"]
    assert len(one_json(out)["message"].splitlines()) == 5


# The same contract for more bad inputs, through the CLI's main() in this process (no
# start-up cost; bad input never reaches the run loop): id -> (args, stderr pattern)
MORE_BAD = {
    "unimportable_controller": (
        ["{d}/unimportable.toml"],
        r"{d}/unimportable\.toml: controller\.type: expected an importable module "
        r"'nosuch_pkg\.ctl', got ModuleNotFoundError: No module named 'nosuch_pkg'"),
    "set_unknown_section": (
        [DISTURBANCE, "--set", "nosuch.x=1"],
        r"--set: nosuch\.x: expected a key in one of the sections run, plant, .*, "
        r"got 'nosuch\.x'"),
    "set_negative_stop": (
        [DISTURBANCE, "--set", "run.stop_time=-3"],
        r"--set: run\.stop_time: expected a number > 0, got -3"),
    "set_without_value": (
        [DISTURBANCE, "--set", "run.stop_time"],
        r"--set: run\.stop_time: expected KEY=VALUE with KEY like run\.stop_time or "
        r"disturbance\[0\]\.amplitude, got 'run\.stop_time'"),
    "missing_scenario": (
        ["{d}/absent.toml"],
        r"{d}/absent\.toml: expected an existing scenario file, got no such file"),
    "unwritable_out": (
        [DISTURBANCE, "--set", "run.stop_time=3", "--out", "{d}/file.txt/run.mcap"],
        r"--out: cannot write {d}/file\.txt/run\.mcap: .+"),
}


@pytest.mark.parametrize("case", list(MORE_BAD))
def test_more_bad_input_in_process(case, tmp_path, capsys, monkeypatch):
    from testbench.cli import main

    monkeypatch.chdir(ROOT)
    (tmp_path / "unimportable.toml").write_text(
        variant('type = "lqr"', 'type = "nosuch_pkg.ctl:make"'))
    (tmp_path / "file.txt").write_text("a file, so no directory can be made here")
    args, pattern = MORE_BAD[case]
    args = [a.replace("{d}", str(tmp_path)) for a in args]
    pattern = pattern.replace("{d}", re.escape(str(tmp_path)))
    assert main(["run", *args, "--json"]) == 2
    out, err = capsys.readouterr()
    assert any(re.fullmatch("error: " + pattern, line) for line in err.splitlines()), err
    report = one_json(out)
    assert (report["outcome"], report["exit_code"], report["log"]) == ("bad_input", 2, None)
    assert re.search(pattern, report["message"])


# ------------------------------------------------------------------ (c) a user's controller
def trace_of(work, mode) -> list[str]:
    return (work.dir / f"trace_{mode}.txt").read_text().split()


def test_user_controller_fault_is_exit_3_with_a_finished_log(work):
    rc, out, err = work.result("user_raise")
    assert rc == 3, err
    assert "Traceback" not in err
    report = one_json(out)
    assert (report["outcome"], report["exit_code"]) == ("fault", 3)
    f = report["fault"]
    assert set(f) == FAULT_FIELDS
    assert f == {"kind": "component_fault", "component": "controller", "step": 1000, "t": 1.0,
                 "message": "controller: RuntimeError: user bug at t = 1000000000 ns"}
    assert report["steps"] == 1000 and report["sim_time_s"] == 1.0
    assert {c["name"]: c["passed"] for c in report["criteria"]} == {"no_fault": False}
    # the user's component was stopped safely and closed, once each, after its start
    assert trace_of(work, "raise") == ["start", "safe_stop", "close"]

    summary, counts = summary_of(report["log"])
    assert counts["/controller"] == counts["/plant"] == counts["/encoder"] == 1001
    log = read_log(report["log"])
    assert log.complete
    (fe,) = [e for e in log.events if e.kind == "fault"]
    assert (fe.t_ns, fe.source, fe.data) == (1000 * DT_NS, "controller", f)
    # the plant stopped with the run: its last sample is the state at the fault, t = 1 s
    assert log.channels["plant"].t_ns[-1] == 1000 * DT_NS
    assert np.isfinite(log["plant.theta1"]).all()
    assert log.metadata["result"]["outcome"] == "fault"


def test_user_controller_fault_safe_stops_the_plant_fmu(work, monkeypatch, tmp_path):
    """The same scenario in-process, to watch the real FMU component's safe_stop and close
    (FmuComponent.safe_stop is a no-op for a simulated plant, so a subprocess can't see it)."""
    from rigs.leg.assemble import assemble
    from testbench.log.mcap_log import McapLogger
    from testbench.runner import run
    from testbench.scenario import load_scenario

    monkeypatch.syspath_prepend(str(work.dir / "userpkgs"))
    trace = tmp_path / "trace.txt"
    sc_path = tmp_path / "s.toml"
    sc_path.write_text(user_scenario(work.fmu, "raise", trace))
    asm = assemble(load_scenario(sc_path))
    plant = asm.system.component("plant")
    calls = []
    real_stop = plant.safe_stop
    monkeypatch.setattr(plant, "safe_stop", lambda: (calls.append("safe_stop"), real_stop()))
    res = run(asm.algorithm, asm.scenario.run.n_steps, asm.info,
              [McapLogger(tmp_path / "s.mcap")], asm.externals, asm.edges, asm.evaluate)
    assert (res.exit_code, res.fault["component"], res.steps) == (3, "controller", 1000)
    assert calls == ["safe_stop"]
    assert plant._slave is None and plant._unzip is None  # the FMU instance was freed
    assert trace.read_text().split() == ["start", "safe_stop", "close"]
    assert read_log(tmp_path / "s.mcap").complete


# ------------------------------------------------------------------ (f) NaN
def test_nan_from_a_controller_is_a_plant_fault_that_says_non_finite(work):
    rc, out, err = work.result("user_nan")
    assert rc == 3, err
    assert "Traceback" not in err
    report = one_json(out)  # the FMU's own log line went to stderr, not into the JSON
    f = report["fault"]
    # the master checks every output where it is produced: the NaN torque is the
    # controller's fault, caught before the plant steps on it (the FMU reports nothing)
    assert (report["outcome"], f["kind"], f["component"], f["step"]) == (
        "fault", "component_fault", "controller", 1000)
    assert f["message"] == ("controller: non-finite output tau = nan from step at "
                            "t = 1.000000 s (step returned array([nan]))")
    assert "fmi2DoStep" not in err and "[Error]" not in err
    assert trace_of(work, "nan") == ["start", "safe_stop", "close"]
    log = read_log(report["log"])
    assert log.complete and [e.kind for e in log.events][0] == "fault"
    assert summary_of(report["log"])[1]["/plant"] == 1001


# ------------------------------------------------------------------ interrupt before the run
def test_ctrl_c_before_the_run_still_prints_one_json_object(work):
    rc, out, err = work.result("user_sigint")
    assert rc == 130
    assert "Traceback" not in err
    assert "interrupted before the run started: no log written" in err
    assert one_json(out) == {"outcome": "interrupted", "exit_code": 130, "log": None,
                             "message": "interrupted before the run started: no log written"}
    assert not (work.dir / "user_sigint.mcap").exists()


def test_none_from_a_controller_is_its_fault(work):
    rc, out, err = work.result("user_none")
    assert rc == 3, err
    assert "Traceback" not in err
    f = one_json(out)["fault"]
    assert (f["component"], f["step"]) == ("controller", 1000)
    assert f["message"] == ("controller: non-finite output tau = nan from step at "
                            "t = 1.000000 s (step returned None)")
    assert read_log(one_json(out)["log"]).complete


# ------------------------------------------------------------------ (e) validate
def test_validate_committed_scenarios(work):
    rc, out, err = work.result("validate_ok")
    assert rc == 0, err
    assert out == ""
    for path in COMMITTED:
        assert re.search(rf"^{re.escape(path)}: ok \(\d+ steps, \d+ criteria\)$", err, re.M)


def test_validate_refuses_a_run_too_long_to_record_without_allocating_it(work):
    rc, out, err = work.result("validate_long")
    assert rc == 2, err
    assert "Traceback" not in err
    (problem,) = one_json(out)["scenarios"][0]["problems"]
    assert problem.startswith("--set: run.stop_time: expected a run of at most 12201610 steps")
    assert problem.endswith("got 1000000000 steps (1e+06 s, 82 GiB)")


def test_validate_says_which_criteria_a_shortened_run_will_not_evaluate(work):
    rc, out, err = work.result("validate_short")
    assert rc == 0, err
    (sc,) = one_json(out)["scenarios"]
    assert sc["valid"] and sc["criteria_not_evaluated"] == [
        "recovers_after_0.2Nm_ccw", "recovers_after_0.1Nm_ccw", "recovers_after_0.5Nm_cw"]
    assert any("recovers_after_0.2Nm_ccw will not be evaluated: no samples after 0.2Nm_ccw "
               "ended at t=18 s (the run ends at t=3 s" in w for w in sc["warnings"])


def test_a_stall_of_negative_length_is_bad_input(work):
    rc, out, err = work.result("emulate_negative_stall")
    assert rc == 2, err
    assert "Traceback" not in err and "PORT" not in out  # refused before serving
    assert "error: --fault: stall@1:-0.1: expected " in err and "D > 0" in err


def test_validate_bad_scenario(work):
    rc, out, err = work.result("validate_bad")
    bad = work.paths["validate_bad"]
    assert rc == 2
    assert "Traceback" not in err
    report = one_json(out)
    assert (report["outcome"], report["exit_code"]) == ("bad_input", 2)
    none = {"warnings": [], "criteria_not_evaluated": []}
    assert report["scenarios"] == [
        {"scenario": COMMITTED[0], "valid": True, "problems": [], **none},
        {"scenario": bad, "valid": False, "problems": [
            f"{bad}: disturbance[0].duration: expected a number > 0, got -0.1"], **none}]
    assert f"error: {bad}: disturbance[0].duration: expected a number > 0, got -0.1" in err


# ------------------------------------------------------------------ (d) signals
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_a_long_run_is_exit_130_with_a_finished_log(tmp_path, fmu_path, sig):
    out_path = tmp_path / "long.mcap"
    p = subprocess.Popen([sys.executable, "-m", "testbench.cli", "run", "scenarios/leg_settle.toml",
                          "--set", "run.stop_time=200", "--json", "--out", str(out_path)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out_path.exists() and out_path.stat().st_size > 0):  # the run has started
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, "the log never appeared"
            time.sleep(0.01)
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    report = one_json(out)
    assert (report["outcome"], report["exit_code"]) == ("interrupted", 130)
    steps = report["steps"]
    assert 0 <= steps < 200_000
    assert report["fault"]["kind"] == "interrupted" and report["fault"]["step"] == steps

    summary, counts = summary_of(out_path)
    assert counts["/encoder"] == counts["/controller"] == counts["/plant"] == steps + 1
    log = read_log(out_path)
    assert log.complete
    (fe,) = [e for e in log.events if e.kind == "fault"]
    assert fe.data["kind"] == "interrupted" and fe.t_ns == steps * DT_NS
    assert log.channels["plant"].t_ns[-1] == steps * DT_NS
    assert log.metadata["result"]["outcome"] == "interrupted"


def test_a_serial_plant_that_cannot_open_is_link_lost_with_one_json_object(tmp_path):
    """A port that does not exist fails in start(): still exit 4, one JSON object, and a log
    that reads back with the fault in it (the recorder has no samples at all)."""
    from testbench.log.logread import read_log

    log = tmp_path / "r.mcap"
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "run", "scenarios/leg_settle.toml",
                        "--json", "--quiet", "--set", "run.stop_time=2", "--out", str(log),
                        "--plant", f"serial:{tmp_path / 'no-such-port'}"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 4, r.stderr
    j = json.loads(r.stdout)
    assert j["outcome"] == "link_lost" and j["fault"]["component"] == "plant"
    assert j["steps"] == 0 and j["signals"] == {}
    data = read_log(log)
    assert data.complete and any(e.kind == "fault" for e in data.events)
