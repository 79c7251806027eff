"""One FMU, no Python component: testbench against fmpy, libcosimpy and ecospy, in one run.

    .venv/bin/python bench/peers.py [--steps N] [--repeat R] [--fmus DIR]

For each of VanDerPol and Feedthrough (Modelica Reference FMUs, FMI 2 and FMI 3; `../shared/
fmus` or --fmus), at h = 1 ms, µs per step, best of R:

- ``C doStep loop``: the FMU's own doStep called n times from a C loop (a five-line function
  compiled here with gcc, handed the instance and the doStep pointer that fmpy made): the
  lower bound, what every master's overhead is measured beyond;
- ``testbench``: ``runner.run`` over the FMU as ``FmuComponent`` on the default compiled path
  (testbench/native.py: blocks of steps in C, the FMU called through its function pointers,
  the finite-output check, the in-memory Recorder fed per block), nothing logged / with every
  output logged to MCAP (``McapLogger``, the default for ``testbench run``; and its
  per-message path, ``bulk=False``; "outputs only": no input on the bus, none set, as the
  peers' loops with nothing connected, every output logged); "no signals": the FMU with no
  inputs or outputs on the bus, so a step is its doStep alone; the
  same on the Python path (``engine="python"``) for before/after; then the Python path's
  layers, each a Python loop: the doStep alone through ctypes, ``FmuComponent.step``,
  ``Algorithm.step``, and the MCAP logger alone fed through ``on_block`` (indented rows);
- ``fmpy``: its bare Python loop (``FMU2Slave.doStep``/``FMU3Slave.doStep``), nothing
  recorded / ``simulate_fmu`` recording every output at every step;
- ``libcosimpy``: ``CosimExecution.step(n)`` (its engine loop), nothing observed / with a
  time-series observer on every output (libcosim runs no FMI 3 FMU: skipped with a line,
  not tried: the process would die);
- ``ecospy``: ``EcosSimulation.step(n)``, nothing recorded / with its CSV writer on every
  output.

Prints per FMU each master's µs/step, overhead beyond the C loop ("beyond C": the master's
overhead beyond ``doStep``, the C loop run on a fresh instance in the same run) and its ratio
to it, and the ratios of each row to testbench's compiled path, nothing logged or with the
MCAP log (> 1: testbench is faster). Rows are interleaved, best of R. A peer that cannot be imported or
run is skipped with a line saying why. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbench.algorithm import Algorithm  # noqa: E402
from testbench.fmu import FmuComponent  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.observer import RunInfo  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.system import System  # noqa: E402

H = 1e-3
H_NS = 1_000_000
# CPU time of the whole process (all its threads: libcosim and ecos may use their own), not
# wall time: on a shared machine the wall clock counts the other sessions' work too
clock = time.process_time

_C_LOOP = r"""
#include <stdbool.h>
typedef int (*do2)(void *, double, double, int);
typedef int (*do3)(void *, double, double, bool, bool *, bool *, bool *, double *);
long loop2(do2 f, void *c, long n, double h) {
    for (long k = 0; k < n; k++) if (f(c, k * h, h, 1) != 0) return k;
    return n;
}
long loop3(do3 f, void *c, long n, double h) {
    bool ev, term, early; double last;
    for (long k = 0; k < n; k++)
        if (f(c, k * h, h, true, &ev, &term, &early, &last) != 0) return k;
    return n;
}
"""


def c_loop_library() -> ctypes.CDLL:
    """The C loop, compiled once into a temporary shared library."""
    tmp = Path(tempfile.mkdtemp(prefix="peers_"))
    (tmp / "loop.c").write_text(_C_LOOP)
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp / "loop.so"),
                    str(tmp / "loop.c")], check=True)
    lib = ctypes.CDLL(str(tmp / "loop.so"))
    for name in ("loop2", "loop3"):
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_double]
        fn.restype = ctypes.c_long
    return lib


def fmpy_slave(path: Path):
    from fmpy import extract, read_model_description

    md = read_model_description(str(path))
    unzip = extract(str(path))
    if md.fmiVersion.startswith("3"):
        from fmpy.fmi3 import FMU3Slave

        s = FMU3Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="peer")
        s.instantiate()
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
    else:
        from fmpy.fmi2 import FMU2Slave

        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="peer")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
    return md, s


def c_loop(lib: ctypes.CDLL, path: Path, n: int) -> float:
    md, s = fmpy_slave(path)
    v3 = md.fmiVersion.startswith("3")
    fn = ctypes.cast(s.dll.fmi3DoStep if v3 else s.dll.fmi2DoStep, ctypes.c_void_p).value
    comp = s.component
    t0 = clock()
    done = (lib.loop3 if v3 else lib.loop2)(fn, comp, n, H)
    el = clock() - t0
    s.terminate()
    s.freeInstance()
    if done != n:
        raise RuntimeError(f"{path}: doStep failed at step {done}")
    return el / n


def fmpy_bare(path: Path, n: int) -> float:
    md, s = fmpy_slave(path)
    t0 = clock()
    for k in range(n):
        s.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
    el = clock() - t0
    s.terminate()
    s.freeInstance()
    return el / n


def fmpy_recorded(path: Path, n: int) -> float:
    import fmpy

    t0 = clock()
    fmpy.simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=n * H, step_size=H,
                      output_interval=H)
    return (clock() - t0) / n


def outputs(path: Path) -> list:
    from fmpy import read_model_description

    md = read_model_description(str(path))
    return [v for v in md.modelVariables if v.causality == "output"
            and v.type in ("Real", "Float64")]


def start_values(path: Path, names) -> list[float]:
    """The model description's start value of each input (Feedthrough's enumeration input
    refuses 0), as the bus holds it: booleans 0/1, a missing start 0."""
    from fmpy import read_model_description

    starts = {v.name: v.start for v in read_model_description(str(path)).modelVariables}
    out = []
    for name in names:
        text = str(starts.get(name.split("[")[0]) or "0").split()[0].lower()
        out.append(1.0 if text == "true" else 0.0 if text == "false" else float(text))
    return out


class Stopwatch:
    """An observer, last in the list: from on_start (every component started, the log's
    header written) to on_stop (the log finished): the stepping loop and what it logs."""

    def on_start(self, system, info, bus) -> None:
        self.t0 = clock()

    def on_step(self, k: int, t_ns: int, bus) -> None:
        pass

    def on_block(self, k0: int, t_ns, rows) -> None:  # else runner calls on_step per row
        pass

    def on_event(self, event) -> None:
        pass

    def on_stop(self, summary) -> None:
        self.t1 = clock()


def ours(path: Path, n: int, log: bool, bulk: bool = True, engine: str = "native",
         signals: str = "all") -> float:
    """runner.run over the FMU; inputs (Feedthrough's) are external, at their start values.
    ``signals``: "all" every input and output on the bus; "outputs" no input (none set, as
    the peers' loops with nothing connected); "none" neither (a step is doStep alone)."""
    comp = FmuComponent("m", path, inputs=None if signals == "all" else [],
                        outputs=[] if signals == "none" else None)
    ext = [f"m.{x}" for x in comp.inputs]
    system = System([comp], externals=ext)
    table = np.tile(start_values(path, comp.inputs), (n, 1)) if ext else None
    watch = Stopwatch()
    obs: list = []
    tmp = None
    if log:
        tmp = tempfile.NamedTemporaryFile(suffix=".mcap", delete=False)
        obs.append(McapLogger(tmp.name, bulk=bulk))
    res = run(Algorithm(system, H_NS, engine=engine), n, RunInfo(str(path), H_NS, n * H_NS),
              [*obs, watch], table)
    if tmp is not None:
        os.unlink(tmp.name)
    if res.outcome != "passed":
        raise RuntimeError(f"{path}: {res.outcome} {res.fault}")
    return (watch.t1 - watch.t0) / res.steps


def engine_alone(path: Path, n: int) -> float:
    """testbench's compiled loop alone: every step of the run in one ``tb_run`` call, no
    observer, no bus rows kept (what the FMU's set/get calls and the loop's bookkeeping cost
    beyond doStep; the run above adds the Python between blocks and the Recorder)."""
    from testbench.native import Engine

    comp = FmuComponent("m", path)
    system = System([comp], externals=[f"m.{x}" for x in comp.inputs])
    bus = system.new_bus()
    starts = start_values(path, comp.inputs)
    bus[system.external_idx] = starts
    alg = Algorithm(system, H_NS)
    alg.start(bus, 0)
    eng = Engine(alg, bus)
    table = np.ascontiguousarray(np.tile(starts, (n, 1))) if comp.inputs else None
    t0 = clock()
    done = eng.lib.tb_run(eng._ptr, 0, n, table.ctypes.data if table is not None else 0, 0)
    el = clock() - t0
    comp.close()
    if done != n:
        raise RuntimeError(f"{path}: the compiled loop stopped at step {done}")
    return el / n


def block_logging(path: Path, n: int) -> float:
    """The MCAP logger alone, fed through ``on_block`` 1000 steps a call (as a compiled
    stepping loop would hand it steps), on the buses of a real run of the FMU."""
    comp = FmuComponent("m", path)
    ext = [f"m.{x}" for x in comp.inputs]
    system = System([comp], externals=ext)
    table = np.tile(start_values(path, comp.inputs), (n, 1)) if ext else None
    res = run(Algorithm(system, H_NS), n, RunInfo(str(path), H_NS, n * H_NS), [], table)
    rec = res.recorder
    t_ns, rows = rec.t_ns[: res.steps + 1], rec.data[: res.steps + 1]
    with tempfile.TemporaryDirectory() as tmp:
        log = McapLogger(Path(tmp) / "b.mcap")
        log.on_start(system, RunInfo(str(path), H_NS, n * H_NS), rows[0])
        t0 = clock()
        for k in range(0, res.steps, 1000):
            log.on_block(k, t_ns[k + 1:k + 1001], rows[k + 1:k + 1001])
        log.on_stop({})
        el = clock() - t0
    return el / res.steps


def layers(path: Path, n: int) -> dict[str, float]:
    """Where testbench's time goes, layer by layer, in µs/step: each a Python loop over one
    more layer than the last (the FMU's doStep through ctypes; FmuComponent.step: inputs set,
    doStep, outputs got; Algorithm.step: the bus and the finite check)."""
    md, s = fmpy_slave(path)
    v3 = md.fmiVersion.startswith("3")
    do, comp = (s.dll.fmi3DoStep if v3 else s.dll.fmi2DoStep), s.component
    flags = [ctypes.c_bool() for _ in range(3)]
    last = ctypes.c_double()
    refs = (*(ctypes.byref(f) for f in flags), ctypes.byref(last))
    t0 = clock()
    if v3:
        for k in range(n):
            do(comp, k * H, H, True, *refs)
    else:
        for k in range(n):
            do(comp, k * H, H, 1)
    out = {"ctypes doStep loop": (clock() - t0) / n}
    s.terminate()
    s.freeInstance()
    c = FmuComponent("m", path)
    ext = [f"m.{x}" for x in c.inputs]
    system = System([c], externals=ext)
    bus = system.new_bus()
    bus[system.external_idx] = start_values(path, c.inputs)
    alg = Algorithm(system, H_NS)
    alg.start(bus, 0)
    u = bus[system.in_idx["m"]].copy()
    step = c.step
    t0 = clock()
    for k in range(n):
        step(k * H_NS, H_NS, u)
    out["FmuComponent.step loop"] = (clock() - t0) / n
    astep = alg.step
    t0 = clock()
    for k in range(n, 2 * n):
        astep(k, bus)
    out["Algorithm.step loop"] = (clock() - t0) / n
    c.close()
    return out


def libcosim(path: Path, n: int, observe: bool) -> float:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    from fmpy import read_model_description

    if read_model_description(str(path)).fmiVersion.startswith("3"):
        # libcosim reads FMI 1 and 2; given an FMI 3 FMU the process dies (seen here)
        raise RuntimeError("libcosim does not run FMI 3 FMUs")
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(H_NS)
    index = ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="m"))
    if index < 0:
        raise RuntimeError("libcosim refused the FMU")
    if observe:
        obs = CosimObserver.create_time_series(buffer_size=n + 10)
        ex.add_observer(obs)
        for v in outputs(path):
            obs.start_time_series(index, v.valueReference, CosimVariableType.REAL)
    t0 = clock()
    ok = ex.step(n)
    el = clock() - t0
    if not ok:
        raise RuntimeError("libcosim step failed")
    return el / n


