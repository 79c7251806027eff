"""testbench montecarlo: the parameters reach the FMU, the controller is told the nominal ones,
the draws are set by the seed, bad input exits 2.

Oracles: ``plant_models.leg.derive`` (the sympy model the FMU is generated from): its
equilibrium puts the centre of mass over the pivot, so ``com_x`` reported by the FMU at the
start is 0 (to 1e-9 m, float rounding) only if the FMU runs the parameters the equilibrium was
computed from; with the nominal parameters at the same state derive.com_x is 1e-5 m or more for
these draws (checked per sample). Runs are 1 s long (no pulse reaches them), a few tenths of
a second each. The --scheduler path runs on a real dask LocalCluster (worker processes); its
oracle is the process pool's report for the same seed.
"""

from __future__ import annotations

import json
import math

import pytest
from mcap.reader import make_reader

from plant_models.leg import derive
from testbench import cli
from rigs.leg.assemble import assemble
from testbench.errors import InputError
from testbench.montecarlo import plan, run_one
from testbench.sweep import check_workers, run_all
from testbench.scenario import load_scenario

LQR = "scenarios/leg_disturbance.toml"
SHORT = ["run.stop_time=1"]
# 1 s of leg_disturbance: its three recoveries (pulses from 17 s on) are not evaluated, so no
# run is a plain pass (issue 18); every criterion that is evaluated passes
RECOVERIES = ("recovers_after_0.2Nm_ccw", "recovers_after_0.1Nm_ccw", "recovers_after_0.5Nm_cw")


def only_unevaluated_fail(sample: dict) -> bool:
    return sample["outcome"] == "criteria_failed" and bool(sample["criteria"]) and all(
        c["passed"] or (not c["evaluated"] and c["name"] in RECOVERIES)
        for c in sample["criteria"])


@pytest.fixture(scope="module")
def leg(fmu_path):
    return fmu_path("Leg")


def _component(asm, name):
    return next(c for c in asm.system.components if c.name == name)


def test_the_controller_is_designed_on_nominal_while_the_plant_is_perturbed(leg):
    m1 = derive.PARAMS["M1"] * 1.05
    sc = load_scenario(LQR, [*SHORT, f"plant.M1={m1}"])
    nominal_th2, nominal_teq = derive.equilibrium(math.pi / 2, {})
    th2, teq = derive.equilibrium(math.pi / 2, {"M1": m1})
    assert abs(teq - nominal_teq) > 0.05  # the perturbation is visible in the oracle
    told = assemble(sc, design_params={})
    assert _component(told, "controller").design.teq == pytest.approx(nominal_teq, rel=1e-12)
    assert _component(told, "controller").design.theta_o[1] == pytest.approx(nominal_th2)
    # the plant: perturbed FMU parameter, started at its own equilibrium, judged against it
    plant = _component(told, "plant")
    assert plant.parameters["M1"] == m1
    assert plant.parameters["theta2_0"] == pytest.approx(th2, abs=1e-12)
    assert told.data["teq"] == pytest.approx(teq) and told.equilibrium["plant.theta2"] == pytest.approx(th2)
    assert json.loads(told.info.metadata["controller.design_params"]) == {}
    # without design_params the LQR designs on the scenario's (here: perturbed) parameters
    knows = assemble(sc)
    assert _component(knows, "controller").design.teq == pytest.approx(teq, rel=1e-12)


