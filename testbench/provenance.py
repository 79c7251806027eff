"""Where a run came from, for its log's metadata: git revision and package versions."""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path

from . import __version__

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("fmpy", "numpy", "scipy", "mcap")


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """``git describe --always --dirty`` of this checkout, once per process (a sweep's runs
    would otherwise start a git subprocess each)."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(packages: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    """``git_revision``, ``version.testbench``, ``python`` and ``version.<package>`` for each
    of ``packages`` (read once per process: installed versions do not change under a run)."""
    return dict(_provenance(tuple(packages)))


@functools.lru_cache(maxsize=8)
def _provenance(packages: tuple[str, ...]) -> dict[str, str]:
    from importlib import metadata as importlib_metadata  # here: it costs every start-up

    md = {"git_revision": git_revision(), "version.testbench": __version__,
          "python": platform.python_version()}
    for pkg in packages:
        try:
            md[f"version.{pkg}"] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            md[f"version.{pkg}"] = "not installed"
    return md