def _load_tbb() -> None:
    """ecospy's library needs libtbb.so.12 from the PyPI tbb package, in sys.prefix/lib."""
    for p in sorted(glob.glob(os.path.join(sys.prefix, "lib", "libtbb.so*"))):
        try:
            ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
        except OSError:
            pass


def ecos(path: Path, n: int, csv: bool) -> float:
    _load_tbb()
    from ecospy import EcosSimulation, EcosSimulationStructure

    structure = EcosSimulationStructure()
    structure.add_model("m", str(path))
    sim = EcosSimulation(structure=structure, step_size=H)
    tmp = None
    if csv:
        tmp = tempfile.NamedTemporaryFile(suffix=".csv", delete=False)
        sim.add_csv_writer(tmp.name, identifiers=[f"m::{v.name}" for v in outputs(path)])
    sim.init()
    t0 = clock()
    sim.step(n)
    el = clock() - t0
    sim.terminate()
    sim.free()
    if tmp is not None:
        os.unlink(tmp.name)
    return el / n


def measure(rows: list, repeat: int) -> dict[str, float | str]:
    """Best of ``repeat`` in µs/step per row, the rows interleaved (row 1, row 2, …, row 1,
    …: the machine's load drifts), or why a row could not run."""
    best: dict[str, float | str] = {}
    for _ in range(repeat):
        for label, fn in rows:
            if isinstance(best.get(label), str):
                continue
            try:
                us = fn() * 1e6
            except Exception as exc:  # noqa: BLE001 - a peer that cannot run is reported
                best[label] = f"skipped: {type(exc).__name__}: {str(exc).splitlines()[0][:90]}"
                continue
            best[label] = min(us, best.get(label, us))
    return best


