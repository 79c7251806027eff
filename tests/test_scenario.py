"""Scenario loading, validation (every problem, with file/field/expected/found) and --set."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from testbench.errors import InputError
from testbench.scenario import load_scenario, parse_value

REPO = Path(__file__).resolve().parents[1]
LEG_FMU = REPO / "build" / "fmus" / "Leg.fmu"
needs_fmu = pytest.mark.skipif(not LEG_FMU.is_file(),
                               reason="build/fmus/Leg.fmu not built yet (run `make`)")

BASE = """
[run]
name = "t"
rig = "leg"
plant = "serial:loop://"
step = 0.001
stop_time = 50.0

[controller]
type = "lqr"

[[disturbance]]
input = "d1"
shape = "pulse"
start = 17.0
duration = 1.0
amplitude = 0.2
label = "first"

[[disturbance]]
input = "d1"
shape = "pulse"
start = 29.0
duration = 0.5
amplitude = 0.1

[[criteria]]
kind = "recovery"
signals = ["plant.theta1", "plant.theta2"]
band_deg = 0.1
limit_s = 8.0
or_next_disturbance = true
"""


def write(tmp_path: Path, text: str, name: str = "x.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def edit(base: str, old: str, new: str) -> str:
    assert old in base, old
    return base.replace(old, new, 1)


def problems(path: Path, **kw) -> list[str]:
    with pytest.raises(InputError) as info:
        load_scenario(path, **kw)
    return [str(p) for p in info.value.problems]


def bad(tmp_path: Path, text: str, message: str, **kw) -> InputError:
    """Load must fail with exactly one problem whose text is ``message`` (path prefix added)."""
    path = write(tmp_path, text)
    with pytest.raises(InputError, match=re.escape(f"{path}: {message}")) as info:
        load_scenario(path, **kw)
    assert len(info.value.problems) == 1, info.value.problems
    return info.value


# ------------------------------------------------------------------ good files
def test_minimal_file_loads_with_documented_defaults(tmp_path):
    path = write(tmp_path, BASE)
    s = load_scenario(path)
    assert s.run.dt_ns == 1_000_000 and s.run.n_steps == 50_000 and s.run.stop_ns == 50 * 10**9
    assert s.run.algorithm == "gauss-seidel" and s.run.theta1o_deg == 90.0
    assert (s.run.plant_kind, s.run.plant_target, s.run.plant_path) == ("serial", "loop://", None)
    assert s.initial.theta1_deg == s.initial.omega2 == 0.0
    assert (s.controller.type, s.controller.rate_hz, s.controller.divider) == ("lqr", 1000.0, 1)
    assert s.controller.params == {}
    assert s.sensors.theta1_resolution == 0.0 and s.sensors.seed == 0
    assert [d.label for d in s.disturbances] == ["first", "pulse@29.0s"]
    assert [c.name for c in s.criteria] == ["recovers_after_first", "recovers_after_pulse@29.0s"]
    assert s.source == path.read_bytes()
    assert s.resolved["run.stop_time"] == 50.0
    assert s.resolved["disturbance[1].label"] == "pulse@29.0s"
    assert "disturbance[0].frequency_hz" not in s.resolved  # only the pulse's own keys
    assert s.metadata()["criteria[0].signals"] == '["plant.theta1", "plant.theta2"]'
    assert s.schedule().inputs == ("d1", "d2")


def test_controller_params_pass_through_and_rate_divides(tmp_path):
    text = edit(BASE, 'type = "lqr"', 'type = "mypkg.ctl:make"\nrate_hz = 250.0\n'
                'q = [1.0, 2, 3]\nK = [[1.0, 2.0], [3.0, 4.0]]\nobserver = true\nmode = "fast"')
    s = load_scenario(write(tmp_path, text))
    assert s.controller.type == "mypkg.ctl:make" and s.controller.divider == 4
    assert s.controller.params == {"q": [1.0, 2, 3], "K": [[1.0, 2.0], [3.0, 4.0]],
                                   "observer": True, "mode": "fast"}


def test_every_shape_and_criterion_kind_loads(tmp_path):
    text = BASE + """
