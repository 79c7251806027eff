"""An FMU file checked before anything runs: archive, model description, kind, binary.

:func:`open_fmu` is the one gate every FMU passes before :class:`~testbench.fmu.FmuComponent`
uses it. It reads the zip without extracting it and collects every problem as bad input
(:class:`~testbench.errors.InputError`, exit 2) naming the file: not a zip, no
``modelDescription.xml``, an FMI version other than 2.0 / 3.0, no interface of the kind asked
for, a zip entry that would land outside the folder it is extracted to, no binary for this
platform, a binary that is not a shared library this process can load (not ELF, wrong ELF
class or machine, not a shared object, truncated). :func:`extract_fmu` then unpacks a checked archive into a fresh temporary folder.

    info = open_fmu("Model.fmu", interface="cs")    # -> FmuFile (model description, paths)
    folder = extract_fmu(info)                      # caller removes it (shutil.rmtree)
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import os
import shutil
import struct
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from fmpy import platform as FMI2_PLATFORM, platform_tuple as FMI3_PLATFORM, \
    read_model_description, sharedLibraryExtension

from .errors import InputError, Problem

Interface = Literal["cs", "me"]
SUPPORTED_VERSIONS = ("2.0", "3.0")


@dataclass(frozen=True)
class FmuFile:
    """A checked FMU: its model description, FMI major version, interface and binary."""

    path: Path
    md: Any                 # fmpy.model_description.ModelDescription
    version: int            # 2 or 3
    interface: Interface
    model_identifier: str
    binary: str             # the zip entry of the shared library for this platform


def _host_elf() -> tuple[int, int] | None:
    """(EI_CLASS, e_machine) of this Python process, read from its own executable: the
    class and machine a shared library must have to load here. None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        with open(sys.executable, "rb") as f:
            head = f.read(20)
        return _elf_id(head)
    except OSError:
        return None


def _elf_id(head: bytes) -> tuple[int, int] | None:
    if len(head) < 20 or head[:4] != b"\x7fELF":
        return None
    endian = "<" if head[5] == 1 else ">"
    return head[4], struct.unpack(endian + "H", head[18:20])[0]


_ELF_CLASS = {1: "32-bit", 2: "64-bit"}
_ELF_MACHINE = {3: "x86 (i386)", 40: "ARM", 62: "x86-64", 183: "AArch64", 243: "RISC-V"}


def unsafe_entries(names: list[str]) -> list[str]:
    """Zip entry names that would be written outside the extraction folder: absolute paths,
    drive letters, backslash paths and any '..' component."""
    bad = []
    for n in names:
        p = PurePosixPath(n.replace("\\", "/"))
        if p.is_absolute() or ".." in p.parts or (p.parts and ":" in p.parts[0]):
            bad.append(n)
    return bad


def open_fmu(path: str | Path, interface: Interface | None = None) -> FmuFile:
    """Check ``path`` and return what it holds. ``interface`` ``"cs"`` or ``"me"``; None
    chooses co-simulation when the FMU has it, else model exchange. Every problem found
    is raised at once as one InputError naming the file."""
    path = Path(path)
    if _FREE is not None and path.is_file():  # a sweep: the same file checked once
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size, interface)
        if key not in _OPENED:
            _OPENED[key] = _open_fmu(path, interface)
        return _OPENED[key]
    return _open_fmu(path, interface)


_OPENED: dict[tuple, FmuFile] = {}  # reuse_extractions(): files already checked


def _open_fmu(path: Path, interface: Interface | None) -> FmuFile:
    where = str(path)
    if not path.is_file():
        raise InputError(Problem(where, "", "an FMU file (run `make` to build it)",
                                 "no such file"))
    if interface not in (None, "cs", "me"):
        raise InputError(Problem(where, "interface", "'cs' or 'me'", repr(interface)))
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            infos = {i.filename: i for i in z.infolist()}
            bad = unsafe_entries(names)
            if bad:
                raise InputError(Problem(where, "zip entries", "paths inside the FMU folder",
                                         "entries that would be extracted outside it: "
                                         + ", ".join(map(repr, bad))))
            if "modelDescription.xml" not in names:
                raise InputError(Problem(where, "modelDescription.xml",
                                         "an FMU (a zip with modelDescription.xml at its root)",
                                         "a zip without it"))
            declared = _declared_version(where, z.read("modelDescription.xml"))
            if declared not in SUPPORTED_VERSIONS:
                raise InputError(Problem(where, "fmiVersion",
                                         "FMI " + " or ".join(SUPPORTED_VERSIONS),
                                         repr(declared)))
            md = _read_md(path)
            problems: list[Problem] = []
            version = 2 if md.fmiVersion == "2.0" else 3
            kinds = {"cs": md.coSimulation, "me": md.modelExchange}
            if interface is None:
                interface = "cs" if md.coSimulation is not None else "me"
            if kinds[interface] is None:
                have = [k for k, v in kinds.items() if v is not None]
                raise InputError(Problem(where, "interface", {
                    "cs": "a co-simulation FMU", "me": "a model-exchange FMU"}[interface],
                    "an FMU with " + (" and ".join(have) or "neither co-simulation nor "
                                      "model exchange (scheduled execution is not supported)")))
            ident = kinds[interface].modelIdentifier
            plat = FMI2_PLATFORM if version == 2 else FMI3_PLATFORM
            binary = f"binaries/{plat}/{ident}{sharedLibraryExtension}"
            if binary not in infos:
                found = sorted(n for n in names if n.startswith("binaries/") and
                               not n.endswith("/"))
                problems.append(Problem(where, binary, f"a binary for this platform ({plat})",
                                        "binaries " + ", ".join(found) if found
                                        else "no binaries"))
            else:
                problems += _check_binary(where, binary, z.read(binary))
    except zipfile.BadZipFile as e:
        raise InputError(Problem(where, "", "an FMU (a zip archive)", f"not a zip file ({e})"))
    except OSError as e:
        raise InputError(Problem(where, "", "a readable FMU file", str(e)))
    if problems:
        raise InputError(problems)
    return FmuFile(path, md, version, interface, ident, binary)


