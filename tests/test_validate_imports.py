"""``testbench validate`` checks a leg scenario without building its controller's design
(issue 18, section 5): python-control, scipy's signal and linalg packages, sympy and
matplotlib are never imported (nor importlib.metadata, read at every start-up otherwise), and every check validate made before still fails the same
inputs (exit 2, the field named). How long it takes is bench/cli_startup.py's, not a test's.

Oracle for "the same system": validate --expand with the controller only checked must equal
the expansion of the fully built assembly (the run's), component for component.
Real subprocesses, the real Leg FMU, the committed μ design file.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]
NOT_IMPORTED = ("control", "sympy", "scipy.signal", "scipy.linalg", "scipy.optimize",
                "matplotlib", "importlib.metadata")  # the last: testbench/entry_points.py
PROBE = ("import sys\n"
         "from testbench.cli import main\n"
         "code = main(sys.argv[1:])\n"
         f"print('LOADED', *[m for m in {NOT_IMPORTED!r} if m in sys.modules], file=sys.stderr)\n"
         "sys.exit(code)\n")


def probe(*argv: str) -> tuple[int, list[str], str]:
    r = subprocess.run([sys.executable, "-c", PROBE, *argv], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    line = [x for x in r.stderr.splitlines() if x.startswith("LOADED")]
    assert line, r.stderr
    return r.returncode, line[-1].split()[1:], r.stderr


@pytest.mark.parametrize("scenario", ["scenarios/leg_disturbance.toml",
                                      "scenarios/leg_mu_disturbance.toml",
                                      "scenarios/leg_settle.toml"])
def test_validate_imports_no_design_module(scenario, fmu_path):
    fmu_path("Leg")
    code, loaded, err = probe("validate", scenario)
    assert code == 0, err
    assert loaded == [], f"validate imported {loaded}"


@pytest.mark.parametrize("sets, field", [
    (["controller.q=[1, 2]"], "controller.q"),
    (["controller.r=0"], "controller.r"),
    (["controller.nonsense=1"], "controller.nonsense"),
    (["run.step=1e-6"], "run.step"),  # below the LQR's MIN_PERIOD_S (controllers/lqr.py)
])
def test_validate_still_checks_the_lqr_parameters(sets, field):
    argv = ["validate", "scenarios/leg_disturbance.toml", "--json"]
    for s in sets:
        argv += ["--set", s]
    code, loaded, err = probe(*argv)
    assert code == 2 and field in err, err
    assert "control" not in loaded


@pytest.mark.parametrize("sets, field", [
    (["controller.torque_limit=-1"], "controller.torque_limit"),
    (["controller.antiwindup=\"sometimes\""], "controller.antiwindup"),
    (["controller.file=\"no/such/design.json\""], "file"),
    (["run.theta1o_deg=80"], "equilibrium.theta1o"),  # the design is for 90°
])
def test_validate_still_checks_the_mu_parameters_and_file(sets, field):
    argv = ["validate", "scenarios/leg_mu_disturbance.toml", "--json"]
    for s in sets:
        argv += ["--set", s]
    code, loaded, err = probe(*argv)
    assert code == 2 and field in err, err
    assert "control" not in loaded


@pytest.mark.parametrize("scenario", ["scenarios/leg_disturbance.toml",
                                      "scenarios/leg_mu_disturbance.toml"])
def test_the_checked_system_is_the_built_one(scenario, fmu_path):
    from rigs.leg.assemble import assemble
    from testbench.cli import _expanded
    from testbench.scenario import load_scenario

    fmu_path("Leg")
    sc = load_scenario(ROOT / scenario)
    built, checked = assemble(sc), assemble(sc, check_only=True)
    assert json.dumps(_expanded(sc, checked), sort_keys=True) == \
        json.dumps(_expanded(sc, built), sort_keys=True)
    assert checked.system.connection_table() == built.system.connection_table()
    for asm in (built, checked):
        for c in asm.system.components:
            c.close()


@pytest.mark.parametrize("group", ["testbench.rigs", "testbench.controllers",
                                   "console_scripts", "pytest11"])
def test_entry_points_read_as_importlib_metadata_reads_them(group):
    """Oracle: importlib.metadata itself, on this environment's installed distributions."""
    from importlib import metadata

    from testbench.entry_points import entry_points

    assert entry_points(group) == {ep.name: ep.value for ep in
                                   metadata.entry_points(group=group)}
