"""The disturbance schedule: exact integer-step edges, shapes, noise statistics, events."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from testbench.schedule import Disturbance, Schedule

MS = 1_000_000  # ns


def pulse(start=17.0, duration=1.0, amplitude=0.2, input="d1", label="p"):
    return Disturbance(input, "pulse", start, label, amplitude=amplitude, duration=duration)


def test_pulse_is_on_for_exactly_its_steps():
    col = Schedule([pulse()], ("d1", "d2")).table(MS, 50_000)
    assert col.shape == (50_000, 2)
    on = np.flatnonzero(col[:, 0])
    assert on[0] == 17_000 and on[-1] == 17_999 and len(on) == 1000
    assert np.all(col[on, 0] == 0.2) and np.all(col[:, 1] == 0.0)


@pytest.mark.parametrize("start, duration, dt_ns, first, count", [
    (0.3, 0.2, 100_000, 3000, 2000),   # 0.3 s is 299999999.99999994 ns as a float: round, not floor
    (0.0105, 0.001, MS, 11, 1),        # an edge between steps starts at the next step
    (1e-9, 2e-9, 1, 1, 2),             # 1 ns steps
])
def test_edges_use_integer_nanoseconds(start, duration, dt_ns, first, count):
    col = Schedule([pulse(start, duration)], ("d1",)).table(dt_ns, first + count + 10)[:, 0]
    on = np.flatnonzero(col)
    assert on[0] == first and len(on) == count


@given(start_steps=st.integers(0, 10**6), duration_steps=st.integers(1, 10**5),
       dt_ns=st.sampled_from([1, 100_000, 250_000, 1_000_000, 5_000_000]))
def test_pulse_on_whole_steps_covers_exactly_those_steps(start_steps, duration_steps, dt_ns):
    # times given as float seconds, as a TOML file would: the integer steps survive the trip
    d = pulse(start_steps * dt_ns * 1e-9, duration_steps * dt_ns * 1e-9)
    n = start_steps + duration_steps + 1
    k = np.arange(max(0, start_steps - 1), n)
    col = d.values(k * dt_ns, dt_ns)
    assert np.flatnonzero(col).tolist() == list(range(start_steps - k[0],
                                                      start_steps + duration_steps - k[0]))
    events = Schedule([d], ("d1",)).events(dt_ns, n)
    assert [k for k, _ in events] == [start_steps, start_steps + duration_steps]


def test_step_and_ramp():
    step = Disturbance("d1", "step", 0.005, "s", amplitude=-0.5)
    ramp = Disturbance("d2", "ramp", 0.002, "r", amplitude=1.0, duration=0.004)
    tab = Schedule([step, ramp], ("d1", "d2")).table(MS, 10)
    assert tab[:, 0].tolist() == [0, 0, 0, 0, 0, -0.5, -0.5, -0.5, -0.5, -0.5]
    assert tab[:, 1].tolist() == [0, 0, 0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0, 1.0]


def test_sine_values_start_phase_and_end():
    d = Disturbance("d1", "sine", 1.0, "s", amplitude=0.3, frequency_hz=2.0, phase_deg=30.0,
                    duration=0.5)
    col = Schedule([d], ("d1",)).table(MS, 2000)[:, 0]
    k = np.arange(1000, 1500)
    expected = 0.3 * np.sin(2 * np.pi * 2.0 * (k - 1000) * 1e-3 + math.radians(30.0))
    np.testing.assert_allclose(col[1000:1500], expected, rtol=0, atol=1e-15)
    assert col[999] == 0.0 and np.all(col[1500:] == 0.0)
    assert col[1000] == pytest.approx(0.15, abs=1e-15)  # sin(30 deg) at the start
    open_ended = Disturbance("d1", "sine", 0.0, "s", amplitude=1.0, frequency_hz=1.0)
    col = Schedule([open_ended], ("d1",)).table(MS, 1001)[:, 0]
    assert col[250] == pytest.approx(1.0, abs=1e-15) and col[1000] == pytest.approx(0.0, abs=1e-12)


def test_disturbances_on_one_input_add():
    tab = Schedule([pulse(0.0, 0.004, 0.2), pulse(0.002, 0.004, -0.5, label="q")],
                   ("d2", "d1")).table(MS, 8)
    assert tab[:, 1].tolist() == pytest.approx([0.2, 0.2, -0.3, -0.3, -0.5, -0.5, 0, 0])
    assert np.all(tab[:, 0] == 0.0)  # columns follow `inputs`, not the disturbances


def noise(seed=1, std=0.01, bandwidth_hz=5.0, start=0.0, duration=None):
    return Disturbance("d1", "noise", start, "n", std=std, bandwidth_hz=bandwidth_hz, seed=seed,
                       duration=duration)


def test_noise_is_deterministic_from_the_seed():
    a = Schedule([noise(seed=1)], ("d1",)).table(MS, 5000)
    b = Schedule([noise(seed=1)], ("d1",)).table(MS, 5000)
    c = Schedule([noise(seed=2)], ("d1",)).table(MS, 5000)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # a shorter run sees the same noise: the sequence does not depend on the run length
    np.testing.assert_array_equal(Schedule([noise(seed=1)], ("d1",)).table(MS, 1234), a[:1234])


def test_noise_std_and_bandwidth():
    n = 1_000_000
    x = Schedule([noise(seed=3, std=0.01, bandwidth_hz=5.0)], ("d1",)).table(MS, n)[:, 0]
    a = math.exp(-2 * math.pi * 5.0 * 1e-3)
    # Oracle: the AR(1) x[k] = a x[k-1] + sqrt(1-a^2) w[k] has variance 1 (times std^2) and
    # lag-1 correlation a. Effective sample count n (1-a)/(1+a) ~ 15 700, so the sample std
    # has a relative standard error of about 1/sqrt(2 * 15 700) = 0.6 %: allow 3 % (5 sigma).
    assert np.std(x) == pytest.approx(0.01, rel=0.03)
    assert abs(np.mean(x)) < 5 * 0.01 / math.sqrt(n * (1 - a) / (1 + a))
    r1 = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert r1 == pytest.approx(a, abs=0.002)
    # stationary from the first sample: over many seeds, x[0] and x[1000] have the same spread
    firsts = [Schedule([noise(seed=s)], ("d1",)).table(MS, 1001)[[0, 1000], 0] for s in range(400)]
    firsts = np.array(firsts)
    # 400 draws: the std estimate has a relative error of about 1/sqrt(800) = 3.5 %: allow 18 %
    assert np.std(firsts[:, 0]) == pytest.approx(0.01, rel=0.18)
    assert np.std(firsts[:, 1]) == pytest.approx(0.01, rel=0.18)


def test_noise_window():
    col = Schedule([noise(start=0.01, duration=0.02)], ("d1",)).table(MS, 50)[:, 0]
    assert np.all(col[:10] == 0) and np.all(col[30:] == 0) and np.all(col[10:30] != 0)


def test_events_mark_edges_in_step_order():
    s = Schedule([pulse(0.003, 0.002, 0.2, label="a"), pulse(0.005, 0.001, -0.5, "d2", "b"),
                  Disturbance("d1", "step", 0.001, "c", amplitude=0.1),
                  Disturbance("d1", "ramp", 0.0, "r", amplitude=0.1, duration=0.002),
                  pulse(0.009, 0.005, 1.0, label="late")], ("d1", "d2"))
    ev = s.events(MS, 10)
    assert [(k, e.kind, e.data["label"]) for k, e in ev] == [
        (0, "disturbance_start", "r"),
        (1, "disturbance_start", "c"),
        (3, "disturbance_start", "a"),
        (5, "disturbance_end", "a"),      # ends first at a shared step
        (5, "disturbance_start", "b"),
        (6, "disturbance_end", "b"),
        (9, "disturbance_start", "late"),  # its end at step 14 is past the run
    ]
    k, e = ev[4]
    assert e.t_ns == 5 * MS and e.source == "scenario"
    assert e.data == {"input": "d2", "shape": "pulse", "amplitude": -0.5, "label": "b"}
    assert "b" in e.message and "d2" in e.message


def test_noise_event_carries_std():
    (_, e), = Schedule([noise(std=0.02)], ("d1",)).events(MS, 10)
    assert e.kind == "disturbance_start" and e.data["amplitude"] == 0.02


def test_unknown_input_rejected():
    with pytest.raises(ValueError, match="d3"):
        Schedule([pulse(input="d3")], ("d1", "d2"))


def test_end_properties():
    assert pulse().end == 18.0 and pulse().end_ns == 18 * 10**9
    assert Disturbance("d1", "step", 1.0, "s", amplitude=1.0).end is None
    assert Disturbance("d1", "ramp", 1.0, "r", amplitude=1.0, duration=1.0).end is None
    assert noise().end is None and noise(start=1.0, duration=2.0).end == 3.0


# ------------------------------------------------------------------ streamed (issue 18)
def _every_shape():
    return [pulse(0.004, 0.011, input="d1", label="p"),
            Disturbance("d2", "ramp", 0.002, "r", amplitude=1.0, duration=0.013),
            Disturbance("d1", "sine", 0.001, "s", amplitude=0.3, frequency_hz=40.0,
                        phase_deg=30.0, duration=0.02),
            Disturbance("d2", "noise", 0.003, "n", std=0.05, bandwidth_hz=50.0, seed=7,
                        duration=0.025),
            Disturbance("d1", "step", 0.017, "st", amplitude=-0.1)]


@pytest.mark.parametrize("chunk", [1, 7, 4096])
def test_the_streamed_schedule_is_the_table_row_for_row(chunk):
    # oracle: the table, computed in one piece; chunk boundaries (1 and 7 steps cut every
    # shape, the noise's filter state and its generator) must not change a single bit
    s = Schedule(_every_shape(), ("d1", "d2"))
    table = s.table(MS, 40)
    ext = s.stream(MS, 40, chunk=chunk)
    assert len(ext) == 40
    np.testing.assert_array_equal(np.array([ext[k] for k in range(40)]), table)
    # a real-time clock may skip slots (read k forward in jumps), or a reader may go back
    jumps = [0, 3, 11, 12, 30, 5, 39]
    assert [ext[k].tolist() for k in jumps] == [table[k].tolist() for k in jumps]
    with pytest.raises(IndexError):
        ext[40]


def test_the_streamed_schedule_does_not_grow_with_the_run():
    import tracemalloc

    # 1e12 steps of 1 ms (the run.stop_time=1e9 that used to ask for 7.28 TiB): reading the
    # first and the last rows holds one chunk (4096 rows x 2 inputs x 8 bytes = 64 kB)
    s = Schedule([pulse(start=5e8, duration=1.0)], ("d1", "d2"))
    tracemalloc.start()
    ext = s.stream(MS, 10**12)
    first, inside, last = ext[0].copy(), ext[500_000_000_000].copy(), ext[10**12 - 1].copy()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert first.tolist() == [0.0, 0.0] and inside.tolist() == [0.2, 0.0]
    assert last.tolist() == [0.0, 0.0]
    assert peak < 1 << 20, peak