def reference_fmus() -> Path:
    """As the tests find them (tests/fmu_refs.py): TESTBENCH_REFERENCE_FMUS, ../shared/fmus
    beside the project, or beside the main checkout of a git worktree."""
    sys.path.insert(0, str(ROOT / "tests"))
    from fmu_refs import _reference

    return _reference()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fmi", default="fmi2,fmi3", help="which of fmi2,fmi3")
    ap.add_argument("--fmus", default=str(reference_fmus()))
    args = ap.parse_args()
    n, r = args.steps, args.repeat
    logging.disable(logging.WARNING)  # Feedthrough's String variables: one warning each
    lib = c_loop_library()
    print(f"{n} steps at h = 1 ms, best of {r}; load average {os.getloadavg()[0]:.1f} "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    for fmi in args.fmi.split(","):
        for name in ("VanDerPol", "Feedthrough"):
            path = Path(args.fmus) / fmi / f"{name}.fmu"
            if not path.exists():
                print(f"\n{path}: not found, skipped")
                continue
            rows = [
                ("C doStep loop", lambda: c_loop(lib, path, n)),
                ("testbench, nothing logged", lambda: ours(path, n, False)),
                ("testbench, no signals (doStep only)",
                 lambda: ours(path, n, False, signals="none")),
                ("testbench, MCAP log of every output", lambda: ours(path, n, True)),
                ("testbench, MCAP log, outputs only",
                 lambda: ours(path, n, True, signals="outputs")),
                ("testbench, MCAP per-message (bulk=False)",
                 lambda: ours(path, n, True, bulk=False)),
                ("testbench Python path, nothing logged",
                 lambda: ours(path, n, False, engine="python")),
                ("testbench Python path, MCAP log",
                 lambda: ours(path, n, True, engine="python")),
                ("  compiled loop alone (one tb_run call)", lambda: engine_alone(path, n)),
                ("  MCAP logger alone, via on_block", lambda: block_logging(path, n)),
                ("fmpy bare loop", lambda: fmpy_bare(path, n)),
                ("fmpy simulate_fmu (records outputs)", lambda: fmpy_recorded(path, n)),
                ("libcosimpy step(n)", lambda: libcosim(path, n, False)),
                ("libcosimpy + time-series observer", lambda: libcosim(path, n, True)),
                ("ecospy step(n)", lambda: ecos(path, n, False)),
                ("ecospy + CSV writer", lambda: ecos(path, n, True)),
            ]
            got = measure(rows, r)
            try:
                lay = [layers(path, n) for _ in range(r)]
                for key in lay[0]:
                    got[f"  {key}"] = min(x[key] for x in lay) * 1e6
            except Exception as exc:  # noqa: BLE001
                got["  layers"] = f"skipped: {type(exc).__name__}: {exc}"
            base = got["C doStep loop"]
            print(f"\n{fmi}/{name}.fmu")
            print(f"  {'master':38} {'us/step':>8} {'beyond C':>9} {'x C':>6} {'vs ours':>8}")
            for label, us in got.items():
                if isinstance(us, str):
                    print(f"  {label:38} {us}")
                    continue
                if label == "C doStep loop" or label.startswith("  "):
                    extra = "" if label == "C doStep loop" else f" {us - base:9.3f}"
                    print(f"  {label:38} {us:8.3f}{extra}")
                    continue
                mine = got["testbench, MCAP log of every output" if any(
                    w in label for w in ("records", "observer", "CSV", "MCAP"))
                    else "testbench, nothing logged"]
                beyond = us - base if isinstance(base, float) else float("nan")
                xc = us / base if isinstance(base, float) else float("nan")
                vs = us / mine if isinstance(mine, float) else float("nan")
                print(f"  {label:38} {us:8.3f} {beyond:9.3f} {xc:6.2f} {vs:8.2f}")


if __name__ == "__main__":
    main()