def test_parameters_reach_the_fmu_and_the_seed_fixes_the_draws(leg):
    p = plan(LQR, runs=4, spread=0.05, params=["M1", "M2", "Lc1x", "Lc2"], seed=7, sets=SHORT)
    assert p.jobs[0].design == p.nominal and p.nominal["M1"] == derive.PARAMS["M1"]
    parallel = run_all(run_one, p.jobs, workers=2)
    for job, s in zip(p.jobs, parallel):
        assert s["params"] == job.params
        for k, v in job.params.items():
            assert f"plant.{k}={v!r}" in job.sets
            assert abs(v / p.nominal[k] - 1) <= 0.05 and v != p.nominal[k]
        th2, _ = derive.equilibrium(math.pi / 2, job.params)
        x0 = (math.pi / 2, th2, 0.0, 0.0)
        assert abs(derive.com_x(x0, job.params)) < 1e-12  # the oracle's own equilibrium
        ignored = abs(derive.com_x(x0, {}))  # what an FMU on nominal parameters would report
        assert ignored > 1e-5
        assert abs(s["first"]["plant.com_x"]) < 1e-9 < ignored
        assert s["first"]["plant.theta2"] == pytest.approx(th2, abs=1e-12)
    # the draws and the runs are the seed's: same seed, in one process, gives the same numbers
    again = plan(LQR, runs=4, spread=0.05, params=["M1", "M2", "Lc1x", "Lc2"], seed=7, sets=SHORT)
    assert [j.params for j in again.jobs] == [j.params for j in p.jobs]
    serial = run_all(run_one, again.jobs[:2], workers=1)
    strip = lambda s: {k: v for k, v in s.items() if k != "wall_s"}  # noqa: E731
    assert [strip(s) for s in serial] == [strip(s) for s in parallel[:2]]
    # and a perturbed plant really runs differently: the trajectories differ between samples
    assert len({s["max_dev_deg"]["plant.theta2"] for s in parallel}) == 4
    other = plan(LQR, runs=4, spread=0.05, params=["M1", "M2", "Lc1x", "Lc2"], seed=8, sets=SHORT)
    assert [j.params for j in other.jobs] != [j.params for j in p.jobs]


def test_cli_json_report_and_exit_codes(leg, capsys, tmp_path):
    code = cli.main(["montecarlo", LQR, "--runs", "2", "--workers", "1", "--params", "M1",
                     "--set", SHORT[0], "--json", "--quiet", "--out-dir", str(tmp_path)])
    rep = json.loads(capsys.readouterr().out)
    # --out-dir keeps one log per run, whose metadata says what the plant and controller got
    logs = sorted(tmp_path.glob("leg_disturbance_*.mcap"))
    assert [s["log"] for s in rep["samples"]] == [str(p) for p in logs] and len(logs) == 2
    with open(logs[1], "rb") as f:
        md = {m.name: m.metadata for m in make_reader(f).iter_metadata()}["run"]
    assert json.loads(md["resolved.plant.M1"]) == rep["samples"][1]["params"]["M1"]
    assert json.loads(md["controller.design_params"])["M1"] == derive.PARAMS["M1"]
    assert code == 1 and rep["passed"] == 0 and rep["failed"] == 2 and rep["faults"] == 0
    assert rep["failures_by_criterion"] == {n: 2 for n in RECOVERIES}
    assert all(only_unevaluated_fail(s) for s in rep["samples"])
    assert {"scenario", "runs", "passed", "failed", "faults", "spread", "params", "seed",
            "samples", "worst"} <= set(rep)
    assert rep["params"] == ["M1"] and rep["spread"] == 0.05 and rep["seed"] == 0
    assert [set(s["params"]) for s in rep["samples"]] == [{"M1"}, {"M1"}]
    assert rep["worst"]["index"] in (0, 1)
    # the linear loop's diagnosis (controllers/linear_loop.py): the LQR told the nominal leg
    # stays stable for M1 within ±5 % (tests/test_linear_loop.py checks the rate itself)
    assert rep["linear_unstable"] == 0 == rep["linear_unstable_fell"]
    assert all(-2.5 < s["linear_growth_rad_s"] < 0 for s in rep["samples"])
    # a criterion that every run fails: exit 1, counted per criterion
    code = cli.main(["montecarlo", LQR, "--runs", "2", "--workers", "1", "--params", "M1",
                     "--set", SHORT[0], "--set", "criteria[1].limit_nm=0.001", "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert code == 1 and rep["passed"] == 0
    assert rep["failures_by_criterion"] == {"peak_torque": 2, **{n: 2 for n in RECOVERIES}}


@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs: expected a whole number >= 1, got 0"),
    (["--spread", "1"], "--spread: expected a fraction in (0, 1)"),
    (["--spread", "0"], "--spread: expected a fraction in (0, 1)"),
    (["--params", "M1,M3"], "--params: M3: expected a Real parameter of Leg.fmu"),
    (["--params", "theta1_0"], "--params: theta1_0: expected a Real parameter"),
    (["--workers", "0"], "--workers: expected a whole number >= 1, got 0"),
    (["--set", "plant.M9=1"], "--set: plant.M9: expected a parameter of Leg.fmu"),
])
def test_bad_input_exits_2_naming_the_field(leg, capsys, argv, message):
    code = cli.main(["montecarlo", LQR, *argv, "--json"])
    captured = capsys.readouterr()
    assert code == 2
    assert message in captured.err
    assert json.loads(captured.out)["outcome"] == "bad_input"


