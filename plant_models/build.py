"""Build every plant model into ``build/fmus/<Name>.fmu`` (FMI 2.0, co-simulation + model exchange).

    python -m plant_models.build              # build what is missing or stale
    python -m plant_models.build --force      # rebuild everything
    python -m plant_models.build --reference  # (re)write each model's reference.csv

An FMU is stale when any input is newer than it: the model's C files and generated header,
its generator (derive.py), its variable list (fmu_spec.py), the shared framework, the FMI
headers, modeldesc.py or this file. A generated header older than its generator is
regenerated first. The C is compiled from the FMU's own ``sources/`` folder, so the sources
shipped in the FMU are exactly the ones that built its binary.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

import numpy as np

from plant_models.modeldesc import ModelSpec, model_description_xml, vars_header

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BUILD_DIR = ROOT / "build" / "fmus"
FRAMEWORK = tuple(HERE / "fmi" / f for f in ("fmi2_framework.c", "fmi2_modelexchange.c",
                                              "fmi2_refused.c", "framework.h", "model.h"))
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
TOOL_FILES = (Path(__file__).resolve(), HERE / "modeldesc.py")
#: "module:attribute" of every model's ModelSpec
MODELS = ("plant_models.leg.fmu_spec:LEG", "plant_models.biped.fmu_spec:BIPED")
CFLAGS = ("-shared", "-fPIC", "-O2", "-std=c11", "-Wall", "-Wextra", "-fvisibility=hidden")


class BuildError(RuntimeError):
    """A model could not be built (generator failed, compiler error, inconsistent spec)."""


def fmi_include_dir() -> Path:
    """The FMI 2.0 headers shipped inside the fmpy wheel."""
    import fmpy

    return Path(os.path.dirname(fmpy.__file__)) / "c-code"


def load_specs() -> list[ModelSpec]:
    specs = []
    for entry in MODELS:
        module, attr = entry.split(":")
        specs.append(getattr(importlib.import_module(module), attr))
    return specs


def fmu_path(name: str) -> Path:
    return BUILD_DIR / f"{name}.fmu"


def _regenerate(spec: ModelSpec) -> None:
    """Rewrite generated headers that are missing or older than their generator."""
    for header, generator, write in spec.generated:
        h, g = spec.folder / header, spec.folder / generator
        if not h.exists() or h.stat().st_mtime < g.stat().st_mtime:
            print(f"generating {h.relative_to(ROOT)} ({generator} is newer)", file=sys.stderr)
            write()


def _source_files(spec: ModelSpec) -> dict[str, Path]:
    """Flat name -> path of every file that goes into sources/ (model_vars.h is added later)."""
    files: dict[str, Path] = {}
    paths = [*FRAMEWORK, *(spec.folder / f for f in spec.c_files),
             *(fmi_include_dir() / h for h in FMI_HEADERS)]
    for p in paths:
        if p.name in files or p.name == "model_vars.h":
            raise BuildError(f"{spec.name}: two source files named {p.name}")
        if not p.exists():
            raise BuildError(f"{spec.name}: missing source file {p}")
        files[p.name] = p
    return files


def _inputs(spec: ModelSpec) -> list[Path]:
    gens = [spec.folder / g for _, g, _ in spec.generated]
    return [*_source_files(spec).values(), *gens, *spec.extra_inputs, *TOOL_FILES]


def is_stale(spec: ModelSpec) -> bool:
    fmu = fmu_path(spec.name)
    if not fmu.exists():
        return True
    newest = max(p.stat().st_mtime for p in _inputs(spec))
    return newest > fmu.stat().st_mtime


def _guid(spec: ModelSpec, files: dict[str, Path]) -> str:
    """A GUID from the sources and the variable list: same inputs, same GUID."""
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name].read_bytes() + b"\0")
    h.update(model_description_xml(spec, "{guid}", tuple(sorted(files))).encode())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def _compile(spec: ModelSpec, sources: Path, out: Path) -> None:
    c_files = sorted(str(p) for p in sources.glob("*.c"))
    cmd = ["gcc", *CFLAGS, "-I", str(sources), "-o", str(out), *c_files, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{spec.name}: gcc failed ({' '.join(cmd)}):\n{proc.stderr}")
    if proc.stderr.strip():
        print(f"{spec.name}: compiler warnings:\n{proc.stderr}", file=sys.stderr)


def _zip(stage: Path, target: Path) -> None:
    """Deterministic zip (fixed timestamps, sorted names), written aside then renamed."""
    tmp = target.with_name(target.name + f".{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(q for q in stage.rglob("*") if q.is_file()):
            info = zipfile.ZipInfo(p.relative_to(stage).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            zf.writestr(info, p.read_bytes(), zipfile.ZIP_DEFLATED)
    os.replace(tmp, target)


def build_model(spec: ModelSpec, force: bool = False) -> Path:
    """Build one FMU if missing, stale or forced; return its path."""
    _regenerate(spec)
    target = fmu_path(spec.name)
    if not force and not is_stale(spec):
        return target
    files = _source_files(spec)
    guid = _guid(spec, files)
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=BUILD_DIR, prefix=f".{spec.name}-") as tmp:
        stage = Path(tmp)
        sources = stage / "sources"
        sources.mkdir()
        for name, p in files.items():
            shutil.copyfile(p, sources / name)
        (sources / "model_vars.h").write_text(vars_header(spec, guid))
        names = tuple(sorted([*files, "model_vars.h"]))
        (stage / "modelDescription.xml").write_text(model_description_xml(spec, guid, names))
        binaries = stage / "binaries" / "linux64"
        binaries.mkdir(parents=True)
        _compile(spec, sources, binaries / f"{spec.name}.so")
        _zip(stage, target)
    print(f"built {target.relative_to(ROOT)} {guid}", file=sys.stderr)
    return target


def build_all(force: bool = False) -> list[Path]:
    """Build every model that is missing or stale (all of them with force); return the FMUs.

    Holds a lock file, so parallel test sessions do not compile over each other.
    """
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with open(BUILD_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return [build_model(spec, force) for spec in load_specs()]


def ensure_built() -> dict[str, Path]:
    """For tests and the CLI: every FMU up to date, by model name."""
    return {p.stem: p for p in build_all()}


def write_reference(spec: ModelSpec) -> Path:
    """Write the model's reference CSV from its oracle (not from the FMU)."""
    case = spec.reference
    if case is None:
        raise BuildError(f"{spec.name} has no reference case")
    rows = case.solve(case)
    path = spec.folder / spec.reference_csv
    np.savetxt(path, rows, delimiter=",", fmt="%.17g", comments="",
               header=",".join(("time", *case.columns)))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_models.build", description=__doc__.split("\n")[0])
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument("--reference", action="store_true", help="rewrite each model's reference CSV")
    args = parser.parse_args(argv)
    try:
        for p in build_all(force=args.force):
            print(p)
        if args.reference:
            for spec in load_specs():
                if spec.reference is not None:
                    print(write_reference(spec))
    except (BuildError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
