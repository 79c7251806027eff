"""Build and load the compiled stepping library, ``build/native/libtbnative.so``.

    python -m testbench.native_build          # build it if missing or older than its source
    python -m testbench.native_build --force

The source is ``testbench/native/tbnative.c``; ``make fmus`` (and so ``make run`` and
``make test``) builds it with gcc, which the Makefile installs. :func:`library` builds it on
first use when it is missing or stale and gcc is there; when it cannot be had, it returns
None after one warning, and the master steps on the Python path (testbench/algorithm.py).

Flags: ``-O2 -ffp-contract=off`` and no ``-ffast-math``: every product and sum in the library
is one IEEE double operation in source order (no fused multiply-add), as in numpy's
elementwise loops, so a block gives the bits of the numpy code it stands for.
"""

from __future__ import annotations

import ctypes
import fcntl
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

log = logging.getLogger("testbench.native")

ROOT = Path(__file__).resolve().parent.parent
SOURCE = Path(__file__).resolve().parent / "native" / "tbnative.c"
LIBRARY = ROOT / "build" / "native" / "libtbnative.so"
CFLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c11",
          "-Wall", "-Wextra", "-fvisibility=hidden")
ABI_VERSION = 3

_lib: ctypes.PyDLL | None = None
_tried = False


def compile_shared(source: Path, library: Path, cflags: tuple[str, ...], fresh) -> Path:
    """Compile ``source`` into the shared ``library`` with gcc, unless ``fresh()`` (called under
    the lock) says the library is up to date; the library's path. Parallel workers build once
    (a lock file beside the library) and a reader never sees half a library (the result is
    renamed into place). Raises RuntimeError with gcc's message when compiling fails."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with open(library.parent / f".lock-{library.stem}", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if fresh():
            return library
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=library.parent)
        os.close(fd)
        cmd = ["gcc", *cflags, "-o", tmp, str(source), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as e:
            os.unlink(tmp)
            raise RuntimeError(f"gcc not found ({e})") from None
        if proc.returncode != 0:
            os.unlink(tmp)
            raise RuntimeError(f"gcc failed ({' '.join(cmd)}):\n{proc.stderr}")
        os.replace(tmp, library)  # atomic
    return library


def build(force: bool = False) -> Path:
    """Compile the library if it is missing or older than its source; its path. Raises
    RuntimeError with gcc's message when compiling fails."""
    return compile_shared(SOURCE, LIBRARY, CFLAGS, lambda: not force and LIBRARY.exists()
                          and LIBRARY.stat().st_mtime >= SOURCE.stat().st_mtime)


def library() -> ctypes.PyDLL | None:
    """The loaded library (built first if need be), or None with one warning."""
    global _lib, _tried
    if _tried:
        return _lib
    _tried = True
    if os.environ.get("TESTBENCH_NATIVE", "") == "0":  # tests and benchmarks: Python only
        return None
    try:
        path = build()
        lib = ctypes.PyDLL(str(path))  # keeps the GIL: callbacks into Python are cheap
        if lib.tb_abi_version() != ABI_VERSION:
            raise RuntimeError(f"{path} is ABI {lib.tb_abi_version()}, expected "
                               f"{ABI_VERSION}: rebuild with python -m testbench.native_build "
                               "--force")
    except (OSError, RuntimeError) as e:
        log.warning("compiled stepping unavailable, running on the Python path (slower, same "
                    "results): %s", " ".join(str(e).split())[:300])
        return None
    lib.tb_run.restype = ctypes.c_int64
    lib.tb_run.argtypes = (ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p,
                           ctypes.c_void_p)
    _lib = lib
    return lib


def main(argv: list[str] | None = None) -> int:
    force = "--force" in (argv if argv is not None else sys.argv[1:])
    try:
        print(build(force))
    except RuntimeError as e:
        print(f"testbench.native_build: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
