"""μ-synthesis pieces: interconnection, μ bounds on matrices with known μ, the DC proof that the
printed W3 admits no controller with μ < 1, the controller file checks, and the committed design.

The regenerate check (``test_synth_regenerates_the_committed_design``) runs the whole D-K
iteration, ~1 min here; its wall time is measured in ``bench/mu_synth.py``, never asserted.
"""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from controllers import mu, mu_synthesis as ms
from controllers.linear_loop import growth_rate, leg_zoh
from plant_models.leg import derive
from testbench.errors import InputError

LEG = ms.leg_plant()


def test_interconnection_dimensions_and_orders():
    P = ms.generalized_plant(LEG)
    # 1 actuator + 4 parametric + 2 disturbances + 2 noises + u; 1 + 4 + 5 penalties + 2 y
    assert (P.ninputs, P.noutputs) == (10, 12)
    # plant 4, Wp1, W1, W2, W5 one each, W3 and W6 two each
    assert P.nstates == 12
    # the last input (u) does not reach y directly (D22 = 0, needed by hinfsyn)
    assert np.allclose(P.D[-2:, -1], 0)


def test_interconnection_at_dc_matches_the_weights():
    """Oracle: each weight's DC gain, read off the printed fractions (§5)."""
    P = ms.generalized_plant(LEG)
    G0 = ms.freqresp(P, np.array([1e-9]))[0].real
    u = P.ninputs - 1
    assert G0[0, u] == pytest.approx(74 / 1472, rel=1e-6)   # Wp1(0) on u
    assert G0[7, u] == pytest.approx(14.6 / 194, rel=1e-6)  # W1(0): 1/13.3 N·m
    assert abs(G0[8, u]) < 1e-6                             # W2(0) = 0: a differentiator
    assert G0[10, 7] == pytest.approx(0.000125)             # W7 on n1 -> y1


def test_mu_bounds_on_matrices_with_known_mu():
    rng = np.random.default_rng(1)
    # one full block: μ = σ̄
    M = rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3))
    blk = ((3, 3),)
    up, _ = ms.mu_upper(M[None], blk)
    lo = ms.mu_lower(M[None], blk)
    s = np.linalg.norm(M, 2)
    assert up[0] == pytest.approx(s, rel=1e-9) and lo[0] == pytest.approx(s, rel=1e-6)
    # scalar blocks on a diagonal matrix: μ = max |m_ii|
    D = np.diag([0.3, 2.0, 1.0 + 1j]).astype(complex)
    blk = ((1, 1),) * 3
    up, _ = ms.mu_upper(D[None], blk)
    lo = ms.mu_lower(D[None], blk)
    assert up[0] == pytest.approx(2.0, rel=1e-3) and lo[0] == pytest.approx(2.0, rel=1e-6)
    # rank one M = a bᴴ with scalar blocks: μ = Σ|a_i b_i| (Packard–Doyle), both bounds tight
    a = rng.standard_normal(4) + 1j * rng.standard_normal(4)
    b = rng.standard_normal(4) + 1j * rng.standard_normal(4)
    R1 = np.outer(a, b.conj())
    blk = ((1, 1),) * 4
    up, _ = ms.mu_upper(R1[None], blk)
    lo = ms.mu_lower(R1[None], blk)
    exact = float(np.sum(np.abs(a * b)))
    assert lo[0] <= exact * (1 + 1e-9) and lo[0] == pytest.approx(exact, rel=1e-3)
    assert up[0] >= exact * (1 - 1e-9) and up[0] == pytest.approx(exact, rel=2e-2)


def test_printed_W3_admits_no_controller_with_mu_below_one():
    """μ ≥ the performance block's norm ≥ ‖W6 x‖ for the steady state forced by d1 = W3(0)."""
    assert ms.dc_performance_bound(LEG, ms.PRINTED) == pytest.approx(2.641, abs=1e-3)
    assert ms.dc_performance_bound(LEG, ms.DESIGN_WEIGHTS) == pytest.approx(0.2641, abs=1e-4)


