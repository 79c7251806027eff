"""Screen LQR designs on the linearised leg before any Monte Carlo (issue 15 §2).

    .venv/bin/python bench/lqr_integral_screen.py [--set controller.KEY=VALUE]...

For each design (the rows below, or one given by ``--set``), with the controller built by
``controllers.lqr.make_lqr`` (so ``linear()`` is the controller that runs):

* ``unstable``: of the Monte Carlo's 200 legs (±5 % on L1 … Im, seed 0, the draws of
  ``testbench montecarlo --runs 200 --seed 0``), those on which the loop's growth rate
  (``controllers/linear_loop.py``) is > 0; ``worst`` the largest rate, rad/s;
* ``nominal``: the growth rate on the nominal leg (the slowest mode: the integrator's);
* ``peak``: the unsaturated torque deviation |τ − Teq| answering the −0.5 N·m, 0.3 s pulse of
  Fig. 6 on the nominal leg, N·m (11.97 N·m are available on that side: 13.3 − Teq);
* ``tau_rms``: the torque noise at rest if the encoder quantisation were white (q²/12 per
  encoder), N·m: a lower bound (the real quantised loop limit-cycles).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import scipy.linalg

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.linear_loop import CP, growth_rate, leg_zoh, loop_matrix  # noqa: E402
from controllers.lqr import make_lqr, zoh  # noqa: E402
from controllers.registry import ControllerContext  # noqa: E402
from plant_models.leg import derive  # noqa: E402
from plant_models.leg import PHYSICAL  # noqa: E402

UP, TS = math.pi / 2, 1e-3
ROWS = [
    {},  # the baseline: Kalman filter, Q = (1e4, 1e3, 1, 1)
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0},
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "integral": True},
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "q": [1e6, 1e4, 1e2, 1]},
    {"velocity": "difference", "velocity_cutoff_rad_s": 50.0, "q": [1e6, 1e4, 1e2, 1]},
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "q": [1e6, 1e4, 1e2, 1],
     "integral": True, "q_integral": 1e5},  # scenarios/leg_lqri_disturbance.toml
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "q": [1e6, 1e4, 1e2, 1],
     "integral": True, "q_integral": 1e6},
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "q": [1e6, 1e4, 1e2, 1],
     "integral": True, "q_integral": 1e5, "r": 3.0},
    {"velocity": "difference", "velocity_cutoff_rad_s": 15.0, "q": [3e6, 1e4, 1e2, 1],
     "integral": True, "q_integral": 1e5},
]


def legs(runs: int = 200, spread: float = 0.05, seed: int = 0) -> list[dict]:
    """The Monte Carlo's draws (testbench/montecarlo.plan: uniform, the leg rig's PHYSICAL order)."""
    draws = np.random.default_rng(seed).uniform(-spread, spread, size=(runs, len(PHYSICAL)))
    return [{p: derive.PARAMS[p] * (1 + float(u)) for p, u in zip(PHYSICAL, row)}
            for row in draws]


def screen(params: dict, samples: list[dict]) -> dict:
    c = make_lqr(ControllerContext("controller", TS, {}, rig={"theta1o": UP}), params)
    rates = np.array([growth_rate(c, UP, p) for p in samples])
    A, B, C, D, Ts = c.linear()
    Ap, Bp = leg_zoh(UP, Ts)
    A0, _, E0 = derive.linearize(UP, {})
    _, Ep = zoh(A0, E0, Ts)
    L = loop_matrix(A, B, C, D, Ap, Bp)
    Cu = np.hstack([D @ CP, C])[0]
    x, peak = np.zeros(L.shape[0]), 0.0
    e = np.concatenate([Ep[:, 0], np.zeros(A.shape[0])])
    for k in range(3000):  # 0.3 s of −0.5 N·m on link 1, then 2.7 s
        peak = max(peak, abs(float(Cu @ x)))
        x = L @ x + e * (-0.5 if k < 300 else 0.0)
    W = np.diag([0.000125**2 / 12, 0.000025**2 / 12])
    Bn = np.vstack([Bp @ D, B])
    X = scipy.linalg.solve_discrete_lyapunov(L, Bn @ W @ Bn.T)
    tau_rms = math.sqrt((Cu @ X @ Cu + (D @ W @ D.T).item()))
    return {"design": params, "unstable": int((rates > 0).sum()), "worst": round(rates.max(), 3),
            "nominal": round(growth_rate(c, UP), 3), "peak": round(peak, 1),
            "tau_rms": round(tau_rms, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], metavar="controller.KEY=VALUE")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = ROWS
    if args.set:
        rows = [{k.removeprefix("controller."): json.loads(v) for k, v in
                 (s.split("=", 1) for s in args.set)}]
    samples = legs()
    for row in rows:
        r = screen(row, samples)
        print(json.dumps(r) if args.json else
              f"{r['unstable']:3d}/200 unstable (worst {r['worst']:+.3f}), nominal "
              f"{r['nominal']:+.3f} rad/s, pulse peak {r['peak']:5.1f} N.m, "
              f"tau_rms >= {r['tau_rms']:.2f} N.m  {json.dumps(row)}", flush=True)


if __name__ == "__main__":
    main()
