"""Bad FMU input is refused before the first step (exit 2, file and field named, no
traceback), and what the model description declares reaches the bus and the log.

Each broken FMU is built in tmp_path from our Leg.fmu (FMI 2.0, CS + ME, always built, so
these tests never skip) by rewriting one thing: its model description, a zip entry, its
binary. The tests of types, units and arrays use the Reference FMUs that have them.
"""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys
import urllib.parse
import urllib.request
import zipfile
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from testbench.errors import InputError
from testbench.fmu import FmuComponent
from testbench.fmu_archive import _host_elf, extract_fmu, open_fmu, resource_location
from testbench.log.mcap_log import McapLogger
from testbench.observer import RunInfo
from testbench.runner import run
from testbench.algorithm import Algorithm
from testbench.system import System

from fmu_refs import ROOT, ref_fmu, run_system


def rewrite(src: Path, dst: Path, edit=None, drop=(), add=()) -> Path:
    """Copy the zip ``src`` to ``dst``: ``edit(name, data) -> data``, entries in ``drop``
    left out (a prefix), ``add`` (name, data) appended."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zi.read(item.filename)
            zo.writestr(item, edit(item.filename, data) if edit else data)
        for name, data in add:
            zo.writestr(name, data)
    return dst


def md_edit(old: bytes, new: bytes):
    def edit(name: str, data: bytes) -> bytes:
        if name == "modelDescription.xml":
            assert old in data
            return data.replace(old, new, 1)
        return data
    return edit


def refused(path: Path, **kw) -> str:
    with pytest.raises(InputError) as e:
        FmuComponent("m", path, **kw)
    text = str(e.value)
    assert str(path) in text
    return text


@pytest.fixture
def leg(fmu_path) -> Path:
    return fmu_path("Leg")


def test_unsupported_fmi_version(tmp_path: Path, leg: Path) -> None:
    src = leg
    bad = rewrite(src, tmp_path / "v1.fmu", md_edit(b'fmiVersion="2.0"', b'fmiVersion="1.0"'))
    assert "fmiVersion" in refused(bad)


def test_unsupported_kind(tmp_path: Path, leg: Path) -> None:
    """An ME-only FMU asked for co-simulation; by default it runs as ME."""
    with zipfile.ZipFile(leg) as z:
        md = z.read("modelDescription.xml").decode()
    cs = re.search(r"<CoSimulation\b[^>]*/>|<CoSimulation\b.*?</CoSimulation>", md, re.S)
    bad = rewrite(leg, tmp_path / "me_only.fmu", md_edit(cs.group(0).encode(), b""))
    assert "co-simulation" in refused(bad, interface="cs")
    assert FmuComponent("m", bad).interface == "me"
    assert "'cs' or 'me'" in refused(leg, interface="se")


def test_a_zip_that_is_not_an_fmu(tmp_path: Path, leg: Path) -> None:
    src = leg
    nomd = rewrite(src, tmp_path / "nomd.fmu", drop=("modelDescription.xml",))
    assert "modelDescription.xml" in refused(nomd)
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    assert "not a zip" in refused(text)
    garbled = rewrite(src, tmp_path / "garbled.fmu",
                      md_edit(b"<ModelVariables>", b"<ModelVariables"))
    assert "modelDescription.xml" in refused(garbled)


@pytest.mark.parametrize("entry", ["../evil.txt", "resources/../../evil.txt", "/tmp/evil.txt"])
def test_path_traversal_entry(tmp_path: Path, leg: Path, entry: str) -> None:
    bad = rewrite(leg, tmp_path / "evil.fmu", add=[(entry, b"x")])
    with zipfile.ZipFile(bad) as z:  # the entry is in the archive as written
        assert entry in z.namelist()
    text = refused(bad)
    assert "outside" in text and repr(entry) in text
    assert not (tmp_path.parent / "evil.txt").exists()


def test_no_binary_for_this_platform(tmp_path: Path, leg: Path) -> None:
    bad = rewrite(leg, tmp_path / "nobin.fmu", drop=("binaries/linux64",),
                  add=[("binaries/win64/Leg.dll", b"MZ")])
    text = refused(bad)
    assert "binaries/linux64/Leg.so" in text and "binaries/win64/Leg.dll" in text


def test_binary_of_the_wrong_class(tmp_path: Path, leg: Path) -> None:
    """A 32-bit ELF (EI_CLASS = 1: the real library with its class byte changed, as a
    32-bit build's header reads), an ELF for another machine (e_machine = 183, AArch64)
    and a file that is not ELF at all."""
    src = leg
    so = "binaries/linux64/Leg.so"

    def to32(name: str, data: bytes) -> bytes:
        return data[:4] + b"\x01" + data[5:] if name == so else data

    text = refused(rewrite(src, tmp_path / "elf32.fmu", to32))
    assert so in text and "32-bit" in text
    other, label = (b"\xb7\x00", "AArch64") if _host_elf() != (2, 183) else (b"\x3e\x00",
                                                                           "x86-64")
    text = refused(rewrite(src, tmp_path / "arm.fmu",
                           lambda n, d: d[:18] + other + d[20:] if n == so else d))
    assert so in text and label in text
    text = refused(rewrite(src, tmp_path / "text.fmu",
                           lambda n, d: b"#!/bin/sh\n" if n == so else d))
    assert so in text and "not ELF" in text


def test_a_truncated_library(tmp_path: Path, leg: Path) -> None:
    """A right ELF header on a truncated file: dlopen of it dies of SIGBUS, so the check
    before the run reads the ELF headers against the file's length."""
    so = "binaries/linux64/Leg.so"
    text = refused(rewrite(leg, tmp_path / "cut.fmu", lambda n, d: d[:4096] if n == so else d))
    assert so in text and "truncated" in text


def test_parameter_outside_min_max_all_reported(tmp_path: Path) -> None:
    """BouncingBall declares e in [0.5, 1]; a name that is no parameter and a wrong type are
    reported in the same error."""
    text = refused(ref_fmu(3, "BouncingBall"),
                   parameters={"e": 0.3, "nope": 1.0}, start={"h": "high"})
    assert "m.e" in text and "[0.5, 1]" in text
    assert "m.nope" in text and "m.start.h" in text


def test_leg_mass_below_its_min_exits_2_before_the_run(tmp_path: Path, fmu_path) -> None:
    """Leg.fmu declares min = 0 on its masses (plant_models/leg/fmu_spec.py); before, a
    negative mass failed at initialisation (exit 3)."""
    fmu_path("Leg")
    out = tmp_path / "m1.mcap"
    proc = subprocess.run([sys.executable, "-m", "testbench.cli", "run",
                           "scenarios/leg_disturbance.toml", "--set", "plant.M1=-5",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "plant.M1" in proc.stderr and "Leg.fmu" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()  # refused before anything ran


def test_types_in_and_out_and_string_skipped(caplog) -> None:
    """Feedthrough copies each input to its output within the step, so the output after
    step k is input k: the oracle for Integer/Boolean/Enumeration (numbers, Boolean 0/1)."""
    path = ref_fmu(3, "Feedthrough")
    with caplog.at_level(logging.WARNING, logger="testbench.fmu"):
        fmu = FmuComponent("f", path)
    warnings = [r.getMessage() for r in caplog.records]
    assert len([w for w in warnings if "inputs" in w]) == 1
    assert "String_input" in warnings[0] and "Binary_input" in warnings[0]
    names = ("Int8", "UInt16", "Int64", "Boolean", "Enumeration")
    ins = [f"{n}_input" for n in names]
    outs = [f"{n}_output" for n in names]
    fmu = FmuComponent("f", path, inputs=ins, outputs=outs)
    n = 6
    table = np.array([[-5 + k, 7 * k, 2 ** 40 + k, k % 2, 1 + k % 2] for k in range(n)],
                     dtype=float)
    res = run_system([fmu], [], 100_000_000, n, [f"f.{i}" for i in ins], table)
    assert res.outcome == "passed", res.fault
    got = np.column_stack([res.recorder[f"f.{o}"] for o in outs])[1:]
    np.testing.assert_array_equal(got, table)


def test_array_variables_flattened() -> None:
    """FMI 3 StateSpace: u and y have 3 elements (m = r = 3 in its model description)."""
    path = ref_fmu(3, "StateSpace")
    fmu = FmuComponent("p", path, inputs=("u",), outputs=("y[2]", "y[0]"))
    assert fmu.inputs == ("u[0]", "u[1]", "u[2]") and fmu.outputs == ("y[2]", "y[0]")
    assert "m.A" in refused(path, parameters={"A": [1.0, 2.0]})  # 9 values expected
    assert "u[3]" in refused(path, inputs=("u[3]",))


def test_signal_info_and_mcap_schema_units(tmp_path: Path) -> None:
    path = ref_fmu(3, "BouncingBall")
    fmu = FmuComponent("ball", path)
    assert fmu.signal_info["h"]["unit"] == "m"  # from its declaredType Position
    assert fmu.signal_info["v"]["unit"] == "m/s"
    assert fmu.signal_info["h"]["description"] == "Position of the ball"
    log = tmp_path / "ball.mcap"
    system = System([fmu])
    n = 10
    run(Algorithm(system, 10_000_000), n, RunInfo("<test>", 10_000_000, n * 10_000_000),
        [McapLogger(log)])
    with open(log, "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary()
                   .schemas.values()}
    field = schemas["ball"]["properties"]["outputs"]["properties"]["h"]
    assert field["unit"] == "m" and field["description"] == "[m] Position of the ball"


def test_resource_location(tmp_path: Path) -> None:
    """FMI 3 resourcePath: absolute, trailing separator, NULL without resources/ (FMI 3.0
    §2.3.1, fmi3Instantiate*); FMI 2 fmuResourceLocation: a file URI of the folder."""
    src = ref_fmu(3, "Dahlquist")
    with_res = rewrite(src, tmp_path / "res.fmu", add=[("resources/table.txt", b"1 2 3")])
    folder = extract_fmu(open_fmu(with_res))
    loc = resource_location(folder, 3).decode()
    assert loc.endswith("/") and Path(loc, "table.txt").read_bytes() == b"1 2 3"
    assert resource_location(extract_fmu(open_fmu(src)), 3) is None
    uri = resource_location(folder, 2).decode()
    assert uri.startswith("file:///")
    assert Path(urllib.request.url2pathname(urllib.parse.urlparse(uri).path)) == \
        Path(folder, "resources").resolve()
    # and the FMU runs with it
    res = run_system([FmuComponent("d", with_res)], [], 100_000_000, 5)
    assert res.outcome == "passed"
