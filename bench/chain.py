"""Growth with work: a chain of n FMUs, Dahlquist -> Feedthrough -> Feedthrough -> ...

    .venv/bin/python bench/chain.py [--steps N] [--repeat R] [--sizes 1,2,5,10,50] [--fmus DIR]
                                    [--fmi fmi2|fmi3]

The chain (FMI 2 Reference FMUs, or FMI 3 with ``--fmi fmi3``: libcosim then skipped, it
runs no FMI 3 FMU and its process dies given one; h = 1 ms): ``c0`` is Dahlquist, ``c1`` ... ``c{n-1}`` are
Feedthrough, ``c0.x -> c1.Float64_continuous_input`` and ``c{i}.Float64_continuous_output ->
c{i+1}.Float64_continuous_input``. Per n, µs per step (best of R) for:

- ``testbench``: ``runner.run`` over the chain (Gauss-Seidel, in chain order) on the default
  compiled path (testbench/native.py; one extracted folder and one loaded library per FMU
  file, testbench/fmu_archive.py), nothing logged, and with the MCAP log of every signal;
- ``libcosimpy``: ``CosimExecution.step(n)`` with the same connections;
- ``ecospy``: ``EcosSimulation.step(n)`` with the same connections.

Printed: the table, µs per FMU per step, and the slope and intercept of a least-squares line
through (n, µs/step) for each master: linear growth shows as a per-FMU cost that stays flat.
A peer that cannot be imported or run is skipped with a line saying why. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peers import H, H_NS, Stopwatch, _load_tbb, clock, reference_fmus, start_values  # noqa: E402, I001

from testbench.algorithm import Algorithm  # noqa: E402
from testbench.fmu import FmuComponent  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.observer import RunInfo  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.system import System  # noqa: E402

IN, OUT = "Float64_continuous_input", "Float64_continuous_output"


def chain(fmus: Path, n: int) -> list[tuple[str, Path, str | None, str | None]]:
    """(name, FMU, input fed by the previous, output feeding the next) per link."""
    links = [("c0", fmus / "Dahlquist.fmu", None, "x")]
    links += [(f"c{i}", fmus / "Feedthrough.fmu", IN, OUT) for i in range(1, n)]
    return links


def ours(fmus: Path, n: int, steps: int, log: bool) -> float:
    links = chain(fmus, n)
    comps = [FmuComponent(name, path) for name, path, _, _ in links]
    conns = [f"{a[0]}.{a[3]} -> {b[0]}.{b[2]}" for a, b in zip(links, links[1:])]
    driven = {c.split(" -> ")[1] for c in conns}
    ext = [f"{c.name}.{x}" for c in comps for x in c.inputs if f"{c.name}.{x}" not in driven]
    system = System(comps, conns, externals=ext)
    starts = {}
    for c, (_, path, _, _) in zip(comps, links):
        starts.update({f"{c.name}.{x}": v for x, v in zip(c.inputs, start_values(path, c.inputs))})
    table = np.tile([starts[e] for e in ext], (steps, 1)) if ext else None
    watch = Stopwatch()
    obs: list = []
    tmp = None
    if log:
        tmp = tempfile.NamedTemporaryFile(suffix=".mcap", delete=False)
        obs.append(McapLogger(tmp.name))
    res = run(Algorithm(system, H_NS), steps, RunInfo("<chain>", H_NS, steps * H_NS),
              [*obs, watch], table)
    if tmp is not None:
        os.unlink(tmp.name)
    if res.outcome != "passed":
        raise RuntimeError(f"{res.outcome}: {res.fault}")
    return (watch.t1 - watch.t0) / res.steps


def _vr(path: Path) -> dict[str, int]:
    from fmpy import read_model_description

    return {v.name: v.valueReference for v in read_model_description(str(path)).modelVariables}


def libcosim(fmus: Path, n: int, steps: int) -> float:
    if fmus.name == "fmi3":
        raise RuntimeError("libcosim does not run FMI 3 FMUs")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(H_NS)
    links = chain(fmus, n)
    index = [ex.add_local_slave(CosimLocalSlave(fmu_path=str(p), instance_name=name))
             for name, p, _, _ in links]
    vrs = {p: _vr(p) for _, p, _, _ in links}
    for i in range(1, n):
        a, b = links[i - 1], links[i]
        if ex.connect_real_variables(index[i - 1], vrs[a[1]][a[3]], index[i],
                                     vrs[b[1]][b[2]]) != 0:  # the C API: 0 is success
            raise RuntimeError(f"libcosim refused {a[0]}.{a[3]} -> {b[0]}.{b[2]}")
    t0 = clock()
    if not ex.step(steps):
        raise RuntimeError("libcosim step failed")
    return (clock() - t0) / steps


def ecos(fmus: Path, n: int, steps: int) -> float:
    _load_tbb()
    from ecospy import EcosSimulation, EcosSimulationStructure

    structure = EcosSimulationStructure()
    links = chain(fmus, n)
    for name, p, _, _ in links:
        structure.add_model(name, str(p))
    for a, b in zip(links, links[1:]):
        structure.make_real_connection(f"{a[0]}::{a[3]}", f"{b[0]}::{b[2]}")
    sim = EcosSimulation(structure=structure, step_size=H)
    sim.init()
    t0 = clock()
    sim.step(steps)
    el = clock() - t0
    sim.terminate()
    sim.free()
    return el / steps


def best(fn, repeat: int) -> float | str:
    try:
        return min(fn() for _ in range(repeat)) * 1e6
    except Exception as exc:  # noqa: BLE001 - a peer that cannot run is reported, not fatal
        return f"skipped: {type(exc).__name__}: {str(exc).splitlines()[0][:80]}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="1,2,5,10,50")
    ap.add_argument("--fmus", default=str(reference_fmus()))
    ap.add_argument("--fmi", default="fmi2", choices=("fmi2", "fmi3"))
    args = ap.parse_args()
    logging.disable(logging.WARNING)  # Feedthrough's String variables: one warning each
    fmus = Path(args.fmus) / args.fmi
    sizes = [int(x) for x in args.sizes.split(",")]
    masters = {
        "testbench": lambda n: ours(fmus, n, args.steps, False),
        "testbench + MCAP": lambda n: ours(fmus, n, args.steps, True),
        "libcosimpy": lambda n: libcosim(fmus, n, args.steps),
        "ecospy": lambda n: ecos(fmus, n, args.steps),
    }
    print(f"chain of n {args.fmi.upper()} FMUs (Dahlquist -> Feedthrough -> ...), {args.steps} steps at "
          f"h = 1 ms, best of {args.repeat}; load average {os.getloadavg()[0]:.1f} "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    got: dict[str, dict[int, float | str]] = {m: {} for m in masters}
    for _ in range(args.repeat):  # interleaved: every master and size once, then again
        for m, fn in masters.items():
            for n in sizes:
                if isinstance(got[m].get(n), str):
                    continue
                v = best(lambda: fn(n), 1)
                old = got[m].get(n)
                got[m][n] = v if old is None or isinstance(v, str) else min(v, old)
    print(f"\n{'n':>4} " + " ".join(f"{m:>18}" for m in masters) + "   (µs/step; µs/FMU)")
    for n in sizes:
        cells = []
        for m in masters:
            v = got[m][n]
            cells.append(f"{v:9.1f} ({v / n:5.2f})" if isinstance(v, float) else f"{'-':>18}")
        print(f"{n:>4} " + " ".join(f"{c:>18}" for c in cells))
    for m in masters:
        pts = [(n, v) for n, v in got[m].items() if isinstance(v, float)]
        skipped = [v for v in got[m].values() if isinstance(v, str)]
        if skipped:
            print(f"{m}: {skipped[0]}")
        if len(pts) >= 2:
            slope, icpt = np.polyfit(*zip(*pts), 1)
            print(f"{m}: {slope:.2f} µs per FMU per step + {icpt:.2f} µs (least squares)")


if __name__ == "__main__":
    main()