def _declared_version(where: str, xml: bytes) -> str | None:
    """The root's fmiVersion, read before fmpy parses the rest (which an FMI 1.0 or 4.0
    description would fail in ways that do not say why)."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise InputError(Problem(where, "modelDescription.xml", "well-formed XML",
                                 str(e))) from None
    return root.get("fmiVersion")


@functools.lru_cache(maxsize=32)
def _cached_md(path: str, mtime_ns: int, size: int) -> Any:
    return read_model_description(path, validate=False)


def model_description(path: str | Path) -> Any:
    """fmpy's ModelDescription of the FMU at ``path``, parsed once per file version (path,
    mtime, size) in a process: the loader, the FMU component and a sweep's runs share it.
    Raises what fmpy raises (OSError for a missing file)."""
    st = os.stat(path)
    return _cached_md(str(path), st.st_mtime_ns, st.st_size)


def _read_md(path: Path) -> Any:
    try:
        return model_description(path)
    except Exception as e:  # fmpy raises plain Exception (or lxml's) for a broken file
        raise InputError(Problem(str(path), "modelDescription.xml", "a readable FMI model "
                                 "description", f"{type(e).__name__}: {e}")) from None


def _check_binary(where: str, entry: str, data: bytes) -> list[Problem]:
    """A shared library this process can load: on Linux a whole ELF shared object of our
    class and machine (dlopen of a truncated one dies of SIGBUS, so it is checked here)."""
    host = _host_elf()
    if host is None:
        return []
    got = _elf_id(data[:20])
    if got is None:
        return [Problem(where, entry, "an ELF shared library", "a file that is not ELF")]
    if got != host:
        def say(ident: tuple[int, int]) -> str:
            return (f"{_ELF_CLASS.get(ident[0], f'class {ident[0]}')} "
                    f"{_ELF_MACHINE.get(ident[1], f'machine {ident[1]}')}")
        return [Problem(where, entry, f"a {say(host)} ELF library (this process)",
                        f"a {say(got)} one")]
    why = _elf_damage(data)
    return [Problem(where, entry, "a whole ELF shared library", why)] if why else []


def _elf_damage(data: bytes) -> str | None:
    """What is wrong with an ELF file of a known class, or None: not a shared object, or
    headers or loadable segments reaching past the end of the file (truncated)."""
    e = "<" if data[5] == 1 else ">"
    wide = data[4] == 2
    try:
        e_type = struct.unpack_from(e + "H", data, 16)[0]
        if wide:
            phoff, shoff = struct.unpack_from(e + "QQ", data, 32)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 54)
        else:
            phoff, shoff = struct.unpack_from(e + "II", data, 28)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 42)
        if e_type != 3:  # ET_DYN
            return f"an ELF file of type {e_type}, not a shared object (3)"
        n = len(data)
        if phoff + phentsize * phnum > n or shoff + shentsize * shnum > n:
            return f"a truncated ELF file ({n} bytes, its headers reach further)"
        for i in range(phnum):
            at = phoff + i * phentsize
            if wide:
                p_type, offset, filesz = (struct.unpack_from(e + "I", data, at)[0],
                                          *struct.unpack_from(e + "Q", data, at + 8),
                                          *struct.unpack_from(e + "Q", data, at + 32))
            else:
                p_type, offset = struct.unpack_from(e + "II", data, at)
                filesz = struct.unpack_from(e + "I", data, at + 16)[0]
            if p_type == 1 and offset + filesz > n:  # PT_LOAD
                return f"a truncated ELF file ({n} bytes, a segment ends at {offset + filesz})"
    except struct.error:
        return f"a truncated ELF file ({len(data)} bytes)"
    return None


def extract_fmu(fmu: FmuFile) -> str:
    """Unpack a checked FMU into a new temporary folder and return its path."""
    folder = tempfile.mkdtemp(prefix=f"tb_{fmu.model_identifier}_")
    with zipfile.ZipFile(fmu.path) as z:
        z.extractall(folder)  # entries were checked by open_fmu: none leaves the folder
    return folder


#: reuse_extractions(): (file, mtime, size) -> extracted folders not in use (None: off)
_FREE: dict[tuple, list[str]] | None = None
_MADE: dict[str, tuple[tuple, Any]] = {}  # folder -> (its key, its library held loaded)
_CLEANUP_PID: int | None = None


def reuse_extractions(on: bool = True) -> None:
    """For sweeps (testbench/montecarlo.py, testbench/poincare.py): in this process, a
    folder that :func:`release_extraction` gets back is kept, with its shared library held
    loaded, and :func:`acquire_extraction` hands it to the next component of the same FMU
    file (same path, mtime and size) instead of unzipping and loading it again. Components
    alive at the same time still get folders (and library copies) of their own, as with
    :func:`extract_fmu`. The folders are removed when the process exits."""
    global _FREE
    if on and _FREE is None:
        _FREE = {}
    elif not on and _FREE is not None:
        free, _FREE = _FREE, None
        for folders in free.values():
            for folder in folders:
                _remove(folder)


def acquire_extraction(fmu: FmuFile) -> str:
    """An extracted folder of ``fmu`` for one component: a kept one (reuse_extractions()),
    the folder of another component of the same file alive now (FMI instances of one
    library are independent unless the FMU says ``canBeInstantiatedOnlyOncePerProcess``:
    one unzip and one loaded library for a chain of 50), or a new one; give it back with
    :func:`release_extraction`."""
    if _FREE is None:
        if _once_per_process(fmu):
            return extract_fmu(fmu)
        st = fmu.path.stat()  # (a forked process does not share its parent's folders)
        key = (str(fmu.path.resolve()), st.st_mtime_ns, st.st_size, os.getpid())
        shared = _SHARED.get(key)
        if shared is None:
            shared = _SHARED[key] = [extract_fmu(fmu), 0]
            _SHARED_BY[shared[0]] = key
        shared[1] += 1
        return shared[0]
    _own()
    st = fmu.path.stat()
    key = (str(fmu.path.resolve()), st.st_mtime_ns, st.st_size)
    free = _FREE.get(key)
    if free:
        return free.pop()
    folder = extract_fmu(fmu)
    try:  # held: the component's dlclose then leaves it loaded for the next one
        lib = ctypes.CDLL(str(Path(folder, fmu.binary)))
    except OSError:
        lib = None  # the component's own load reports it
    _MADE[folder] = (key, lib)
    return folder


def release_extraction(folder: str) -> None:
    """Done with a folder from :func:`acquire_extraction`: kept for reuse, still in use by
    another component, else removed."""
    key = _SHARED_BY.get(folder)
    if key is not None:
        shared = _SHARED[key]
        shared[1] -= 1
        if shared[1] > 0:
            return
        del _SHARED[key], _SHARED_BY[folder]
    if _FREE is not None:
        _own()
        made = _MADE.get(folder)
        if made is not None and made[1] is not None:
            _FREE.setdefault(made[0], []).append(folder)
            return
    _remove(folder)


def _once_per_process(fmu: FmuFile) -> bool:
    kind = fmu.md.coSimulation if fmu.interface == "cs" else fmu.md.modelExchange
    return bool(getattr(kind, "canBeInstantiatedOnlyOncePerProcess", False))


#: folders that components alive at the same time share: (file, mtime, size, pid) ->
#: [folder, components using it]
_SHARED: dict[tuple, list] = {}
_SHARED_BY: dict[str, tuple] = {}


def _remove(folder: str) -> None:
    _MADE.pop(folder, None)
    shutil.rmtree(folder, ignore_errors=True)


def _own() -> None:
    """First use in this process (a forked pool worker inherits its parent's tables, whose
    folders are the parent's): start empty, and remove this process's kept folders at its
    exit (a pool worker's exit runs multiprocessing's finalizers, not atexit)."""
    global _CLEANUP_PID
    if _CLEANUP_PID == os.getpid():
        return
    _CLEANUP_PID = os.getpid()
    _MADE.clear()
    if _FREE is not None:
        _FREE.clear()
    from multiprocessing.util import Finalize

    Finalize(None, _remove_all, exitpriority=0)
    atexit.register(_remove_all)


def _remove_all() -> None:
    for folder in list(_MADE):
        _remove(folder)
    if _FREE is not None:
        _FREE.clear()


def resource_location(folder: str, version: int) -> bytes | None:
    """What the FMU is told of its ``resources/`` folder. FMI 2 (fmuResourceLocation): a
    file URI of the folder (RFC 3986, percent-encoded, as fmpy passes it). FMI 3
    (resourcePath): the absolute path with a trailing separator, or NULL when the FMU has
    no resources folder (FMI 3.0 §2.3.1)."""
    res = Path(folder, "resources").resolve()
    if version == 2:
        return res.as_uri().encode()
    if not res.is_dir():
        return None
    return (str(res) + ("\\" if sys.platform.startswith("win") else "/")).encode()


__all__ = ["FmuFile", "Interface", "acquire_extraction", "extract_fmu", "open_fmu",
           "release_extraction", "resource_location", "reuse_extractions", "unsafe_entries"]
