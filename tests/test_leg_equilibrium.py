"""Issue 15 §1: a perturbed leg is judged by its own equilibrium (rigs/leg/equilibrium.py).

Oracles are physical, independent of the equilibrium code: at the leg's own equilibrium the
centre of mass is over the pivot (``derive.com_x`` = 0, the generated kinematics, not the
closed form of eq. (2)) and the knee holds link 2's gravity moment, Teq = M2 g Lc2 cos(θ1+θ2)
(eq. (3)). Tolerances: com_x is a few products of O(1) numbers in metres, so 1e-12 m is
~1e4 ulp; the torque is compared at 1e-12 relative for the same reason.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plant_models.leg import derive
from rigs.leg.assemble import assemble
from rigs.leg.equilibrium import equilibrium, physical, teq, theta2o
from testbench.criteria import evaluate
from testbench.errors import InputError
from testbench.montecarlo import Plan, _print_summary, summarise
from testbench.scenario import load_scenario

UP = math.pi / 2
HEAVY = {"M2": derive.PARAMS["M2"] * 1.05}  # +5 %: the edge of the Monte Carlo's box


@pytest.mark.parametrize("params", [{}, HEAVY, {"Lc2": 0.3192, "M1": 16.5}])
def test_the_equilibrium_balances_that_leg(params):
    eq = equilibrium(UP, params)
    p = {**derive.PARAMS, **params}
    assert derive.com_x((eq.theta1o, eq.theta2o, 0.0, 0.0), params) == pytest.approx(0, abs=1e-12)
    assert eq.teq == pytest.approx(p["M2"] * p["g"] * p["Lc2"] * math.cos(UP + eq.theta2o),
                                   rel=1e-12)
    assert 0 < UP + eq.theta2o < math.pi  # link 2 above the knee
    assert (theta2o(UP, params), teq(UP, params)) == (eq.theta2o, eq.teq)


def test_a_heavier_link2_balances_at_another_angle():
    """+5 % on M2 moves θ2o by more than the 0.1° band: judged against the nominal
    equilibrium, that leg would fail for the offset alone."""
    assert abs(math.degrees(theta2o(UP, HEAVY) - theta2o(UP))) > 0.1


def test_physical_ignores_fmu_only_values():
    assert physical({"M2": 8, "theta1_0": 1.0, "internal_step": 1e-4}) == {"M2": 8.0}


def test_a_single_run_with_set_judges_against_its_own_equilibrium(fmu_path):
    """``testbench run --set plant.M2=…``: the assembly's equilibrium (what the criteria
    judge), the FMU's start and the log's metadata are that leg's, the torque at Teq(p)."""
    fmu_path("Leg")
    sc = load_scenario("scenarios/leg_disturbance.toml", [f"plant.M2={HEAVY['M2']!r}"])
    asm = assemble(sc)
    eq = equilibrium(UP, HEAVY)
    assert asm.equilibrium["plant.theta2"] == eq.theta2o != theta2o(UP)
    assert asm.equilibrium["plant.theta1"] == UP
    assert asm.equilibrium["controller.tau"] == asm.equilibrium["plant.tau_knee"] == eq.teq
    md = asm.info.metadata
    assert float(md["equilibrium.theta2o"]) == eq.theta2o
    assert float(md["equilibrium.teq"]) == eq.teq
    plant = asm.system.component("plant")
    assert plant.parameters["theta2_0"] == eq.theta2o


class _Rec:
    def __init__(self, t, **signals):
        self.t, self._s = np.asarray(t), signals

    def __getitem__(self, k):
        return self._s[k]


def _settle_scenario(tmp_path, table: str):
    text = open("scenarios/leg_disturbance.toml").read() + "\n[[criteria]]\n" + table
    path = tmp_path / "s.toml"
    path.write_text(text)
    return load_scenario(str(path), [])


def test_torque_settles_at_the_legs_own_teq(tmp_path):
    """``settle`` on the torque in N·m: its target is the simulated leg's Teq(p)."""
    sc = _settle_scenario(tmp_path, 'kind = "settle"\nsignal = "controller.tau"\n'
                          "tol_nm = 0.05\nwindow_s = 1.0\n")
    cr = sc.criteria[-1]
    eq = equilibrium(UP, HEAVY)
    t = np.arange(0, 2.0, 1e-3)
    for offset, passed in ((0.04, True), (0.06, False)):
        rec = _Rec(t, **{"controller.tau": np.full(t.size, eq.teq + offset)})
        (res,) = evaluate([cr], rec, eq.signals(), (), False)
        assert res.passed is passed
        assert res.value == pytest.approx(offset, abs=1e-12)
        assert "N.m" in res.message


def test_torque_settle_refuses_degrees_too(tmp_path):
    with pytest.raises(InputError) as e:
        _settle_scenario(tmp_path, 'kind = "settle"\nsignal = "controller.tau"\n'
                         "tol_nm = 0.05\ntol_deg = 0.1\nwindow_s = 1.0\n")
    assert "tol_deg" in str(e.value)


def test_montecarlo_reports_what_each_failed_run_missed(capsys):
    p = Plan("s.toml", 3, 0.05, ("M2",), 0, (), {"M2": 8.174})

    def sample(i, failed, fell=None):
        crit = [{"name": n, "passed": n not in failed, "value": None, "limit": None,
                 "evaluated": True, "message": "m"} for n in ("recovers_a", "recovers_b",
                                                               "peak_torque")]
        return {"index": i, "params": {"M2": 8.2}, "outcome": "criteria_failed" if failed else
                "passed", "criteria": crit, "missed": list(failed), "max_dev_deg": {},
                "fell_at_s": fell, "linear_growth_rad_s": -0.5, "fault": None}

    rep = summarise(p, [sample(0, ["recovers_b"]), sample(1, []),
                        sample(2, ["recovers_a", "recovers_b"], 36.0),
                        sample(3, ["recovers_b"])], 1.0)
    assert [f["index"] for f in rep["failed_runs"]] == [0, 2, 3]
    assert rep["failed_runs"][1]["missed"] == ["recovers_a", "recovers_b"]
    assert rep["failed_runs"][1]["fell_at_s"] == 36.0
    assert rep["missed_groups"] == [{"missed": ["recovers_b"], "runs": [0, 3]},
                                    {"missed": ["recovers_a", "recovers_b"], "runs": [2]}]
    json.dumps(rep)  # the report is JSON
    _print_summary({**rep, "runs": 4})
    err = capsys.readouterr().err
    assert "2 missed recovers_b: runs 0, 3" in err
    assert "1 missed recovers_a + recovers_b: runs 2" in err
