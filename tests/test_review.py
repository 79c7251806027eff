"""``testbench review``: the summary, the overlay, the plot, biped steps, and bad input.

Oracles: the run's own criteria (testbench.criteria, evaluated by the runner on the in-memory
recorder, not on the log) for recovery times; ``testbench.log.logread.read_log`` (json.loads per
message through mcap.reader: an independent, slow reader) for every number the fast reader
parses, bit for bit; numpy on read_log's arrays for peaks, settle values and differences;
synthetic logs written with the real McapLogger where the answer is known in closed form
(a constant offset; a geometric Poincaré sequence). Real runs: leg_disturbance cut to 25 s
(the first pulse at 17-18 s and its recovery), ~1 s each.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from testbench.log import review, review_read
from testbench.cli import main
from testbench.component import FunctionComponent
from testbench.log.logread import read_log
from testbench.log.mcap_log import McapLogger
from testbench.observer import Event, RunInfo
from testbench.system import System
from tests.hil_compare import relax  # hil/leg.toml's safe stops raised for a loaded machine

ROOT = Path(__file__).resolve().parents[1]
STOP = 25.0


def leg_run(out: Path, sets=()):
    from rigs.leg.assemble import assemble
    from testbench.runner import run
    from testbench.scenario import load_scenario

    sc = load_scenario("scenarios/leg_disturbance.toml", [f"run.stop_time={STOP:g}", *sets])
    asm = assemble(sc)
    return run(asm.algorithm, sc.run.n_steps, asm.info, [McapLogger(out)], asm.externals,
               asm.edges, asm.evaluate)


@pytest.fixture(scope="module")
def sim(fmu_path, tmp_path_factory):
    fmu_path("Leg")
    out = tmp_path_factory.mktemp("review") / "sim.mcap"
    res = leg_run(out)
    assert passed_what_it_covers(res)
    return out, res


def passed_what_it_covers(res) -> bool:
    """25 s of leg_disturbance: the recovery from the 17 s pulse passes; those from the 29 s
    and 35 s pulses are not evaluated (issue 18), so the outcome is criteria_failed."""
    return res.outcome == "criteria_failed" and [
        (c.name, c.evaluated) for c in res.criteria if not c.passed] == [
        ("recovers_after_0.1Nm_ccw", False), ("recovers_after_0.5Nm_cw", False)]


def review_json(capsys, *argv: str) -> tuple[int, dict, str]:
    code = main(["review", *argv, "--json"])
    cap = capsys.readouterr()
    return code, json.loads(cap.out), cap.err


# ------------------------------------------------------------------ the fast reader
def same_as_read_log(path: Path, metadata_from: Path | None = None) -> None:
    fast = review_read.read(path).data
    slow = read_log(path)
    if metadata_from is not None:  # read_log finds metadata through the (absent) index
        ref = read_log(metadata_from)
        slow.metadata, slow.attachments = ref.metadata, ref.attachments
    assert set(fast.channels) == set(slow.channels)
    for name, ch in slow.channels.items():
        got = fast.channels[name]
        assert np.array_equal(got.t_ns, ch.t_ns)
        for part in ("inputs", "outputs"):
            a, b = getattr(got, part), getattr(ch, part)
            assert list(a) == list(b)
            for k in b:  # bit for bit, -0.0 and NaN included
                assert np.array_equal(a[k].view(np.int64), b[k].view(np.int64)) or \
                    np.array_equal(a[k], b[k], equal_nan=True), (name, k)
                assert np.array_equal(np.signbit(a[k]), np.signbit(b[k]))
    assert fast.events == slow.events
    assert fast.metadata == slow.metadata and fast.attachments == slow.attachments
    assert fast.message_count == slow.message_count and fast.complete == slow.complete


def test_fast_reader_matches_read_log_on_a_real_run(sim):
    same_as_read_log(sim[0])


SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308,
           -2.2250738585072014e-308, 3.0, 1e21, 0.1]


def edge_system() -> System:
    """Values that print oddly (null, -0, denormals, integers) and names with digits,
    escapes and a colon, which must not be mistaken for numbers or structure."""
    k = {"n": 0}

    def plant(t, u):
        k["n"] += 1
        v = SPECIAL[k["n"] % len(SPECIAL)]
        return [v, 1.5 * k["n"], -k["n"] * 1e-7]

    odd = 'a1"b:2\\{3}'
    leg = FunctionComponent("plant", ["tau_knee", "d1"], ["theta1", "theta2", odd], plant)
    ctrl = FunctionComponent("controller", ["theta1"], ["tau"], lambda t, u: [-2.0 * float(u[0])])
    return System([ctrl, leg], ["plant.theta1 -> controller.theta1",
                                "controller.tau -> plant.tau_knee"], externals=["plant.d1"])


def write_steps(path: Path, system: System, n: int, dt_ns: int = 1_000_000, finish=True,
                info: RunInfo | None = None, events=(), **logger) -> McapLogger:
    log = McapLogger(path, **logger)
    bus = system.new_bus()
    for c in system.components:
        bus[system.out_idx[c.name]] = c.start(0)
    log.on_start(system, info or RunInfo("synthetic.toml", dt_ns, n * dt_ns), bus)
    for t_ns, e in events:
        if t_ns == 0:
            log.on_event(e)
    for k in range(n):
        for c in system.components:
            bus[system.out_idx[c.name]] = c.step(k * dt_ns, dt_ns, bus[system.in_idx[c.name]])
        for t_ns, e in events:
            if t_ns == (k + 1) * dt_ns:
                log.on_event(e)
        log.on_step(k, (k + 1) * dt_ns, bus)
    if finish:
        log.on_stop({"outcome": "passed", "exit_code": 0})
    return log


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_fast_reader_round_trips_edge_values_and_odd_names(tmp_path, compression):
    path = tmp_path / "edge.mcap"
    write_steps(path, edge_system(), 3000, compression=compression, chunk_size=4096)
    same_as_read_log(path)


def test_chunks_without_message_indexes_take_the_slow_path(sim, tmp_path):
    """Another writer (here mcap's own, indexes off, schemas inside chunks) is read the
    same, record by record."""
    from mcap.reader import make_reader
    from mcap.writer import IndexType

    path = tmp_path / "noindex.mcap"
    with open(sim[0], "rb") as f, open(path, "wb") as out:
        r = make_reader(f)
        w = Writer(out, index_types=IndexType.NONE, chunk_size=20000)
        w.start(library="testbench/other")
        ids = {}
        summary = r.get_summary()
        for sid, s in summary.schemas.items():
            ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        chans = {cid: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id])
                 for cid, c in summary.channels.items()}
        for m in r.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, c, m in r.iter_messages(log_time_order=False):
            if m.log_time >= 3_000_000_000:
                continue
            w.add_message(chans[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    same_as_read_log(path, metadata_from=sim[0])
    assert len(review_read.read(path).data.channels["plant"].t_ns) == 3000  # t < 3 s


# ------------------------------------------------------------------ the summary
def test_review_json_of_a_real_run(sim, capsys):
    path, res = sim
    code, rep, err = review_json(capsys, str(path))
    assert code == 0 and err == ""
    assert rep["scenario"] == "scenarios/leg_disturbance.toml"
    assert rep["scenario_name"] == "leg_disturbance" and rep["plant"].startswith("fmu:")
    # 25 s: two recoveries not evaluated (passed_what_it_covers), so not a plain pass
    assert rep["outcome"] == "criteria_failed" and rep["exit_code"] == 1 and rep["faults"] == []
    assert rep["complete"] and rep["warnings"] == [] and rep["realtime"] is None
    assert rep["duration_s"] == STOP and rep["samples"] == round(STOP * 1000) + 1
    # only the first pulse starts before 25 s
    [d] = rep["disturbances"]
    assert (d["label"], d["start_s"], d["end_s"]) == ("0.2Nm_ccw", 17.0, 18.0)
    assert d["band_deg"] == rep["band_deg"] == 0.1  # the scenario's recovery band
    # oracle 1: the runner's own recovery criterion, on its in-memory recording
    [crit] = [c for c in res.criteria if c.name == "recovers_after_0.2Nm_ccw"]
    assert d["recovery_s"] == pytest.approx(crit.value, abs=1e-9) and d["recovered"]
    # oracle 2: numpy on read_log's arrays
    log = read_log(path)
    t = log.channels["plant"].t_ns
    eq1 = float(log.metadata["run"]["equilibrium.theta1o"])
    eq2 = float(log.metadata["run"]["equilibrium.theta2o"])
    w = (t >= 17_000_000_000)  # the window runs to the end: no later disturbance
    dev2 = np.degrees(log["plant.theta2"][w] - eq2)
    dev1 = np.degrees(log["plant.theta1"][w] - eq1)
    i2 = int(np.argmax(np.abs(dev2)))
    assert d["peak_deviation_deg"]["theta2"]["value"] == pytest.approx(dev2[i2], abs=1e-6)
    assert d["peak_deviation_deg"]["theta2"]["t_s"] == pytest.approx(t[w][i2] * 1e-9)
    assert abs(d["peak_deviation_deg"]["theta1"]["value"]) == pytest.approx(
        np.abs(dev1).max(), abs=1e-6)
    tau = log["plant.tau_knee"][w]
    assert abs(d["peak_torque_nm"]["value"]) == pytest.approx(np.abs(tau).max(), abs=1e-6)
    last = t >= t[-1] - 2_000_000_000
    assert rep["settle"]["deg"]["theta1"] == pytest.approx(
        math.degrees(log["plant.theta1"][last].mean()), abs=1e-4)
    assert rep["settle"]["deg"]["theta2"] == pytest.approx(
        math.degrees(log["plant.theta2"][last].mean()), abs=1e-4)
    # after its recovery the leg stays inside the scenario's ±0.1° band around the model's
    # equilibrium (−3.139°; the paper's leg settled at −3.15°, Fig. 6), so the settle mean
    # does too. Where in the band depends on the quantised limit cycle, and so on the BLAS
    # kernel that rounded the Kalman gain (−3.118° under Prescott, −3.15° under SkylakeX)
    assert rep["settle"]["deg"]["theta2"] == pytest.approx(math.degrees(eq2), abs=d["band_deg"])
    assert [c["name"] for c in rep["criteria"]] == [c.name for c in res.criteria]


def test_review_table_and_band_override(sim, capsys):
    assert main(["review", str(sim[0])]) == 0
    out = capsys.readouterr().out
    for text in ("leg_disturbance", "0.2Nm_ccw", "recovery", "criteria_failed", "settle"):
        assert text in out
    code, rep, _ = review_json(capsys, str(sim[0]), "--band-deg", "2")
    assert rep["band_deg"] == 2.0
    assert rep["disturbances"][0]["recovery_s"] < review_json(
        capsys, str(sim[0]))[1]["disturbances"][0]["recovery_s"]


# ------------------------------------------------------------------ against + plot
def hil_copy(src: Path, dst: Path, offset: float, realtime: dict) -> None:
    """A "HIL" log: the sim's samples, its angles those its encoder read (a HIL plant's
    angles are encoder readings) with θ1 shifted by ``offset`` rad, marked real time. The
    encoder has no reading at t = 0: the copy holds its first one there."""
    log = review_read.read(src).data  # fast; it equals read_log (tested above)
    p, enc = log.channels["plant"], log.channels["encoder"]
    assert np.array_equal(p.t_ns, enc.t_ns)
    names_in, names_out = list(p.inputs), list(p.outputs)
    rows = {"i": np.column_stack([p.inputs[n] for n in names_in]),
            "o": np.column_stack([p.outputs[n] for n in names_out])}
    for a in ("theta1", "theta2"):
        x = enc.outputs[a].copy()
        x[0] = x[1]
        rows["o"][:, names_out.index(a)] = x
    rows["o"][:, names_out.index("theta1")] += offset
    k = {"i": 0}

    def step(t, u):
        k["i"] += 1
        return list(rows["o"][k["i"]])

    plant = FunctionComponent("plant", names_in, names_out, step, y0=list(rows["o"][0]))
    system = System([plant], externals=[f"plant.{n}" for n in names_in])
    run_md = dict(log.metadata["run"], plant="serial:/dev/ttyACM0", realtime="true")
    info = RunInfo("scenarios/leg_disturbance.toml", 1_000_000, 0, run_md, (), True)
    dlog = McapLogger(dst)
    bus = system.new_bus()
    bus[system.out_idx["plant"]] = rows["o"][0]
    bus[system.external_idx] = rows["i"][0]
    dlog.on_start(system, info, bus)
    for e in log.events:
        if e.kind.startswith("disturbance"):
            dlog.on_event(e)
    for j in range(1, len(p.t_ns)):
        bus[system.external_idx] = rows["i"][j]
        bus[system.out_idx["plant"]] = rows["o"][j]
        dlog.on_step(j - 1, int(p.t_ns[j]), bus)
    dlog.on_stop({"outcome": "passed", "exit_code": 0, "realtime": realtime})


def test_against_reports_rms_and_max_difference(sim, tmp_path, capsys):
    hil = tmp_path / "hil.mcap"
    rt = {"lateness_us": {"p50": 12.0, "p99": 80.0, "max": 410.0}, "overruns": 1,
          "lost_steps": 0}
    hil_copy(sim[0], hil, 0.01, rt)
    code, rep, _ = review_json(capsys, str(hil), "--against", str(sim[0]))
    assert code == 0
    ag = rep["against"]["signals"]
    # sim against HIL compares the sim's encoder readings with the HIL encoder's (README)
    assert rep["against"]["angles"].startswith("encoder readings")
    # a constant 0.01 rad offset: RMS = max = 0.573°; θ2 and the torque are identical (the
    # angles from the sim's first encoder reading, at t = 1 ms: it has none at t = 0)
    assert ag["theta1_deg"]["rms"] == pytest.approx(math.degrees(0.01), rel=1e-9)
    assert ag["theta1_deg"]["max"] == pytest.approx(math.degrees(0.01), rel=1e-9)
    assert ag["theta2_deg"] == {"rms": 0.0, "max": 0.0, "t_max_s": 0.001}
    assert ag["tau_knee_nm"] == {"rms": 0.0, "max": 0.0, "t_max_s": 0.0}
    assert rep["against"]["overlap_s"] == [0.0, STOP] and not rep["against"]["interpolated"]
    # the HIL log's real-time statistics come through, its plant is the serial one
    assert rep["realtime"]["lateness_us"] == rt["lateness_us"]
    assert rep["realtime"]["overruns"] == 1 and rep["plant"] == "serial:/dev/ttyACM0"


def test_against_interpolates_a_coarser_run(sim, tmp_path, capsys):
    """A run logged at 2 ms against the 1 ms one: b is interpolated at a's samples."""
    fine = read_log(sim[0]).channels["plant"]
    system = edge_system()
    path = tmp_path / "coarse.mcap"
    n = 100
    write_steps(path, system, n, dt_ns=2_000_000)
    a, b = read_log(path).channels["plant"], fine
    cmp = review.compare(b, a)
    assert cmp["interpolated"] and cmp["overlap_s"] == [0.0, 0.2]
    want = np.degrees(b.outputs["theta2"][:201] - np.interp(b.t_ns[:201], a.t_ns,
                                                             a.outputs["theta2"]))
    assert cmp["signals"]["theta2_deg"]["max"] == pytest.approx(np.abs(want).max())


