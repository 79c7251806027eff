"""The human-readable form of a ``testbench review`` report (rich tables on stdout)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

from testbench.console import console as make_console


def _f(x: Any, fmt: str = ".3f", unit: str = "") -> str:
    if x is None:
        return "—"
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return f"{x:{fmt}}{unit}"
    return str(x)


def _peak(p: dict[str, Any] | None, fmt: str, unit: str) -> str:
    if not p or p.get("value") is None:
        return "—"
    return f"{p['value']:{fmt}}{unit} ({p['t_s']:.2f} s)"


def _fault(f: dict) -> str:
    """One fault in words, naming only what the log holds (never "None")."""
    out = str(f.get("kind") or "fault")
    if f.get("component"):
        out += f" in {f['component']}"
    if f.get("t_s") is not None:
        out += f" at t={f['t_s']} s"
    return out + (f": {f['message']}" if f.get("message") else "")


def render(report: dict[str, Any], console: Console | None = None) -> None:
    con = console or make_console(emoji=False, markup=False, highlight=False)
    if not con.is_terminal:
        con.width = max(con.width, 132)  # a pipe or file gets the whole table, unwrapped
    head = Table(title=f"review: {report['log']}", show_header=False, box=None)
    head.add_column(style="bold")
    head.add_column()
    plant = report["plant_channel"] is not None
    duration = (f"{report['duration_s']:.3f} s, {report['samples']} samples" if plant
                else "no plant sample")
    rows = [
        ("scenario", f"{report['scenario'] or '—'} ({report['scenario_name'] or '—'})"),
        ("plant", f"{report['plant'] or '—'} (channel {report['plant_channel'] or '—'})"),
        ("controller", report["controller"] or "—"),
        ("duration", duration + ("" if report["complete"] else " (truncated log)")),
        ("outcome", f"{report['outcome']}"
                    + (f" (exit {report['exit_code']})" if report["exit_code"] is not None
                       else "")),
        ("faults", "; ".join(_fault(f) for f in report["faults"]) or "none"),
    ]
    from .review import extensions

    rig_parts = [(ext, report[name]) for name, ext in extensions() if report.get(name)]
    # a rig's part that says its robot has no equilibrium to settle to (a walking robot)
    walking = any(not getattr(ext, "SETTLES", True) for ext, _ in rig_parts)
    if plant and not walking:
        rows.append(("equilibrium", f"θ1 {_f(report['equilibrium_deg']['theta1'], '.4f', '°')}, "
                                    f"θ2 {_f(report['equilibrium_deg']['theta2'], '.4f', '°')} "
                                    f"({report['equilibrium_source']})"))
    elif not plant:
        run = report.get("run_metadata") or {}
        for key in ("git_revision", "version.testbench", "sets", "step_ns", "stop_ns"):
            if run.get(key):
                rows.append((key, str(run[key])))
        rows.append(("channels", ", ".join(f"{t} {n}" for t, n in report["channels"].items())))
    s = report["settle"]
    if plant and not walking:
        rows.append(("settle", f"θ1 {_f(s['deg']['theta1'], '.2f', '°')}, θ2 "
                               f"{_f(s['deg']['theta2'], '.2f', '°')} (mean of the last "
                               f"{s['window_s']:g} s; paper: θ1 89.78°, θ2 −3.15°)"))
    rt = report.get("realtime")
    if rt is not None:
        def pct(name: str) -> str | None:
            p = rt.get(f"{name}_us")
            if not p:
                return None
            return (f"{name} p50 {_f(p.get('p50'), '.1f')} / p99 {_f(p.get('p99'), '.1f')} / "
                    f"max {_f(p.get('max'), '.1f')} µs")

        parts = [x for x in (pct("lateness"), pct("compute")) if x]
        parts += [f"overruns {_f(rt.get('overruns'), 'd')}",
                  f"lost steps {_f(rt.get('lost_steps'), 'd')}"]
        if rt.get("note"):
            parts = [rt["note"]]
        rows.append(("real time", ", ".join(parts) + (f" (from {rt['source']})"
                                                       if rt.get("source") else "")))
    for k, v in rows:
        head.add_row(k, v)
    con.print(head)

    sig = report.get("signals")
    if sig:
        t = Table(title="signals")
        for col in ("signal", "unit", "samples", "from (s)", "to (s)", "min", "max", "final"):
            t.add_column(col, justify="left" if col in ("signal", "unit") else "right")
        for name, v in sig.items():
            t.add_row(name, v["unit"] or "—", str(v["samples"]), _f(v["from_s"]),
                      _f(v["to_s"]), _f(v["min"], ".6g"), _f(v["max"], ".6g"),
                      _f(v["final"], ".6g"))
        con.print(t)
    if report.get("csv"):
        con.print(f"csv: {report['csv']['path']} ({report['csv']['rows']} rows)")
    if not plant:
        pass
    elif report["disturbances"]:
        t = Table(title=f"disturbances (recovery to ±{report['band_deg']:g}°)")
        for col in ("label", "input", "N·m", "on (s)", "peak Δθ1 (at)", "peak Δθ2 (at)",
                    "recovery", "peak torque (at)"):
            t.add_column(col, justify="left" if col in ("label", "input") else "right",
                         no_wrap=True)
        for d in report["disturbances"]:
            tq = d["peak_torque_nm"]
            t.add_row(d["label"], str(d["input"]), _f(d["amplitude"], "g"),
                      f"{_f(d['start_s'], 'g')}–{_f(d['end_s'], 'g')}",
                      _peak(d["peak_deviation_deg"]["theta1"], ".3f", "°"),
                      _peak(d["peak_deviation_deg"]["theta2"], ".3f", "°"),
                      _f(d["recovery_s"], ".3f", " s") if d["recovered"] else "never",
                      _peak(tq, ".3f", " N·m"))
        con.print(t)
    else:
        con.print("no disturbances in /events")

    if report["criteria"]:
        t = Table(title="criteria (as the run judged them)")
        for col in ("name", "result", "value", "limit"):
            t.add_column(col)
        for c in report["criteria"]:
            t.add_row(c.get("name", "?"), "PASS" if c.get("passed") else "FAIL",
                      _f(c.get("value"), ".4g"), _f(c.get("limit"), ".4g"))
        con.print(t)

    ag = report.get("against")
    if ag:
        t = Table(title=f"against {ag['log']} (scenario time "
                        f"{_f((ag['overlap_s'] or [None])[0], 'g')}–"
                        f"{_f((ag['overlap_s'] or [None, None])[-1], 'g')} s)")
        for col in ("signal", "RMS difference", "max difference", "at"):
            t.add_column(col, justify="right")
        for name, v in ag["signals"].items():
            unit = "°" if name.endswith("_deg") else " N·m"
            t.add_row(name, _f(v["rms"], ".4g", unit), _f(v["max"], ".4g", unit),
                      _f(v["t_max_s"], ".3f", " s"))
        con.print(t)

    for ext, part in rig_parts:  # a rig's own table of its part (the biped's steps)
        if hasattr(ext, "table"):
            con.print(ext.table(part))
    if report.get("plot"):
        con.print(f"plot: {report['plot']}")
