"""Components of one FMU file alive at the same time share one extracted folder and one
loaded library (testbench/fmu_archive.py acquire_extraction), unless the FMU declares
``canBeInstantiatedOnlyOncePerProcess``.

Oracle: FMI 2.0 §2.1.6 / FMI 3.0 §2.3.1: instances of one library are independent unless the
FMU says otherwise. So two VanDerPol instances with different ``mu`` stepped in one system
give, bit for bit, the trajectories each gives alone (same calls, same library, same inputs).
"""

from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest

from testbench import fmu_archive
from testbench.algorithm import Algorithm
from testbench.fmu import FmuComponent
from testbench.observer import RunInfo
from testbench.runner import run
from testbench.system import System

from fmu_refs import ref_fmu

DT_NS = 1_000_000


@pytest.fixture(autouse=True)
def default_extraction_mode():
    """These tests are of the default mode. A Monte Carlo run earlier in the same test worker
    (tests/test_montecarlo.py, test_sweeps.py) leaves the sweep mode on, where each component
    takes a kept folder of its own (reuse_extractions); off here, restored after."""
    was = fmu_archive._FREE is not None
    fmu_archive.reuse_extractions(False)
    yield
    fmu_archive.reuse_extractions(was)
N = 2000


def trajectory(comps, engine):
    res = run(Algorithm(System(comps), DT_NS, engine=engine), N,
              RunInfo("<t>", DT_NS, N * DT_NS))
    assert res.outcome == "passed", res.fault
    return res.recorder.data[:res.recorder._n]


@pytest.mark.parametrize("engine", ["native", "python"])
@pytest.mark.parametrize("version", [2, 3])
def test_two_instances_of_one_file_share_a_folder_and_stay_independent(version, engine):
    path = ref_fmu(version, "VanDerPol")
    a, b = FmuComponent("a", path, {"mu": 1.0}), FmuComponent("b", path, {"mu": 3.0})
    a.start(0)
    b.start(0)
    folder = a._unzip
    assert b._unzip == folder  # one unzip, one library
    a.close()
    assert os.path.isdir(folder)  # b still uses it
    b.close()
    assert not os.path.exists(folder)  # the last one out removes it

    both = trajectory([FmuComponent("a", path, {"mu": 1.0}),
                       FmuComponent("b", path, {"mu": 3.0})], engine)
    alone_a = trajectory([FmuComponent("a", path, {"mu": 1.0})], engine)
    alone_b = trajectory([FmuComponent("b", path, {"mu": 3.0})], engine)
    assert np.array_equal(both[:, :2], alone_a) and np.array_equal(both[:, 2:], alone_b)
    assert not np.array_equal(alone_a, alone_b)  # mu matters: the check can fail


def test_an_fmu_instantiable_once_per_process_gets_a_folder_per_component(tmp_path):
    src = ref_fmu(2, "VanDerPol")
    dst = tmp_path / "VanDerPolOnce.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert "<CoSimulation" in text
                data = text.replace("<CoSimulation", "<CoSimulation "
                                    'canBeInstantiatedOnlyOncePerProcess="true"', 1).encode()
            zout.writestr(item, data)
    a, b = FmuComponent("a", dst), FmuComponent("b", dst)
    assert a.fmu.md.coSimulation.canBeInstantiatedOnlyOncePerProcess
    a.start(0)
    b.start(0)
    try:
        assert a._unzip != b._unzip
    finally:
        a.close()
        b.close()