[[disturbance]]
input = "d2"
shape = "step"
start = 40.0
amplitude = -0.05
[[disturbance]]
input = "d2"
shape = "ramp"
start = 41.0
duration = 2.0
amplitude = 0.05
[[disturbance]]
input = "d1"
shape = "sine"
start = 0.0
amplitude = 0.01
frequency_hz = 2.0
phase_deg = 90.0
[[disturbance]]
input = "d2"
shape = "noise"
start = 1.0
duration = 10.0
std = 0.01
bandwidth_hz = 5.0
seed = 7
[[criteria]]
kind = "max_deviation"
signals = ["plant.theta1"]
window = [17, 30]
limit_deg = 5.0
[[criteria]]
kind = "settle"
signal = "plant.theta2"
target_deg = -3.14
tol_deg = 0.2
window_s = 2.0
[[criteria]]
kind = "peak_torque"
limit_nm = 13.3
[[criteria]]
kind = "no_fault"
"""
    s = load_scenario(write(tmp_path, text))
    assert [d.shape for d in s.disturbances] == ["pulse", "pulse", "step", "ramp", "sine", "noise"]
    sine, noise = s.disturbances[4], s.disturbances[5]
    assert sine.duration is None and sine.phase_deg == 90.0
    assert (noise.std, noise.bandwidth_hz, noise.seed, noise.end) == (0.01, 5.0, 7, 11.0)
    # recovery expands over the disturbances that end before the stop: both pulses and the noise
    assert [c.name for c in s.criteria] == [
        "recovers_after_first", "recovers_after_pulse@29.0s", "recovers_after_noise@1.0s",
        "max_deviation_theta1_17-30s", "settles_theta2", "peak_torque", "no_fault"]
    assert s.criteria[5].signal == "plant.tau_knee"


def test_recovery_after_names_and_custom_name(tmp_path):
    text = edit(BASE, "or_next_disturbance = true",
                'or_next_disturbance = true\nafter = "first"\nname = "back_fast"')
    text += '[[criteria]]\nkind = "recovery"\nname = "r"\nsignals = "plant.theta1"\n' \
            "band_deg = 1.0\nlimit_s = 2.0\n"
    s = load_scenario(write(tmp_path, text))
    assert [(c.name, c.after) for c in s.criteria] == [
        ("back_fast", "first"), ("r_first", "first"), ("r_pulse@29.0s", "pulse@29.0s")]
    assert s.criteria[1].signals == ("plant.theta1",) and not s.criteria[1].or_next_disturbance


# ------------------------------------------------------------------ file-level problems
def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(InputError, match=re.escape(
            f"{path}: expected an existing scenario file, got no such file")):
        load_scenario(path)


def test_unreadable_file(tmp_path):
    with pytest.raises(InputError, match=re.escape(
            f"{tmp_path}: expected a readable scenario file, got Is a directory")):
        load_scenario(tmp_path)


def test_not_utf8(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(b'[run]\nname = "\xff"\n')
    with pytest.raises(InputError,
                       match=re.escape(f"{path}: expected a UTF-8 text file, got byte")):
        load_scenario(path)


def test_toml_syntax_error_reports_line_and_column(tmp_path):
    path = write(tmp_path, '[run]\nname = "t"\nstep 0.001\n')
    with pytest.raises(InputError, match=re.escape(
            f"{path}: line 3, column 6: expected valid TOML, got Expected '=' after a key")):
        load_scenario(path)


# ------------------------------------------------------------------ structure and types
def test_unknown_section(tmp_path):
    bad(tmp_path, BASE + "[plnat]\nM1 = 1.0\n",
        "plnat: expected one of the sections [run], [plant], [controller], [disturbance], "
        "[criteria], [initial], [sensors], got 'plnat'")  # the shared ones, then the leg's


def test_unknown_key_lists_allowed_keys(tmp_path):
    bad(tmp_path, edit(BASE, "step = 0.001", "step = 0.001\nstpe = 1"),
        "run.stpe: expected one of the keys name, description, plant, step, stop_time, "
        "algorithm, rig, theta1o_deg, got 'stpe'")


def test_bool_is_not_a_number(tmp_path):
    bad(tmp_path, edit(BASE, "step = 0.001", "step = true"),
        "run.step: expected a number > 0, got true (a boolean)")


def test_string_is_not_a_number(tmp_path):
    bad(tmp_path, edit(BASE, "[controller]", "[initial]\ntheta1_deg = \"1\"\n[controller]"),
        "initial.theta1_deg: expected a number, got '1'")


def test_missing_required_key(tmp_path):
    bad(tmp_path, edit(BASE, "stop_time = 50.0\n", ""),
        "run.stop_time: expected a number > 0, got nothing (the key is required)")


def test_section_of_wrong_type(tmp_path):
    text = "controller = 3\n" + BASE.replace('[controller]\ntype = "lqr"', "")
    bad(tmp_path, text, "controller: expected a table, got 3")


def test_disturbance_must_be_array_of_tables(tmp_path):
    text = BASE.split("[[disturbance]]")[0] + "[disturbance]\ninput = \"d1\"\n"
    bad(tmp_path, text, "disturbance: expected an array of tables [[disturbance]], got a table")


def test_negative_duration(tmp_path):
    bad(tmp_path, edit(BASE, "duration = 0.5", "duration = -0.1"),
        "disturbance[1].duration: expected a number > 0, got -0.1")


def test_infinite_number_rejected(tmp_path):
    bad(tmp_path, edit(BASE, "amplitude = 0.2", "amplitude = inf"),
        "disturbance[0].amplitude: expected a number, got inf")


@pytest.mark.parametrize("step", ["1.5e-10", "1.5e-9", "0.0010000001"])
def test_step_must_be_whole_nanoseconds(tmp_path, step):
    bad(tmp_path, edit(BASE, "step = 0.001", f"step = {step}"),
        f"run.step: expected a whole number of nanoseconds, got {float(step)!r}")


def test_step_of_whole_nanoseconds_accepted(tmp_path):
    text = edit(edit(BASE, "step = 0.001", "step = 3e-9"), "stop_time = 50.0", "stop_time = 50.001")
    s = load_scenario(write(tmp_path, text.split("[[disturbance]]")[0]))
    assert s.run.dt_ns == 3 and s.run.n_steps == 50_001_000_000 // 3


def test_stop_must_be_whole_number_of_steps(tmp_path):
    bad(tmp_path, edit(BASE, "stop_time = 50.0", "stop_time = 50.0005"),
        "run.stop_time: expected a whole number of steps of 0.001 s, got 50.0005")


@pytest.mark.parametrize("rate", ["300.0", "2000.0"])
def test_rate_must_divide_step_rate(tmp_path, rate):
    bad(tmp_path, edit(BASE, 'type = "lqr"', f'type = "lqr"\nrate_hz = {rate}'),
        f"controller.rate_hz: expected the step rate 1000 Hz divided by a whole number, "
        f"got {float(rate)!r}")


def test_unknown_algorithm(tmp_path):
    bad(tmp_path, edit(BASE, "step = 0.001", 'step = 0.001\nalgorithm = "rk4"'),
        "run.algorithm: expected one of 'gauss-seidel', 'jacobi', got 'rk4'")


def test_bad_plant_url(tmp_path):
    bad(tmp_path, edit(BASE, "serial:loop://", "build/fmus/Leg.fmu"),
        "run.plant: expected 'fmu:PATH' or 'serial:URL', got 'build/fmus/Leg.fmu'")


def test_missing_fmu_says_how_to_build_it(tmp_path):
    err = bad(tmp_path, edit(BASE, "serial:loop://", "fmu:build/fmus/Nope.fmu"),
              "run.plant: expected an existing FMU file (run `make` or "
              "`python -m plant_models.build` to build it), got 'build/fmus/Nope.fmu', "
              "which is missing")
    assert err.exit_code == 2
    # a caller that only wants the file checked can accept a not-yet-built FMU
    s = load_scenario(tmp_path / "x.toml", require_plant=False)
    assert s.run.plant_kind == "fmu" and s.run.plant_target == "build/fmus/Nope.fmu"


def test_bad_controller_type_and_param(tmp_path):
    path = write(tmp_path, edit(BASE, 'type = "lqr"', 'type = "a b"\nx = {y = 1}\nz = ["s"]'))
    assert problems(path) == [
        f"{path}: controller.type: expected a registered name or 'package.module:factory', "
        "got 'a b'",
        f"{path}: controller.x: expected a number, boolean, string or (nested) list of numbers, "
        "got a table",
        f"{path}: controller.z: expected a number, boolean, string or (nested) list of numbers, "
        "got ['s']",
    ]


def test_sensor_values_non_negative(tmp_path):
    bad(tmp_path, BASE + "[sensors]\ntheta1_noise_std = -1e-4\n",
        "sensors.theta1_noise_std: expected a number >= 0, got -0.0001")


# ------------------------------------------------------------------ disturbances
def test_disturbance_on_unknown_input(tmp_path):
    path = write(tmp_path, edit(BASE, 'input = "d1"', 'input = "d3"'))
    with pytest.raises(InputError, match=re.escape(
            f"{path}: disturbance[0].input: expected one of 'd1', 'd2', got 'd3'")):
        load_scenario(path)
    s = load_scenario(path, plant_inputs=("d1", "d2", "d3"))
    assert s.disturbances[0].input == "d3" and s.schedule().inputs == ("d1", "d2", "d3")


def test_unknown_shape(tmp_path):
    bad(tmp_path, edit(BASE, 'shape = "pulse"', 'shape = "square"'),
        "disturbance[0].shape: expected one of 'step', 'pulse', 'ramp', 'sine', 'noise', "
        "got 'square'")


def test_key_of_another_shape(tmp_path):
    bad(tmp_path, edit(BASE, "amplitude = 0.2", "amplitude = 0.2\nfrequency_hz = 3.0"),
        "disturbance[0].frequency_hz: expected one of the keys input, shape, start, label, "
        "amplitude, duration, got 'frequency_hz'")


def test_noise_needs_std_not_amplitude(tmp_path):
    text = BASE + '[[disturbance]]\ninput = "d2"\nshape = "noise"\nstart = 0.0\n' \
                  'amplitude = 0.1\nbandwidth_hz = 5.0\n'
    path = write(tmp_path, text)
    assert problems(path) == [
        f"{path}: disturbance[2].amplitude: expected one of the keys input, shape, start, "
        "label, std, bandwidth_hz, seed, duration, got 'amplitude'",
        f"{path}: disturbance[2].std: expected a number >= 0, got nothing (the key is required)",
    ]


def test_disturbance_starting_after_the_run_is_never_applied(tmp_path):
    # shortening a run (--set run.stop_time=...) must not make later pulses bad input
    sc = load_scenario(write(tmp_path, edit(BASE, "start = 29.0", "start = 50.0")),
                       require_plant=False)
    table = sc.schedule().table(sc.run.dt_ns, sc.run.n_steps)
    assert len(sc.disturbances) == 2
    assert all(ev.data.get("label") != sc.disturbances[1].label
               for _, ev in sc.schedule().events(sc.run.dt_ns, sc.run.n_steps))
    assert table.shape[0] == sc.run.n_steps


def test_duplicate_labels(tmp_path):
    bad(tmp_path, edit(BASE, "amplitude = 0.1", 'amplitude = 0.1\nlabel = "first"'),
        "disturbance[1].label: expected a label unused by disturbance[0] (set `label`), "
        "got 'first'")


# ------------------------------------------------------------------ criteria
def test_unknown_criterion_kind(tmp_path):
    bad(tmp_path, BASE + '[[criteria]]\nkind = "overshoot"\n',
        "criteria[1].kind: expected one of 'recovery', 'max_deviation', 'settle', "
        "'peak_torque', 'no_fault', got 'overshoot'")


@pytest.mark.parametrize("window", ["[40, 60]", "[5, 2]", "[-1, 2]", "[1]", "[true, 2]"])
def test_window_out_of_range(tmp_path, window):
    text = BASE + f'[[criteria]]\nkind = "max_deviation"\nsignals = ["plant.theta1"]\n' \
                  f"window = {window}\nlimit_deg = 1.0\n"
    path = write(tmp_path, text)
    (msg,) = problems(path)
    assert msg.startswith(f"{path}: criteria[1].window: expected [t0, t1] in seconds with "
                          "0 <= t0 < t1 <= run.stop_time (50), got ")


def test_settle_window_longer_than_run(tmp_path):
    bad(tmp_path, BASE + '[[criteria]]\nkind = "settle"\nsignal = "plant.theta1"\n'
        "tol_deg = 0.1\nwindow_s = 60.0\n",
        "criteria[1].window_s: expected a number > 0 <= 50, got 60.0")


def test_recovery_after_unknown_or_unending_disturbance(tmp_path):
    text = BASE + '[[disturbance]]\ninput = "d2"\nshape = "step"\nstart = 45.0\n' \
                  'amplitude = 0.1\nlabel = "push"\n'
    path = write(tmp_path, edit(text, "or_next_disturbance = true",
                                'after = ["push", "fisrt"]'))
    assert problems(path) == [
        f"{path}: criteria[0].after: expected a disturbance that ends before run.stop_time, "
        "got 'push', which does not end",
        f"{path}: criteria[0].after: expected a disturbance label: first, pulse@29.0s, push, "
        "got 'fisrt'",
    ]


def test_recovery_without_disturbances(tmp_path):
    text = BASE.split("[[disturbance]]")[0] + "[[criteria]]" + BASE.split("[[criteria]]")[1]
    bad(tmp_path, text, "criteria[0]: expected a disturbance that ends before run.stop_time "
        "to recover from (a pulse, or a sine or noise with a duration), got none")


def test_criterion_signal_must_be_component_dot_signal(tmp_path):
    bad(tmp_path, BASE + '[[criteria]]\nkind = "peak_torque"\nsignal = "tau"\nlimit_nm = 1.0\n',
        "criteria[1].signal: expected signal names written 'component.signal', got ['tau']")


def test_duplicate_criterion_names(tmp_path):
    bad(tmp_path, BASE + '[[criteria]]\nkind = "no_fault"\n[[criteria]]\nkind = "no_fault"\n',
        "criteria[2].name: expected a name unused by criteria[1] (set `name`), got 'no_fault'")


# ------------------------------------------------------------------ all problems at once
def test_every_problem_is_reported_together(tmp_path):
    text = (edit(edit(edit(edit(BASE, "step = 0.001", "step = -1"), 'input = "d1"', 'input = "x"'),
                      "duration = 0.5", "duration = -0.1"), "band_deg = 0.1", "band_deg = false")
            + "[bogus]\n")
    path = write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_scenario(path, sets=["run.nope=1"])
    got = [str(p) for p in info.value.problems]
    assert got == [
        f"{path}: bogus: expected one of the sections [run], [plant], [controller], "
        "[disturbance], [criteria], [initial], [sensors], got 'bogus'",
        "--set: run.nope: expected one of the keys name, description, plant, step, stop_time, "
        "algorithm, rig, theta1o_deg, got 'nope'",
        f"{path}: run.step: expected a number > 0, got -1",
        f"{path}: disturbance[0].input: expected one of 'd1', 'd2', got 'x'",
        f"{path}: disturbance[1].duration: expected a number > 0, got -0.1",
        f"{path}: criteria[0].band_deg: expected a number > 0, got false (a boolean)",
    ]
    assert str(info.value) == "\n".join(got)


# ------------------------------------------------------------------ --set
def test_parse_value_is_toml_or_bare_string():
    assert parse_value("true") is True
    assert parse_value("1.5") == 1.5 and parse_value("10") == 10
    assert parse_value('"s p"') == "s p" and parse_value("[1, 2]") == [1, 2]
    assert parse_value("fast") == "fast" and parse_value("fmu:a/b.fmu") == "fmu:a/b.fmu"
    assert parse_value("1\nx = 2") == "1\nx = 2"  # no smuggling of extra keys


def test_set_overrides_apply_before_validation(tmp_path):
    path = write(tmp_path, BASE)
    s = load_scenario(path, sets=["run.stop_time=40", "controller.q1=3", "controller.mode=fast",
                                  "initial.theta1_deg=1", "sensors.seed=3",
                                  "disturbance[0].amplitude=0.3", "criteria[0].limit_s=6.5",
                                  'run.plant="serial:spy://x"'])
    assert s.run.stop_time == 40.0 and s.run.n_steps == 40_000
    assert s.controller.params == {"q1": 3, "mode": "fast"}
    assert s.initial.theta1_deg == 1.0 and s.sensors.seed == 3
    assert s.disturbances[0].amplitude == 0.3 and s.criteria[0].limit_s == 6.5
    assert s.run.plant_target == "spy://x"
    assert s.sets[0] == "run.stop_time=40" and s.resolved["sets"][0] == "run.stop_time=40"
    assert s.source == path.read_bytes()  # the attachment is the file as written


@pytest.mark.parametrize("item, message", [
    ("run.stpe=1", "--set: run.stpe: expected one of the keys name, description, plant, step, "
                   "stop_time, algorithm, rig, theta1o_deg, got 'stpe'"),
    ("runn.step=1", "--set: runn.step: expected a key in one of the sections run, plant, "
                    "controller, disturbance, criteria, initial, sensors, got 'runn.step'"),
    # the shared sections, then the leg rig's
    ("run.step", "--set: run.step: expected KEY=VALUE with KEY like run.stop_time or "
                 "disturbance[0].amplitude, got 'run.step'"),
    ("stop_time=1", "--set: stop_time: expected KEY=VALUE with KEY like run.stop_time or "
                    "disturbance[0].amplitude, got 'stop_time=1'"),
    ("disturbance[2].amplitude=1", "--set: disturbance[2].amplitude: expected an index below 2 "
                                   "(the file has 2 [[disturbance]] entries), got 2"),
    ("disturbance.amplitude=1", "--set: disturbance.amplitude: expected a key written "
                                "disturbance[N].KEY, got 'disturbance.amplitude'"),
    ("run.stop_time=abc", "--set: run.stop_time: expected a number > 0, got 'abc'"),
])
def test_set_failures(tmp_path, item, message):
    with pytest.raises(InputError, match=re.escape(message)) as info:
        load_scenario(write(tmp_path, BASE), sets=[item])
    assert info.value.exit_code == 2


def test_set_shape_change_is_checked_like_the_file(tmp_path):
    path = write(tmp_path, BASE)
    # the pulse's duration and amplitude are valid sine keys; its frequency is missing
    assert problems(path, sets=["disturbance[1].shape=sine"]) == [
        f"{path}: disturbance[1].frequency_hz: expected a number > 0, "
        "got nothing (the key is required)"]


# ------------------------------------------------------------------ FMU parameters
@needs_fmu
def test_plant_parameters_checked_against_the_fmu(tmp_path):
    text = edit(BASE, "serial:loop://", f"fmu:{LEG_FMU}") + "[plant]\nM1 = 17.5\nMx = 1.0\n"
    path = write(tmp_path, text)
    (msg,) = problems(path)
    assert msg.startswith(f"{path}: plant.Mx: expected a parameter of Leg.fmu: L1, Lc1x, ")
    assert msg.endswith(", got 'Mx'") and " M1, " in msg
    # still checked when [run] has a problem of its own
    assert problems(path, sets=["run.step=-1"]) == [
        "--set: run.step: expected a number > 0, got -1", msg]
    s = load_scenario(write(tmp_path, edit(text, "Mx = 1.0\n", "")), sets=["plant.M2=8.0"])
    assert s.plant_params == {"M1": 17.5, "M2": 8.0}
    with pytest.raises(InputError, match=re.escape(
            "--set: plant.Mq: expected a parameter of Leg.fmu: L1")):
        load_scenario(path, sets=["plant.Mq=1"])
    with pytest.raises(InputError, match=re.escape(
            "--set: plant.M1: expected a number, got true (a boolean)")):
        load_scenario(path, sets=["plant.M1=true"])


def test_plant_parameters_unchecked_for_serial_plant(tmp_path):
    s = load_scenario(write(tmp_path, BASE + "[plant]\nanything = 1\n"))
    assert s.plant_params == {"anything": 1.0}


def test_fmu_path_relative_to_repo_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the repo: the repo root is tried second
    path = write(tmp_path, edit(BASE, "serial:loop://", "fmu:build/fmus/Leg.fmu"))
    s = load_scenario(path, require_plant=False)
    assert s.run.plant_path == (LEG_FMU if LEG_FMU.is_file() else Path("build/fmus/Leg.fmu"))


# ------------------------------------------------------------------ the committed scenarios
SCENARIOS = REPO / "scenarios"


def load_committed(name: str):
    # without the FMU the file is still checked, except for its [plant] parameters
    return load_scenario(SCENARIOS / name, require_plant=LEG_FMU.is_file())


@pytest.mark.parametrize("name", ["leg_settle.toml", "leg_disturbance.toml",
                                  "leg_disturbance_link2.toml"])
def test_committed_scenarios_share_the_paper_setup(name):
    s = load_committed(name)
    assert s.run.plant == "fmu:build/fmus/Leg.fmu" and s.run.dt_ns == 1_000_000
    assert s.controller.type == "lqr" and s.run.theta1o_deg == 90.0
    assert (s.sensors.theta1_resolution, s.sensors.theta2_resolution) == (0.000125, 0.000025)
    peak = [c for c in s.criteria if c.kind == "peak_torque"]
    assert [c.limit_nm for c in peak] == [13.3]
    assert s.criteria[-1].kind == "no_fault"


def test_leg_settle():
    s = load_committed("leg_settle.toml")
    assert s.run.stop_time == 15.0 and s.disturbances == ()
    assert (s.initial.theta1_deg, s.initial.theta2_deg) == (1.0, -4.7)
    settle = [c for c in s.criteria if c.kind == "settle"]
    assert [(c.signal, c.tol_deg, c.window_s, c.target_deg) for c in settle] == [
        ("plant.theta1", 0.1, 2.0, None), ("plant.theta2", 0.1, 2.0, None)]


@pytest.mark.parametrize("name, inp", [("leg_disturbance.toml", "d1"),
                                       ("leg_disturbance_link2.toml", "d2")])
def test_leg_disturbance_pulses(name, inp):
    s = load_committed(name)
    assert s.run.stop_time == 50.0
    assert [(d.input, d.shape, d.start, d.duration, d.amplitude) for d in s.disturbances] == [
        (inp, "pulse", 17.0, 1.0, 0.2), (inp, "pulse", 29.0, 0.5, 0.1),
        (inp, "pulse", 35.0, 0.3, -0.5)]
    rec = [c for c in s.criteria if c.kind == "recovery"]
    assert [c.name for c in rec] == ["recovers_after_0.2Nm_ccw", "recovers_after_0.1Nm_ccw",
                                     "recovers_after_0.5Nm_cw"]
    assert all(c.limit_s == 8.0 and c.band_deg == 0.1 and c.or_next_disturbance
               and c.signals == ("plant.theta1", "plant.theta2") for c in rec)
    table = s.schedule().table(s.run.dt_ns, s.run.n_steps)
    col = table[:, s.plant_inputs.index(inp)]
    assert np.all(table[:, 1 - s.plant_inputs.index(inp)] == 0.0)
    on = np.flatnonzero(col)
    assert on[0] == 17_000 and on[-1] == 35_299 and len(on) == 1000 + 500 + 300


# ------------------------------------------------------------------ hardening (issue 18)
@pytest.mark.parametrize("key", ["run.stop_time", "run.step", "disturbance[0].start",
                                 "disturbance[0].duration", "criteria[0].limit_s"])
@pytest.mark.parametrize("value", ["1e300", "1e10", "inf"])
def test_a_time_beyond_1e9_s_is_bad_input_naming_the_limit(tmp_path, key, value):
    # every time becomes int64 nanoseconds (9.2e18 at most): 1e300 overflowed (exit 1)
    path = write(tmp_path, BASE)
    msgs = problems(path, sets=[f"{key}={value}"], require_plant=False)
    if value == "inf":  # TOML inf: not a number at all
        assert any(m.startswith(f"--set: {key}: expected a number") and m.endswith(", got inf")
                   for m in msgs), msgs
    else:
        assert f"--set: {key}: expected a time of at most 1e+09 s (times are whole " \
               f"nanoseconds in 64 bits), got {float(value)!r}" in msgs, msgs


def test_times_up_to_the_limit_are_whole_nanoseconds(tmp_path):
    s = load_scenario(write(tmp_path, BASE), sets=["run.stop_time=1e9", "run.step=1e9"],
                      require_plant=False)
    assert s.run.dt_ns == 10**18 and s.run.n_steps == 1


@pytest.mark.parametrize("key", ["theta1_deg", "theta2_deg"])
def test_an_initial_offset_beyond_half_a_turn_is_bad_input(tmp_path, key):
    path = write(tmp_path, BASE)
    assert problems(path, sets=[f"initial.{key}=1e300"], require_plant=False) == [
        f"--set: initial.{key}: expected an angle offset within ±180° (half a turn either "
        "way: beyond, it is the same pose), got 1e+300"]
    s = load_scenario(path, sets=[f"initial.{key}=-180"], require_plant=False)
    assert getattr(s.initial, key) == -180.0


def test_what_a_shortened_run_leaves_out_is_said(tmp_path):
    # the pulses are at 17 s (1 s) and 29 s (0.5 s); a run stopped at 17.5 s cuts the first
    # and never applies the second; neither recovery can be judged
    s = load_scenario(write(tmp_path, BASE), sets=["run.stop_time=17.5"], require_plant=False)
    path = tmp_path / "x.toml"
    assert s.warnings == (
        f"{path}: disturbance[0].duration: first ends at 18 s, after run.stop_time (17.5 s): "
        "it is cut off there",
        f"{path}: disturbance[1].start: pulse@29.0s starts at 29 s, at or after "
        "run.stop_time (17.5 s): it is never applied",
        f"{path}: criteria[0]: recovers_after_first will not be evaluated: no samples after "
        "first ended at t=18 s (the run ends at t=17.5 s; nothing to recover from)",
        f"{path}: criteria[0]: recovers_after_pulse@29.0s will not be evaluated: no samples "
        "after pulse@29.0s ended at t=29.5 s (the run ends at t=17.5 s; nothing to recover "
        "from)")
    assert [c.name for c in s.criteria] == ["recovers_after_first", "recovers_after_pulse@29.0s"]
    assert load_scenario(write(tmp_path, BASE, "y.toml"), require_plant=False).warnings == ()


def test_overlapping_disturbances_on_one_input_are_said_to_add(tmp_path):
    text = BASE + '[[disturbance]]\ninput = "d1"\nshape = "ramp"\nstart = 17.5\n' \
                  'duration = 4.0\namplitude = 0.3\nlabel = "ramp"\n' \
                  '[[disturbance]]\ninput = "d2"\nshape = "step"\nstart = 0.0\n' \
                  'amplitude = 0.01\nlabel = "other_input"\n'
    s = load_scenario(write(tmp_path, text), require_plant=False)
    path = tmp_path / "x.toml"
    # the ramp holds its amplitude to the end of the run: it overlaps both pulses on d1;
    # the step on d2 overlaps nothing on d1
    assert s.warnings == (
        f"{path}: disturbance[2]: ramp overlaps first (disturbance[0]) on d1 from 17.5 s to "
        "18 s: the two add",
        f"{path}: disturbance[2]: ramp overlaps pulse@29.0s (disturbance[1]) on d1 from 29 s "
        "to 29.5 s: the two add")


def test_a_ramp_cut_off_by_the_stop_says_how_far_it_got(tmp_path):
    text = BASE + '[[disturbance]]\ninput = "d2"\nshape = "ramp"\nstart = 40.0\n' \
                  'duration = 20.0\namplitude = 0.3\nlabel = "slow"\n'
    (w,) = load_scenario(write(tmp_path, text), require_plant=False).warnings
    assert w.endswith("disturbance[2].duration: slow ends at 60 s, after run.stop_time "
                      "(50 s): it reaches 0.5 of its amplitude")


def test_a_window_past_a_shortened_run_is_accepted_and_not_evaluated(tmp_path):
    # in the file itself a window past its own stop_time stays bad input
    # (test_window_out_of_range); shortened by --set, the criterion is not evaluated
    text = BASE + '[[criteria]]\nkind = "max_deviation"\nsignals = ["plant.theta1"]\n' \
                  'window = [10, 40]\nlimit_deg = 1.0\n' \
                  '[[criteria]]\nkind = "settle"\nsignal = "plant.theta1"\ntol_deg = 0.1\n' \
                  'window_s = 30.0\n'
    s = load_scenario(write(tmp_path, text), sets=["run.stop_time=20"], require_plant=False)
    skipped = [w for w in s.warnings if "will not be evaluated" in w]
    assert [w.split(": ")[1] for w in skipped] == ["criteria[0]", "criteria[1]", "criteria[2]"]
    assert "its window [10, 40] s reaches past the run (the run ends at t=20 s)" in skipped[1]
    assert "its 30 s window is longer than the run (the run ends at t=20 s)" in skipped[2]


def test_a_controller_rate_below_one_per_1e9_s_is_bad_input(tmp_path):
    # 1e-300 Hz made a divider of 1e303 steps, whose period overflowed a float (exit 1)
    assert problems(write(tmp_path, BASE), sets=["controller.rate_hz=1e-300"],
                    require_plant=False) == [
        "--set: controller.rate_hz: expected a rate of at least 1e-09 Hz (a period of at most "
        "1e+09 s), got 1e-300"]
