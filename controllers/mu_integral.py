"""Integral action of a μ controller file: the explicit integrator and its anti-windup.

A file written by ``testbench synth leg-mu --integral`` holds K(s) on three inputs
[y1, y2, x_I], y = θ − θo (rad) and x_I = ∫ y1 dt (rad·s): the integrator is a state of the
generalised plant (``controllers/mu_robust_plant.py``), so K itself is stable and the only
integrator of the controller is x_I. ``augment`` turns the Tustin-discretised K into one
discrete controller on y = (θ1, θ2) with state [xk; x_I]:

    u  = Cd xk + Dd₁₂ y + Dd₃ x_I
    xk⁺ = Ad xk + Bd₁₂ y + Bd₃ x_I
    x_I⁺ = x_I + Ts y1 + l (u_sat − u)          (forward Euler at the controller period)

so ``controllers/mu.py`` runs it as any other file (the same step, release start and
compiled block).

Anti-windup: **back-calculation** on x_I, l = Ts / (g Tt), g = Dd₃ the discrete K's
instantaneous gain from x_I to u (``integral_gain``), Tt = the file's
``integral.tracking_time_s``. While the command is clipped, the
integrator is driven so that the unsaturated command returns to the limit with time constant Tt
(per step x_I moves by Ts/Tt of the excess, in rad·s): x_I stays within (limit − the rest of
the command)/g of where it was, and when the saturation ends the command leaves the limit with
no stored excess to unwind. Why this and not freezing the integrator (conditional
integration, the LQR's choice): freezing keeps the excess that accumulated before the limit was
reached, and it needs a branch in the step; back-calculation is the linear correction
L (u_sat − u) that the step already applies (the ``"observer"`` form, with L nonzero only on
x_I), so the compiled block runs it too. Why not the observer form on K's states as well: K is
stable, its slowest mode decays whatever the saturation (``controllers/mu.py``: "none"), and
feeding the excess into it held the leg off after the pulse (controllers/README.md). Tt: shorter
than the Fig. 6 saturations (≈ 0.2 s at the 0.5 N·m pulse) so x_I tracks within one, and
≫ Ts so the correction loop is stable (per-step factor 1 − Ts/Tt on the direct path).

Bumpless start: the release start of ``controllers/mu.py`` (least predicted cost subject to
u₀ = 0) chooses x_I(0) together with xk(0), so the first command is Teq and the integrator is
preloaded with what the measured offset asks for.
"""

from __future__ import annotations

import numpy as np


def integral_gain(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray, Dd: np.ndarray) -> float:
    """The gain of the discrete K (n×3 B) from its third input, x_I, to u within one step
    (Dd₃): what a change of x_I does to the command at once, so what the back-calculation's
    correction loop sees (its DC gain can differ in size and sign: K's own states answer x_I
    too, and a DC-gain l made that loop unstable, 1 − l Dd₃ = 17 per step on a trial design)."""
    return float(Dd[0, 2])


def augment(Ad, Bd, Cd, Dd, L, Ts: float, tracking_time_s: float):
    """(A, B, C, D, L) of the controller on y = (θ1, θ2) with the integrator appended as the
    last state (module docstring). L: the file's correction gain for K's states (n×1)."""
    n = Ad.shape[0]
    g = integral_gain(Ad, Bd, Cd, Dd)
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = Ad
    A[:n, n] = Bd[:, 2]
    A[n, n] = 1.0
    B = np.zeros((n + 1, 2))
    B[:n] = Bd[:, :2]
    B[n, 0] = Ts
    C = np.hstack([Cd, Dd[:, 2:3]])
    D = Dd[:, :2].copy()
    La = np.zeros((n + 1, 1))
    La[:n] = L
    La[n, 0] = Ts / (g * tracking_time_s) if g != 0 else 0.0
    return A, B, C, D, La
