"""Section VI vs Table I: the paper's closed loop in continuous time, to test why Ĵ differs.

Full-state feedback (12)/(21) with Ψ of (19)-(20) evaluated exactly (no sampling, no observer),
integrated by DOP853 (rtol = atol = 1e-10) to the impact event θ1 = θ1d, Ĵ as an extra state.

``python bench/biped_table1.py [SECTION ...]`` from the repository root; sections (default all):

- ``baseline`` (~90 s): the model as derived and the printed eq. (25) (erratum B1), g = 9.8,
  ε and α other than §V's, Ĵ by a left Riemann sum, Table I's a from Δ(σ(1.55)) and Δ(σ_a).
- ``psi``: eq. (20) implemented literally from the printed text (must equal
  controllers.hzd.psi_alpha) and three one-symbol typos of it (exponent α for 2−α in φ,
  exponent α for α/(2−α), sign(x2) dropped in φ), each for the outputs (6) and Table I's a.
- ``impact``: u at the first sample after an impact when the controller still sees
  pre-impact (un-relabelled) angles and/or velocities, and the actuator impulse that would
  land the impact on Z (ẏ⁺ = 0), i.e. Ĵ with an impulsive torque.
- ``walk``: several steps in a row from Δ(σ(ω0)) (the paper gives no initial condition for
  Figs. 3, 6, 7): peak |u| over the run and Ĵ of each step.
- ``offset``: the first step from Δ(σ(1.6)) with the torso off θ3d by d rad (a start off Z).
- ``outputs``: outputs (6) with θ3 measured relative to a leg, or θ3d counter-clockwise /
  from the horizontal: λ(1.55) against the paper's 1.574.
- ``units``: Ĵ and peak for other actuator pairs (hip motor between the legs) and a gear
  ratio, from the Gram integrals ∫u uᵀ dt of the same runs; and Ĵ per unit time (mean power).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from controllers.hzd import psi_alpha  # noqa: E402
from plant_models.biped import biped_numeric as gen  # noqa: E402
from plant_models.biped import derive, paper  # noqa: E402
from rigs.biped.optimize_gait import PAPER, sigma_a  # noqa: E402

TH1D, TH3D, W = math.pi / 8, math.pi / 6, 1.55
B = np.array([[-1, 0], [0, -1], [1, 1.0]])
A0 = [TH3D, 0, 0, 0, 0, 0, 0, 0]
PA = PAPER["a_after"]


def model(printed: bool = False, g: float = 9.81):
    params = {**derive.PARAMS, "g": g}
    if not printed:
        p = derive.pvec(params)
        return (lambda x: np.array(gen.mass(x, p)).reshape(3, 3),
                lambda x: np.array(gen.bias(x, (0.0, 0.0), p)))
    L = paper.L.subs({derive.P[k]: v for k, v in params.items()})
    th, w = derive.th, derive.w
    dLdw = sp.Matrix([sp.diff(L, wi) for wi in w])
    fD = sp.lambdify([*th, *w], dLdw.jacobian(w))
    fr = sp.lambdify([*th, *w], dLdw.jacobian(th) * w - sp.Matrix([sp.diff(L, q) for q in th]))
    return lambda x: np.array(fD(*x), float), lambda x: -np.array(fr(*x), float).ravel()


MODELS = {}


def _model(printed, g):
    if (printed, g) not in MODELS:
        MODELS[printed, g] = model(printed, g)
    return MODELS[printed, g]


# ------------------------------------------------------------------ ψ of eq. (20) and typos


def psi_printed(x1, x2, al):
    """Eq. (20) as printed, symbol by symbol (numpy sign; sign(0) = 0)."""
    phi = x1 + 1 / (2 - al) * np.sign(x2) * abs(x2) ** (2 - al)
    return -np.sign(x2) * abs(x2) ** al - np.sign(phi) * abs(phi) ** (al / (2 - al))


def psi_typo_phi_exp(x1, x2, al):
    """Typo: |x2|^α for |x2|^(2−α) inside φ."""
    phi = x1 + 1 / (2 - al) * np.sign(x2) * abs(x2) ** al
    return -np.sign(x2) * abs(x2) ** al - np.sign(phi) * abs(phi) ** (al / (2 - al))


def psi_typo_outer_exp(x1, x2, al):
    """Typo: |φ|^α for |φ|^(α/(2−α))."""
    phi = x1 + 1 / (2 - al) * np.sign(x2) * abs(x2) ** (2 - al)
    return -np.sign(x2) * abs(x2) ** al - np.sign(phi) * abs(phi) ** al


def psi_typo_no_sign(x1, x2, al):
    """Typo: sign(x2) dropped inside φ (φ = x1 + |x2|^(2−α)/(2−α))."""
    phi = x1 + 1 / (2 - al) * abs(x2) ** (2 - al)
    return -np.sign(x2) * abs(x2) ** al - np.sign(phi) * abs(phi) ** (al / (2 - al))


# ------------------------------------------------------------------ closed loop


def outputs(a, x):
    """h, ∂h/∂θ and ∂²h/∂θ1² ω1² of eqs. (23)-(24) at x."""
    P1, P2 = np.polynomial.Polynomial(a[:4]), np.polynomial.Polynomial(a[4:8])
    E2 = np.polynomial.Polynomial([0, -1]) + P2 * np.polynomial.Polynomial([-TH1D**2, 0, 1])
    t = x[0]
    h = np.array([x[2] - P1(t), x[1] - E2(t)])
    J = np.array([[-P1.deriv()(t), 0, 1], [-E2.deriv()(t), 1, 0]])
    hess = np.array([-P1.deriv(2)(t), -E2.deriv(2)(t)]) * x[3] ** 2
    return h, J, hess


def control(a, x, mass, drift, eps, alpha, psi=psi_alpha):
    """u of eq. (21) for the outputs (23)-(24)."""
    h, J, hess = outputs(a, x)
    Minv = np.linalg.inv(mass(x))
    dy = J @ x[3:]
    v = np.array([psi(h[i], eps * dy[i], alpha) / eps**2 for i in range(2)])
    return np.linalg.solve(J @ Minv @ B, v - J @ Minv @ drift(x) - hess)


def run(a, x_minus=None, x0=None, printed=False, g=9.81, eps=0.1, alpha=0.9, riemann=None,
        psi=psi_alpha) -> dict:
    """One step from x0 (default Δ(x_minus)) to the impact: Ĵ, Gram ∫uuᵀ, λ, peak."""
    mass, drift = _model(printed, g)

    def f(t, z):
        u = control(a, z[:6], mass, drift, eps, alpha, psi)
        return np.concatenate([z[3:6], np.linalg.solve(mass(z[:6]), drift(z[:6]) + B @ u),
                               [u[0] ** 2, u[1] ** 2, u[0] * u[1]]])

    ev = lambda t, z: z[0] - TH1D  # noqa: E731
    ev.terminal, ev.direction = True, 1
    if x0 is None:
        x0 = derive.impact(x_minus)["x_plus"]
    sol = solve_ivp(f, (0, 2), [*x0, 0.0, 0.0, 0.0], "DOP853", rtol=1e-10, atol=1e-10,
                    events=ev, dense_output=True, max_step=5e-3)
    T = sol.t[-1]
    ts = np.linspace(0, T, 2001) if riemann is None else np.arange(0, T, riemann)
    us = np.array([control(a, sol.sol(t)[:6], mass, drift, eps, alpha, psi) for t in ts])
    gram = np.array([[sol.y[6, -1], sol.y[8, -1]], [sol.y[8, -1], sol.y[7, -1]]])
    J = gram[0, 0] + gram[1, 1] if riemann is None else float(np.sum(us**2) * riemann)
    h, Jh, _ = outputs(a, sol.y[:6, -1])
    return {"J": J, "gram": gram, "lam": sol.y[3, -1], "peak": np.abs(us).max(), "us": us,
            "T": T, "impact": sol.status == 1, "x_end": sol.y[:6, -1],
            "y_end": float(np.abs(h).max()), "dy_end": float(np.abs(Jh @ sol.y[3:6, -1]).max())}


def fmt(r: dict) -> str:
    tail = "" if r["impact"] else "  (no impact in 2 s)"
    return (f"J = {r['J']:7.1f}  λ = {r['lam']:.4f}  peak = {r['peak']:6.1f} N·m  "
            f"|y(T)| = {r['y_end']:.1e}{tail}")


def step(a, x_minus, **kw) -> str:
    return fmt(run(a, x_minus, **kw))


S5 = derive.sigma(W, TH1D, TH3D)


def baseline() -> None:
    rows = [("outputs (6), model as derived (this testbench)", lambda: step(A0, S5)),
            ("outputs (6), printed eq. (25) (erratum B1)", lambda: step(A0, S5, printed=True)),
            ("outputs (6), g = 9.8", lambda: step(A0, S5, g=9.8)),
            *[(f"outputs (6), ε = {e}", lambda e=e: step(A0, S5, eps=e)) for e in (0.08, 0.072)],
            *[(f"outputs (6), α = {al}", lambda al=al: step(A0, S5, alpha=al)) for al in (0.8, 0.7)],
            *[(f"outputs (6), left Riemann sum, h = {h} s", lambda h=h: step(A0, S5, riemann=h))
              for h in (0.01, 0.018)],
            ("Table I a, from Δ(σ(1.55)) of §V (eq. 22 literally)", lambda: step(PA, S5)),
            ("Table I a, from Δ(σ(1.55)), left Riemann h = 0.018 s",
             lambda: step(PA, S5, riemann=0.018)),
            ("Table I a, from Δ(σ(1.55)), ε = 0.072", lambda: step(PA, S5, eps=0.072)),
            ("Table I a, from Δ(σ(1.55)), α = 0.7", lambda: step(PA, S5, alpha=0.7)),
            ("Table I a, from Δ(σ_a(1.55)) (on Z^a)", lambda: step(PA, sigma_a(W, PA, TH1D)))]
    for name, f in rows:
        print(f"{name:58s} {f()}", flush=True)


# ------------------------------------------------------------------ hypotheses


def h_psi() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(10000, 2)) * [0.3, 3.0]
    dev = max(abs(psi_printed(x1, x2, 0.9) - psi_alpha(x1, x2, 0.9)) for x1, x2 in pts)
    print(f"eq. (20) as printed vs controllers.hzd.psi_alpha: max |Δψ| = {dev:.1e} "
          "over 10^4 random (x1, x2)")
    for name, psi in (("printed", psi_printed), ("typo |x2|^α in φ", psi_typo_phi_exp),
                      ("typo |φ|^α", psi_typo_outer_exp), ("typo sign(x2) dropped in φ",
                                                          psi_typo_no_sign)):
        for lab, a in (("outputs (6)", A0), ("Table I a", PA)):
            print(f"ψ {name:28s} {lab:12s} from Δ(σ(1.55)): {step(a, S5, psi=psi)}", flush=True)


def _u_at(a, x):
    mass, drift = _model(False, 9.81)
    return control(a, np.asarray(x, float), mass, drift, 0.1, 0.9)


def impulse_to_Z(a, x_minus):
    """Actuator impulse I (N·m·s) added to the impact so that ẏ⁺ = 0 (lands on Z^a):
    D_e(q̇⁺ − q̇⁻) = Eᵀ F + B_e I, E q̇⁺ = 0, ∂h/∂θ(θ⁺) ω⁺(swapped) = 0."""
    p = derive.pvec(None)
    De = np.array(gen.impact_De(x_minus, p)).reshape(5, 5)
    E = np.array(gen.impact_E(x_minus, p)).reshape(2, 5)
    Be = np.vstack([B, np.zeros((2, 2))])
    x_plus_angles = np.array([x_minus[1], x_minus[0], x_minus[2], 0, 0, 0])
    _, Jh, _ = outputs(a, x_plus_angles)
    S = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1.0]])  # the leg swap of velocities
    A = np.zeros((9, 9))
    A[:5, :5], A[:5, 5:7], A[:5, 7:9] = De, -E.T, -Be
    A[5:7, :5] = E
    A[7:9, :3] = Jh @ S
    qd = np.concatenate([x_minus[3:6], [0.0, 0.0]])
    sol = np.linalg.solve(A, np.concatenate([De @ qd, [0, 0, 0, 0]]))
    return sol[7:9], sol[5:7]


def h_impact() -> None:
    imp = derive.impact(S5)
    om, xp = imp["omega"], imp["x_plus"]
    th_m, w_m = S5[:3], S5[3:]
    sw = lambda v: np.array([v[1], v[0], v[2]])  # noqa: E731
    cases = [("correct x⁺ = Δ(x⁻) (reference, the continuous t = 0⁺)", xp),
             ("pre-impact x⁻ (no impact map, no relabelling)", S5),
             ("relabelled angles, pre-impact ω relabelled (no impact map)",
              [*sw(th_m), *sw(w_m)]),
             ("relabelled angles, post-impact ω NOT relabelled", [*sw(th_m), *om]),
             ("un-relabelled angles, post-impact ω relabelled", [*th_m, *sw(om)]),
             ("un-relabelled angles, post-impact ω un-relabelled", [*th_m, *om])]
    for lab, a in (("outputs (6)", A0), ("Table I a", PA)):
        for name, x in cases:
            u = _u_at(a, x)
            print(f"{lab:11s} {name:58s} u = ({u[0]:8.1f}, {u[1]:8.1f}) N·m  |u|max = "
                  f"{np.abs(u).max():6.1f}  u·u×1ms = {u @ u * 1e-3:6.1f}", flush=True)
    for lab, a in (("outputs (6)", A0), ("Table I a", PA)):
        for T in (1e-3, 5e-3, 1e-2):  # ω by a backward difference of the angles across the swap
            th_prev = th_m - T * w_m
            u = _u_at(a, [*sw(th_m), *((sw(th_m) - th_prev) / T)])
            print(f"{lab:11s} ω̂ = (θ⁺ − θ(t−T))/T across the leg swap, T = {T * 1e3:4.0f} ms: "
                  f"u = ({u[0]:9.1f}, {u[1]:9.1f}) N·m  u·u×T = {u @ u * T:9.1f}", flush=True)
    for lab, a, xm in (("outputs (6)", A0, S5), ("Table I a, σ of §V", PA, S5),
                       ("Table I a, σ_a", PA, sigma_a(W, PA, TH1D))):
        I, F = impulse_to_Z(a, xm)
        print(f"{lab:20s} impulse landing the impact on Z: I = ({I[0]:7.2f}, {I[1]:7.2f}) N·m·s, "
              f"I·I = {I @ I:6.2f} N²m²s² (Ĵ += I·I/δ for an impulse of duration δ; "
              f"+210 needs δ = {I @ I / 210 * 1e3:.1f} ms), ground |F_T/F_N| = "
              f"{abs(F[0] / F[1]):.3f}", flush=True)


def walk(a, w0, steps, start="sigma"):
    x_minus = derive.sigma(w0, TH1D, TH3D) if start == "sigma" else sigma_a(w0, a, TH1D)
    out = []
    for _ in range(steps):
        r = run(a, x_minus)
        out.append(r)
        if not r["impact"]:
            break
        x_minus = r["x_end"]
    return out


def h_walk() -> None:
    for lab, a, w0s in (("outputs (6)", A0, (1.32, 1.4, 1.55, 1.8, 2.0, 2.2)),
                        ("Table I a", PA, (1.4, 1.55, 1.8))):
        for w0 in w0s:
            rs = walk(a, w0, 6)
            js = " ".join(f"{r['J']:.0f}" for r in rs)
            pk = " ".join(f"{r['peak']:.0f}" for r in rs)
            ws = " ".join(f"{r['lam']:.4f}" for r in rs)
            print(f"{lab:11s} from Δ(σ({w0})) {len(rs)} steps: Ĵ per step {js}; peak per step "
                  f"{pk} N·m; ω1⁻ {ws}; run peak {max(r['peak'] for r in rs):.1f}", flush=True)


def h_offset() -> None:
    """Start off Z: Δ(σ(1.6)) with the torso rotated by d (y1(0) = d): peak of the first step."""
    for d in (0.05, 0.1, 0.2, 0.3):
        x0 = derive.impact(derive.sigma(1.6, TH1D, TH3D))["x_plus"] + [0, 0, d, 0, 0, 0]
        for lab, a in (("outputs (6)", A0), ("Table I a", PA)):
            print(f"{lab:11s} from Δ(σ(1.6)) + torso {d:4.2f} rad: {fmt(run(a, x0=x0))}",
                  flush=True)


def h_outputs() -> None:
    rows = [("θ3 absolute (6), reference", A0),
            ("θ3 relative to the stance leg: θ3 − θ1 = θ3d", [TH3D, 1, 0, 0, 0, 0, 0, 0]),
            ("θ3 relative to the swing leg (on Z2): θ3 + θ1 = θ3d", [TH3D, -1, 0, 0, 0, 0, 0, 0]),
            ("θ3d counter-clockwise: θ3 = −π/6", [-TH3D, 0, 0, 0, 0, 0, 0, 0]),
            ("θ3d from the horizontal: θ3 = π/2 − π/6", [math.pi / 3, 0, 0, 0, 0, 0, 0, 0])]
    for name, a in rows:
        print(f"{name:55s} from Δ(σ_a(1.55)): {fmt(run(a, sigma_a(W, a, TH1D)))}", flush=True)


def h_units() -> None:
    # u' = T u for another actuator pair with the same generalised forces B u = B' u'.
    Ts = {"(torso–stance, torso–swing) eq. (26)": np.eye(2),
          "(torso–stance, hip between legs)": np.array([[1, 1], [0, -1.0]]),
          "(torso–swing, hip between legs)": np.array([[1, 1], [1, 0.0]]),
          "gear ratio N = 2 (motor side)": np.eye(2) / 2}
    for name, T in Ts.items():
        assert np.allclose(B @ np.linalg.inv(T) @ T, B)
    runs = {"outputs (6), Δ(σ(1.55))": run(A0, S5), "Table I a, Δ(σ(1.55))": run(PA, S5),
            "Table I a, Δ(σ_a(1.55))": run(PA, sigma_a(W, PA, TH1D))}
    for name, T in Ts.items():
        cells = []
        for lab, r in runs.items():
            J = float(np.trace(T @ r["gram"] @ T.T))
            pk = float(np.abs(r["us"] @ T.T).max())
            cells.append(f"{lab}: Ĵ = {J:7.1f} peak = {pk:6.1f}")
        j0 = float(np.trace(T @ runs["outputs (6), Δ(σ(1.55))"]["gram"] @ T.T))
        j1 = float(np.trace(T @ runs["Table I a, Δ(σ(1.55))"]["gram"] @ T.T))
        print(f"{name:38s} " + "; ".join(cells) + f"; before/after = {j0 / j1:.2f} "
              "(paper 1.79)", flush=True)
    # Ĵ per unit time (the mean power ∫u·u dt / T_I): "an approximation of the average energy
    # consumed over a walking cycle" (§VI), read as an average over the step's duration.
    cells = [f"{lab}: Ĵ/T = {r['J'] / r['T']:7.1f} (T = {r['T']:.4f} s)" for lab, r in runs.items()]
    p0, p1 = (runs[k]["J"] / runs[k]["T"] for k in ("outputs (6), Δ(σ(1.55))",
                                                       "Table I a, Δ(σ(1.55))"))
    print(f"{'mean power Ĵ/T over the step':38s} " + "; ".join(cells)
          + f"; before/after = {p0 / p1:.2f} (paper 1.79)", flush=True)


SECTIONS = {"baseline": baseline, "psi": h_psi, "impact": h_impact, "walk": h_walk, "offset": h_offset,
            "outputs": h_outputs, "units": h_units}


def main(argv: list[str]) -> None:
    for name in argv or list(SECTIONS):
        print(f"== {name}", flush=True)
        SECTIONS[name]()


if __name__ == "__main__":
    main(sys.argv[1:])