def test_dscale_fit_is_stable_and_minimum_phase():
    w = np.logspace(-2, 2, 50)
    target = np.abs(2 * (1j * w + 0.5) / (1j * w + 5))
    t = ms.fit_dscale(w, target, 1)
    assert np.all(np.real(control.poles(t)) < 0) and np.all(np.real(control.zeros(t)) < 0)
    mag = np.abs(ms.freqresp(control.ss(t), w)[:, 0, 0])
    assert np.max(np.abs(np.log(mag / target))) < 1e-3


def test_fl_integral_lhs_of_a_known_sensitivity():
    """S = s/(s+a): ∫ log|S| 2z/(z²+ω²) dω = π log(z/(z+a)) (Poisson integral, S(z) = z/(z+a))."""
    z, a = 2.0, 3.0
    w = np.logspace(-6, 6, 20001)
    S = 1j * w / (1j * w + a)
    assert ms.fl_integral_lhs(w, S, z) == pytest.approx(math.pi * math.log(z / (z + a)), abs=2e-3)
    with pytest.raises(ValueError, match="omega"):
        ms.fl_integral_lhs(np.array([1.0]), np.array([1.0]), z)


def _file(tmp_path, **change):
    doc = json.loads(mu.DEFAULT_FILE.read_text())
    for k, v in change.items():
        section, key = k.split("__")
        doc[section][key] = v
    p = tmp_path / "k.json"
    p.write_text(json.dumps(doc))
    return p


def test_controller_file_bad_input_names_file_and_field(tmp_path):
    p = _file(tmp_path, controller__B=[[1.0, 2.0, 3.0]])
    with pytest.raises(InputError, match=r"k\.json: controller\.B: expected a \d+×2 matrix"):
        mu.load(p)
    doc = json.loads(p.read_text())
    doc["controller"]["B"] = json.loads(mu.DEFAULT_FILE.read_text())["controller"]["B"]
    doc["controller"]["D"] = [[float("nan"), 0.0]]
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"controller\.D: expected finite numbers"):
        mu.load(p)
    p.write_text("{")
    with pytest.raises(InputError, match=r"k\.json: file: expected JSON"):
        mu.load(p)


def test_committed_design_loads_and_is_stable_in_closed_loop():
    f = mu.load(mu.DEFAULT_FILE)
    K = control.ss(f.A, f.B, f.C, f.D)
    P = ms.generalized_plant(LEG, ms.DESIGN_WEIGHTS)
    cl = ms.closed_loop(P, K)
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    assert f.theta2o == pytest.approx(LEG.theta2o) and f.teq == pytest.approx(LEG.teq)
    # the μ stored in the file is what this grid gives for it (same grid, same code)
    lo, hi, n = f.meta["omega_grid"]
    an = ms.analyze_mu(P, K, np.logspace(math.log10(lo), math.log10(hi), n), lower=False)
    assert an.peak == pytest.approx(f.meta["mu_upper_peak"], rel=1e-3)
    assert an.peak < 1  # robust performance on the linear plant (issue 3, item 2)


