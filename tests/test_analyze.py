"""``testbench analyze leg`` against independent computations.

Oracles, each computed here without rigs.leg.analyze:
- ``derive.linearize``: the full symbolic Jacobian of the sympy model (analyze lambdifies only
  H and ∂G/∂θ), rel 1e-10 (both double precision from the same expressions);
- the paper's own (correct) sub-expressions in ``plant_models/leg/paper.py``: h11, h12, Δ, the
  positive g11, g12 and eq. (6), evaluated by sympy at the derived θ2o, rel 1e-10;
- the corrected denominator s⁴ − (h11 g22 + h22 g11 − 2 h12 g12)/Δ s² + det g/Δ, from h and g
  alone, whose roots must be eig(A), rel 1e-9 (simple roots, κ ~ 10);
- the Poisson integral of log|S(jω)| for a real stabilising (LQG) controller, by scipy quad,
  which must equal eq. (10)'s right-hand side plus the controller's own RHP-pole terms (rel 1e-6,
  quad's tolerance);
- the paper's measured steady state θ2 ≈ −3.15° (§5, Experimental Results);
- eq. (10) on the closed loops: scipy quad on S = 1/(1 − G1 K_eq), K_eq = K1/(1 − G2 K2), built
  here from separate plant and controller responses, and the Poisson–Jensen sum over the RHP
  poles of the θ2-only loop computed here (tolerance: the grid's own estimate, stated in
  rigs/leg/analyze_loop.py, plus quad's 1e-8); the LQR controller's state space against the
  LqrController component stepped on the same inputs (rel 1e-12).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import quad
from scipy.linalg import solve_continuous_are

from plant_models.leg import derive as D
from plant_models.leg import paper
from rigs.leg import analyze as AN
from rigs.leg.analyze_fmu import TOLERANCE, check_fmu
from testbench.errors import InputError

NUM = {D.P[k]: v for k, v in D.PARAMS.items()}


@pytest.fixture(scope="module")
def leg_fmu(fmu_path):
    return fmu_path("Leg")


@pytest.fixture(scope="module")
def r90(leg_fmu):
    return AN.analyze_leg(90.0, fmu_path=leg_fmu)


def paper_num(expr, theta1o_deg: float = 90.0) -> float:
    th1o = math.radians(theta1o_deg)
    th2o, _ = D.equilibrium(th1o)
    return float(sp.sympify(expr).subs({paper.th1o: th1o, paper.th2o: th2o, **NUM}))


# ---------------------------------------------------------------- equilibrium and linear model


def test_equilibrium_at_90_deg_and_the_measured_steady_state(r90):
    assert r90.theta1o_rad == math.pi / 2
    # derive.equilibrium at θ1o = 90°: −3.138697° (4 decimals quoted in the brief)
    assert math.degrees(r90.theta2o_rad) == pytest.approx(-3.1387, abs=5e-5)
    # paper §5: "θ2 settles to −3.15°" (θ1 to 89.78°): within 0.05°, the paper's rounding plus
    # the closed loop's steady-state error
    assert math.degrees(r90.theta2o_rad) == pytest.approx(-3.15, abs=0.05)
    # eq. (3): Teq = M2 g Lc2 cos(θ1o + θ2o)
    p = D.PARAMS
    assert r90.teq_nm == pytest.approx(p["M2"] * p["g"] * p["Lc2"] * math.cos(math.pi / 2 + r90.theta2o_rad), rel=1e-12)


@pytest.mark.parametrize("deg", [80.0, 90.0, 100.0])
def test_A_B_E_equal_the_full_symbolic_jacobian(deg):
    r = AN.analyze_leg(deg, check_fmu_derivatives=False)
    A, B, E = D.linearize(math.radians(deg))
    np.testing.assert_allclose(r.A, A, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.B, B, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.E, E, rtol=1e-10, atol=1e-12)


def test_h_and_g_are_the_papers_correct_subexpressions(r90):
    h = [[paper.h11, paper.h12], [paper.h12, paper.h22]]
    np.testing.assert_allclose(r90.h, [[paper_num(e) for e in row] for row in h], rtol=1e-10)
    # the paper's g (positive, −∂G/∂θ): g11 = g1, g12 = g21 = g22 = g2
    g = [[paper.g1, paper.g2], [paper.g2, paper.g2]]
    np.testing.assert_allclose(r90.g, [[paper_num(e) for e in row] for row in g], rtol=1e-10)
    assert (r90.g > 0).all()


def test_open_loop_poles_are_the_roots_of_the_corrected_denominator(r90):
    h, g = r90.h, r90.g
    delta = np.linalg.det(h)
    s2 = np.roots([1.0, -(h[0, 0] * g[1, 1] + h[1, 1] * g[0, 0] - 2 * h[0, 1] * g[0, 1]) / delta,
                   np.linalg.det(g) / delta]).astype(complex)
    expected = np.sort_complex(np.concatenate([np.sqrt(s2), -np.sqrt(s2)]))
    np.testing.assert_allclose(r90.open_loop_poles, expected, rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(np.array(r90.A))), expected, rtol=1e-9)
    # two real RHP poles, two LHP mirror images (§2: "symmetric about the imaginary axis")
    assert np.allclose(r90.open_loop_poles.imag, 0) and (r90.open_loop_poles.real > 0).sum() == 2
    np.testing.assert_allclose(r90.G1.poles, expected, rtol=1e-9)
    np.testing.assert_allclose(r90.G2.poles, expected, rtol=1e-9)


def test_zeros_are_plus_minus_sqrt_g_over_h_with_the_papers_positive_g(r90):
    z1 = math.sqrt(paper_num(paper.g12) / paper_num(paper.h12))
    z2 = math.sqrt(paper_num(paper.g11) / paper_num(paper.h11))
    np.testing.assert_allclose(r90.G1.zeros, [-z1, z1], rtol=1e-9)
    np.testing.assert_allclose(r90.G2.zeros, [-z2, z2], rtol=1e-9)
    assert r90.G1.rhp_zero == pytest.approx(z1, rel=1e-9)
    assert r90.G2.rhp_zero == pytest.approx(z2, rel=1e-9)


def test_gains_against_the_corrected_closed_form(r90):
    delta = paper_num(paper.Delta)
    assert r90.G1.hf_gain == pytest.approx(-paper_num(paper.h12) / delta, rel=1e-9)
    assert r90.G2.hf_gain == pytest.approx(paper_num(paper.h11) / delta, rel=1e-9)
    # DC gain = C (−A)⁻¹ B, by a linear solve (no python-control)
    dc = np.linalg.solve(-np.array(r90.A), np.array(r90.B))[:2, 0]
    assert [r90.G1.dc_gain, r90.G2.dc_gain] == pytest.approx(list(dc), rel=1e-9)
    assert r90.G1.closed_form_matches and r90.G2.closed_form_matches


def test_controllability_and_observability(r90):
    assert r90.eq6_value == pytest.approx(paper_num(paper.eq6), rel=1e-10)
    assert abs(r90.eq6_value) > 1.0  # eq. (6) non-zero: controllable
    assert r90.ctrb_rank == 4 and r90.obsv_rank == 4


# ---------------------------------------------------------------- Freudenberg–Looze, eq. (10)


def _lqg(A, B, c):
    """An observer-based controller u = K(s) y stabilising (A, B, c): (Ak, Bk, Ck)."""
    K = B.T @ solve_continuous_are(A, B, np.eye(4), np.eye(1))  # R = 1
    L = solve_continuous_are(A.T, c.T, np.eye(4), np.eye(1)) @ c.T
    return A - B @ K - L @ c, L, -K


@pytest.mark.parametrize("row", [0, 1])
def test_fl_rhs_equals_the_poisson_integral_for_a_stabilising_controller(r90, row):
    """∫₀^∞ log|S(jω)| 2z/(z²+ω²) dω = π Σ log|(p̄+z)/(p−z)| over the RHP poles of the loop,
    i.e. eq. (10)'s right-hand side plus one term per RHP pole of the controller (the parity
    interlacing property forces an unstable controller here: one real pole lies beyond z)."""
    tf = r90.G1 if row == 0 else r90.G2
    z = tf.rhp_zero
    assert z is not None and 0 < tf.fl_integral_rhs < math.inf
    # by hand, eq. (10) with the two real RHP poles
    p1, p2 = sorted(p.real for p in tf.rhp_poles)
    assert tf.fl_integral_rhs == pytest.approx(
        math.pi * math.log(abs((p1 + z) * (p2 + z) / ((p1 - z) * (p2 - z)))), rel=1e-12)
    A, B = np.array(r90.A), np.array(r90.B)
    c = np.eye(4)[row:row + 1]
    Ak, Bk, Ck = _lqg(A, B, c)
    closed = np.block([[A, B @ Ck], [Bk @ c, Ak]])
    assert (np.linalg.eigvals(closed).real < 0).all()

    def S(w):
        s = 1j * w
        G = (c @ np.linalg.solve(s * np.eye(4) - A, B))[0, 0]
        Kc = (Ck @ np.linalg.solve(s * np.eye(4) - Ak, Bk))[0, 0]
        return 1 / (1 - G * Kc)  # y = G u + d, u = Kc y

    # ω = z tan t turns the weight 2z/(z²+ω²) dω into 2 dt on [0, π/2)
    integral, err = quad(lambda t: 2 * math.log(abs(S(z * math.tan(t)))), 0, math.pi / 2,
                         limit=400, epsabs=1e-10, epsrel=1e-10)
    controller_rhp = [p for p in np.linalg.eigvals(Ak) if p.real > 0]
    assert controller_rhp, "expected an unstable controller (parity interlacing)"
    extra = math.pi * sum(math.log(abs((np.conj(p) + z) / (p - z))) for p in controller_rhp)
    assert integral == pytest.approx(tf.fl_integral_rhs + extra, rel=1e-6)
    assert integral >= tf.fl_integral_rhs  # eq. (10) as the lower bound


# ---------------------------------------------------------------- the FMU cross-check


def test_fmu_finite_differences_match(r90):
    f = r90.fmu
    assert f is not None and r90.fmu_matches
    assert f.max_abs_diff < TOLERANCE and f.residual_at_equilibrium < 1e-12
    np.testing.assert_allclose(f.A_fd, r90.A, atol=TOLERANCE)


def test_fmu_check_catches_the_printed_A32_and_unset_parameters(r90, leg_fmu):
    x0 = np.array([r90.theta1o_rad, r90.theta2o_rad, 0, 0])
    u0 = np.array([r90.teq_nm, 0, 0])
    BE = np.hstack([r90.B, r90.E])
    A_printed = np.array(r90.A)
    A_printed[2, 1] = r90.paper_printed["A32"]
    assert not check_fmu(leg_fmu, r90.params, x0, u0, A_printed, BE).matches
    # a 20 % heavier link 1: the FMU follows the parameter, so the defaults no longer match
    heavy = AN.analyze_leg(90.0, {"M1": D.PARAMS["M1"] * 1.2}, fmu_path=leg_fmu)
    assert heavy.fmu_matches
    x0h = np.array([heavy.theta1o_rad, heavy.theta2o_rad, 0, 0])
    u0h = np.array([heavy.teq_nm, 0, 0])
    assert not check_fmu(leg_fmu, D.PARAMS, x0h, u0h, np.array(heavy.A),
                         np.hstack([heavy.B, heavy.E])).matches


# ---------------------------------------------------------------- the paper as printed


def test_paper_printed_table_shows_the_errata(r90):
    pr, co = r90.paper_printed, r90.paper_corrected
    assert pr["A32"] == pytest.approx(paper_num(paper.A[2, 1]), rel=1e-10)
    assert abs(pr["A32"] - co["A32"]) > 1.0
    A = np.array(r90.A)
    assert co["G_den_s2_coeff"] == pytest.approx(-(A[2, 0] + A[3, 1]), rel=1e-12)
    assert pr["G_den_s2_coeff"] == pytest.approx(-(A[2, 0] + A[3, 0]), rel=1e-10)
    assert pr["G1_hf_gain"] == 1.0 != co["G1_hf_gain"]
    assert pr["eq6_value"] == pytest.approx(co["eq6_value"], rel=1e-10)  # eq. (6) is right
    assert not np.allclose(pr["open_loop_poles"], co["open_loop_poles"], rtol=1e-2)
    assert pr["theta2o_deg"] == pytest.approx(co["theta2o_deg"], abs=1e-9)  # agree at 90° only
    r85 = AN.analyze_leg(85.0, check_fmu_derivatives=False)
    assert abs(r85.paper_printed["theta2o_deg"] - r85.paper_corrected["theta2o_deg"]) > 1.0


# ---------------------------------------------------------------- JSON and CLI

JSON_NAMES = {
    "model", "complex_format", "parameters", "equilibrium", "states", "input", "disturbances",
    "h", "g", "delta", "A", "B", "E", "open_loop_poles", "transfer_functions",
    "controllability", "observability", "fmu_check", "self_consistent", "paper_printed",
    "paper_corrected", "closed_loop_fl", "torque_limit"}
LIMIT_NAMES = {"band_nm", "lp_step_s", "lp_horizon_s", "min_peak_nm", "pulse_checks"}
CHECK_NAMES = {"controller", "amplitude_nm", "duration_s", "peak_nm", "first_over_limit_s",
               "leaves_recoverable_s", "verdict"}
LOOP_NAMES = {"controller", "source", "loop", "sample_period_s", "status", "reason",
              "sensitivity", "z1", "lhs", "rhs", "rhs_eq10", "lhs_ge_rhs", "tolerance",
              "poisson_jensen", "matches_poisson_jensen", "rhp_zeros_of_S", "stability_margin",
              "grid"}
TF_NAMES = {"output", "num", "den", "zeros", "poles", "hf_gain", "hf_gain_closed_form",
            "dc_gain", "zero_squared_closed_form", "rhp_zero", "rhp_poles", "fl_integral_rhs",
            "closed_form_max_rel_error", "closed_form_matches"}


def test_json_has_every_name_and_is_strict_json(r90):
    j = json.loads(json.dumps(r90.to_json(), allow_nan=False))
    assert set(j) == JSON_NAMES
    assert set(j["torque_limit"]) == LIMIT_NAMES
    assert [c["controller"] for c in j["torque_limit"]["pulse_checks"]] == ["mu", "lqr"]
    assert all(set(c) == CHECK_NAMES for c in j["torque_limit"]["pulse_checks"])
    assert set(j["equilibrium"]) == {"theta1o_rad", "theta1o_deg", "theta2o_rad",
                                     "theta2o_deg", "teq_nm"}
    for name in ("G1", "G2"):
        assert set(j["transfer_functions"][name]) == TF_NAMES
    assert set(j["controllability"]) == {"eq6_value", "rank", "controllable"}
    assert set(j["observability"]) == {"C", "rank", "observable"}
    assert {"max_abs_diff", "fmu_matches", "tolerance", "fd_step"} <= set(j["fmu_check"])
    assert set(j["paper_printed"]) == set(j["paper_corrected"])
    assert {"A32", "G_den_s2_coeff", "G1_hf_gain", "G1_fl_integral_rhs"} <= set(j["paper_printed"])
    assert np.array(j["A"]).shape == (4, 4) and np.array(j["B"]).shape == (4, 1)
    poles = np.array(j["open_loop_poles"])  # [re, im] pairs
    assert poles.shape == (4, 2)
    np.testing.assert_allclose(poles[:, 0] + 1j * poles[:, 1], r90.open_loop_poles)
    assert j["fmu_check"]["fmu_matches"] is True and j["self_consistent"] is True
    assert [c["controller"] for c in j["closed_loop_fl"]] == ["mu", "lqr"]
    for c in j["closed_loop_fl"]:
        assert set(c) == LOOP_NAMES
        assert c["status"] == "stable" and isinstance(c["lhs_ge_rhs"], bool)


def _cli(argv):
    parser = argparse.ArgumentParser(prog="testbench")
    AN.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_json_prints_one_object(capsys):
    assert _cli(["analyze", "leg", "--theta1-deg", "90", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["equilibrium"]["theta1o_deg"] == 90.0
    assert j["transfer_functions"]["G1"]["fl_integral_rhs"] > 0


def test_cli_report_shows_the_tables(capsys):
    assert _cli(["analyze", "leg"]) == 0
    out = capsys.readouterr().out
    for text in ("θ2o = -3.1387°", "FL RHS", "A32", "FMU matches", "±3.18075", "Poisson–Jensen",
                 "sampled, T = 0.001 s"):
        assert text in out


@pytest.mark.parametrize("value", ["0", "abc", "nan", "inf", "200"])
def test_theta_without_equilibrium_is_bad_input(value):
    with pytest.raises(InputError, match="--theta1-deg") as e:
        _cli(["analyze", "leg", "--theta1-deg", value, "--json"])
    assert e.value.exit_code == 2
    assert "an angle with an equilibrium" in str(e.value)


def test_analyze_leg_rejects_no_equilibrium_and_bad_parameters():
    with pytest.raises(InputError, match="--theta1-deg"):
        AN.analyze_leg(0.0, check_fmu_derivatives=False)
    with pytest.raises(InputError, match="params: M3") as e:
        AN.analyze_leg(90.0, {"M3": 1.0, "M1": "heavy"}, check_fmu_derivatives=False)
    assert len(e.value.problems) == 2


def test_equilibrium_ranges_are_tight():
    for lo, hi in AN.equilibrium_ranges_deg():
        for inside in (lo + 1e-6, hi - 1e-6):
            D.equilibrium(math.radians(inside))
        for outside in (lo - 1e-6, hi + 1e-6):
            with pytest.raises(ValueError):
                D.equilibrium(math.radians(outside))


def test_disk_cache_round_trips(tmp_path, monkeypatch):
    monkeypatch.setattr(AN, "CACHE_DIR", tmp_path)
    H, dG = AN._symbolic_H_dG()  # writes
    (path,) = tmp_path.glob("leg_H_dG_*.txt")
    H2, dG2 = AN._symbolic_H_dG()  # reads
    assert H2 == H and dG2 == dG
    path.write_text("not sympy(\n")
    H3, _ = AN._symbolic_H_dG()  # a broken cache is recomputed, not trusted
    assert H3 == D.derive().H


def test_fmu_failures_are_typed_errors(r90, leg_fmu, tmp_path):
    import re
    import zipfile

    from testbench.errors import ComponentError

    x0 = np.array([r90.theta1o_rad, r90.theta2o_rad, 0, 0])
    args = (r90.params, x0, np.array([r90.teq_nm, 0, 0]), np.array(r90.A),
            np.hstack([r90.B, r90.E]))
    with pytest.raises(InputError, match="no such file"):
        check_fmu(tmp_path / "missing.fmu", *args)
    # the same FMU with a foreign GUID in its description: fmi2Instantiate refuses it
    forged = tmp_path / "Leg.fmu"
    with zipfile.ZipFile(leg_fmu) as src, zipfile.ZipFile(forged, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'guid="[^"]+"', b'guid="{00000000-0000-0000-0000-000000000000}"', data)
            dst.writestr(item, data)
    with pytest.raises(ComponentError, match="model exchange set-up"):
        check_fmu(forged, *args)


# ---------------------------------------------------------------- eq. (10) on the closed loop

from controllers import lqr as LQR  # noqa: E402
from controllers import mu as MU  # noqa: E402
from rigs.leg import analyze_loop as AL  # noqa: E402


def _frd(A, B, C, D, s):
    """C (sI − A)⁻¹ B + D at one complex s (a plain solve; no testbench code)."""
    A = np.atleast_2d(A)
    if A.size == 0:
        return np.asarray(D, complex)
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D


def _s_e1_d1(Ap, Bp, K, s):
    """S = 1/(1 − G1 K_eq), K_eq = K1/(1 − G2 K2) (eq. 9 with u = K y), at s."""
    G = _frd(Ap, Bp, np.eye(4)[:2], np.zeros((2, 1)), s)[:, 0]
    Kr = _frd(*K, s)[0]
    keq = Kr[0] / (1 - G[1] * Kr[1])
    return 1 / (1 - G[0] * keq)


def _theta2_only_poles(Ap, Bp, K):
    """Poles of the loop closed through θ2 alone: the zeros of S (= roots of d c − n2 a2)."""
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(m, float)) for m in K)
    c2 = np.eye(4)[1:2]
    m = Ak.shape[0] if Ak.size else 0
    if not m:
        return np.linalg.eigvals(Ap + Bp @ Dk[:, 1:] @ c2)
    return np.linalg.eigvals(np.block([[Ap + Bp @ Dk[:, 1:] @ c2, Bp @ Ck],
                                       [Bk[:, 1:] @ c2, Ak]]))


def _mu_K():
    f = MU.load(MU.DEFAULT_FILE)
    return f.A, f.B, f.C, f.D


def test_lqr_state_space_is_the_component(r90):
    """The (Ak, Bk, Ck, Dk) analyze uses is what LqrController computes, step by step."""
    d = LQR.design(math.pi / 2, AL.LQR_PERIOD_S, LQR.LqrConfig())
    Ak, Bk, Ck, Dk = AL.lqr_controller(d)
    comp = LQR.LqrController("k", d, torque_limit=1e9)
    comp.start(0)
    rng = np.random.default_rng(3)
    ys = 1e-3 * rng.standard_normal((40, 2))
    x = None
    for i, y in enumerate(ys):
        tau = comp.step(i, 1, d.theta_o + y)[0]
        if x is None:  # the component starts its filter at the first measurement, at rest
            x = np.concatenate([y, [0.0, 0.0]])
        u = (Ck @ x + Dk @ y).item()
        assert tau - d.teq == pytest.approx(u, rel=1e-12, abs=1e-12)
        x = Ak @ x + Bk @ y


def test_closed_loop_fl_of_the_committed_mu_design(r90):
    (c,) = [c for c in r90.closed_loop_fl if c.controller == "mu"]
    A, B = np.array(r90.A), np.array(r90.B)
    K = _mu_K()  # whatever design is committed: dimensions from the file
    z1 = r90.G1.rhp_zero
    assert c.status == "stable" and c.loop == "continuous"
    closed = AL.sensitivity_ss(A, B, *K)[0]
    assert (np.linalg.eigvals(closed).real < 0).all()
    assert c.rhs == pytest.approx(r90.G1.fl_integral_rhs, rel=1e-12)
    # ω = z1 tan t: 2z1/(z1²+ω²) dω = 2 dt on [0, π/2)
    integral, err = quad(lambda t: 2 * math.log(abs(_s_e1_d1(A, B, K, 1j * z1 * math.tan(t)))),
                         0, math.pi / 2, limit=500, epsabs=1e-9, epsrel=1e-9)
    assert c.tolerance < 1e-2
    assert c.lhs == pytest.approx(integral, abs=c.tolerance + 10 * err + 1e-8)
    # Poisson–Jensen with the zeros of S = the RHP poles of the θ2-only loop
    q = [p for p in _theta2_only_poles(A, B, K) if p.real > 0]
    np.testing.assert_allclose(np.sort_complex(np.array(q, complex)), c.rhp_zeros_of_S,
                               rtol=1e-8)
    assert abs(_s_e1_d1(A, B, K, complex(z1))) == pytest.approx(1.0, abs=1e-9)  # G1(z1) = 0
    pj = math.pi * sum(math.log(abs((np.conj(p) + z1) / (p - z1))) for p in q)
    assert integral == pytest.approx(pj, abs=1e-6)
    assert c.matches_poisson_jensen
    # the reported comparison is the stated one, whichever way it comes out for this design
    assert c.lhs_ge_rhs == (c.lhs >= c.rhs - c.tolerance)


def test_closed_loop_fl_of_the_sampled_lqr_loop(r90):
    (c,) = [c for c in r90.closed_loop_fl if c.controller == "lqr"]
    Ts = c.sample_period_s
    assert c.status == "stable" and c.loop == "discrete" and Ts == AL.LQR_PERIOD_S
    A, B = np.array(r90.A), np.array(r90.B)
    Ad, Bd = LQR.zoh(A, B, Ts)
    K = AL.lqr_controller(LQR.design(math.pi / 2, Ts, LQR.LqrConfig()))
    closed = AL.sensitivity_ss(Ad, Bd, *K)[0]
    assert np.abs(np.linalg.eigvals(closed)).max() < 1
    z1 = r90.G1.rhp_zero
    # the sampled G1 of this even plant has the zeros e^{±z1 T} (and −1): ζ = e^{z1 T}
    zeta = math.exp(z1 * Ts)
    assert AL.sampled_zero(Ad, Bd) == pytest.approx(zeta, rel=1e-12)
    integral, err = quad(
        lambda th: math.log(abs(_s_e1_d1(Ad, Bd, K, np.exp(1j * th)))) * AL.disc_kernel(zeta, th),
        0, math.pi, points=[z1 * Ts, 10 * z1 * Ts], limit=800, epsabs=1e-9, epsrel=1e-9)
    assert c.lhs == pytest.approx(integral, abs=c.tolerance + 10 * err + 1e-8)
    # discrete Poisson–Jensen: zeros of S outside the unit circle = θ2-only loop poles there
    q = [p for p in _theta2_only_poles(Ad, Bd, K) if abs(p) > 1]
    pj = math.pi * sum(math.log(abs((1 - np.conj(p) * zeta) / (zeta - p))) for p in q)
    assert integral == pytest.approx(pj, abs=1e-6)
    np.testing.assert_allclose(np.sort_complex(np.log(np.array(q, complex)) / Ts),
                               c.rhp_zeros_of_S, rtol=1e-8)
    # the sampled right side tends to eq. (10)'s: O(T²) apart at T = 1 ms
    assert c.rhs == pytest.approx(c.rhs_eq10, rel=1e-5)
    assert c.lhs_ge_rhs == (c.lhs >= c.rhs - c.tolerance)


def test_eq10_is_a_lower_bound_for_a_theta1_only_controller(r90):
    """The case the paper's derivation covers: K2 = 0, so the RHP zeros of S are p1, p2 and
    the controller's own RHP poles: LHS = RHS + their terms ≥ RHS, through analyze_loop."""
    A, B = np.array(r90.A), np.array(r90.B)
    c1 = np.eye(4)[:1]
    Ak, Bk1, Ck = _lqg(A, B, c1)
    K = (Ak, np.hstack([Bk1, np.zeros((4, 1))]), Ck, np.zeros((1, 2)))
    z1, rhs = r90.G1.rhp_zero, r90.G1.fl_integral_rhs
    c = AL.continuous_fl("lqg-theta1", "test", A, B, K, z1, rhs)
    assert c.status == "stable" and c.lhs_ge_rhs and c.matches_poisson_jensen
    extra = math.pi * sum(math.log(abs((np.conj(p) + z1) / (p - z1)))
                          for p in np.linalg.eigvals(Ak) if p.real > 0)
    assert c.lhs == pytest.approx(rhs + extra, abs=c.tolerance)
    poles = np.sort_complex(np.concatenate([r90.G1.rhp_poles,
                                            [p for p in np.linalg.eigvals(Ak) if p.real > 0]]))
    np.testing.assert_allclose(c.rhp_zeros_of_S, poles, rtol=1e-6)


