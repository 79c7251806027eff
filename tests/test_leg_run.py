"""The leg scenarios end to end on the real Leg FMU with the LQR baseline, and the log they
leave, checked the way Foxglove reads it.

Oracles: the scenario criteria themselves (paper §5 / Fig. 6: back within 0.1° within 8 s,
"about 7 s" in the paper; torque within W1's 13.3 N·m). Full 50 s runs take ~1.5 s here.
"""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from rigs.leg.assemble import assemble
from testbench.log.mcap_log import McapLogger
from testbench.runner import run
from testbench.scenario import load_scenario


def run_scenario(path, out=None, sets=()):
    sc = load_scenario(path, list(sets))
    asm = assemble(sc)
    obs = [McapLogger(out)] if out else []
    return sc, asm, run(asm.algorithm, sc.run.n_steps, asm.info, obs, asm.externals,
                        asm.edges, asm.evaluate)


@pytest.mark.parametrize("name", ["leg_settle", "leg_disturbance", "leg_disturbance_link2"])
def test_scenario_passes_with_lqr(fmu_path, name):
    fmu_path("Leg")
    sc, asm, res = run_scenario(f"scenarios/{name}.toml")
    assert res.outcome == "passed", [(c.name, c.message) for c in res.criteria if not c.passed]
    assert res.steps == sc.run.n_steps
    # the torque limit holds at every step, not just at the peak the criterion reports
    assert np.abs(res.recorder["controller.tau"]).max() <= 13.3 + 1e-12


def test_recovery_times_are_within_the_papers_seven_seconds(fmu_path):
    fmu_path("Leg")
    _, _, res = run_scenario("scenarios/leg_disturbance.toml")
    rec = {c.name: c.value for c in res.criteria if c.name.startswith("recovers")}
    assert set(rec) == {"recovers_after_0.2Nm_ccw", "recovers_after_0.1Nm_ccw",
                        "recovers_after_0.5Nm_cw"}
    assert all(0 < v < 7.0 for v in rec.values()), rec  # paper: "about 7 s"


def test_real_log_is_foxglove_readable(fmu_path, tmp_path):
    fmu_path("Leg")
    out = tmp_path / "run.mcap"
    sc, asm, res = run_scenario("scenarios/leg_disturbance.toml", out, ["run.stop_time=2"])
    assert res.outcome in ("passed", "criteria_failed")
    counts: dict[str, int] = {}
    last_time: dict[str, int] = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for sid, schema in summary.schemas.items():
            assert schema.encoding == "jsonschema"
            jsonschema.Draft7Validator.check_schema(json.loads(schema.data))
        validators = {cid: jsonschema.Draft7Validator(json.loads(summary.schemas[ch.schema_id].data))
                      for cid, ch in summary.channels.items()}
        for ch in summary.channels.values():
            assert ch.message_encoding == "json"
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            validators[channel.id].validate(json.loads(message.data))
            prev = last_time.get(channel.topic, -1)
            # strictly increasing per component channel; events may share an instant
            assert message.log_time > prev or (channel.topic == "/events" and message.log_time >= prev)
            last_time[channel.topic] = message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    for comp in ("encoder", "controller", "plant"):
        assert counts[f"/{comp}"] == sc.run.n_steps + 1  # t0 and one per step
    assert last_time["/plant"] == sc.run.n_steps * sc.run.dt_ns
    run_md = meta["run"]
    for key in ("scenario", "git_revision", "plant.fmu_guid", "step_ns", "version.fmpy"):
        assert run_md.get(key), key
    assert run_md["step_ns"] == "1000000"
    assert "leg_disturbance.toml" in attachments
    assert "result" in meta
