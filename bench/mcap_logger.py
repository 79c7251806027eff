"""How much the MCAP logger costs per step, on the 2-component leg layout at 1 kHz.

    .venv/bin/python bench/mcap_logger.py [steps]

Prints, all measured in this run: the per-step cost of ``McapLogger.on_step`` for each
compression, bytes per step and per second at 1 kHz, how much time one chunk holds, and the
choices made inside the hot path (``%.17g`` against ``%r``, ``sum`` against ``np.isfinite``,
and ``mcap.writer.Writer.add_message`` for reference).
"""

from __future__ import annotations

import io
import math
import os
import sys
import tempfile
import time
import timeit

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from mcap.writer import CompressionType, Writer  # noqa: E402

from testbench.component import FunctionComponent  # noqa: E402
from testbench.log.logread import read_log  # noqa: E402
from testbench.log.mcap_log import DEFAULT_CHUNK_SIZE, McapLogger, _template  # noqa: E402
from testbench.log.mcap_writer import _compressor  # noqa: E402
from testbench.observer import RunInfo  # noqa: E402
from testbench.system import System  # noqa: E402

DT_NS = 1_000_000  # 1 kHz


def leg_system() -> System:
    ctrl = FunctionComponent("controller", ["theta1", "theta2"], ["tau"], lambda t, u: [0.0])
    plant = FunctionComponent("plant", ["tau", "d1"], ["theta1", "theta2", "omega1", "omega2"],
                              lambda t, u: [0.0] * 4)
    return System([ctrl, plant],
                  ["plant.theta1 -> controller.theta1", "plant.theta2 -> controller.theta2",
                   "controller.tau -> plant.tau"], externals=["plant.d1"])


def trajectory(n: int, size: int) -> np.ndarray:
    """Smooth signals with full-precision noise: what a plant really puts on the bus."""
    t = np.arange(n)[:, None] * 1e-3
    rng = np.random.default_rng(0)
    return np.sin(t * (1 + np.arange(size))) + 1e-3 * rng.standard_normal((n, size))


def per_step(n: int, compression: str, block: int = 5000) -> tuple[float, float, int, int]:
    """(best, median) us per on_step over blocks of ``block`` steps, file size, raw bytes.

    Blocks, because the machine may be shared: the best block is the logger's own cost, the
    median shows the noise. A block of 5000 steps spans ~50 chunk closes, so it pays them.
    """
    system = leg_system()
    data = trajectory(n + 1, system.size)
    bus = system.new_bus()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "run.mcap")
        log = McapLogger(path, compression=compression)
        bus[:] = data[0]
        log.on_start(system, RunInfo("bench", DT_NS, n * DT_NS), bus)
        costs = []
        for start in range(0, n, block):
            ks = range(start, min(n, start + block))
            t0 = time.perf_counter()
            for k in ks:
                bus[:] = data[k + 1]
                log.on_step(k, (k + 1) * DT_NS, bus)
            t1 = time.perf_counter()
            for k in ks:  # the same loop without the logger, to subtract
                bus[:] = data[k + 1]
            t2 = time.perf_counter()
            costs.append(((t1 - t0) - (t2 - t1)) / len(ks) * 1e6)
        log.on_stop({})
        size = os.path.getsize(path)
        raw = sum(c.uncompressed_size for c in log._w._chunk_indexes)  # noqa: SLF001
        assert read_log(path).message_count == 2 * (n + 1) + 1
    return min(costs), float(np.median(costs)), size, raw


def one_chunk() -> bytes:
    """The uncompressed records of one full default chunk of the leg layout."""
    system = leg_system()
    data = trajectory(1000, system.size)
    bus = data[0].copy()
    with tempfile.TemporaryDirectory() as tmp:
        log = McapLogger(os.path.join(tmp, "c.mcap"), chunk_size=10**9, max_chunk_ns=10**18)
        log.on_start(system, RunInfo("bench", DT_NS, 10**9), bus)
        k = 0
        while len(log._w._buf) < DEFAULT_CHUNK_SIZE:  # noqa: SLF001
            bus[:] = data[k + 1]
            log.on_step(k, (k + 1) * DT_NS, bus)
            k += 1
        chunk = bytes(log._w._buf)  # noqa: SLF001
        log.on_stop({})
    return chunk


def best(fn, number: int = 20000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    system = leg_system()
    print(f"leg layout: {system.size} bus slots, channels /controller /plant, {n} steps\n")
    for comp in ("lz4", "zstd", "none"):
        us, med, size, raw = per_step(n, comp)
        print(f"{comp:>5}: on_step {us:5.2f} us/step best, {med:5.2f} median "
              f"({2e6 / us:8.0f} messages/s)   file {size / n:6.1f} B/step")
    _, _, _, raw = per_step(2000, "none")
    per_step_bytes = raw / 2000
    print(f"\nuncompressed records: {per_step_bytes:.0f} B/step = {per_step_bytes:.0f} kB/s "
          f"at 1 kHz; a {DEFAULT_CHUNK_SIZE // 1024} KiB chunk holds "
          f"{DEFAULT_CHUNK_SIZE / per_step_bytes:.0f} ms at 1 kHz (what a hard kill can lose)")
    chunk = one_chunk()
    print(f"one {len(chunk)} B chunk:", end="")
    for comp in ("lz4", "zstd"):
        packed = _compressor(comp)(chunk)
        us = best(lambda: _compressor(comp)(chunk), number=300)
        print(f"  {comp} {us:.0f} us (ratio {len(chunk) / len(packed):.1f})", end="")
    print()

    data = trajectory(1, system.size)[0]
    c = system.components
    vals = tuple(v for x in c for idx in (system.in_idx[x.name], system.out_idx[x.name])
                 for v in data[idx].tolist())
    fast = "\0".join(_template(x.inputs, x.outputs, "%.17g") for x in c)
    rep = "\0".join(_template(x.inputs, x.outputs, "%r") for x in c)
    assert all(float(s) == v for s, v in zip(("%.17g," * 9 % vals).split(",")[:-1], vals))
    g = best(lambda: fast % vals)
    r = best(lambda: rep % vals)
    print(f"\nformat 9 values: %.17g {g:.2f} us, %r {r:.2f} us (ratio {r / g:.2f})")
    lst = list(vals)
    s = best(lambda: math.isfinite(sum(lst)))
    f = best(lambda: np.isfinite(data).all())
    print(f"finite check: math.isfinite(sum(vals)) {s:.3f} us, np.isfinite(bus).all() {f:.3f} us "
          f"(ratio {f / s:.1f})")
    w = Writer(io.BytesIO(), chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.LZ4)
    w.start()
    ch = w.register_channel("/a", "json", w.register_schema("a", "jsonschema", b"{}"))
    body = (fast % vals).encode().split(b"\0")[1]
    k = iter(range(10**9))
    m = best(lambda: w.add_message(ch, next(k), body, 0))
    print(f"mcap.writer.Writer.add_message: {m:.2f} us per message (x2 channels = {2 * m:.2f} us)")


if __name__ == "__main__":
    main()
