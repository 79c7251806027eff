"""Open an SSP package safely: unpack the ZIP into a private folder, refusing any entry that
would land outside it, and resolve the relative URIs an SSD uses (``resources/x.fmu``).

Used by :mod:`testbench.ssp`. ``open_package(path)`` accepts an ``.ssp`` ZIP or a bare
``.ssd`` file (an SSP already unpacked: its URIs resolve against the file's folder). The unpacked
folder lives until the process exits (the FMUs in it are loaded from there during the run).

Refused, naming the entry (SSP 1.0/2.0 section "System Structure Package": the archive must
hold ``SystemStructure.ssd`` at its root; names with ``..``, absolute names, drive letters and
backslashes are the "Zip Slip" the standard warns of; symbolic links could point anywhere):
not a ZIP, an encrypted entry, an unsafe name, a link, more than ``MAX_BYTES`` unpacked.
"""

from __future__ import annotations

import atexit
import shutil
import stat
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlsplit

from .errors import InputError, Problem

ROOT_SSD = "SystemStructure.ssd"
MAX_BYTES = 4 << 30  # 4 GiB unpacked: far above any FMU set, far below a ZIP bomb's claim


@dataclass(frozen=True)
class Package:
    """An opened SSP: ``base`` is the folder the SSD's relative URIs resolve against."""

    path: Path  # the .ssp, .ssd or folder as given
    base: Path  # unpacked root (or the .ssd's folder)
    ssd: Path  # the SystemStructure.ssd inside ``base``
    unpacked: bool = False  # True: ``base`` is a private copy of a ZIP

    def label(self, inner: Path | str) -> str:
        """How errors name a file inside the package: ``sys.ssp/resources/a.ssv``."""
        try:
            rel = Path(inner).resolve().relative_to(self.base.resolve()).as_posix()
        except ValueError:
            return str(inner)
        if self.unpacked:
            return f"{self.path}/{rel}"
        return str((self.path if self.path.is_dir() else self.path.parent) / rel)


def _safe_name(name: str) -> str | None:
    """Why ``name`` may not be unpacked, or None when it is safe."""
    if "\\" in name:
        return "a backslash (entry names use '/')"
    p = PurePosixPath(name)
    if p.is_absolute() or (p.parts and ":" in p.parts[0]):
        return "an absolute path"
    if ".." in p.parts:
        return "'..' (it would land outside the package)"
    if "\x00" in name:
        return "a NUL character"
    return None


def _unpack(path: Path, dest: Path) -> None:
    where = str(path)
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise InputError(Problem(where, "", "an SSP package (a ZIP archive holding "
                                 f"{ROOT_SSD})", "a file that is not a ZIP archive")) from None
    except OSError as e:
        raise InputError(Problem(where, "", "a readable SSP package", e.strerror or str(e)))
    problems = []
    total = 0
    with zf:
        infos = zf.infolist()
        for info in infos:
            why = _safe_name(info.filename)
            if why is None and stat.S_ISLNK(info.external_attr >> 16):
                why = "a symbolic link"
            if why is None and info.flag_bits & 0x1:
                why = "encryption (SSP forbids it)"
            if why:
                problems.append(Problem(where, f"entry '{info.filename}'",
                                        "a relative name inside the package", why))
            total += info.file_size
        if total > MAX_BYTES:
            problems.append(Problem(where, "", f"at most {MAX_BYTES >> 30} GiB unpacked",
                                    f"{total / 2**30:.1f} GiB"))
        if not any(i.filename == ROOT_SSD for i in infos):
            problems.append(Problem(where, ROOT_SSD, f"an entry named {ROOT_SSD} at the root "
                                    "of the package", "none (entries: " + ", ".join(
                                        sorted(i.filename for i in infos)[:8]) + ")"))
        if problems:
            raise InputError(problems)
        root = dest.resolve()
        for info in infos:
            target = (dest / info.filename).resolve()
            if root != target and root not in target.parents:  # belt and braces
                raise InputError(Problem(where, f"entry '{info.filename}'",
                                         "a name inside the package", "one outside it"))
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    shutil.copyfileobj(src, out, 1 << 20)
            except (zipfile.BadZipFile, NotImplementedError, OSError) as e:
                raise InputError(Problem(where, f"entry '{info.filename}'",
                                         "an entry stored or deflated (SSP allows these two)",
                                         str(e))) from None


def open_package(path: str | Path) -> Package:
    """Open ``path`` (``.ssp`` or ``.ssd``); raises :class:`InputError` (exit 2)."""
    path = Path(path)
    if not path.exists():
        raise InputError(Problem(str(path), "", "an SSP package (.ssp) or an SSD file",
                                 "no such file"))
    if path.is_dir():
        ssd = path / ROOT_SSD
        if not ssd.is_file():
            raise InputError(Problem(str(path), ROOT_SSD, f"a folder holding {ROOT_SSD}",
                                     "no such file"))
        return Package(path, path, ssd)
    if path.suffix.lower() == ".ssd":
        return Package(path, path.parent, path)
    dest = Path(tempfile.mkdtemp(prefix="testbench-ssp-"))
    atexit.register(shutil.rmtree, dest, True)
    try:
        _unpack(path, dest)
    except InputError:
        shutil.rmtree(dest, True)
        raise
    return Package(path, dest, dest / ROOT_SSD, unpacked=True)


def resolve(pkg: Package, uri: str, relative_to: Path) -> tuple[Path | None, str]:
    """The file a relative URI in an SSD names, or (None, why not).

    Only relative URIs without scheme, authority or fragment are followed, and only to a file
    inside the package (SSP: "implementations are only required to support relative URIs";
    those that climb out with ``..`` are not followed here, for safety).
    """
    if uri == "":
        return None, "an empty URI"
    parts = urlsplit(uri)
    if parts.scheme or parts.netloc:
        return None, f"the absolute URI '{uri}' (only relative URIs inside the package are " \
                     "followed)"
    if parts.fragment or parts.query:
        return None, f"'{uri}' with a fragment or query (not supported)"
    rel = unquote(parts.path)
    target = (relative_to / rel).resolve()
    root = pkg.base.resolve()
    if root not in target.parents:
        return None, f"'{uri}', which leads outside the package"
    if not target.is_file():
        return None, f"'{uri}', which is not in the package"
    return target, ""
