"""``testbench biped-plots LOG.mcap --out-prefix P``: the biped paper's figures from a run log.

- ``P_cycle.png``: the trajectory projected on (θ1, ω1, ω3), the limit cycle of Fig. 3 (the
  last steps of the walk drawn dark, the transient from the perturbed start light);
- ``P_theta_u.png``: θ1..3 and u1, u2 over the last ``--cycles`` steps (Figs. 6–7), impacts
  (the log's ``impact`` events) as vertical lines.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from testbench.errors import InputError
from testbench.figures import save_figure
from testbench.log.logread import read_log


def walk_data(path: str) -> dict:
    log = read_log(path)
    if "plant" not in log.channels or "controller" not in log.channels:
        raise InputError(f"{path}: not a biped run log (needs /plant and /controller)")
    p, c = log.channels["plant"], log.channels["controller"]
    impacts = [e for e in log.events if e.kind == "impact"]
    return {"t": p.t, "theta": np.array([p.outputs[f"theta{i}"] for i in (1, 2, 3)]),
            "omega": np.array([p.outputs[f"omega{i}"] for i in (1, 2, 3)]),
            "u": np.array([c.outputs["u1"], c.outputs["u2"]]), "t_u": c.t,
            "impacts": impacts}


def plot_walk(path: str, prefix: str, cycles: int = 3) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = walk_data(path)
    t, th, om = d["t"], d["theta"], d["omega"]
    ti = [e.data["t"] for e in d["impacts"]]
    t_tail = ti[-cycles - 1] if len(ti) > cycles else t[0]
    tail = t >= t_tail
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    # one line per step, so the impact jumps are not drawn as segments
    edges = [t[0], *ti, t[-1] + 1]
    for a, b in zip(edges, edges[1:]):
        m = (t >= a) & (t < b)
        dark = a >= t_tail
        ax.plot(th[0, m], om[0, m], om[2, m], color="k" if dark else "0.7",
                lw=1.5 if dark else 0.7)
    ax.set_xlabel("θ1 (rad)")
    ax.set_ylabel("ω1 (rad/s)")
    ax.set_zlabel("ω3 (rad/s)")
    ax.set_title(f"limit cycle (last {cycles} steps dark), {len(ti)} impacts")
    out1 = f"{prefix}_cycle.png"
    fig.tight_layout()
    _save(plt, fig, out1)

    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for i in range(3):
        a1.plot(t[tail], th[i, tail], label=f"θ{i + 1}")
    tu = d["t_u"] >= t_tail
    for i in range(2):
        a2.plot(d["t_u"][tu], d["u"][i, tu], label=f"u{i + 1}")
    for x in ti:
        if x >= t_tail:
            for a in (a1, a2):
                a.axvline(x, color="0.6", lw=0.5, ls="--")
    a1.set_ylabel("θ (rad)")
    a2.set_ylabel("u (N·m)")
    a2.set_xlabel("t (s)")
    for a in (a1, a2):  # right of the axes, where it covers no trace
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    out2 = f"{prefix}_theta_u.png"
    fig.tight_layout()
    _save(plt, fig, out2)
    return [out1, out2]


def _save(plt, fig, path: str) -> None:
    save_figure(plt, fig, path, "--out-prefix", 110)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("biped-plots", help="biped: limit cycle and θ, u plots from a log",
                              description=__doc__.split("\n")[0])
    p.add_argument("log", help="MCAP log of a biped run (testbench run scenarios/biped_walk.toml)")
    p.add_argument("--out-prefix", required=True, help="PNG files P_cycle.png, P_theta_u.png")
    p.add_argument("--cycles", type=int, default=3, help="steps drawn in θ, u (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_plots)
    return p


def run_plots(args) -> int:
    try:
        files = plot_walk(args.log, args.out_prefix, args.cycles)
    except OSError as e:
        raise InputError(f"{args.log}: cannot read the log: {e}") from None
    d = walk_data(args.log)
    omegas = [e.data["omega1_minus"] for e in d["impacts"]]
    if args.json:
        print(json.dumps({"outcome": "passed", "exit_code": 0, "files": files,
                          "omega1_minus": omegas}))
    else:
        print("wrote " + ", ".join(files), file=sys.stderr)
    return 0