def test_plot_png_single_and_overlay(sim, tmp_path, capsys):
    from PIL import Image

    png = tmp_path / "one.png"
    code, rep, _ = review_json(capsys, str(sim[0]), "--plot", str(png))
    assert code == 0 and rep["plot"] == str(png)
    hil = tmp_path / "hil.mcap"
    hil_copy(sim[0], hil, 0.01, {})
    png2 = tmp_path / "overlay.png"
    assert main(["review", str(hil), "--against", str(sim[0]), "--plot", str(png2)]) == 0
    for p in (png, png2):
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size[0] > 1000 and im.size[1] > 800


# ------------------------------------------------------------------ biped
def biped_log(path: Path, omega_star: float, rho: float, w0: float, steps: int) -> list[float]:
    """A plant with the biped's documented outputs; ω1⁻ follows ω(k+1) = ω* + ρ(ω(k) − ω*)
    at impacts 0.7 s apart, each located between samples (t_impact not on the grid)."""
    seq = [w0]
    for _ in range(steps - 1):
        seq.append(omega_star + rho * (seq[-1] - omega_star))
    period = 0.7
    state = {"k": 0}

    def plant(t, u):
        state["k"] += 1
        t_s = state["k"] * 1e-3
        n = int((t_s - 0.0003) // period)  # impacts at 0.7 k + 0.0003 s
        n = max(0, min(n, steps))
        last = n * period + 0.0003 if n else 0.0
        w_minus = seq[n - 1] if n else 0.0
        ph = (t_s - last) / period
        th1 = -0.39 + 0.78 * ph
        return [th1, -th1, 0.52, 1.6, -1.6, 0.1 * math.sin(6.28 * ph), float(n), last,
                w_minus]

    outs = ["theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "impacts",
            "t_impact", "omega1_minus"]
    bip = FunctionComponent("plant", ["u1", "u2"], outs, plant, y0=[0.0] * len(outs))
    ctrl = FunctionComponent("controller", ["theta1"], ["u1", "u2"],
                             lambda t, u: [10 * u[0], -5 * u[0]])
    system = System([ctrl, bip], ["plant.theta1 -> controller.theta1",
                                  "controller.u1 -> plant.u1", "controller.u2 -> plant.u2"])
    write_steps(path, system, round(steps * period * 1000) + 200)
    return seq


def test_biped_steps_periods_and_poincare_convergence(tmp_path, capsys):
    """Unverified against a real Biped.fmu log (that FMU has not landed): the output names
    are the ones the biped issue documents, see rigs/biped/review.py."""
    path = tmp_path / "walk.mcap"
    seq = biped_log(path, 1.6, 0.45, 1.9, 12)
    png = tmp_path / "walk.png"
    code, rep, _ = review_json(capsys, str(path), "--plot", str(png))
    assert code == 0 and png.stat().st_size > 10_000
    b = rep["biped"]
    assert b["steps"] == 12
    assert b["omega1_minus"] == pytest.approx(seq, abs=1e-12)
    # impact times from t_impact (off the 1 ms grid), not from the sample times
    assert b["impact_times_s"] == pytest.approx([0.7 * k + 0.0003 for k in range(1, 13)])
    assert all(p == pytest.approx(0.7) for p in b["period_s"]["values"])
    c = b["convergence"]
    assert c["ratio"] == pytest.approx(0.45, abs=1e-6)
    assert c["fixed_point"] == pytest.approx(1.6, abs=1e-9)  # Aitken: exact if geometric
    assert c["converged"]  # 0.3 · 0.45^10 ≈ 1e-4 < 1e-3


def test_biped_diverging_sequence_is_not_converged(tmp_path, capsys):
    path = tmp_path / "fall.mcap"
    biped_log(path, 1.6, -1.3, 1.62, 8)
    c = review_json(capsys, str(path))[1]["biped"]["convergence"]
    assert not c["converged"] and c["ratio"] == pytest.approx(-1.3, abs=1e-6)
    assert "not converging" in c["verdict"]


def test_faults_open_disturbances_and_repeated_labels(tmp_path, capsys):
    """A step that never ends (its window runs to the log's end, no recovery time), two
    pulses sharing a label (made unique), and a fault event with the run's fault result."""
    system = edge_system()
    ev = lambda t, kind, label, **d: (t, Event(t, kind, "scenario", f"{label}: x",  # noqa
                                               {"label": label, "input": "d1", **d}))
    events = [ev(100_000_000, "disturbance_start", "kick", shape="pulse", amplitude=1.0),
              ev(200_000_000, "disturbance_end", "kick", shape="pulse", amplitude=1.0),
              ev(300_000_000, "disturbance_start", "kick", shape="pulse", amplitude=2.0),
              ev(400_000_000, "disturbance_end", "kick", shape="pulse", amplitude=2.0),
              ev(500_000_000, "disturbance_start", "push", shape="step", amplitude=0.5),
              (900_000_000, Event(900_000_000, "fault", "plant", "plant: NaN in theta1",
                                  {"kind": "component_fault", "component": "plant"}))]
    path = tmp_path / "fault.mcap"
    log = write_steps(path, system, 900, events=events, finish=False)
    log.on_stop({"outcome": "fault", "exit_code": 3,
                 "fault": {"kind": "component_fault", "component": "plant", "step": 899,
                           "t": 0.899, "message": "plant: NaN in theta1"}})
    code, rep, _ = review_json(capsys, str(path))
    assert code == 0 and rep["outcome"] == "fault" and rep["exit_code"] == 3
    assert rep["faults"] == [{"t_s": 0.9, "kind": "component_fault", "component": "plant",
                              "message": "plant: NaN in theta1"}]
    labels = [(d["label"], d["start_s"], d["end_s"]) for d in rep["disturbances"]]
    assert labels == [("kick", 0.1, 0.2), ("kick#2", 0.3, 0.4), ("push", 0.5, None)]
    push = rep["disturbances"][2]
    assert push["recovery_s"] is None and not push["recovered"]
    assert push["window_end_s"] == 0.9  # to the end of the log
    assert rep["disturbances"][0]["window_end_s"] == pytest.approx(0.299)  # next start
    assert main(["review", str(path)]) == 0
    assert "component_fault in plant" in capsys.readouterr().out


def test_leg_log_has_no_biped_section(sim, capsys):
    assert "biped" not in review_json(capsys, str(sim[0]))[1]


# ------------------------------------------------------------------ bad input
def foreign_mcap(path: Path) -> None:
    """What another tool writes: a JSON channel that is not a testbench component."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(library="some-other-recorder 2.1")
        sid = w.register_schema("Pose", "jsonschema", json.dumps(
            {"type": "object", "properties": {"x": {"type": "number"}}}).encode())
        cid = w.register_channel("/pose", "json", sid)
        for k in range(50):
            w.add_message(cid, k * 1000, json.dumps({"x": k}).encode(), k * 1000)
        w.finish()


@pytest.fixture
def bad_files(tmp_path):
    files = {"text": tmp_path / "notes.mcap", "empty": tmp_path / "empty.mcap",
             "foreign": tmp_path / "other.mcap", "magic_only": tmp_path / "magic.mcap"}
    files["text"].write_text("time,theta1\n0,1.57\n")
    files["empty"].write_bytes(b"")
    foreign_mcap(files["foreign"])
    files["magic_only"].write_bytes(review_read.MAGIC)
    return files


@pytest.mark.parametrize("kind,message", [
    ("text", "not an MCAP file"), ("empty", "empty file"),
    ("foreign", "not a testbench run log"), ("magic_only", "not a testbench run log"),
    ("missing", "no such file"), ("dir", "is a directory")])
def test_bad_input_exits_2_with_a_clear_message(bad_files, tmp_path, capsys, kind, message):
    path = {"missing": tmp_path / "nope.mcap", "dir": tmp_path}.get(kind) or bad_files[kind]
    assert main(["review", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err and "Traceback" not in err
    assert main(["review", str(path), "--json"]) == 2
    cap = capsys.readouterr()
    assert json.loads(cap.out)["outcome"] == "bad_input"


def test_foreign_log_message_names_the_writer_and_topics(bad_files, capsys):
    assert main(["review", str(bad_files["foreign"])]) == 2
    err = capsys.readouterr().err
    assert "some-other-recorder 2.1" in err and "/pose" in err


def test_bad_input_in_a_subprocess_has_no_traceback(bad_files, sim):
    """Two cases end to end (the others run in-process above: the same code path)."""
    for argv in (["review", str(sim[0]), "--against", str(bad_files["foreign"]), "--plot",
                  "/nonexistent/dir/x.png"],
                 ["recover", str(bad_files["empty"]), str(bad_files["text"].parent / "f.mcap")]):
        p = subprocess.run([sys.executable, "-m", "testbench.cli", *argv], cwd=ROOT,
                           capture_output=True, text=True)
        assert p.returncode == 2, (argv, p.stderr)
        assert p.stderr.startswith("error: ") and "Traceback" not in p.stderr, p.stderr


def test_bad_band_and_plot_directory_are_bad_input(sim, capsys):
    assert main(["review", str(sim[0]), "--band-deg", "-1"]) == 2
    assert "--band-deg: expected a number > 0, got -1" in capsys.readouterr().err
    assert main(["review", str(sim[0]), "--plot", "/nonexistent/dir/x.png"]) == 2
    assert "--plot: the directory /nonexistent/dir does not exist" in capsys.readouterr().err


def test_a_log_cut_inside_its_first_records_is_bad_input(sim, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim[0].read_bytes()[:200])  # the header and part of a schema
    assert main(["review", str(cut)]) == 2
    assert "not a testbench run log" in capsys.readouterr().err


def test_a_real_biped_walk_log(fmu_path, tmp_path, capsys):
    """On the real Biped.fmu and HZD controller: scenarios/biped_walk.toml cut to 6 s
    (7 impacts from ω1⁻ = 1.9 rad/s). Oracles: the FMU's own impact outputs read back by
    read_log (each counter increment is one step, its t_impact and omega1_minus the
    values review must list); the paper's fixed point "approximately 1.6 rad/s" (§V), which
    ``testbench poincare`` puts at 1.6024 with λ′ = 0.555 (measured on this tree)."""
    scenario = ROOT / "scenarios/biped_walk.toml"
    if not scenario.exists():
        pytest.skip("scenarios/biped_walk.toml has not landed")
    fmu_path("Biped")
    from testbench.rig import assemble  # the scenario's rig (the biped's)
    from testbench.runner import run
    from testbench.scenario import load_scenario

    sc = load_scenario(str(scenario.relative_to(ROOT)), ["run.stop_time=6"])
    asm = assemble(sc)
    path = tmp_path / "walk.mcap"
    run(asm.algorithm, sc.run.n_steps, asm.info, [McapLogger(path)], asm.externals,
        asm.edges, asm.evaluate)
    code, rep, _ = review_json(capsys, str(path))
    assert code == 0
    log = read_log(path)
    n = log["plant.impacts"]
    hit = np.flatnonzero(np.diff(n) > 0) + 1
    b = rep["biped"]
    assert b["steps"] == len(hit) == int(n[-1]) >= 6
    assert b["omega1_minus"] == list(log["plant.omega1_minus"][hit])
    assert b["impact_times_s"] == list(log["plant.t_impact"][hit])
    w = np.array(b["omega1_minus"])
    assert np.all(np.diff(w) < 0) and 1.6 < w[-1] < w[0] < 1.9  # falling towards ω*
    c = b["convergence"]
    assert 0.4 < c["ratio"] < 0.7 and abs(c["fixed_point"] - 1.6) < 0.01
    from test_recover import foxglove_problems

    assert foxglove_problems(path, stride=20) == []  # impacts on /events included


def test_a_real_hil_run_over_the_emulator_pty(fmu_path, tmp_path, capsys):
    """``testbench emulate --pty`` serving the Leg FMU, ``testbench run --plant serial:``
    over it for 2 s: review's real-time statistics are the ones the run printed
    (testbench.realtime.RealtimeClock.stats, the oracle), taken from the logged run result,
    with the run's step count; recomputed from the log's /clock channel (what review does for
    a log without a result) they are the same up to the last step, whose figures are
    measured after its log row (so: one sample of 2000)."""
    fmu_path("Leg")
    relaxed = tmp_path / "leg.toml"  # a loaded CI machine must not trip the watchdogs
    relaxed.write_text(relax((ROOT / "hil/leg.toml").read_text()))
    cli = [sys.executable, "-m", "testbench.cli"]
    emu = subprocess.Popen([*cli, "emulate", "--pty", "--scenario", "scenarios/leg_settle.toml"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = emu.stdout.readline()
        assert line.startswith("PORT "), line
        hil = tmp_path / "hil.mcap"
        r = subprocess.run([*cli, "run", "scenarios/leg_settle.toml", "--set", "run.stop_time=2",
                            "--plant", f"serial:{line.split()[1]}", "--hil", str(relaxed),
                            "--out", str(hil), "--json", "--quiet"],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
    finally:
        emu.terminate()
        emu.communicate(timeout=10)
    run_json = json.loads(r.stdout)
    run_rt = run_json["realtime"]
    assert run_rt is not None, r.stderr
    assert run_json["fault"] is None, run_json  # a safe stop would end it before 2000 steps
    code, rep, _ = review_json(capsys, str(hil))
    assert code == 0 and rep["plant"].startswith("serial:")
    rt = rep["realtime"]
    assert rt["source"] == "the run result" and rt["steps"] == run_json["steps"] == 2000
    assert rt["overrun_events"] >= 0
    for key, value in run_rt.items():  # the run's figures, exactly, links included
        assert rt[key] == value, key
    ran = 2000 - run_rt["skipped_steps"]  # a stall of this machine may skip slots
    assert rt["links"]["plant"]["exchanges"] == ran
    from testbench.log.review_hil import CLOCK, clock_stats

    data = review_read.read(hil).data
    clock = next(c for c in data.channels.values() if all(k in c.outputs for k in CLOCK))
    rt = clock_stats(clock, int(float(data.metadata["run"]["dt_ns"])))
    assert rt["steps"] == ran - 1 and rt["source"] == "the /clock channel"
    # slots skipped after the last step that ran have no row (no step follows to log them)
    tail = run_rt["skipped_steps"] - rt["skipped_steps"]
    assert tail >= 0
    assert rt["period_us"] == run_rt["period_us"] == 1000.0
    for key in ("lateness_us", "compute_us"):
        ours, theirs = rt[key], run_rt[key]
        assert ours["max"] <= theirs["max"], key  # one sample fewer: never a larger max
        # the median sits in the dense part: one sample moves it by ~0.1 µs; the 99th
        # percentile (the 20th largest of 2000) may sit in a sparse tail: only bounded
        assert ours["p50"] == pytest.approx(theirs["p50"], rel=0.05, abs=2.0), key
        assert ours["p50"] <= ours["p99"] <= theirs["max"], key
    assert 0 <= run_rt["overruns"] - rt["overruns"] <= 1
    assert 0 <= run_rt["lost_steps"] - tail - rt["lost_steps"] <= 1
    from test_recover import foxglove_problems

    assert foxglove_problems(hil, stride=10) == []  # the HIL log, /clock included


# ------------------------------------------------------------------ runs that never stepped
def _bad_fmu(tmp_path: Path, leg: Path) -> Path:
    import zipfile

    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(leg) as src, zipfile.ZipFile(bad, "w") as dst:
        for n in src.namelist():  # the same FMU, with a binary that is not one
            dst.writestr(n, b"not a shared library" if n.startswith("binaries/")
                         else src.read(n))
    return bad


@pytest.mark.parametrize("case", ["bad_fmu_binary", "no_such_port", "loop_without_board",
                                  "controller_start_raises"])
def test_a_run_that_faults_before_its_first_sample_is_reviewed(fmu_path, tmp_path, case):
    """The log of a run that stopped at step 0 holds no component sample, only /events, the
    run metadata and empty channels: review shows the fault, the outcome and the metadata
    (it used to refuse: 'no component channel')."""
    leg = fmu_path("Leg")
    log = tmp_path / "run.mcap"
    args = {"bad_fmu_binary": ["--plant", f"fmu:{_bad_fmu(tmp_path, leg)}"],
            "no_such_port": ["--plant", "serial:/dev/nonexistent"],
            "loop_without_board": ["--plant", "serial:loop://"],
            "controller_start_raises": ["--set",
                                        'controller.type="tests.failing_controller:make"']}[case]
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "run", "scenarios/leg_settle.toml",
                        "--out", str(log), "--json", "--quiet", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    run = json.loads(r.stdout)
    assert "Traceback" not in r.stderr
    if r.returncode == 2 and not log.exists():
        return  # refused as bad input before the run: no log to review
    assert r.returncode in (3, 4) and run["fault"], r.stderr
    rv = subprocess.run([sys.executable, "-m", "testbench.cli", "review", str(log), "--json"],
                        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert rv.returncode == 0, rv.stderr
    rep = json.loads(rv.stdout)
    assert rep["outcome"] == run["outcome"] and rep["exit_code"] == r.returncode
    assert [f["message"] for f in rep["faults"]] == [run["fault"]["message"]]
    assert rep["scenario"] == "scenarios/leg_settle.toml" and rep["plant_channel"] is None
    assert rep["run_metadata"]["git_revision"] and rep["samples"] == 0
    assert "no component sample" in rv.stderr
    text = subprocess.run([sys.executable, "-m", "testbench.cli", "review", str(log)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert text.returncode == 0 and run["fault"]["message"][:40] in " ".join(text.stdout.split())


# ------------------------------------------------------------------ --signals, --csv, --plot
def test_signals_csv_and_plot_of_a_leg_run(sim, tmp_path, capsys):
    """The CSV read back equals the log as read_log (json.loads per message) reads it, bit
    for bit (%.17g round-trips a float64), with times in seconds to the nanosecond."""
    import csv

    path, _ = sim
    out_csv, png = tmp_path / "s.csv", tmp_path / "s.png"
    code, rep, _ = review_json(capsys, str(path), "--signals",
                               "plant.theta1,controller.tau,plant.tau_knee",
                               "--csv", str(out_csv), "--plot", str(png))
    assert code == 0
    ref = read_log(path)
    with open(out_csv, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", "plant.theta1", "controller.tau", "plant.tau_knee"]
    body = rows[1:]
    t_ns = np.array([int(r[0].replace(".", "")) for r in body])
    assert np.array_equal(t_ns, ref.channels["plant"].t_ns)  # same rate: one time base
    for j, sig in enumerate(["plant.theta1", "controller.tau", "plant.tau_knee"], start=1):
        got = np.array([float(r[j]) for r in body])
        assert np.array_equal(got, ref[sig], equal_nan=True), sig
        st = rep["signals"][sig]
        assert st["samples"] == len(got) and st["max"] == float(np.nanmax(ref[sig]))
        assert st["final"] == float(ref[sig][-1])
    assert rep["csv"] == {"path": str(out_csv), "rows": len(body)}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # no unit in this log's schemas: each signal gets its own panel
    assert [p["signals"] for p in rep["plot"]["panels"]] == [[s] for s in rep["signals"]]


def _general_log(path: Path) -> None:
    """A log of a system with no leg: a component 'vdp' (x0, x1 with units), 'gain' (y
    without one) at half the rate, written with mcap's own Writer."""
    def schema(ins: dict, outs: dict) -> bytes:
        def part(d):
            return {"type": "object", "properties": {
                k: {"type": ["number", "null"], **({"unit": u} if u else {})}
                for k, u in d.items()}}
        return json.dumps({"type": "object", "properties": {
            "inputs": part(ins), "outputs": part(outs)}}).encode()

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(library="testbench/0.1.0")
        a = w.register_channel("/vdp", "json", w.register_schema(
            "vdp", "jsonschema", schema({}, {"x0": "m", "x1": "m/s"})))
        b = w.register_channel("/gain", "json", w.register_schema(
            "gain", "jsonschema", schema({"u": "m"}, {"y": None})))
        for k in range(200):
            t = k * 10_000_000
            w.add_message(a, t, json.dumps({"inputs": {}, "outputs": {
                "x0": math.sin(k / 10), "x1": None if k == 7 else math.cos(k / 10)}}).encode(), t)
            if k % 2 == 0:
                w.add_message(b, t, json.dumps({"inputs": {"u": k * 0.5},
                                                "outputs": {"y": -k}}).encode(), t)
        w.finish()


def test_signals_on_a_log_of_any_system_with_units(tmp_path, capsys):
    import csv

    log, out_csv, png = tmp_path / "g.mcap", tmp_path / "g.csv", tmp_path / "g.png"
    _general_log(log)
    code, rep, err = review_json(capsys, str(log), "--signals", "vdp.x0,vdp.x1,gain.y,gain.u",
                                 "--csv", str(out_csv), "--plot", str(png))
    assert code == 0, err
    assert {k: v["unit"] for k, v in rep["signals"].items()} == {
        "vdp.x0": "m", "vdp.x1": "m/s", "gain.y": None, "gain.u": "m"}
    assert rep["signals"]["vdp.x1"]["non_finite"] == 1 and rep["signals"]["gain.y"]["samples"] == 100
    panels = {p["unit"]: p["signals"] for p in rep["plot"]["panels"]}
    assert panels["m"] == ["vdp.x0", "gain.u"] and panels["m/s"] == ["vdp.x1"]
    assert [None, ["gain.y"]] in [[p["unit"], p["signals"]] for p in rep["plot"]["panels"]]
    with open(out_csv, newline="") as f:
        rows = list(csv.reader(f))[1:]
    assert len(rows) == 200  # the union of both channels' times
    assert rows[7][2] == "nan" and rows[1][3] == "" and rows[2][3] == "-2"
    assert float(rows[5][1]) == math.sin(0.5) and rows[5][0] == "0.050000000"


@pytest.mark.parametrize("argv,message", [
    (["--signals", "plant.nope,x.y"], "plant has no variable 'nope'"),
    (["--signals", "theta1"], "expected COMPONENT.VARIABLE"),
    (["--csv", "out.csv"], "--csv: name the signals"),
    (["--signals", "plant.theta1", "--csv", "/proc/x.csv"], "--csv: cannot write")])
def test_bad_signals_and_targets_are_bad_input(sim, capsys, argv, message):
    code, rep, err = review_json(capsys, str(sim[0]), *argv)
    assert code == 2 and rep["exit_code"] == 2 and message in err
    if "x.y" in argv[1]:
        assert "no component 'x'" in err and "components: controller, encoder, plant" in err
