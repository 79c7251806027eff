"""`testbench run scenarios/biped_walk.toml`: the walk on the master, impact events in the MCAP
log, the convergence criterion, the plots; bad input. Oracle for convergence: the fixed point
of λ found independently by rigs/biped/poincare.py (one step from Δ(σ(ω)))."""

from __future__ import annotations

import json

import pytest

from testbench.cli import main
from testbench.log.logread import read_log

SCENARIO = "scenarios/biped_walk.toml"
SHORT = ["--set", "run.stop_time=3.5", "--set", "walk.steps=4", "--set", "walk.tol=0.03"]


def test_short_walk_passes_logs_impacts_and_plots(tmp_path, capsys):
    out = tmp_path / "walk.mcap"
    code = main(["run", SCENARIO, "--json", "--out", str(out), *SHORT])
    rep = json.loads(capsys.readouterr().out)
    assert code == 0, rep
    crit = {c["name"]: c for c in rep["criteria"]}
    assert crit["walks_steps"]["value"] >= 4 and crit["omega1_converges"]["passed"]
    log = read_log(out)
    imp = [e for e in log.events if e.kind == "impact"]
    assert len(imp) == crit["walks_steps"]["value"]
    assert set(imp[0].data) == {"step", "t", "omega1_minus", "force_ratio", "swing_foot_vz"}
    assert [e.data["step"] for e in imp] == list(range(1, len(imp) + 1))
    # the events sit at the located impact time, inside the step that holds it
    assert all(abs(e.t_ns * 1e-9 - e.data["t"]) < 1e-9 for e in imp)
    w = [e.data["omega1_minus"] for e in imp]
    assert abs(w[-1] - 1.6024) < abs(w[0] - 1.6024)  # converging from 1.9 towards ω*
    code = main(["biped-plots", str(out), "--out-prefix", str(tmp_path / "w"), "--json"])
    files = json.loads(capsys.readouterr().out)["files"]
    assert code == 0 and all((tmp_path / f).stat().st_size > 10_000 for f in files)


@pytest.mark.parametrize("sets, field", [
    (["walk.nope=1"], "walk.nope"),
    (["controller.epsilon=-0.1"], "controller.epsilon"),
    (["plant.theta1d=2.0"], "plant.theta1d"),
    (["walk.bracket=[1.8, 1.4]"], "walk.bracket"),
    (["plant.nope=1"], "plant.nope"),
])
def test_bad_input_exits_2_naming_the_field(sets, field, capsys):
    args = ["run", SCENARIO, "--json"] + [a for s in sets for a in ("--set", s)]
    assert main(args) == 2
    rep = json.loads(capsys.readouterr().out)
    assert field in rep["message"]
