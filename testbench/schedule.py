"""The disturbance schedule: scenario-driven external inputs (disturbance torques, N.m).

Step k applies the value sampled at ``t_k = k * dt_ns`` over ``[t_k, t_k + dt)``. Edges use
integer nanoseconds: a disturbance is on for the steps with ``start_ns <= t_k < end_ns``
(``start_ns = round(start * 1e9)``), so a 1 s pulse from 17 s at 1 ms is on exactly for
steps 17000..17999. Several disturbances on one input add.

Shapes (``amplitude`` in N.m, signed: + is counter-clockwise):

* ``step``  — ``amplitude`` from ``start`` on.
* ``pulse`` — ``amplitude`` for ``duration``, then 0.
* ``ramp``  — linear from 0 at ``start`` to ``amplitude`` at ``start + duration``, then held.
* ``sine``  — ``amplitude * sin(2π f (t - start) + phase)``; until ``start + duration`` or
  the end of the run.
* ``noise`` — Gaussian white noise through a first-order low-pass with corner
  ``bandwidth_hz``, scaled so the output's standard deviation is ``std``; stationary from its
  first sample (an exact AR(1) discretisation at the step), deterministic from ``seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from .fields import REQUIRED, Checker, Table, show
from .observer import Event


Shape = Literal["step", "pulse", "ramp", "sine", "noise"]
SHAPES: tuple[str, ...] = ("step", "pulse", "ramp", "sine", "noise")
COMMON_KEYS = ("input", "shape", "start", "label")
SHAPE_KEYS: dict[str, tuple[str, ...]] = {
    "step": ("amplitude",),
    "pulse": ("amplitude", "duration"),
    "ramp": ("amplitude", "duration"),
    "sine": ("amplitude", "frequency_hz", "phase_deg", "duration"),
    "noise": ("std", "bandwidth_hz", "seed", "duration"),
}
# Times are integer nanoseconds (int64, up to 9.2e18 ns): every time a scenario states is
# at most MAX_TIME_S, so a start plus a duration, or a stop time, stays far inside that range.
MAX_TIME_S = 1e9
ALL_KEYS = COMMON_KEYS + tuple(dict.fromkeys(k for ks in SHAPE_KEYS.values() for k in ks))


@dataclass(frozen=True)
class Disturbance:
    input: str  # a plant input name, e.g. "d1"
    shape: Shape
    start: float  # s
    label: str
    amplitude: float = 0.0  # N.m (step, pulse, ramp final value, sine amplitude)
    duration: float | None = None  # s; None: to the end of the run (sine, noise), or no end
    frequency_hz: float = 0.0
    phase_deg: float = 0.0
    std: float = 0.0  # noise output standard deviation, N.m
    bandwidth_hz: float = 0.0
    seed: int = 0

    @property
    def start_ns(self) -> int:
        return round(self.start * 1e9)

    @property
    def end(self) -> float | None:
        """When the input returns to zero; None for step, ramp and open-ended sine/noise."""
        if self.shape in ("step", "ramp") or self.duration is None:
            return None
        return self.start + self.duration

    @property
    def end_ns(self) -> int | None:
        """End of the on-interval in ns (None: on until the end of the run)."""
        if self.shape == "step" or self.duration is None:
            return None
        return self.start_ns + round(self.duration * 1e9)

    def values(self, t_ns: np.ndarray, dt_ns: int,
               noise: "_NoiseState | None" = None) -> np.ndarray:
        """The disturbance sampled at the integer times ``t_ns`` (consecutive steps). For a
        noise, ``noise`` carries the filter and generator on from the previous call (one
        chunk of the run after another); None starts afresh."""
        s0, s1 = self.start_ns, self.end_ns
        on = t_ns >= s0 if s1 is None or self.shape == "ramp" else (t_ns >= s0) & (t_ns < s1)
        out = np.zeros(len(t_ns))
        if self.shape in ("step", "pulse"):
            out[on] = self.amplitude
        elif self.shape == "ramp":
            frac = (t_ns[on] - s0) / (s1 - s0)
            out[on] = self.amplitude * np.minimum(frac, 1.0)
        elif self.shape == "sine":
            tau = (t_ns[on] - s0) * 1e-9
            out[on] = self.amplitude * np.sin(2 * np.pi * self.frequency_hz * tau
                                              + math.radians(self.phase_deg))
        else:
            out[on] = (noise or _NoiseState(self, dt_ns)).next(int(np.count_nonzero(on)))
        return out


class _NoiseState:
    """A noise disturbance's generator and filter state, so it can be drawn a chunk at a time.

    y[k] = a y[k-1] + sqrt(1 - a^2) w[k], y[0] = w[0]: the exact sampled first-order
    low-pass, with variance 1 from the first sample on. Drawing n1 then n2 samples gives the
    n1 + n2 samples of one draw (numpy's Generator keeps no cached normals)."""

    def __init__(self, d: Disturbance, dt_ns: int):
        self.std = d.std
        self.a = math.exp(-2 * math.pi * d.bandwidth_hz * dt_ns * 1e-9)
        self.rng = np.random.default_rng(d.seed)
        self.y = None  # the last output (unit variance), None before the first sample

    def next(self, n: int) -> np.ndarray:
        if n == 0:
            return np.zeros(0)
        a = self.a
        w = self.rng.standard_normal(n)
        x = math.sqrt(1 - a * a) * w
        if self.y is None:
            x[0], zi = w[0], 0.0
        else:
            zi = a * self.y
        from scipy.signal import lfilter  # lazy: scipy.signal costs ~0.9 s to import
        y, _ = lfilter([1.0], [1.0, -a], x, zi=[zi])
        self.y = float(y[-1])
        return self.std * y


CHUNK_STEPS = 4096  # rows of the schedule computed at once (32 kB per external input)


class Externals:
    """The schedule's rows for a run, computed a chunk at a time: ``ext[k]`` is the row of
    values applied during step k. Memory is one chunk whatever the run's length. Read it in
    increasing k (jumps forward are fine: a real-time clock may skip slots); reading an
    earlier chunk again recomputes from step 0."""

    def __init__(self, schedule: "Schedule", dt_ns: int, n_steps: int,
                 chunk: int = CHUNK_STEPS):
        self.schedule, self.dt_ns, self.n_steps, self.chunk = schedule, dt_ns, n_steps, chunk
        self._reset()

    def _reset(self) -> None:
        self._k0, self._rows = 0, np.zeros((0, len(self.schedule.inputs)))
        self._noise = {i: _NoiseState(d, self.dt_ns)
                       for i, d in enumerate(self.schedule.disturbances) if d.shape == "noise"}

    def __len__(self) -> int:
        return self.n_steps

    def __getitem__(self, k: int) -> np.ndarray:
        k = int(k)
        if not 0 <= k < self.n_steps:
            raise IndexError(f"step {k} outside the run's {self.n_steps} steps")
        if k < self._k0:
            self._reset()
        if not self._noise and k >= self._k0 + len(self._rows):  # nothing carries over
            self._k0, self._rows = k - k % self.chunk, self._rows[:0]
        while k >= self._k0 + len(self._rows):
            self._next_chunk()
        return self._rows[k - self._k0]

    def block(self, k0: int, k1: int) -> np.ndarray:
        """Rows k0 .. k1-1 (a view when they lie in one chunk, as testbench/native.py asks)."""
        self[k0]
        if k1 <= self._k0 + len(self._rows):
            return self._rows[k0 - self._k0:k1 - self._k0]
        return np.array([self[k] for k in range(k0, k1)])

    def _next_chunk(self) -> None:
        k0 = self._k0 + len(self._rows)
        n = min(self.chunk, self.n_steps - k0)
        t_ns = np.arange(k0, k0 + n, dtype=np.int64) * self.dt_ns
        rows = np.zeros((n, len(self.schedule.inputs)))
        rows[:] = self.schedule.base
        for i, d in enumerate(self.schedule.disturbances):
            rows[:, self.schedule.inputs.index(d.input)] += d.values(t_ns, self.dt_ns,
                                                                     self._noise.get(i))
        self._k0, self._rows = k0, rows


class Schedule:
    """The disturbances of a scenario, laid out per external input."""

    def __init__(self, disturbances: Sequence[Disturbance], inputs: tuple[str, ...],
                 held: Mapping[str, float] | None = None):
        """``held``: a value for an input that no disturbance drives (its start value, in
        the general form); other inputs are 0 where no disturbance acts."""
        self.disturbances = tuple(disturbances)
        self.inputs = tuple(inputs)
        touched = {d.input for d in self.disturbances}
        self.base = np.array([float((held or {}).get(i, 0.0)) if i not in touched else 0.0
                              for i in self.inputs])
        unknown = [d.input for d in self.disturbances if d.input not in self.inputs]
        if unknown:
            raise ValueError(f"disturbances on inputs {unknown} not in {list(self.inputs)}")

    def table(self, dt_ns: int, n_steps: int) -> np.ndarray:
        """Array (n_steps, len(inputs)): row k is the value applied during step k. It holds
        the whole run: a run uses :meth:`stream`, whose memory does not grow with it."""
        if n_steps <= 0:
            return np.zeros((0, len(self.inputs)))
        ext = self.stream(dt_ns, n_steps, chunk=n_steps)
        ext[0]  # computes the one chunk: the whole run
        return ext._rows

    def stream(self, dt_ns: int, n_steps: int, chunk: int = CHUNK_STEPS) -> Externals:
        """The rows of :meth:`table`, computed a chunk at a time as the run reads them."""
        return Externals(self, dt_ns, n_steps, chunk)

    def events(self, dt_ns: int, n_steps: int) -> list[tuple[int, Event]]:
        """(k, event) for each edge inside the run, sorted by k (ends before starts at one k).

        ``disturbance_start`` at the first step that applies it; ``disturbance_end`` at the
        first step after it (pulses, and sine/noise with a duration). Edges at k >= n_steps
        are not reported."""
        found: list[tuple[int, int, Event]] = []
        for d in self.disturbances:
            amp = d.std if d.shape == "noise" else d.amplitude
            data: dict[str, Any] = {"input": d.input, "shape": d.shape, "amplitude": amp,
                                    "label": d.label}
            what = "std" if d.shape == "noise" else "amplitude"
            for order, kind, edge in ((1, "disturbance_start", d.start_ns),
                                      (0, "disturbance_end", d.end_ns)):
                if edge is None or d.shape == "ramp" and kind == "disturbance_end":
                    continue
                k = -(-edge // dt_ns)  # first step with k * dt_ns >= edge
                if k < n_steps:
                    msg = f"{d.label}: {d.shape} {what} {amp:g} N.m on {d.input}"
                    found.append((k, order, Event(k * dt_ns, kind, "scenario", msg, data)))
        found.sort(key=lambda e: (e[0], e[1]))
        return [(k, ev) for k, _, ev in found]


def whole_ns(seconds: float) -> int | None:
    """``seconds`` as a whole positive number of nanoseconds, None if it is not one (or is
    not finite, or is beyond MAX_TIME_S)."""
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_TIME_S):
        return None
    n = round(seconds * 1e9)
    return n if n > 0 and abs(n * 1e-9 - seconds) <= 1e-12 * seconds else None


def step_count(c: Checker, step: float | None, stop: float | None
               ) -> tuple[int | None, int | None]:
    """``[run] step`` and ``stop_time`` (s) as (dt_ns, n_steps), each None where it is not a
    whole number of nanoseconds, or of steps (the problem goes to ``c``)."""
    dt_ns = n_steps = None
    if step is not None:
        dt_ns = whole_ns(step)
        if dt_ns is None:
            c.bad("run.step", "a whole number of nanoseconds", repr(step))
    if stop is not None and dt_ns is not None:
        stop_ns = whole_ns(stop)
        if stop_ns is None or stop_ns % dt_ns:
            c.bad("run.stop_time", f"a whole number of steps of {step:g} s", repr(stop))
        else:
            n_steps = stop_ns // dt_ns
    return dt_ns, n_steps


def time_number(t: Table, key: str, default: Any = REQUIRED, *, gt: float | None = None,
                ge: float | None = None) -> float | None:
    """A time in seconds (``Table.number``) that is also at most MAX_TIME_S."""
    v = t.number(key, default, gt=gt, ge=ge)
    if v is not None and v > MAX_TIME_S:
        t.checker.bad(t.field(key), f"a time of at most {MAX_TIME_S:g} s (times are whole "
                      "nanoseconds in 64 bits)", show(v))
        return None
    return v


def parse_disturbances(items: list[Any], c: Checker, plant_inputs: tuple[str, ...],
                       stop_time: float | None) -> tuple[Disturbance, ...]:
    """Validate the [[disturbance]] tables (problems go to ``c``)."""
    out: list[Disturbance] = []
    index: list[int] = []  # the entry each one came from
    labels: dict[str, int] = {}
    for i, raw in enumerate(items):
        prefix = f"disturbance[{i}]"
        if not isinstance(raw, dict):
            c.bad(prefix, "a table", show(raw))
            continue
        shape_raw = raw.get("shape")
        allowed = COMMON_KEYS + SHAPE_KEYS.get(shape_raw, ALL_KEYS[len(COMMON_KEYS):])
        t = c.table(raw, prefix, allowed)
        inp = t.string("input", choices=plant_inputs)
        shape = t.string("shape", choices=SHAPES)
        start = time_number(t, "start", ge=0.0)
        # a start at or after run.stop_time is accepted and never applied (with a warning):
        # shortening a run with --set run.stop_time=... must not turn the rest of the
        # scenario into bad input
        if shape is None:
            continue
        keys = SHAPE_KEYS[shape]
        f: dict[str, Any] = {}
        if "amplitude" in keys:
            f["amplitude"] = t.number("amplitude")
        if "duration" in keys:
            needed = shape in ("pulse", "ramp")  # sine and noise default to the end of the run
            f["duration"] = time_number(t, "duration", REQUIRED if needed else None, gt=0.0)
        if shape == "sine":
            f["frequency_hz"] = t.number("frequency_hz", gt=0.0)
            f["phase_deg"] = t.number("phase_deg", 0.0)
        if shape == "noise":
            f["std"] = t.number("std", ge=0.0)
            f["bandwidth_hz"] = t.number("bandwidth_hz", gt=0.0)
            f["seed"] = t.integer("seed", 0, ge=0)
        label = t.string("label", f"{shape}@{start}s")
        if label is not None:
            if label in labels:
                c.bad(t.field("label"), f"a label unused by disturbance[{labels[label]}] "
                      "(set `label`)", repr(label))
            labels.setdefault(label, i)
        optional = ("duration",) if shape in ("sine", "noise") else ()
        if None in (inp, start, label) or any(v is None for k, v in f.items() if k not in optional):
            continue
        out.append(Disturbance(inp, shape, start, label, **f))
        index.append(i)
    if stop_time is not None:
        _warn_about_times(out, index, c, stop_time)
    return tuple(out)


def _warn_about_times(ds: list[Disturbance], index: list[int], c: Checker,
                      stop_time: float) -> None:
    """Warnings (accepted, but said) for a disturbance that the run stops before or during,
    and for disturbances whose on-intervals on one input overlap (they add)."""
    stop_ns = round(stop_time * 1e9)
    for i, d in zip(index, ds):
        prefix = f"disturbance[{i}]"
        if d.start_ns >= stop_ns:
            c.warn(f"{prefix}.start", f"{d.label} starts at {d.start:g} s, at or after "
                   f"run.stop_time ({stop_time:g} s): it is never applied")
        elif d.end_ns is not None and d.end_ns > stop_ns:
            what = ("reaches {:.3g} of its amplitude".format((stop_ns - d.start_ns)
                                                           / (d.end_ns - d.start_ns))
                    if d.shape == "ramp" else "is cut off there")
            c.warn(f"{prefix}.duration", f"{d.label} ends at {d.start + d.duration:g} s, "
                   f"after run.stop_time ({stop_time:g} s): it {what}")
    spans = [(i, d, d.start_ns, stop_ns if d.end_ns is None or d.shape == "ramp"  # held
              else min(stop_ns, d.end_ns)) for i, d in zip(index, ds)]
    for a, (i, d, s0, s1) in enumerate(spans):
        for j, e, t0, t1 in spans[a + 1:]:
            lo, hi = max(s0, t0), min(s1, t1)
            if e.input == d.input and lo < hi:
                c.warn(f"disturbance[{j}]", f"{e.label} overlaps {d.label} "
                       f"(disturbance[{i}]) on {d.input} from {lo * 1e-9:g} s to "
                       f"{hi * 1e-9:g} s: the two add")

