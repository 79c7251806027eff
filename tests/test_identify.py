"""`testbench identify leg` on real logs: a 60 s run of scenarios/leg_identify.toml through the
real master and Leg.fmu, read back from its MCAP file, identified through the CLI in a
subprocess; bad logs exit 2 and write nothing.

Oracles: the truth is the nominal leg (plant_models/leg/derive.py PARAMS, the scenario has no
[plant] table), its combinations evaluated at the log's θ2* (rigs.leg.identify.combos). The
tolerance is issue 15 §3's: within 1 % of the truth or 3 of the fit's own standard errors,
whichever is wider. Spread over 20 perturbed legs: bench/identify_legs.py.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from fmu_refs import REFERENCE

ROOT = Path(__file__).resolve().parents[1]
TB = [sys.executable, "-m", "testbench.cli"]
SCENARIO = "scenarios/leg_identify.toml"
DAHLQUIST = REFERENCE / "fmi2" / "Dahlquist.fmu"


def _tb(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*TB, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


def _run(out: Path, *sets: str) -> Path:
    args = ["run", SCENARIO, "--out", str(out), "-q"]
    for s in sets:
        args += ["--set", s]
    r = _tb(*args)
    assert r.returncode in (0, 1), r.stderr  # a log is written either way
    return out


@pytest.fixture(scope="module")
def nominal_log(tmp_path_factory) -> Path:
    if not (ROOT / "build" / "fmus" / "Leg.fmu").is_file():
        pytest.skip("build/fmus/Leg.fmu missing: run `make fmus`")
    return _run(tmp_path_factory.mktemp("identify") / "nominal.mcap")


def test_identifies_the_nominal_leg_and_writes_a_plant_table(nominal_log, tmp_path):
    from plant_models.leg import derive
    from rigs.leg.identify import MAX_REL_STD, combos
    from rigs.leg.analyze import plant_sets
    from testbench.scenario import load_scenario

    out = tmp_path / "plant.toml"
    r = _tb("identify", "leg", str(nominal_log), "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert (rep["outcome"], rep["exit_code"]) == ("passed", 0)
    truth = combos({}, rep["theta2_ref_rad"])
    for k, c in rep["combinations"].items():
        tol = max(0.01 * abs(truth[k]), 3 * c["std"])
        assert abs(c["value"] - truth[k]) <= tol, (k, c, truth[k])
        assert c["relative_std"] < MAX_REL_STD
    # the plant is the model itself: what is left is quantisation (measured 0.18 % of the knee
    # torque's variation); a wrong regressor (a missing term, a sign) leaves more than 10 %
    assert rep["residual_relative"] < 0.01
    # M2·L1·Lc2 cannot be told apart here: fitted freely it is known worse than 10x the
    # limit an identifiable combination must meet
    assert rep["unidentifiable"]["M2*L1*Lc2"]["relative_std_if_fitted"] > 10 * MAX_REL_STD
    # --out: a [plant] table that reproduces the combinations (an algebraic identity, so
    # to rounding), that analyze/synth's --set parser and a scenario accept
    plant = tomllib.loads(out.read_text())["plant"]
    assert sorted(plant) == sorted(rep["plant"]) and set(plant) <= set(derive.PARAMS)
    back = combos(plant, rep["theta2_ref_rad"])
    for k, c in rep["combinations"].items():
        assert math.isclose(back[k], c["value"], rel_tol=1e-9), k
    assert plant_sets(rep["sets"]) == plant
    for k in ("L1", "M1", "M2"):
        assert plant[k] == derive.PARAMS[k]  # held at nominal, as the output says
    sc_file = tmp_path / "identified.toml"
    sc_file.write_text((ROOT / SCENARIO).read_text().replace(
        'plant = "fmu:build/fmus/Leg.fmu"', f'plant = "fmu:{ROOT}/build/fmus/Leg.fmu"')
        + "\n" + out.read_text())
    assert load_scenario(str(sc_file)).plant_params == pytest.approx(plant)


def _negated_torque(src: Path, dst: Path) -> Path:
    """A copy of a real log with the knee torque's sign flipped (a wiring error in the log)."""
    def flip(topic, t_ns, obj):
        for part, key in (("outputs", "tau"), ("inputs", "tau_knee")):
            if obj.get(part, {}).get(key) is not None:
                obj[part][key] = -obj[part][key]
        return obj
    return _rewrite(src, dst, flip)


