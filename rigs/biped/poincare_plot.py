"""``poincare --plot PNG``: the Poincaré map of a sweep (rigs/biped/poincare.py's result), λ
and δλ = λ − ω1⁻ against ω1⁻ as the paper's Fig. 2, with the points where the biped fell or
found no settled impact marked and the fixed points annotated with ω* and λ′."""

from __future__ import annotations

import numpy as np

from testbench.errors import InputError


def plot(result: dict, path: str) -> None:
    """λ and δλ against ω1⁻ (paper Fig. 2), each ω where the biped fell (or found no
    settled impact) marked on the axis, the fixed points annotated with ω* and λ′."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = figure(plt, result)
    try:
        fig.savefig(path, dpi=120)
    except OSError as e:
        raise InputError(f"--plot: cannot write {path}: {e.strerror or e}") from None
    finally:
        plt.close(fig)


def figure(plt, result: dict):
    """The figure :func:`plot` saves (the caller closes it)."""
    pts = [(w, v) for w, v, _ in result["samples"] if v is not None]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8.5, 6.5))
    if pts:
        w, v = np.array(pts).T
        a1.plot(w, v, "k-", lw=2, label="λ(ω1⁻)")
        a2.plot(w, v - w, "k-", lw=2, label="δλ")
    ws = [w for w, _, _ in result["samples"]]
    if ws:
        a1.plot([min(ws), max(ws)], [min(ws), max(ws)], "k-", lw=0.5, label="identity λ = ω1⁻")
    a2.axhline(0, color="k", lw=0.5)
    marks = {"fell": ("x", "C3", "fell"), "not_settled": ("+", "C1", "not settled at impact"),
             "no_impact": ("|", "C7", "no impact")}
    for reason, (m, color, text) in marks.items():
        bad = [w for w, v, why in result["samples"] if v is None and why == reason]
        if bad:  # on the axis line, below the curves: λ is undefined there
            for ax in (a1, a2):
                ax.plot(bad, np.zeros(len(bad)), m, color=color, ms=7, mew=1.5, clip_on=False,
                        transform=ax.get_xaxis_transform(),
                        label=f"{text} ({len(bad)} ω)" if ax is a1 else None)
    for fp in result["fixed_points"]:
        color = "C0" if fp["stable"] else "C3"
        kind = "stable" if fp["stable"] else "unstable"
        a1.plot(fp["omega"], fp["omega"], "o", color=color, ms=7,
                label=f"fixed point ({kind})")
        a2.plot(fp["omega"], 0.0, "o", color=color, ms=7)
        a1.annotate(f"ω* = {fp['omega']:.4f} rad/s\nλ′ = {fp['slope']:.3f}",
                    (fp["omega"], fp["omega"]), xytext=(12, -28), textcoords="offset points",
                    fontsize=8, arrowprops={"arrowstyle": "-", "lw": 0.5},
                    bbox={"boxstyle": "round", "fc": "white", "ec": color, "lw": 0.6})
    a1.set_ylabel("λ(ω1⁻) (rad/s)")
    a2.set_ylabel("δλ = λ − ω1⁻ (rad/s)")
    a2.set_xlabel("ω1⁻ (rad/s)")
    for ax in (a1, a2):
        ax.grid(True, lw=0.3)
        h, lab = ax.get_legend_handles_labels()
        if h:  # right of the axes: it covers no curve
            ax.legend(h, lab, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                      borderaxespad=0.0)
    fig.tight_layout()
    return fig
