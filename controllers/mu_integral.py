"""Integral action of a μ controller file: the explicit integrator and its anti-windup.

A file written by ``testbench synth leg-mu --robust`` holds K(s) on three inputs
[y1, y2, x_I], y = θ − θo (rad) and x_I = ∫ y1 dt (rad·s): the integrator is a state of the
generalised plant (``controllers/mu_robust_plant.py``), so K itself is stable and the only
integrator of the controller is x_I. ``augment`` turns the Tustin-discretised K into one
discrete controller on y = (θ1, θ2) with state [xk; x_I]:

    u  = Cd xk + Dd₁₂ y + Dd₃ x_I
    xk⁺ = Ad xk + Bd₁₂ y + Bd₃ x_I
    x_I⁺ = x_I + Ts y1                 (forward Euler at the controller period)

so ``controllers/mu.py`` runs it with its step and release start.

Anti-windup: **conditional integration**: while the command is clipped at ±13.3 N·m, x_I is
held (``mu.MuController.step``). Bounded by construction: x_I cannot move while the limit
holds, and K's own states are stable (they run on, as for every μ file: ``mu.py`` "none"), so
nothing in the controller grows during a saturation of any length. Why not back-calculation
(x_I⁺ += l (u_sat − u)), tried first: the loop it closes runs through K, and K's gain from x_I
to u differs in sign between the instantaneous path and DC (committed design: Dd₃ = +1165,
DC −94.7 N·m/(rad·s); a trial design +1.6e5 against −97). With l from the DC gain the
correction loop was unstable at once (1 − l Dd₃ = 17 per step: a non-finite torque at the
0.5 N·m pulse); with l from Dd₃ it is stable per step but unstable through K at low frequency
(x_I diverged, 1e36 after 3 s held at the limit; 14 of the 200 Monte Carlo legs ended in a
non-finite torque). The cost of holding: the compiled block (``testbench/native_blocks.py``)
has no branch for it, so these files run on the Python step.

Bumpless start: the release start of ``controllers/mu.py`` (least predicted cost subject to
u₀ = 0) chooses x_I(0) together with xk(0), so the first command is Teq and the integrator is
preloaded with what the measured offset asks for.
"""

from __future__ import annotations

import numpy as np


def integral_gains(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray,
                   Dd: np.ndarray) -> tuple[float, float]:
    """(instantaneous, DC) gain of the discrete K (n×3 B) from x_I to u."""
    n = Ad.shape[0]
    dc = float(Dd[0, 2] + (Cd[0] @ np.linalg.solve(np.eye(n) - Ad, Bd[:, 2]) if n else 0.0))
    return float(Dd[0, 2]), dc


def augment(Ad, Bd, Cd, Dd, L, Ts: float):
    """(A, B, C, D, L) of the controller on y = (θ1, θ2) with the integrator appended as the
    last state (module docstring). L: the file's correction gain for K's states (n×1); the
    integrator's entry is 0 (it is held instead)."""
    n = Ad.shape[0]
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
    return A, B, C, D, La