def test_a_dask_cluster_runs_the_same_samples_as_the_process_pool(leg, capsys, tmp_path,
                                                                   monkeypatch):
    """--scheduler on a real LocalCluster (worker processes) gives the process pool's report:
    the same draws, outcomes, criteria values and deviations, to the last bit (the same FMU
    and arithmetic; wall_s aside). The workers start in another directory, so the relative
    scenario and FMU paths must have been resolved on the client."""
    import logging

    from dask.distributed import Client, LocalCluster

    argv = ["montecarlo", LQR, "--runs", "3", "--params", "M1,M2,Lc2", "--seed", "5",
            "--set", SHORT[0], "--json", "--quiet"]
    monkeypatch.chdir(tmp_path)  # the workers' working directory: no scenarios/ nor build/
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    monkeypatch.undo()
    try:
        code_dask = cli.main([*argv, "--scheduler", cluster.scheduler_address])
        out_dask = capsys.readouterr()
        # workers that cannot import the task's module: one clear error, not one per run
        with Client(cluster.scheduler_address) as client, pytest.raises(
                InputError, match=r"--scheduler: expected workers that import no_such_mod.*"
                r"2 that cannot, e\.g\. tcp://.*ModuleNotFoundError"):
            check_workers(client, cluster.scheduler_address, "no_such_mod")
    finally:
        cluster.close()
    code_pool = cli.main([*argv, "--workers", "2"])
    pool = json.loads(capsys.readouterr().out)
    dask_rep = json.loads(out_dask.out)
    assert code_dask == code_pool == 1, out_dask.err  # 1 s: the recoveries not evaluated
    strip = lambda s: {k: v for k, v in s.items() if k != "wall_s"}  # noqa: E731
    assert [strip(s) for s in dask_rep["samples"]] == [strip(s) for s in pool["samples"]]
    assert strip(dask_rep) == {**strip(pool), "samples": dask_rep["samples"],
                               "worst": dask_rep["worst"]}
    assert strip(dask_rep["worst"]) == strip(pool["worst"])
    # the runs really were the draws, and really ran: each its own trajectory
    drawn = plan(LQR, runs=3, spread=0.05, params=["M1", "M2", "Lc2"], seed=5, sets=SHORT)
    assert [s["params"] for s in dask_rep["samples"]] == [j.params for j in drawn.jobs]
    assert all(only_unevaluated_fail(s) for s in dask_rep["samples"])
    assert len({s["max_dev_deg"]["plant.theta2"] for s in dask_rep["samples"]}) == 3


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "nonsense://x"])
def test_an_unreachable_scheduler_is_bad_input(leg, capsys, monkeypatch, address):
    """Nothing ran and the address is the user's to fix: exit 2 (CLI.md), not 4 (a plant
    link lost during a run); after the connect timeout, shortened here."""
    monkeypatch.setattr("testbench.sweep.CONNECT_TIMEOUT_S", 0.5)
    code = cli.main(["montecarlo", LQR, "--runs", "2", "--params", "M1", "--set", SHORT[0],
                     "--scheduler", address, "--json"])
    captured = capsys.readouterr()
    assert code == 2
    assert "--scheduler: expected a reachable dask scheduler address" in captured.err
    assert address in captured.err
    assert json.loads(captured.out)["outcome"] == "bad_input"
