"""Criteria on synthetic recordings (a fake recorder: `.t` in seconds and `[signal]`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbench.criteria import (CriterionResult, Excursion, MaxDeviation, NoFault, PeakTorque,
                                Recovery, Settle, check_signals, evaluate, late_excursion,
                                parse_criteria)
from testbench.errors import InputError
from testbench.fields import Checker
from testbench.schedule import Disturbance

EQ = {"plant.theta1": math.pi / 2, "plant.theta2": -0.0548}
DT = 1e-3


class FakeRecorder:
    """Samples at k*DT (like Recorder: the state at t=0 and after every step)."""

    def __init__(self, stop: float, **dev_deg):
        n = round(stop / DT) + 1
        self.t = np.arange(n) * DT
        self.signals = {s: np.full(n, EQ[s]) for s in EQ}
        self.signals["controller.tau"] = np.zeros(n)
        for name, f in dev_deg.items():  # deviation from equilibrium, degrees, as f(t)
            sig = "plant." + name
            self.signals[sig] = EQ[sig] + np.radians(f(self.t))

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.signals[signal]


def pulse(start, duration, label):
    return Disturbance("d1", "pulse", start, label, amplitude=0.2, duration=duration)


FIG6 = (pulse(17.0, 1.0, "a"), pulse(29.0, 0.5, "b"), pulse(35.0, 0.3, "c"))


def recovery(after, limit=8.0, or_next=True, band=0.1):
    return Recovery(f"recovers_after_{after}", after, ("plant.theta1", "plant.theta2"), band,
                    limit, or_next)


def decay(t0, peak, tau):
    """A deviation that is `peak` deg at t0 and decays with time constant tau afterwards."""
    return lambda t: np.where(t >= t0, peak * np.exp(-(t - t0) / tau), 0.0)


def test_recovery_time_from_pulse_end():
    # 2 deg at 18 s decaying with tau = 1 s crosses 0.1 deg at 18 + ln(20) = 20.9957 s; the
    # first sample inside is at 20.996 s (1 ms grid)
    rec = FakeRecorder(50.0, theta1=decay(18.0, 2.0, 1.0), theta2=decay(18.0, -0.5, 1.0))
    (r,) = evaluate([recovery("a")], rec, EQ, FIG6, fault=False)
    assert r.passed and r.value == pytest.approx(2.996, abs=1e-9) and r.limit == 8.0
    assert "back inside the ±0.1° band at t=20.996 s" in r.message
    assert r.to_json() == {"name": "recovers_after_a", "passed": True,
                           "value": r.value, "limit": 8.0, "evaluated": True}


def test_recovery_uses_the_slowest_signal():
    rec = FakeRecorder(50.0, theta1=decay(18.0, 2.0, 0.5), theta2=decay(18.0, 2.0, 2.0))
    (r,) = evaluate([recovery("a")], rec, EQ, FIG6, fault=False)
    assert r.value == pytest.approx(2.0 * math.log(20), abs=1.5e-3)  # theta2's crossing
    assert "plant.theta2 last outside at t=23.991 s" in r.message


def test_recovery_must_stay_inside():
    # back inside at ~21 s, out again 23-24 s (before the next pulse at 29 s): counts from 24 s
    bump = lambda t: decay(18.0, 2.0, 1.0)(t) + np.where((t >= 23) & (t < 24), 0.5, 0.0)
    (r,) = evaluate([recovery("a")], FakeRecorder(50.0, theta1=bump), EQ, FIG6, fault=False)
    assert r.value == pytest.approx(6.0, abs=1e-9) and r.passed


def test_deviation_after_the_next_pulse_does_not_count():
    # the 29 s pulse knocks it out again; recovery from pulse "a" is judged up to 29 s only.
    # The sample at 29.000 s is the state before step 29000 applies the pulse, so it is judged.
    dev = lambda t: decay(18.0, 2.0, 1.0)(t) + decay(29.001, 3.0, 1.0)(t)
    (r,) = evaluate([recovery("a")], FakeRecorder(50.0, theta1=dev), EQ, FIG6, fault=False)
    assert r.passed and r.value == pytest.approx(2.996, abs=1e-9)


def test_or_before_the_next_pulse_deadline():
    # pulse b ends at 29.5 s, pulse c starts at 35 s: the deadline is min(29.5 + 8, 35) = 35 s.
    # A recovery 5.8 s after 29.5 s (at 35.3 s, were it not for c) misses it.
    slow = lambda t: np.where((t >= 29.5) & (t < 35.3), 1.0, 0.0)
    rec = FakeRecorder(50.0, theta1=slow)
    strict, lenient = evaluate([recovery("b"), recovery("b", or_next=False)], rec, EQ, FIG6,
                               fault=False)
    assert strict.limit == pytest.approx(5.5) and lenient.limit == 8.0
    # within [29.5 s, 35 s] the signal never comes back: that window is all that is judged
    assert not strict.passed and strict.value == math.inf and strict.to_json()["value"] is None
    assert "never back inside" in strict.message and "by up to 1°" in strict.message
    assert not lenient.passed  # same window (the 35 s pulse still ends the judgement)
    # a recovery at 34 s (4.5 s) passes both
    quick = FakeRecorder(50.0, theta1=lambda t: np.where((t >= 29.5) & (t < 34.0), 1.0, 0.0))
    strict, lenient = evaluate([recovery("b"), recovery("b", or_next=False)], quick, EQ, FIG6,
                               fault=False)
    assert strict.passed and lenient.passed and strict.value == pytest.approx(4.5, abs=1e-9)


def test_recovery_late_fails_with_its_time():
    # 10 s after the last pulse (ends 35.3 s) with no later pulse: value 10 > limit 8
    late = FakeRecorder(50.0, theta2=lambda t: np.where((t >= 35.3) & (t < 45.3), -0.4, 0.0))
    (r,) = evaluate([recovery("c")], late, EQ, FIG6, fault=False)
    assert not r.passed and r.value == pytest.approx(10.0, abs=1e-9) and r.limit == 8.0
    assert "deadline t=43.300 s" in r.message and "0.4° off (plant.theta2" in r.message


def test_never_recovers_says_when_and_how_far():
    stuck = FakeRecorder(50.0, theta1=lambda t: np.where(t >= 36.0, 0.25, 0.0))
    (r,) = evaluate([recovery("c")], stuck, EQ, FIG6, fault=False)
    assert not r.passed and r.value == math.inf
    assert r.message == ("never back inside the ±0.1° band after c ended at 35.3 s: outside "
                         "from t=36.000 s to t=50.000 s, by up to 0.25° (plant.theta1 at "
                         "t=36.000 s)")


def test_late_excursion_tells_a_new_upset_from_a_slow_recovery():
    # pulse c ends at 35.3 s (deadline 43.3 s): back inside by ~38 s, then pushed out again
    # 47.2-47.9 s (0.3° in theta2, as after a stall of the run): that is what failed it
    kicked = lambda t: decay(35.3, 2.0, 1.0)(t) + np.where((t >= 47.2) & (t < 47.9), 0.3, 0.0)
    rec = FakeRecorder(50.0, theta2=kicked)
    (r,) = evaluate([recovery("c")], rec, EQ, FIG6, fault=False)
    assert not r.passed and r.value == pytest.approx(12.6, abs=1e-9)
    x = late_excursion(recovery("c"), rec, EQ, FIG6)
    # worst: 0.3° plus what is left of the decay, 2° * exp(-11.9) = 1.4e-5°
    assert x == Excursion(pytest.approx(47.2, abs=1e-9), pytest.approx(47.899, abs=1e-9),
                          pytest.approx(0.3, abs=2e-5), "plant.theta2", False)
    # still outside at the deadline: a slow recovery (1° until 44 s)
    slow = FakeRecorder(50.0, theta1=lambda t: np.where((t >= 35.3) & (t < 44.0), 1.0, 0.0))
    x = late_excursion(recovery("c"), slow, EQ, FIG6)
    assert x.at_deadline and x.signal == "plant.theta1"
    assert (x.from_s, x.to_s) == (pytest.approx(43.3, abs=1e-9), pytest.approx(43.999, abs=1e-9))
    # a passed recovery, and one judged only up to the next pulse (b: 29.5 s to 35 s, the
    # deviation after 35 s belongs to c), have no late excursion
    assert late_excursion(recovery("a"), rec, EQ, FIG6) is None
    assert late_excursion(recovery("b"), rec, EQ, FIG6) is None


def test_nan_is_outside():
    rec = FakeRecorder(50.0, theta1=lambda t: np.where(t >= 40.0, np.nan, 0.0))
    (r,) = evaluate([recovery("c")], rec, EQ, FIG6, fault=True)
    assert not r.passed and r.to_json()["value"] is None


def test_recovery_on_a_short_recording():
    rec = FakeRecorder(10.0)  # faulted before the pulse ended
    (r,) = evaluate([recovery("a")], rec, EQ, FIG6, fault=True)
    assert not r.passed and "no samples after a ended" in r.message


def test_max_deviation_window():
    rec = FakeRecorder(50.0, theta1=lambda t: np.where((t > 20) & (t < 21), -3.0, 0.2))
    whole, early, late = evaluate([
        MaxDeviation("m", ("plant.theta1", "plant.theta2"), 2.0),
        MaxDeviation("e", ("plant.theta1",), 2.0, (0.0, 20.0)),
        MaxDeviation("l", ("plant.theta1",), 2.0, (21.0, 50.0))], rec, EQ, (), fault=False)
    assert not whole.passed and whole.value == pytest.approx(3.0) and "t=20.001 s" in whole.message
    assert early.passed and early.value == pytest.approx(0.2)
    assert late.passed and late.value == pytest.approx(0.2)
    (empty,) = evaluate([MaxDeviation("x", ("plant.theta1",), 2.0, (60.0, 70.0))], rec, EQ, (),
                        False)
    assert not empty.passed and empty.value is None


def test_settle_mean_over_last_window():
    # theta1 oscillates +-0.5 deg around +0.05 deg in the last 2 s: the mean is what is judged
    rec = FakeRecorder(15.0, theta1=lambda t: np.where(t >= 13.0, 0.05 + 0.5 * np.sin(
        2 * np.pi * (t - 13.0)), 1.0), theta2=lambda t: np.full_like(t, 0.3))
    s1, s2, target = evaluate([
        Settle("settles_theta1", "plant.theta1", 0.1, 2.0),
        Settle("settles_theta2", "plant.theta2", 0.1, 2.0),
        Settle("at", "plant.theta2", 0.01, 2.0, target_deg=math.degrees(EQ["plant.theta2"]) + 0.3),
    ], rec, EQ, (), fault=False)
    # 2001 samples from 13 s to 15 s: the sine averages to ~0 over two whole periods
    assert s1.passed and s1.value == pytest.approx(0.05, abs=1e-3) and s1.limit == 0.1
    assert not s2.passed and s2.value == pytest.approx(0.3)
    assert target.passed and target.value == pytest.approx(0.0, abs=1e-9)


def test_peak_torque_and_no_fault():
    rec = FakeRecorder(10.0)
    rec.signals["controller.tau"] = np.where(rec.t > 5.0, -14.0, 3.0)
    peak, ok, bad = evaluate([PeakTorque("peak_torque", 13.3, "controller.tau"), NoFault()],
                             rec, EQ, (), fault=False) + evaluate([NoFault()], rec, EQ, (), True)
    assert not peak.passed and peak.value == 14.0 and peak.limit == 13.3
    assert "t=5.001 s" in peak.message
    assert ok.passed and ok.to_json() == {"name": "no_fault", "passed": True, "value": None,
                                          "limit": None, "evaluated": True}
    assert not bad.passed


def test_unknown_equilibrium_is_bad_input():
    rec = FakeRecorder(1.0)
    rec.signals["plant.com_x"] = np.zeros_like(rec.t)
    with pytest.raises(InputError, match="plant.com_x"):
        evaluate([MaxDeviation("m", ("plant.com_x",), 1.0)], rec, EQ, (), False)


def test_check_signals_before_a_run():
    crit = [MaxDeviation("m", ("plant.theta1",), 1.0), PeakTorque("p", 13.3, "plant.tau_knee"),
            Settle("s", "plant.com_x", 0.1, 1.0)]
    got = [str(p) for p in check_signals(crit, ["plant.theta1", "plant.com_x", "controller.tau"],
                                         EQ, "x.toml")]
    assert got == [
        "x.toml: p.signal: expected a recorded signal: plant.theta1, plant.com_x, controller.tau, "
        "got 'plant.tau_knee'",
        "x.toml: s.signal: expected a signal with a known equilibrium: plant.theta1, "
        "plant.theta2, got 'plant.com_x'",
    ]


def test_result_json_maps_non_finite_to_null():
    assert CriterionResult("x", False, math.nan, math.inf, "").to_json()["value"] is None
    assert CriterionResult("x", False, 1.0, math.inf, "").to_json()["limit"] is None


def test_fig6_run_evaluates_every_criterion():
    # 50 001 samples, every Fig. 6 criterion (their speed: bench/leg_master.py, not a test)
    dev = lambda t: decay(18.0, 2.0, 1.0)(t) + decay(29.5, 1.0, 1.0)(t) + decay(35.3, -5.0, 1.0)(t)
    rec = FakeRecorder(50.0, theta1=dev, theta2=lambda t: -0.5 * dev(t))
    crit = [recovery("a"), recovery("b"), recovery("c"), MaxDeviation("m", tuple(EQ), 10.0),
            Settle("s", "plant.theta1", 0.1, 2.0), PeakTorque("p", 13.3, "controller.tau"),
            NoFault()]
    results = evaluate(crit, rec, EQ, FIG6, False)
    assert len(results) == len(crit)
    assert all(r.passed for r in results), [r.message for r in results if not r.passed]


def test_band_around_rest_judges_the_return_to_where_the_leg_rested():
    """A leg resting 0.3° off the equilibrium in θ2 (a steady-state offset, as the paper's
    real leg had) returns there after pulse a: around the equilibrium it never recovers,
    around its rest (the mean over the second before the pulse) it recovers when the decay
    crosses 0.1° (2° at 18 s, τ = 1 s: 18 + ln 20 s, first sample 20.996 s), exactly as a leg
    resting on the equilibrium does."""
    offset = lambda t: 0.3 + decay(18.0, 2.0, 1.0)(t)  # noqa: E731
    rec = FakeRecorder(50.0, theta2=offset)
    rest = Recovery("recovers_after_a", "a", ("plant.theta1", "plant.theta2"), 0.1, 8.0, True,
                    "rest")
    (at_eq,) = evaluate([recovery("a")], rec, EQ, FIG6, fault=False)
    (at_rest,) = evaluate([rest], rec, EQ, FIG6, fault=False)
    assert not at_eq.passed and at_eq.value == math.inf
    assert at_rest.passed and at_rest.value == pytest.approx(2.996, abs=1e-9)
    assert late_excursion(rest, rec, EQ, FIG6) is None
    assert late_excursion(recovery("a"), rec, EQ, FIG6).at_deadline
    # the rest is taken before the pulse starts: a pulse at t = 0 has none, so the
    # equilibrium is the reference
    early = (pulse(0.0, 1.0, "a"),)
    (r,) = evaluate([rest], FakeRecorder(10.0, theta2=lambda t: 0.3 + 0 * t), EQ, early, False)
    assert not r.passed


def test_band_around_is_checked(tmp_path):
    from testbench.scenario import load_scenario

    with pytest.raises(InputError) as e:
        load_scenario("scenarios/leg_mu_disturbance.toml", ['criteria[0].band_around="pose"'])
    assert "criteria[0].band_around: expected one of 'equilibrium', 'rest', got 'pose'" in str(
        e.value)


# ------------------------------------------------------------------ not evaluated (issue 18)
def test_criteria_the_recording_does_not_cover_are_not_evaluated():
    # a 20 s recording of the Fig. 6 schedule (pulses end at 18, 29.5 and 35.3 s) with the
    # leg still 1 deg off at 20 s: "a" cannot be judged yet (its deadline is 26 s), "b" and
    # "c" have not even ended; a window past 20 s and a 30 s settle cannot be judged either
    rec = FakeRecorder(20.0, theta1=lambda t: np.where(t >= 17.0, 1.0, 0.0))
    results = evaluate([recovery("a"), recovery("b"), recovery("c"),
                        MaxDeviation("m", ("plant.theta1",), 2.0, (10.0, 40.0)),
                        Settle("s", "plant.theta1", 0.1, 30.0),
                        PeakTorque("peak_torque", 13.3, "controller.tau"), NoFault()],
                       rec, EQ, FIG6, fault=False)
    assert [(r.name, r.evaluated, r.passed) for r in results] == [
        ("recovers_after_a", False, False), ("recovers_after_b", False, False),
        ("recovers_after_c", False, False), ("m", False, False), ("s", False, False),
        ("peak_torque", True, True), ("no_fault", True, True)]
    a, b, _, m, s = results[:5]
    assert a.message == ("not evaluated: still outside the ±0.1° band when the recording "
                         "ended at t=20 s, before the deadline t=26 s")
    assert b.message == ("not evaluated: no samples after b ended at t=29.5 s (the run ends "
                         "at t=20 s; nothing to recover from)")
    assert m.message == "not evaluated: its window [10, 40] s reaches past the run (the run " \
                        "ends at t=20 s)"
    assert s.message == "not evaluated: its 30 s window is longer than the run (the run " \
                        "ends at t=20 s)"
    # the limits stay what they would have been judged against: deadlines 8 s, 5.5 s (the
    # next pulse at 35 s), 8 s; 2 deg; 0.1 deg
    assert [r.limit for r in results[:5]] == [8.0, 5.5, 8.0, 2.0, 0.1]
    assert a.to_json() == {"name": "recovers_after_a", "passed": False, "value": None,
                           "limit": 8.0, "evaluated": False}


def test_a_recovery_judged_at_the_next_start_is_still_evaluated():
    # the window of "b" closes at 35 s, when "c" starts (or_next_disturbance): still outside
    # then is a failure, not "not evaluated", though the recording ends before b's 8 s limit
    rec = FakeRecorder(36.0, theta1=lambda t: np.where(t >= 29.0, 1.0, 0.0))
    (r,) = evaluate([recovery("b")], rec, EQ, FIG6, fault=False)
    assert r.evaluated and not r.passed and r.value == math.inf


def test_peak_torque_signal_is_the_rigs_default_or_required():
    """The master knows no robot's torque: without a rig's default (the general form) a
    peak_torque needs its ``signal``; with the leg's default (rigs/leg/__init__.py) it judges
    plant.tau_knee, as every leg scenario without ``signal`` always has."""
    table = [{"kind": "peak_torque", "limit_nm": 13.3}]
    c = Checker("x.toml")
    assert parse_criteria(table, c, (), 10.0) == ()
    assert [p.field for p in c.problems] == ["criteria[0].signal"]
    c = Checker("x.toml")
    leg = {"peak_torque": {"signal": "plant.tau_knee"}}
    assert parse_criteria(table, c, (), 10.0, leg) == (PeakTorque("peak_torque", 13.3,
                                                                  "plant.tau_knee"),)
    assert c.problems == []
