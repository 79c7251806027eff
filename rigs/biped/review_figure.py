"""``review --plot PNG`` of a biped log (rigs/biped/review.py's ``figure``): θ, u, the limit
cycle projected on (θ1, ω1, ω3) (paper Fig. 3) and the Poincaré sequence ω1⁻, with the impacts
marked."""

from __future__ import annotations

import numpy as np

from testbench.log.logread import ChannelData
from testbench.log.review_plot import envelope as _envelope
from testbench.log.review_plot import legend_above as _legend_above


def figure(plt, report, plant: ChannelData):
    """The biped's figure (the caller saves and closes it)."""
    b = report["biped"]
    t = plant.t_ns * 1e-9
    fig = plt.figure(figsize=(12, 8))
    ax_th = fig.add_subplot(2, 2, 1)
    for n in ("theta1", "theta2", "theta3"):
        if n in plant.outputs:
            ax_th.plot(*_envelope(t, plant.outputs[n]), lw=0.8, label=n)
    ax_th.set_ylabel("θ (rad)")
    _legend_above(ax_th)
    ax_u = fig.add_subplot(2, 2, 3, sharex=ax_th)
    for n in ("u1", "u2"):
        if n in plant.inputs:
            ax_u.plot(*_envelope(t, plant.inputs[n]), lw=0.8, label=n)
    ax_u.set_ylabel("u (N·m)")
    ax_u.set_xlabel("time (s)")
    _legend_above(ax_u)
    for ax in (ax_th, ax_u):
        for ti in b["impact_times_s"]:
            ax.axvline(ti, color="0.7", lw=0.4)
        ax.grid(True, lw=0.3)
    ax_lc = fig.add_subplot(2, 2, 2, projection="3d")
    o = plant.outputs
    if all(n in o for n in ("theta1", "omega1", "omega3")):
        # the last few steps: on a converged gait, the limit cycle (paper Fig. 3)
        times = b["impact_times_s"]
        i0 = int(np.searchsorted(plant.t_ns, times[-4] * 1e9)) if len(times) > 4 else 0
        ax_lc.plot(o["theta1"][i0:], o["omega1"][i0:], o["omega3"][i0:], lw=0.8)
    ax_lc.set_xlabel("θ1")
    ax_lc.set_ylabel("ω1")
    ax_lc.set_zlabel("ω3")
    ax_lc.set_title("limit cycle, last steps", fontsize=9)
    ax_p = fig.add_subplot(2, 2, 4)
    w = np.array([np.nan if x is None else x for x in b["omega1_minus"]], float)
    ax_p.plot(np.arange(1, len(w) + 1), w, "o-", ms=3)
    fp = b["convergence"]["fixed_point"]
    if fp is not None:
        ax_p.axhline(fp, color="0.5", ls=":")
        # above the line at the right end, where the converged sequence lies on the line
        ax_p.annotate(f"ω* ≈ {fp:.4f}", (0.99, fp), xycoords=("axes fraction", "data"),
                      xytext=(0, 4), textcoords="offset points", ha="right", va="bottom",
                      fontsize=8, color="0.3")
    ax_p.set_xlabel("impact k")
    ax_p.set_ylabel("ω1⁻ (rad/s)")
    ax_p.set_title(b["convergence"]["verdict"], fontsize=8)
    ax_p.grid(True, lw=0.3)
    fig.tight_layout()
    return fig