def test_an_unstable_loop_reports_unstable_not_a_number(r90):
    A, B = np.array(r90.A), np.array(r90.B)
    K0 = (np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.zeros((1, 2)))
    c = AL.continuous_fl("none", "test", A, B, K0, r90.G1.rhp_zero, r90.G1.fl_integral_rhs)
    assert c.status == "unstable" and c.lhs is None and c.lhs_ge_rhs is None
    j = c.to_json()
    assert j["lhs"] is None and j["status"] == "unstable"
    Ad, Bd = LQR.zoh(A, B, 0.001)
    d = AL.discrete_fl("none", "test", Ad, Bd, K0, 0.001, r90.G1.rhp_zero, None)
    assert d.status == "unstable" and d.lhs is None


def test_controller_option_bad_file_and_other_equilibrium(tmp_path, capsys):
    bad = tmp_path / "k.json"
    doc = json.loads(MU.DEFAULT_FILE.read_text())
    doc["controller"]["C"] = [[1.0]]
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"k\.json: controller\.C") as e:
        _cli(["analyze", "leg", "--controller", str(bad), "--json"])
    assert e.value.exit_code == 2
    # the committed design is for θ1o = 90°: at 85° it is not evaluated, LQR still is
    r = AN.analyze_leg(85.0, check_fmu_derivatives=False)
    mu_c, lqr_c = r.closed_loop_fl
    assert mu_c.status == "not_evaluated" and "designed for theta1o" in mu_c.reason
    assert lqr_c.status == "stable"


