"""What the command line prints for a user (issue 18, section 5): start-up, --version, help
text, logging with -v / -q, no "None" in a message, one JSON envelope for every command, the
plots of review and poincare. Real subprocesses, the real Leg and Biped FMUs, logs read back.

Oracles: ../shared/CLI.md (exit codes; with --json one object on stdout carrying ``outcome``
and ``exit_code``), the scenario files (scenarios/leg_disturbance.toml: the 0.2 N.m pulse
from 17 s to 18 s, recovery limit 8 s, so the deadline is 26 s; peak_torque limit 13.3 N.m
on controller.tau; the encoder resolutions in [sensors]), the installed package metadata
(``importlib.metadata.version``), and the run's own criteria messages (criteria.py computes
the deadline it judged: the plot must draw the same one). Nothing here is timed: start-up
time is bench/cli_startup.py's.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]
LEG = "scenarios/leg_disturbance.toml"
BIPED = "scenarios/biped_poincare.toml"
HEAVY = ("numpy", "scipy", "control", "sympy", "matplotlib", "fmpy")
OUTCOMES = {"passed", "criteria_failed", "fault", "link_lost", "bad_input", "interrupted"}


def cli(*args: str, timeout: float = 600) -> tuple[int, str, str]:
    r = subprocess.run([*CLI, *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def one_json(out: str) -> dict:
    lines = [x for x in out.splitlines() if x.strip()]
    assert lines, "no JSON on stdout"
    obj = json.loads(out)  # exactly one object (json.loads rejects trailing data)
    assert isinstance(obj, dict)
    return obj


@pytest.fixture(scope="module")
def leg_logs(tmp_path_factory, fmu_path):
    """Two real leg runs to 27 s (the first pulse and its deadline at 26 s inside): the
    nominal leg and one with M1 + 5 %, logged."""
    fmu_path("Leg")
    d = tmp_path_factory.mktemp("out")
    procs = {}
    for name, extra in (("a", []), ("b", ["--set", "plant.M1=19.11"])):
        procs[name] = subprocess.Popen(
            [*CLI, "run", LEG, "--set", "run.stop_time=27", "--json", "--out",
             str(d / f"{name}.mcap"), *extra], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
    reports = {}
    for name, p in procs.items():
        out, err = p.communicate(timeout=600)
        reports[name] = one_json(out)
        assert p.returncode in (0, 1), err
    return d, reports


# ------------------------------------------------------------------ start-up, version, help
def test_help_lists_every_verb_and_imports_no_heavy_module():
    from testbench.cli import LAZY_VERBS

    probe = ("import sys\nfrom testbench.cli import main\n"
             "try:\n    main(['--help'])\nexcept SystemExit as e:\n    code = e.code\n"
             f"print('HEAVY', *[m for m in {HEAVY!r} if m in sys.modules], file=sys.stderr)\n"
             "sys.exit(code)\n")
    r = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    heavy = [x for x in r.stderr.splitlines() if x.startswith("HEAVY")][-1].split()[1:]
    assert heavy == [], f"testbench --help imported {heavy}"
    for verb in ("run", "validate", *LAZY_VERBS):
        assert re.search(rf"^\s+{re.escape(verb)}\s", r.stdout, re.M), (verb, r.stdout)


def test_a_verb_imports_only_its_own_module():
    """`testbench validate --help` builds validate's parser: no synthesis, no plotting."""
    probe = ("import sys\nfrom testbench.cli import main\n"
             "try:\n    main(['validate', '--help'])\nexcept SystemExit as e:\n    code = e.code\n"
             "print('HEAVY', *[m for m in ('scipy', 'control', 'matplotlib', 'sympy') "
             "if m in sys.modules], file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    heavy = [x for x in r.stderr.splitlines() if x.startswith("HEAVY")][-1].split()[1:]
    assert heavy == [] and "--set KEY=VALUE" in r.stdout, (heavy, r.stdout)


def test_version_is_the_installed_package():
    code, out, err = cli("--version")
    assert code == 0, err
    assert out.strip() == f"testbench {importlib_metadata.version('testbench')}"


def test_lazy_verb_summaries_are_the_verbs_own():
    """The summary `testbench --help` shows without importing a verb's module is the help
    text that module gives the verb."""
    import argparse

    from testbench.cli import LAZY_VERBS, build_parser

    sub = next(a for a in build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    own = {a.dest: a.help for a in sub._choices_actions}
    assert {v: own.get(v) for v in LAZY_VERBS} == {v: s for v, (_, _, s) in LAZY_VERBS.items()}


def test_every_flag_has_help_and_every_verb_takes_v_and_q():
    import argparse

    from testbench.cli import _leaf_parsers, build_parser

    missing, no_log_flags = [], []
    for leaf in _leaf_parsers(build_parser()):
        for a in leaf._actions:
            if a.option_strings and not isinstance(a, argparse._HelpAction) and not a.help:
                missing.append(f"{leaf.prog} {'/'.join(a.option_strings)}")
        if not {"-v", "-q"} <= set(leaf._option_string_actions):
            no_log_flags.append(leaf.prog)
    assert missing == [] and no_log_flags == [], (missing, no_log_flags)


@pytest.mark.parametrize("verb", ["run", "validate", "analyze", "synth", "poincare",
                                  "optimize-gait", "biped-plots", "emulate", "hil zero",
                                  "review", "recover", "montecarlo"])
def test_each_verb_help_exits_0(verb, capsys):
    from testbench.cli import main

    with pytest.raises(SystemExit) as e:
        main([*verb.split(), "--help"])
    assert e.value.code == 0
    assert "usage: testbench " + verb in capsys.readouterr().out


# ------------------------------------------------------------------ logging, -v / -q
def test_connection_table_only_with_v(tmp_path, fmu_path):
    fmu_path("Leg")
    args = ["run", LEG, "--set", "run.stop_time=0.01"]
    runs = {"quiet": [*args, "--out", str(tmp_path / "q.mcap")],
            "verbose": [*args, "--out", str(tmp_path / "v.mcap"), "-v"],
            "validate": ["validate", LEG, "-v"]}
    procs = {k: subprocess.Popen([*CLI, *a], cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for k, a in runs.items()}
    err = {}
    for k, p in procs.items():
        err[k] = p.communicate(timeout=600)[1]
        # a 0.01 s run covers none of the recoveries: not evaluated, so criteria_failed (1)
        assert p.returncode == (0 if k == "validate" else 1), err[k]
    table = "controller.theta1  <-  encoder.theta1"  # README's `make run` output
    assert table not in err["quiet"] and "driven by" not in err["quiet"], err["quiet"]
    assert table in err["verbose"] and "unused outputs:" in err["verbose"], err["verbose"]
    assert table in err["validate"], err["validate"]


def test_quiet_silences_warnings_and_keeps_errors(tmp_path, leg_logs):
    d, _ = leg_logs
    broken = tmp_path / "cut.mcap"
    data = (d / "a.mcap").read_bytes()
    broken.write_bytes(data[: len(data) // 2])  # a run killed half-way: no summary, no footer
    code, _, err = cli("review", str(broken))
    assert code == 0 and re.search(r"^warning: the log is truncated", err, re.M), err
    code, _, err = cli("review", str(broken), "-q")
    assert code == 0 and "warning" not in err, err
    code, _, err = cli("review", str(tmp_path / "missing.mcap"), "-q")
    assert code == 2 and "error:" in err, err


# ------------------------------------------------------------------ no "None" in a message
@pytest.mark.parametrize("fault, text", [
    ({"kind": "interrupted", "component": None, "step": 11643, "t": 11.643,
      "message": "interrupted (Ctrl-C or SIGTERM)"},
     "interrupted at step 11643 (t = 11.643 s): interrupted (Ctrl-C or SIGTERM)"),
    ({"kind": "link_lost", "component": "plant", "step": 3, "t": 0.003, "message": "gone"},
     "link_lost in plant at step 3 (t = 0.003 s): gone"),
    ({"kind": "component_fault", "component": "plant", "step": None, "t": None,
      "message": None}, "component_fault in plant"),
    ({"kind": None, "component": None, "step": None, "t": math.nan, "message": ""}, "fault"),
])
def test_fault_text_names_only_what_is_known(fault, text):
    from testbench.cli import fault_text

    assert fault_text(fault) == text


def test_a_run_that_faults_at_step_0_prints_no_none(tmp_path, fmu_path):
    """serial:loop:// echoes our own command back: the link fails at the first exchange."""
    fmu_path("Leg")
    code, out, err = cli("run", LEG, "--plant", "serial:loop://", "--set", "run.stop_time=1",
                         "--out", str(tmp_path / "loop.mcap"), timeout=120)
    assert code in (3, 4), err
    assert "fault:" in err and "None" not in err, err


def test_montecarlo_summary_says_the_leg_fell(tmp_path, fmu_path):
    """A 3 N.m pulse (15 times the scenario's 0.2 N.m, past what the LQR holds) fells the
    leg; the summary says when, and prints no 'None' and no angle of a fallen leg."""
    fmu_path("Leg")
    code, out, err = cli("montecarlo", LEG, "--runs", "1", "--workers", "1", "--params", "M1",
                         "--set", "run.stop_time=19", "--set", "disturbance[0].amplitude=3")
    assert code == 1, err
    assert re.search(r"worst: run 0 \(criteria_failed\): M1 [-+]\d+\.\d %; fell at t = "
                     r"1[78]\.\d\d s", err), err
    assert "None" not in err, err
    degrees = [float(x) for x in re.findall(r"(\d+(?:\.\d+)?)°", err)]
    assert all(x <= 90 for x in degrees), err  # 90°: the fall threshold, FALL_DEG


# ------------------------------------------------------------------ the JSON envelope
def _envelope(code: int, out: str, err: str) -> dict:
    obj = one_json(out)
    assert obj["outcome"] in OUTCOMES and obj["exit_code"] == code, (obj.get("outcome"),
                                                                      obj.get("exit_code"), err)
    return obj


@pytest.fixture(scope="module")
def biped_log(tmp_path_factory, fmu_path):
    fmu_path("Biped")
    d = tmp_path_factory.mktemp("biped")
    code, out, err = cli("run", "scenarios/biped_walk.toml", "--set", "run.stop_time=1.2",
                         "--json", "--out", str(d / "walk.mcap"))
    _envelope(code, out, err)
    return d / "walk.mcap"


def test_json_envelope_of_every_command_that_succeeds(tmp_path, leg_logs, biped_log):
    """Every command with --json: one object, ``outcome`` and ``exit_code`` (the process's
    own), plus its fields. review's ``outcome`` / ``exit_code`` are the reviewed run's (its
    process exits 0 when it has reviewed the log)."""
    d, reports = leg_logs
    cases = {
        "run": (["run", LEG, "--set", "run.stop_time=0.5", "--out", str(tmp_path / "r.mcap")],
                "steps"),
        "validate": (["validate", LEG, BIPED], "scenarios"),
        "poincare": (["poincare", BIPED, "--omega-min", "1.55", "--omega-max", "1.65",
                      "--points", "2"], "fixed_points"),
        "biped-plots": (["biped-plots", str(biped_log), "--out-prefix", str(tmp_path / "w")],
                        "files"),
        "recover": (["recover", str(d / "a.mcap"), str(tmp_path / "fixed.mcap")], "messages"),
        "montecarlo": (["montecarlo", LEG, "--runs", "1", "--workers", "1", "--params", "M1",
                        "--set", "run.stop_time=0.5"], "samples"),
    }
    procs = {k: subprocess.Popen([*CLI, *a, "--json"], cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for k, (a, _) in cases.items()}
    for k, p in procs.items():
        out, err = p.communicate(timeout=900)
        obj = _envelope(p.returncode, out, err)
        assert cases[k][1] in obj, (k, sorted(obj))
    code, out, err = cli("review", str(d / "a.mcap"), "--json")
    rep = one_json(out)
    assert code == 0 and (rep["outcome"], rep["exit_code"]) == (
        reports["a"]["outcome"], reports["a"]["exit_code"]), err


@pytest.mark.parametrize("argv", [
    ["run", "missing.toml"],
    ["validate", "missing.toml"],
    ["analyze", "leg", "--theta1-deg", "abc"],
    ["synth", "leg-mu", "--weights", "missing.toml"],
    ["poincare", "missing.toml"],
    ["optimize-gait", "missing.toml"],
    ["biped-plots", "missing.mcap", "--out-prefix", "/tmp/x"],
    ["hil", "zero", "hil/leg.toml", "--port", "loop://", "--samples", "0"],
    ["review", "missing.mcap"],
    ["recover", "missing.mcap", "fixed.mcap"],
    ["montecarlo", "missing.toml", "--runs", "1"],
], ids=lambda a: " ".join(a[:2]))
def test_json_envelope_on_bad_input(argv):
    code, out, err = cli(*argv, "--json")
    obj = _envelope(code, out, err)
    assert (code, obj["outcome"]) == (2, "bad_input"), err
    assert "Traceback" not in err, err


def test_hil_zero_names_samples():
    code, _, err = cli("hil", "zero", "hil/leg.toml", "--port", "loop://", "--samples", "0")
    assert code == 2 and "--samples: expected a whole number >= 1, got 0" in err, err


# ------------------------------------------------------------------ plots
def _legends_clear_of_their_axes(fig) -> list[str]:
    """Axes whose legend overlaps the axes' own drawing area."""
    fig.canvas.draw()
    bad = []
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None:
            continue
        box, area = leg.get_window_extent(), ax.get_window_extent()
        if box.overlaps(area):
            bad.append(ax.get_ylabel() or ax.get_title())
    return bad


def test_review_plot_draws_band_deadline_and_torque_limit(tmp_path, leg_logs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbench.log import review, review_plot

    d, reports = leg_logs
    log, plant = review.load(d / "a.mcap")
    rep = review.summarize(log, plant)
    run = log.data.metadata["run"]
    marks = review_plot.recovery_marks(rep, plant, run)
    first = marks[0]
    # the deadline criteria.py judged, from the run's own message
    msg = next(c for c in reports["a"]["criteria"] if c["name"] == "recovers_after_0.2Nm_ccw")
    assert msg["passed"]
    assert (first["label"], first["from_s"], first["deadline_s"]) == ("0.2Nm_ccw", 18.0, 26.0)
    assert (first["band_deg"], first["around"]) == (0.1, "equilibrium")
    assert first["centre_deg"] == pytest.approx(rep["equilibrium_deg"], abs=0)
    assert review_plot.torque_limits(run) == [("controller.tau", 13.3)]
    fig = review_plot.figure(plt, rep, plant, log, None, None)
    try:
        v_lines = {round(x, 9) for ax in fig.axes for ln in ax.get_lines()
                   for x in [ln.get_xdata()[0]] if len(set(ln.get_xdata())) == 1}
        h_lines = {round(y, 9) for ax in fig.axes for ln in ax.get_lines()
                   for y in [ln.get_ydata()[0]] if len(set(ln.get_ydata())) == 1}
        assert 26.0 in v_lines and {13.3, -13.3} <= h_lines, (v_lines, h_lines)
        labels = {t for ax in fig.axes for t in ax.get_legend_handles_labels()[1]}
        assert {"recovery band ±0.1° (equilibrium)", "recovery deadline",
                "limit ±13.3 N·m (controller.tau)"} <= labels, labels
        assert _legends_clear_of_their_axes(fig) == []
    finally:
        plt.close(fig)
    code, _, err = cli("review", str(d / "a.mcap"), "--plot", str(tmp_path / "r.png"))
    assert code == 0 and (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", err


def test_against_compares_like_with_like(leg_logs):
    """Sim against HIL: the sim's angles are its encoder's (quantised to the [sensors]
    resolution); two sims compare their true angles (the CLI says which)."""
    from testbench.log import review

    d, _ = leg_logs
    log, plant = review.load(d / "a.mcap")
    _, other = review.load(d / "b.mcap")
    # b stands in for a HIL log: what is tested is which of a's channels is compared
    a, b, angles = review.like_with_like((str(d / "a.mcap"), plant, False),
                                         (str(d / "b.mcap"), other, True))
    assert b is other and angles.startswith("encoder readings")
    run = log.data.metadata["run"]
    for name in ("theta1", "theta2"):
        res = float(run[f"resolved.sensors.{name}_resolution"])
        x = a.outputs[name][np.isfinite(a.outputs[name])]
        assert len(x) > 0.9 * len(plant.t_ns)
        steps = x / res
        assert np.max(np.abs(steps - np.round(steps))) < 1e-6, name  # on the encoder grid
        # the count nearest the true angle of the sample before: the encoder read the plant's
        # output before the plant took its step (Gauss-Seidel order encoder, controller, plant)
        ok = np.isfinite(a.outputs[name][1:])
        err = np.abs(a.outputs[name][1:][ok] - plant.outputs[name][:-1][ok])
        assert np.max(err) <= res / 2 * (1 + 1e-9), name
        assert not np.array_equal(a.outputs[name], plant.outputs[name])
    _, _, angles = review.like_with_like((str(d / "a.mcap"), plant, False),
                                         (str(d / "b.mcap"), other, False))
    assert angles == "true angles (both simulated)"
    code, out, err = cli("review", str(d / "a.mcap"), "--against", str(d / "b.mcap"), "--json")
    assert code == 0 and one_json(out)["against"]["angles"] == angles, err


def test_poincare_plot_marks_falls_and_annotates_the_fixed_point(tmp_path, fmu_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rigs.biped import poincare

    fmu_path("Biped")
    png = tmp_path / "p.png"
    # ω1⁻ = 1.0 falls (paper: λ undefined below ~1.32), 1.4 and 1.8 bracket ω* ≈ 1.6
    code, out, err = cli("poincare", BIPED, "--omega-min", "1.0", "--omega-max", "1.8",
                         "--points", "3", "--plot", str(png), "--json")
    res = _envelope(code, out, err)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [s[2] for s in res["samples"]][0] == "fell"
    (fp,) = res["fixed_points"]
    fig = poincare.figure(plt, res)
    try:
        top = fig.axes[0]
        fell = [ln for ln in top.get_lines() if ln.get_label().startswith("fell")]
        assert len(fell) == 1 and list(fell[0].get_xdata()) == [1.0]
        texts = [t.get_text() for t in top.texts]
        assert any(f"ω* = {fp['omega']:.4f} rad/s" in t and f"λ′ = {fp['slope']:.3f}" in t
                   for t in texts), texts
        assert _legends_clear_of_their_axes(fig) == []
    finally:
        plt.close(fig)
