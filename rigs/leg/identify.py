"""Identify the leg's physical parameters from a run log (``testbench identify leg LOG.mcap``).

The equations of motion (plant_models/leg/derive.py) are linear in base parameters::

    H11 q̈1 + H12 q̈2 + C1 + G1 = d1          H12 q̈1 + H22 q̈2 + C2 + G2 = T + d2
    H11 = β1 + β2 + 2 β3 cos θ2,  H12 = β2 + β3 cos θ2,  H22 = β2 + n² Im
    G1 = g (β5 cos θ1 − β6 sin θ1 + β7 cos(θ1+θ2)),  G2 = g β7 cos(θ1+θ2)
    C1 = −β3 sin θ2 (2 θ̇1 θ̇2 + θ̇2²),  C2 = β3 sin θ2 θ̇1²

with β1 = I1 + M1 (Lc1x² + Lc1y²) + M2 L1², β2 = I2 + M2 Lc2², β3 = M2 L1 Lc2, β5 = M1 Lc1y +
M2 L1, β6 = M1 Lc1x, β7 = M2 Lc2. The identification experiment (scenarios/leg_identify.toml)
holds the leg within a few degrees of its equilibrium, so cos θ2 hardly changes and the velocities
are small: β3 shows only through cos θ2 − cos θ2* (≈ 10⁻⁴) and the Coriolis terms, and the
information matrix cannot tell it from β1, β2 (:func:`identify` reports its relative standard
error when fitted freely, typically far above 100 %). What this experiment identifies are six
combinations, with θ2* the log's mean θ2:

    h11 = H11(θ2*), h12 = H12(θ2*), h22 = H22            (kg·m²: the inertia matrix there)
    m1lc1y_m2l1 = M1 Lc1y + M2 L1,  m1lc1x = M1 Lc1x,  m2lc2 = M2 Lc2   (kg·m: gravity)

They fix the linearisation at the equilibrium (θ2o, Teq, A, B, E), which is all a controller
design uses. β3's small remaining terms are carried with β3 = L1 · m2lc2 (L1 at nominal).

Method: equation error. Angles, torque and d1 are low-passed by the same zero-phase
Butterworth filter (``cutoff_hz``), so filtered torque matches filtered accelerations;
derivatives are central differences; the torque is averaged over the two steps around each
sample (a command acts over the step after it is sampled). Rows are decimated to about four
samples per cutoff period, each equation weighted by its residual RMS (two passes), and the
standard errors are Newey–West (Bartlett, lags over the filter's correlation time), since
filtered residuals are not white.

Mapping back to the [plant] keys (nine physical parameters from six combinations): L1, M1
and M2 are held at their nominal values (a ruler and a scale measure them), then
Lc2 = m2lc2/M2, Lc1x = m1lc1x/M1, Lc1y = (m1lc1y_m2l1 − M2 L1)/M1, and I2, Im, I1 from h12,
h22, h11. The mapped leg reproduces the six combinations exactly.

Bad input (InputError, exit 2; nothing written): see :func:`identify` and identify_log.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant_models.leg import PHYSICAL, derive
from testbench.errors import InputError, Problem

from .identify_log import LegRecord

COMBOS = ("h11", "h12", "h22", "m1lc1y_m2l1", "m1lc1x", "m2lc2")
FORMULAS = {
    "h11": "I1 + M1·(Lc1x² + Lc1y²) + M2·(L1² + Lc2² + 2·L1·Lc2·cos θ2*) + I2",
    "h12": "I2 + M2·(Lc2² + L1·Lc2·cos θ2*)",
    "h22": "I2 + M2·Lc2² + n²·Im",
    "m1lc1y_m2l1": "M1·Lc1y + M2·L1",
    "m1lc1x": "M1·Lc1x",
    "m2lc2": "M2·Lc2",
}
UNITS = {"h11": "kg.m2", "h12": "kg.m2", "h22": "kg.m2", "m1lc1y_m2l1": "kg.m",
         "m1lc1x": "kg.m", "m2lc2": "kg.m"}
HELD = ("L1", "M1", "M2")  # held at nominal when mapping back
MIN_SECONDS = 5.0       # shorter data cannot average the quantisation out
MAX_REL_STD = 0.02      # a combination known worse than 2 % is no better than a ±5 % guess
CUTOFF_HZ = 1.5        # low-pass before differentiating (why: rigs/leg/IDENTIFY.md)
MAX_SPAN_DEG = 30.0     # a wider range of either angle: the leg fell, not a held leg
EDGE_S = 0.5            # trimmed at each end after filtering (filter transients)


@dataclass(frozen=True)
class Identification:
    values: dict[str, float]
    std: dict[str, float]
    theta2_ref: float               # θ2*, rad (the log's mean θ2)
    residual_rms: tuple[float, float]  # N·m, equation 1 (link 1), equation 2 (knee)
    residual_rel: float             # equation 2's residual RMS / RMS of its torque variation
    samples: int                    # rows per equation after decimation
    duration_s: float
    beta3_rel_std: float            # M2·L1·Lc2 fitted freely: its relative standard error
    plant: dict[str, float]         # the [plant] table
    nominal: dict[str, float]
    settings: dict[str, float] = field(default_factory=dict)

    def truth(self, params: dict[str, float]) -> dict[str, float]:
        """The six combinations of a leg with ``params`` (missing keys nominal), at θ2*."""
        return combos(params, self.theta2_ref)


def combos(params: dict[str, float] | None, theta2_ref: float) -> dict[str, float]:
    """The identifiable combinations of a leg (derive.PARAMS with ``params``) at θ2*."""
    p = {**derive.PARAMS, **(params or {})}
    c = math.cos(theta2_ref)
    b2 = p["I2"] + p["M2"] * p["Lc2"] ** 2
    b3 = p["M2"] * p["L1"] * p["Lc2"]
    b1 = p["I1"] + p["M1"] * (p["Lc1x"] ** 2 + p["Lc1y"] ** 2) + p["M2"] * p["L1"] ** 2
    return {"h11": b1 + b2 + 2 * b3 * c, "h12": b2 + b3 * c, "h22": b2 + p["n"] ** 2 * p["Im"],
            "m1lc1y_m2l1": p["M1"] * p["Lc1y"] + p["M2"] * p["L1"],
            "m1lc1x": p["M1"] * p["Lc1x"], "m2lc2": p["M2"] * p["Lc2"]}


def to_plant(v: dict[str, float], theta2_ref: float, nominal: dict[str, float]) -> dict[str, float]:
    """Nine [plant] values reproducing the six combinations, L1, M1, M2 held at ``nominal``."""
    L1, M1, M2, n = nominal["L1"], nominal["M1"], nominal["M2"], nominal["n"]
    c = math.cos(theta2_ref)
    Lc2 = v["m2lc2"] / M2
    Lc1x = v["m1lc1x"] / M1
    Lc1y = (v["m1lc1y_m2l1"] - M2 * L1) / M1
    b3 = M2 * L1 * Lc2
    I2 = v["h12"] - M2 * Lc2 ** 2 - b3 * c
    Im = (v["h22"] - I2 - M2 * Lc2 ** 2) / n ** 2
    I1 = v["h11"] - v["h12"] - b3 * c - M1 * (Lc1x ** 2 + Lc1y ** 2) - M2 * L1 ** 2
    return {"L1": L1, "Lc1x": Lc1x, "Lc1y": Lc1y, "Lc2": Lc2, "M1": M1, "M2": M2,
            "I1": I1, "I2": I2, "Im": Im}


def _filtered(rec: LegRecord, cutoff_hz: float):
    from scipy.signal import butter, sosfiltfilt

    fs = 1.0 / rec.step_s
    sos = butter(4, cutoff_hz, fs=fs, output="sos")
    tau_mid = np.concatenate([rec.tau[:1], 0.5 * (rec.tau[1:] + rec.tau[:-1])])
    d1_mid = np.concatenate([rec.d1[:1], 0.5 * (rec.d1[1:] + rec.d1[:-1])])
    th1, th2, tau, d1 = (sosfiltfilt(sos, x) for x in (rec.theta1, rec.theta2, tau_mid, d1_mid))
    h = rec.step_s
    w1, w2 = np.gradient(th1, h), np.gradient(th2, h)
    a1 = np.empty_like(th1)
    a2 = np.empty_like(th2)
    a1[1:-1] = (th1[2:] - 2 * th1[1:-1] + th1[:-2]) / h ** 2
    a2[1:-1] = (th2[2:] - 2 * th2[1:-1] + th2[:-2]) / h ** 2
    a1[[0, -1]] = a2[[0, -1]] = 0.0
    return th1, th2, w1, w2, a1, a2, tau, d1


def regressor(rec: LegRecord, cutoff_hz: float, nominal: dict[str, float],
              free_beta3: bool = False):
    """(X1, X2, y1, y2, θ2*): rows of equation 1 and 2 against COMBOS (+ β3 when free)."""
    th1, th2, w1, w2, a1, a2, tau, d1 = _filtered(rec, cutoff_hz)
    edge = int(round(EDGE_S / rec.step_s))
    m = max(1, int(1.0 / (4 * cutoff_hz * rec.step_s)))
    sl = slice(edge, len(th1) - edge, m)
    th1, th2, w1, w2, a1, a2, tau, d1 = (x[sl] for x in (th1, th2, w1, w2, a1, a2, tau, d1))
    theta2_ref = float(np.mean(th2))
    g = nominal["g"]
    c2, s2 = np.cos(th2), np.sin(th2)
    dc = c2 - math.cos(theta2_ref)
    rho1 = 2 * dc * a1 + dc * a2 - s2 * (2 * w1 * w2 + w2 ** 2)
    rho2 = dc * a1 + s2 * w1 ** 2
    c12 = np.cos(th1 + th2)
    zero = np.zeros_like(a1)
    L1 = 0.0 if free_beta3 else nominal["L1"]
    cols1 = [a1, a2, zero, g * np.cos(th1), -g * np.sin(th1), g * c12 + L1 * rho1]
    cols2 = [zero, a1, a2, zero, zero, g * c12 + L1 * rho2]
    if free_beta3:
        cols1.append(rho1)
        cols2.append(rho2)
    return np.column_stack(cols1), np.column_stack(cols2), d1, tau, theta2_ref


def _newey_west(X1, X2, r1, r2, w1, w2, lags: int) -> np.ndarray:
    score = X1 * (w1 * w1 * r1)[:, None] + X2 * (w2 * w2 * r2)[:, None]
    S = score.T @ score
    for lag in range(1, lags + 1):
        G = score[lag:].T @ score[:-lag]
        S += (1.0 - lag / (lags + 1)) * (G + G.T)
    return S


def _fit(X1, X2, y1, y2, lags: int):
    """Weighted LS (weights: 1/residual RMS per equation, two passes) with NW covariance."""
    w1 = w2 = 1.0
    for _ in range(2):
        X = np.vstack([X1 * w1, X2 * w2])
        y = np.concatenate([y1 * w1, y2 * w2])
        scale = np.linalg.norm(X, axis=0)
        scale[scale == 0] = 1.0
        beta = np.linalg.lstsq(X / scale, y, rcond=None)[0] / scale
        r1, r2 = y1 - X1 @ beta, y2 - X2 @ beta
        w1 = 1.0 / max(float(np.sqrt(np.mean(r1 ** 2))), 1e-12)
        w2 = 1.0 / max(float(np.sqrt(np.mean(r2 ** 2))), 1e-12)
    X = np.vstack([X1 * w1, X2 * w2])
    info = X.T @ X
    S = _newey_west(X1, X2, r1, r2, w1, w2, lags)
    D = np.diag(1.0 / np.sqrt(np.diag(info)))
    inv = D @ np.linalg.pinv(D @ info @ D, rcond=1e-13) @ D
    cov = inv @ S @ inv
    return beta, cov, info, r1, r2


def _weak(names: list[str], beta, cov, info, path: str, why: str) -> InputError:
    rel = np.sqrt(np.abs(np.diag(cov))) / np.maximum(np.abs(beta), 1e-300)
    i = int(np.argmax(rel))
    D = np.diag(1.0 / np.sqrt(np.maximum(np.diag(info), 1e-300)))
    _, vecs = np.linalg.eigh(D @ info @ D)
    v = vecs[:, 0]
    mix = [names[j] for j in np.argsort(-np.abs(v))[:3] if abs(v[j]) > 0.2]
    return InputError(Problem(path, "excitation", "a run that excites the leg enough to tell "
                              "its parameters apart (scenarios/leg_identify.toml: 60 s, PRBS on "
                              "the knee torque)", f"{why}: {names[i]} "
                              f"({FORMULAS.get(names[i], names[i])}) "
                              f"has a relative standard error of {100 * rel[i]:.3g} % (limit "
                              f"{100 * MAX_REL_STD:g} %); the information matrix cannot tell "
                              f"apart {', '.join(mix) or names[i]}"))


def identify(rec: LegRecord, cutoff_hz: float = CUTOFF_HZ,
             nominal: dict[str, float] | None = None) -> Identification:
    """Estimate the six combinations (module docstring) from ``rec``.

    InputError (exit 2) naming the log and the field: fewer than MIN_SECONDS of data; a
    combination with a relative standard error above MAX_REL_STD (too weakly excited: says
    which combination and what it cannot be told from); a non-physical estimate (a negative
    m2lc2 or inertia, an inertia matrix that is not positive definite, a mapped [plant]
    length or inertia ≤ 0)."""
    nom = {**derive.PARAMS, **(nominal or {})}
    duration = float(rec.t[-1] - rec.t[0]) if len(rec.t) else 0.0
    if duration - 2 * EDGE_S < MIN_SECONDS:
        raise InputError(Problem(rec.path, "log_time", f"a run of at least "
                                 f"{MIN_SECONDS + 2 * EDGE_S:g} s (identification averages "
                                 "over the quantised encoders)", f"{duration:.3g} s: too short"))
    span = max(float(np.ptp(rec.theta1)), float(np.ptp(rec.theta2)))
    if span > math.radians(MAX_SPAN_DEG):
        which = "theta1" if np.ptp(rec.theta1) >= np.ptp(rec.theta2) else "theta2"
        raise InputError(Problem(rec.path, which, f"a run that stays within {MAX_SPAN_DEG:g}° "
                                 "(small motion about the equilibrium: the leg held, as "
                                 "scenarios/leg_identify.toml does)", f"a range of "
                                 f"{math.degrees(span):.4g}° (the leg fell or was not held)"))
    lags = 8
    X1, X2, y1, y2, th2ref = regressor(rec, cutoff_hz, nom)
    beta, cov, info, r1, r2 = _fit(X1, X2, y1, y2, lags)
    std = np.sqrt(np.abs(np.diag(cov)))
    rel = std / np.maximum(np.abs(beta), 1e-300)
    if not np.all(np.isfinite(rel)) or np.any(rel > MAX_REL_STD):
        raise _weak(list(COMBOS), beta, cov, info, rec.path, "too weakly excited")
    F1, F2, *_ = regressor(rec, cutoff_hz, nom, free_beta3=True)
    b7, c7, *_ = _fit(F1, F2, y1, y2, lags)
    beta3_rel = float(math.sqrt(abs(c7[-1, -1])) / max(abs(b7[-1]), 1e-300))
    values = dict(zip(COMBOS, map(float, beta)))
    _physical_or_raise(values, th2ref, nom, rec.path)
    plant = to_plant(values, th2ref, nom)
    dev = y2 - np.mean(y2)
    return Identification(
        values=values, std=dict(zip(COMBOS, map(float, std))), theta2_ref=th2ref,
        residual_rms=(float(np.sqrt(np.mean(r1 ** 2))), float(np.sqrt(np.mean(r2 ** 2)))),
        residual_rel=float(np.sqrt(np.mean(r2 ** 2)) / max(np.sqrt(np.mean(dev ** 2)), 1e-300)),
        samples=len(y1), duration_s=duration, beta3_rel_std=beta3_rel, plant=plant,
        nominal={k: float(nom[k]) for k in PHYSICAL},
        settings={"cutoff_hz": cutoff_hz, "newey_west_lags": lags})


def _physical_or_raise(v: dict[str, float], th2ref: float, nom: dict, path: str) -> None:
    problems = []

    def bad(name: str, want: str, value: float, unit: str) -> None:
        problems.append(Problem(path, f"estimate {name}", want, f"{value:.6g} {unit}: "
                                "not a physical leg (wrong torque sign or units in the log?)"))

    if v["m2lc2"] <= 0:
        bad("m2lc2 = M2·Lc2", "> 0 (a positive mass at a positive distance)", v["m2lc2"], "kg.m")
    if v["m1lc1y_m2l1"] <= 0:
        bad("m1lc1y_m2l1 = M1·Lc1y + M2·L1", "> 0", v["m1lc1y_m2l1"], "kg.m")
    for k in ("h11", "h22"):
        if v[k] <= 0:
            bad(k, "> 0 (an inertia)", v[k], "kg.m2")
    if v["h11"] > 0 and v["h22"] > 0 and v["h11"] * v["h22"] <= v["h12"] ** 2:
        bad("h12", f"|h12| < sqrt(h11·h22) = {math.sqrt(v['h11'] * v['h22']):.6g} (a positive "
            "definite inertia matrix)", v["h12"], "kg.m2")
    if not problems:
        plant = to_plant(v, th2ref, nom)
        for k in ("Lc1y", "Lc2", "I1", "I2", "Im"):
            if plant[k] <= 0:
                held = ", ".join(f"{h} = {nom[h]:g}" for h in HELD)
                bad(f"plant.{k}", f"> 0 with {held} held at nominal", plant[k],
                    derive.PARAM_UNITS[k])
    if problems:
        raise InputError(problems)