def _rewrite(src: Path, dst: Path, edit, decode: bool = True) -> Path:
    """A copy of a real log with each /controller, /plant, /encoder message passed through
    ``edit(topic, log_time, obj)`` (None drops it); ``decode=False``: ``edit`` only decides
    by topic and time (``obj`` is None), a kept message keeps its bytes (no JSON round trip:
    180 000 messages of a 60 s log)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start()
        summary = reader.get_summary()
        schemas = {sid: w.register_schema(s.name, s.encoding, s.data)
                   for sid, s in summary.schemas.items()}
        chans = {cid: w.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0))
                 for cid, c in summary.channels.items()}
        for _, ch, m in reader.iter_messages(log_time_order=False):
            data = m.data
            if ch.topic in ("/controller", "/plant", "/encoder"):
                obj = edit(ch.topic, m.log_time, json.loads(data) if decode else None)
                if obj is None:
                    continue
                data = json.dumps(obj).encode() if decode else data
            w.add_message(chans[m.channel_id], m.log_time, data, m.publish_time)
        w.finish()
    return dst


@pytest.fixture(scope="module")
def bad_logs(nominal_log, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    logs = {"short": _run(d / "short.mcap", "run.stop_time=3"),
            "weak": _run(d / "weak.mcap", "controller.amplitude=0", "run.stop_time=15"),
            "negative": _negated_torque(nominal_log, d / "negative.mcap")}
    if DAHLQUIST.is_file():
        r = _tb("run", str(DAHLQUIST), "--out", str(d / "dahlquist.mcap"), "-q")
        assert r.returncode == 0, r.stderr
        logs["channels"] = d / "dahlquist.mcap"
    return logs


@pytest.mark.parametrize("case, words", [
    ("channels", ["/encoder or /plant outputs theta1, theta2", "/controller outputs tau"]),
    ("short", ["log_time", "too short"]),
    ("weak", ["excitation", "too weakly excited", "cannot tell apart"]),
    ("negative", ["estimate m2lc2", "not a physical leg"]),
])
def test_bad_logs_exit_2_name_the_problem_and_write_nothing(bad_logs, tmp_path, case, words):
    if case not in bad_logs:
        pytest.skip(f"{DAHLQUIST} missing (Modelica Reference FMUs)")
    log = bad_logs[case]
    out = tmp_path / "plant.toml"
    r = _tb("identify", "leg", str(log), "--json", "--out", str(out))
    assert r.returncode == 2, (r.stdout, r.stderr)
    rep = json.loads(r.stdout)
    assert rep["outcome"] == "bad_input" and str(log) in rep["message"]
    for w in words:
        assert w in rep["message"], (w, rep["message"])
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_a_log_with_skipped_periods_is_put_back_on_the_grid(nominal_log, tmp_path):
    """A HIL run that skipped periods has holes (no row on any channel for those steps). Here
    every 40th step from t = 5 s is dropped from a real log (1 450 steps, 2.5 %, holes of one
    step): identify fills them (angles interpolated, torque held) and still meets the issue's
    tolerance; a hole longer than MAX_GAP_S is refused."""
    from rigs.leg.identify import combos
    from rigs.leg.identify_log import MAX_GAP_S

    def holes(every: int, width: int):
        def edit(topic, t_ns, obj):
            k = t_ns // 1_000_000
            return None if k >= 5000 and k % every < width else True
        return edit

    gappy = _rewrite(nominal_log, tmp_path / "gappy.mcap", holes(40, 1), decode=False)
    r = _tb("identify", "leg", str(gappy), "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    truth = combos({}, rep["theta2_ref_rad"])
    for k, c in rep["combinations"].items():
        assert abs(c["value"] - truth[k]) <= max(0.01 * abs(truth[k]), 3 * c["std"]), k
    long_hole = int(MAX_GAP_S * 1000) + 2  # steps of 1 ms
    torn = _rewrite(nominal_log, tmp_path / "torn.mcap", holes(20000, long_hole), decode=False)
    r = _tb("identify", "leg", str(torn), "--json")
    assert r.returncode == 2 and "log_time" in json.loads(r.stdout)["message"]
