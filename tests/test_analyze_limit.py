"""The torque limit on the linearised leg (rigs/leg/analyze_limit.py): the recoverable-set LP,
the least peak torque of a pulse, and the check that tells a linear design's failure from a
saturation (anti-windup) one."""

import math

import numpy as np
import pytest

from controllers import lqr, mu
from rigs.leg import analyze_limit as al
from rigs.leg.analyze_loop import lqr_controller

TS = 0.001  # the leg scenarios' controller period


@pytest.fixture(scope="module")
def plant():
    return al.leg(math.pi / 2, None)


def test_band_is_the_drive_limit_about_teq(plant):
    assert plant.u_max - plant.u_min == pytest.approx(2 * 13.3)
    assert plant.u_max < 13.3 < -plant.u_min  # Teq = 1.33 N·m > 0 uses part of the + side
    assert plant.W.shape == (2, 4)  # two unstable modes (3.85 and 1.58 rad/s)


def test_recoverable_set_against_the_one_mode_bound(plant):
    """Each unstable mode alone, ż = λ z + b u, comes back only if |z| < |b| u_max / λ with
    the band's side that opposes it: a necessary condition the LP must respect (1 % outside →
    unrecoverable); a small state is recoverable."""
    lam, V = np.linalg.eig(plant.A)
    W = plant.W
    assert al.recoverable(plant, np.zeros(4))
    for i in np.flatnonzero(lam.real > 0):
        v = np.real(V[:, i])
        row = int(np.argmax(np.abs(W @ v)))  # the left eigenvector that sees this mode
        z1, b = float(W[row] @ v), float(W[row] @ plant.B[:, 0])
        for sign in (1.0, -1.0):
            # ż = λ z + b u: u opposing z has size at most u_max (if b z < 0 then u > 0) …
            room = plant.u_max if sign * b * z1 < 0 else -plant.u_min
            bound = abs(b) * room / lam[i].real  # largest |z| brought back
            x_out = sign * 1.01 * bound / abs(z1) * v
            assert not al.recoverable(plant, x_out)
        assert al.recoverable(plant, 0.05 * bound / abs(z1) * v)


def test_least_peak_torque_of_the_pulse(plant):
    """A property of the leg, no controller: the 0.3 s, 0.5 N·m pulse of leg_mu_disturbance
    needs only 4.7 N·m of the 11.97 N·m available on that side; longer pulses need more, up to
    the step's 6.85 N·m. Measured with the LP on a 5 ms grid; halving the grid changes the
    0.3 s value by under 1 % (the grid is an inner approximation)."""
    peaks = [al.min_peak_torque(plant, -0.5, T) for T in (0.1, 0.3, 1.0, 3.0)]
    assert np.all(np.diff(peaks) > 0)
    assert peaks[1] == pytest.approx(4.73, abs=0.05)
    assert peaks[-1] == pytest.approx(6.85, abs=0.05)
    assert peaks[-1] < plant.u_max / 1.5
    fine = al.min_peak_torque(plant, -0.5, 0.3, h=0.0025)
    assert fine == pytest.approx(peaks[1], rel=0.01)


OLD_DESIGN = mu.DEFAULT_FILE.parent / "leg_mu_no_pulse_band.json"


def _mu_check(plant, path, T=0.3):
    f = mu.load(path)
    return al.pulse_check("mu", plant, mu.tustin(f.A, f.B, f.C, f.D, TS), TS, -0.5, T)


def test_design_without_the_pulse_band_is_lost_before_it_saturates(plant):
    """Why no anti-windup variant saved the design of the text's W3 (μ 0.823, kept as
    designs/leg_mu_no_pulse_band.json; controllers/README.md): its unsaturated response to the
    0.3 s pulse leaves the recoverable set at 0.58 s, 0.1 s before its command first passes the
    band (0.68 s; peak 17.9 N·m). The default LQR stays inside both (peak 11.1 N·m), and at
    0.4 s it too is lost before saturating — the FMU runs agree (bench/leg_survival.py: LQR
    survives pulses up to 0.36 s, that μ design up to 0.22 s)."""
    m = _mu_check(plant, OLD_DESIGN)
    assert m.verdict == "lost_before_saturation"
    assert m.leaves_recoverable_s < m.first_over_limit_s
    assert m.peak_nm > plant.u_max
    K = lqr_controller(lqr.design(math.pi / 2, TS, lqr.LqrConfig(), None))
    assert al.pulse_check("lqr", plant, K, TS, -0.5, 0.3).verdict == "within_limits"
    assert al.pulse_check("lqr", plant, K, TS, -0.5, 0.4).verdict == "lost_before_saturation"


def test_committed_design_stays_recoverable(plant):
    """The committed design (W3 with the pulse shelf, μ 0.990): its unsaturated response passes
    the band briefly (peak 14.96 N·m, 0.49 s after the pulse starts) but never leaves the
    recoverable set, so saturation decides — and on the FMU it stays up for pulses up to 0.29 s
    (bench/leg_survival.py)."""
    m = _mu_check(plant, mu.DEFAULT_FILE)
    assert m.leaves_recoverable_s is None
    assert m.verdict == "exceeds_limit"
    assert m.peak_nm < 15.0