@pytest.mark.slow
def test_synth_regenerates_the_committed_design(tmp_path):
    """`testbench synth leg-mu` with the file's own settings gives a design that means what the
    committed one means: robust performance (μ < 1, full and reduced), orders within their
    stated limits, a stable loop, and the settle scenario passed on the FMU.

    What is not asserted, and why: the exact reduced order. The reduction keeps the smallest
    order whose μ upper bound is ≤ 1, and the orders either side of the committed one sit at
    μ 1.0037 and 0.9898 (controllers/README.md): a rounding difference (another BLAS kernel)
    can move that choice by a state. Likewise the D-fit orders are the lowest whose rms log
    error is below a threshold. The full μ is a smooth function of the optimum and is checked
    against the committed value at 2 % (rounding in LAPACK/SLICOT and the BFGS D-fits' gtol).
    ~1 min here."""
    from testbench.cli import main

    f = mu.load(mu.DEFAULT_FILE)
    lo, hi, n = f.meta["omega_grid"]
    assert (lo, hi) == (1e-3, 1e4)
    out = tmp_path / "k.json"
    code = main(["synth", "leg-mu", "--quiet", "--points", str(n), "--iterations",
                 str(len(f.meta["iterations"]) - 1), "--out", str(out)])
    assert code == 0  # the reduced controller has μ < 1
    g = mu.load(out)
    assert g.meta["weights"] == f.meta["weights"]
    assert g.plant == f.plant == derive.PARAMS  # designed on the paper's leg, and says so
    def best(meta):  # the best full-order μ of the D-K iterations (None: an iteration failed)
        return min(it["mu_upper"] for it in meta["iterations"] if it["mu_upper"] is not None)

    assert best(g.meta) == pytest.approx(best(f.meta), rel=0.02)
    assert best(g.meta) < 1 and g.meta["mu_upper_peak"] < 1  # full and reduced
    # orders: the full controller is the D-scaled plant's (hinfsyn: plant + 2 × D-fit orders,
    # each fit of order ≤ 4 on the 5 scaled blocks); the reduced one is no larger
    P = ms.generalized_plant(ms.leg_plant(), ms.DESIGN_WEIGHTS)  # the file's weights (above)
    assert g.meta["full_order"] <= P.nstates + 2 * 4 * 5
    assert g.A.shape[0] <= g.meta["full_order"]
    # the loop on the linearised leg is stable, and the controller holds the FMU leg
    c = mu.MuController("c", g, 1e-3)
    assert growth_rate(c, g.theta1o) < 0
    assert main(["run", "scenarios/leg_mu_settle.toml", "--quiet", "--out",
                 str(tmp_path / "settle.mcap"), "--set", f"controller.file={out}"]) == 0


def test_synth_designs_for_a_changed_leg(tmp_path, capsys):
    """`synth --set plant.M2=… --set plant.n=…` (a heavier link 2, a new belt): the file records
    that leg, its equilibrium is that leg's (oracle: derive.equilibrium), and the controller
    stabilises it; the controller module starts it on that leg. A short design (1 iteration,
    30 points): this checks the plumbing, not μ."""
    from testbench.cli import main

    changed = {"M2": 8.6, "n": 50.0}
    out = tmp_path / "k.json"
    code = main(["synth", "leg-mu", "--json", "--quiet", "--iterations", "1", "--points", "30",
                 "--set", "plant.M2=8.6", "--set", "plant.n=50", "--out", str(out)])
    rep = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and rep["plant"] == changed
    f = mu.load(out)
    assert f.plant == {**derive.PARAMS, **changed}
    th2o, teq = derive.equilibrium(math.pi / 2, changed)
    assert (f.theta2o, f.teq) == (pytest.approx(th2o, abs=1e-12), pytest.approx(teq, rel=1e-12))
    assert abs(th2o - derive.equilibrium(math.pi / 2)[0]) > 1e-3  # the change is visible
    c = mu.MuController("c", f, 1e-3)
    assert growth_rate(c, f.theta1o, f.plant) < 0
    Ap, Bp = leg_zoh(f.theta1o, 1e-3, f.plant)
    assert np.allclose(c.M, mu.release_gain(c.Ad, c.Bd, c.Cd, c.Dd, Ap, Bp, 1e-3))


@pytest.mark.parametrize("item, message", [
    ("plant.M9=1", "--set: plant.M9: expected plant.P=VALUE with P one of L1, Lc1x"),
    ("M1=17", "--set: M1: expected plant.P=VALUE"),
    ("plant.M1=-3", "--set: plant.M1: expected a finite number > 0 (kg), got '-3'"),
    ("plant.n=fast", "--set: plant.n: expected a finite number > 0 (1), got 'fast'"),
])
def test_synth_bad_plant_set_exits_2(capsys, item, message):
    from testbench.cli import main

    assert main(["synth", "leg-mu", "--json", "--set", item]) == 2
    assert message in json.loads(capsys.readouterr().out)["message"]