def test_analyze_a_changed_leg_with_set(capsys):
    """`analyze leg --set plant.M2=… --set plant.Lc2=…`: the leg analysed is the changed one
    (oracle: derive.equilibrium), and the committed μ design's loop on it is reported unstable
    with the margin that controllers/linear_loop.py's discrete growth rate gives (two code
    paths: continuous poles here, the Tustin/ZOH loop there). A bad item exits 2."""
    from controllers import mu
    from controllers.linear_loop import growth_rate
    from testbench.cli import main

    heavy = {"M2": D.PARAMS["M2"] * 1.05, "Lc2": D.PARAMS["Lc2"] * 1.05}
    argv = ["analyze", "leg", "--json"] + [a for k, v in heavy.items()
                                           for a in ("--set", f"plant.{k}={v!r}")]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["parameters"]["M2"] == heavy["M2"] and rep["parameters"]["Lc2"] == heavy["Lc2"]
    th2o, _ = D.equilibrium(math.pi / 2, heavy)
    assert rep["equilibrium"]["theta2o_rad"] == pytest.approx(th2o, abs=1e-12)
    loop = next(x for x in rep["closed_loop_fl"] if x["controller"] == "mu")
    c = mu.MuController("c", mu.load(mu.DEFAULT_FILE), 1e-3)
    rate = growth_rate(c, math.pi / 2, heavy)
    assert loop["status"] == "unstable" and rate > 0.1
    assert -loop["stability_margin"] == pytest.approx(rate, abs=1e-3)
    assert main(["analyze", "leg", "--json", "--set", "plant.M1=heavy"]) == 2
    assert "--set: plant.M1: expected a finite number > 0 (kg)" in json.loads(
        capsys.readouterr().out)["message"]