@pytest.mark.parametrize("scenario, stop", [("leg_mu_disturbance", None),
                                            ("leg_mu_disturbance_link2", None),
                                            ("leg_mu_settle", None), ("leg_mu_settle", 25.0)])
def test_mu_controller_passes_the_foundation_scenarios_on_the_fmu(tmp_path, scenario, stop):
    """The committed μ design on the Leg FMU (quantised encoders, 13.3 N·m). Fig. 6 pulses on
    link 1 (0.2, 0.1, 0.5 N·m: back inside 0.1° within 8 s / before the next pulse; here
    6.6 / 5.1 / 5.6 s) and on link 2. Fig. 5 release from (1°, −4.7°): inside 0.1° at 15 s
    (0.003° / 0.013°) and still at 25 s, so the pass is not a slow mode crossing zero at the
    end of the window (controllers/README.md: two earlier designs "passed" that way)."""
    from testbench.cli import main

    extra = ["--set", f"run.stop_time={stop}"] if stop else []
    code = main(["run", f"scenarios/{scenario}.toml", "--quiet", *extra,
                 "--out", str(tmp_path / "r.mcap")])
    assert code == 0


def _release(c, f, y0, seconds=15.0, Ts=1e-3, xk0=None):
    """The linearised loop (the leg c was designed on, ZOH) released at rest from y0 with
    controller state xk0 (default: c's own first step): angles over time and J."""
    Ap, Bp = leg_zoh(f.theta1o, Ts)
    xp, xk = np.concatenate([y0, [0.0, 0.0]]), (c.M @ y0 if xk0 is None else xk0)
    ys, J = [], 0.0
    for _ in range(int(round(seconds / Ts))):
        y = xp[:2]
        u = float(c.Cd[0] @ xk + c.Dd[0] @ y)
        J += (y @ y + mu.START_TORQUE_WEIGHT * u * u) * Ts
        xp, xk = Ap @ xp + Bp[:, 0] * u, c.Ad @ xk + c.Bd @ y
        ys.append(y)
    return np.array(ys), J


def test_mu_controller_starts_at_the_least_cost_state_from_an_offset():
    """Release from a 1°/−4.7° offset at rest: the first command is Teq (a zero state would
    answer with the feed-through D y0, hundreds of N·m), and the state is the one of least
    J = Σ (|y|² + r u²) Ts on the linear loop: every other state with u0 = 0 costs more, and
    the start used before (u0 = 0, then "at rest" with weight 0.01, which left 0.56° on the
    FMU at 15 s) leaves the slow −0.071 rad/s mode excited (mu.py docstring)."""
    f = mu.load(mu.DEFAULT_FILE)
    c = mu.MuController("controller", f, 1e-3)
    dy = np.radians([1.0, -4.7])
    assert abs(float(f.D[0] @ dy)) > 50  # what the kick would be
    c.start(0)
    tau = float(c.step(0, 1_000_000, np.array([f.theta1o, f.theta2o]) + dy)[0])
    assert abs(tau - f.teq) < 1e-6
    assert np.allclose(c._x, c.Ad @ (c.M @ dy) + c.Bd @ dy)

    ys, J = _release(c, f, dy)
    assert np.degrees(np.abs(ys[-2000:])).max() < 0.02  # linear loop, last 2 s of 15
    # other u0 = 0 states: the optimum plus steps in the null space of Cd
    null = np.linalg.svd(c.Cd)[2][1:].T
    rng = np.random.default_rng(0)
    for _ in range(3):
        dx = null @ rng.standard_normal(null.shape[1])
        dx *= 1e-3 * np.linalg.norm(c.M @ dy) / np.linalg.norm(dx)
        assert _release(c, f, dy, xk0=c.M @ dy + dx)[1] > J
    # the old start: least squares of u0 = 0 and, weighted 0.01, at rest for y0
    n, w = c.Ad.shape[0], 0.01
    old = np.linalg.lstsq(np.vstack([w * (np.eye(n) - c.Ad), c.Cd]),
                          np.concatenate([w * (c.Bd @ dy), -c.Dd @ dy]), rcond=None)[0]
    ys_old, J_old = _release(c, f, dy, xk0=old)
    assert J_old > J and np.degrees(np.abs(ys_old[-1])).max() > 0.3


def test_synth_bad_input_exits_2_before_any_work(tmp_path, capsys):
    """An empty frequency grid, negative iterations, a weights file with a NaN: exit 2, the
    field named, one JSON object (issue 3: bad input as everywhere)."""
    from testbench.cli import main

    assert main(["synth", "leg-mu", "--json", "--points", "0"]) == 2
    assert "--points" in json.loads(capsys.readouterr().out)["message"]
    assert main(["synth", "leg-mu", "--json", "--iterations", "-1"]) == 2
    assert "--iterations" in json.loads(capsys.readouterr().out)["message"]
    from controllers.weights_file import dump_weights

    bad = tmp_path / "w.toml"
    text = dump_weights(ms.DESIGN_WEIGHTS)
    w7 = f"theta1 = {ms.DESIGN_WEIGHTS.W7[0]!r}"
    assert w7 in text  # the W7 line the test breaks
    bad.write_text(text.replace(w7, "theta1 = nan"))
    assert main(["synth", "leg-mu", "--json", "--weights", str(bad)]) == 2
    msg = json.loads(capsys.readouterr().out)["message"]
    assert "w.toml" in msg and "W7.theta1" in msg


def test_pulse_shelf_w3_shape():
    """The link-1 W3 of DESIGN_WEIGHTS: the text's 0.5 N·m at DC, a 0.15 N·m shelf over the
    Fig. 6 pulses' band (0.5 N·m × 0.3 s per second of main lobe), and only two poles, at the
    0.1 rad/s corner and at 10 rad/s (no pole in the shelf: controllers/README.md)."""
    num, den = ms.DESIGN_WEIGHTS.W3[0]
    W = control.tf(num, den)
    mag = lambda w: abs(complex(W(1j * w)))  # noqa: E731
    assert mag(0.0) == pytest.approx(0.5)
    for w in (1.0, 2.0, 3.0):
        assert mag(w) == pytest.approx(0.15, rel=0.06)
    assert sorted(np.roots(den).real) == pytest.approx([-10.0, -0.1])


def test_drop_slow_modes_keeps_the_fast_ones():
    """Modal truncation: the modes slower than wmin go, the others keep their eigenvalues and
    their part of the frequency response."""
    K = control.ss(np.diag([-0.008, -0.5, -3.0]), [[1.0], [1.0], [1.0]], [[2.0, 1.0, 1.0]], [[0.5]])
    Ks = ms.drop_slow_modes(K, 0.02)
    assert Ks.nstates == 2
    assert sorted(np.linalg.eigvals(Ks.A).real) == pytest.approx([-3.0, -0.5])
    fast = control.ss(np.diag([-0.5, -3.0]), [[1.0], [1.0]], [[1.0, 1.0]], [[0.5]])
    for w in (0.1, 1.0, 10.0):
        assert complex(Ks(1j * w)) == pytest.approx(complex(fast(1j * w)))
    assert ms.drop_slow_modes(fast, 0.02) is fast


def test_committed_design_has_no_mode_slower_than_the_cut():
    f = mu.load(mu.DEFAULT_FILE)
    assert np.abs(np.linalg.eigvals(f.A)).min() >= ms.SLOW_MODE_RAD_S
