"""Compiled stepping: the master's loop over many steps per call, in native code.

:class:`Engine` lays out a :class:`~testbench.algorithm.Algorithm`'s plan for ``tb_run``
(testbench/native/tbnative.c, loaded by testbench/native_build.py): each component becomes a
node of a generic kind (an FMI 2 or FMI 3 co-simulation FMU through its own function
pointers, its signals of every FMI type moved by one set and one get call per type as
``fmu_vars.TypedIO`` moves them; a declared :mod:`testbench.native_blocks` block; or a
Python component called back through a function pointer). ``runner.run`` hands it blocks of steps, between which it runs
the observers (with the block's bus rows), the disturbance edges and the stop check.

Same results as ``Algorithm.step``: the same calls with the same arguments in the same order,
the same bus; a fault is raised as the Python path raises it (FMI status through the FMU's
own check, the non-finite output check per component, a Python component's exception), with
``algorithm.current`` naming the component. ``[run] engine = "python"`` (``Algorithm(engine=
"python")``) keeps the Python path; so does a missing library (one warning) and a real-time
clock (each step is paced by the clock).
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from .errors import ComponentError
from .native_blocks import Quantiser, Saturation, StateSpace, contiguous
from .native_build import library

_P = ctypes.c_void_p
_I32, _I64 = ctypes.c_int32, ctypes.c_int64
K_PY, K_FMU2, K_FMU3, K_SS, K_QUANT, K_SAT = range(6)
E_NONE, E_FMI, E_NONFINITE, E_SS, E_PY = range(5)
#: steps per native call: the longest a signal waits (about 1 ms of the leg's work)
BLOCK_STEPS = 256
_CALLBACK = ctypes.CFUNCTYPE(_I32, _I32, _I64)


class _Io(ctypes.Structure):  # tb_io: one fmiSet/fmiGet call
    _fields_ = [("fn", _P), ("vr", _P), ("nvr", ctypes.c_size_t), ("buf", _P),
                ("nval", ctypes.c_size_t), ("type", _I32), ("m", _I32), ("direct", _I32),
                ("buf_idx", _P), ("io_idx", _P)]


class _Node(ctypes.Structure):  # tb_node
    _fields_ = [("kind", _I32), ("divider", _I32), ("n_in", _I32), ("n_out", _I32),
                ("in_idx", _P), ("out0", _I64), ("u", _P), ("y", _P), ("comp", _P),
                ("dostep", _P), ("boolstatus", _P), ("gin", _P), ("gout", _P),
                ("n_gin", _I32), ("n_gout", _I32), ("held", _I32), ("newly_held", _I32),
                ("held_t", ctypes.c_double), ("ss", _P), ("p1", _P), ("p2", _P)]


class _Engine(ctypes.Structure):  # tb_engine
    _fields_ = [("n_nodes", _I32), ("jacobi", _I32), ("n_bus", _I32), ("n_ext", _I32),
                ("nodes", _P), ("ext_idx", _P), ("dt_ns", _I64), ("bus", _P), ("snap", _P),
                ("pycb", _CALLBACK), ("err_code", _I32), ("err_node", _I32),
                ("err_status", _I32), ("err_fn", _I32), ("err_k", _I64),
                ("err_group", _I32)]


class _SS(ctypes.Structure):  # tb_ss
    _fields_ = [("n_x", _I32), ("n_y", _I32), ("split", _I32), ("clipped", _I32),
                ("init", _I32), ("started", _I32), ("yoff", ctypes.c_double),
                ("lo", ctypes.c_double), ("hi", ctypes.c_double)] + [
                    (f, _P) for f in ("u0", "Cz", "A", "B", "G", "M", "z", "t1", "t2", "ddot",
                                      "dgemv")]


_blas: list = []


def numpy_blas() -> tuple[int, int] | None:
    """(ddot, dgemv) of the BLAS numpy calls for ``@``, when it is the scipy-openblas ILP64
    library numpy's wheels bundle (``scipy_cblas_*64_``); None otherwise (the state-space
    blocks then stay Python calls)."""
    if not _blas:
        found = None
        libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
        for path in sorted(libs.glob("libscipy_openblas64_*.so*")):
            try:
                lib = ctypes.CDLL(str(path))  # numpy's own copy: dlopen returns its handle
                found = (_addr(lib.scipy_cblas_ddot64_), _addr(lib.scipy_cblas_dgemv64_))
                break
            except (OSError, AttributeError):
                continue
        _blas.append(found)
    return _blas[0]


def _addr(fn) -> int:
    return ctypes.cast(fn, _P).value


#: tb_io element types (tbnative.c T_*), by (TypedIO group kind, ctypes element type)
_TYPES = {("float", ctypes.c_double): 0, ("float", ctypes.c_float): 1,
          ("int", ctypes.c_int8): 2, ("int", ctypes.c_uint8): 3, ("int", ctypes.c_int16): 4,
          ("int", ctypes.c_uint16): 5, ("int", ctypes.c_int32): 6, ("int", ctypes.c_uint32): 7,
          ("int", ctypes.c_int64): 8, ("int", ctypes.c_uint64): 9,
          ("bool", ctypes.c_int32): 10, ("bool", ctypes.c_bool): 11}


def _positions(idx, n: int) -> np.ndarray:
    """A TypedIO index (slice or array) as int64 positions."""
    return np.arange(n, dtype=np.int64)[idx] if isinstance(idx, slice) else \
        np.ascontiguousarray(idx, dtype=np.int64)


def _groups(io, values: np.ndarray, n_values: int, keep: list):
    """The tb_io array of a TypedIO's groups (None when a group's type is not known), each
    moving its elements between ``values`` (float64, in signal order) and its buffer."""
    arr = (_Io * len(io.groups))()
    for g, s in zip(io.groups, arr):
        t = _TYPES.get((g.kind, g.buf._type_))
        if t is None:
            return None
        b, x = _positions(g.buf_idx, g.n), _positions(g.io_idx, n_values)
        keep += [b, x]
        s.fn, s.vr, s.nvr = _addr(g.fn), ctypes.addressof(g.vr), g.nvr
        s.buf, s.nval, s.type, s.m = ctypes.addressof(g.buf), g.n, t, len(b)
        s.buf_idx = b.ctypes.data if len(b) else 0
        s.io_idx = x.ctypes.data if len(x) else 0
        s.direct = int(t == 0 and len(b) == g.n == n_values and
                       ctypes.addressof(g.buf) == values.ctypes.data and
                       np.array_equal(b, x) and np.array_equal(b, np.arange(g.n)))
    keep.append(arr)
    return arr


def _fmu_node(c, node: _Node, keep: list) -> bool:
    """Fill an FMU node from a started co-simulation FmuComponent: its doStep, and one set
    and one get call per FMI type, as its own step makes them (fmu_vars.TypedIO); False for
    model exchange or an FMU that has ended."""
    from .fmu import FmuComponent

    if not isinstance(c, FmuComponent) or c._slave is None or c._held or \
            c.interface != "cs" or c.step not in (c._step_cs2_real, c._step_cs3_f64,
                                                  c._step_cs):
        return False
    gi = c._in.single
    u = gi.view if gi is not None and gi.kind == "float" and gi.buf._type_ is \
        ctypes.c_double and gi.n == len(c.inputs) else np.zeros(len(c.inputs))
    y = c._out_np  # the component's own outputs (the single Float64 group's buffer, direct)
    gin, gout = _groups(c._in, u, len(c.inputs), keep), _groups(c._outio, y,
                                                                len(c.outputs), keep)
    if gin is None or gout is None or not (u.flags.c_contiguous and y.flags.c_contiguous):
        return False
    keep.append(u)
    node.comp = c._comp.value if isinstance(c._comp, _P) else c._comp
    node.kind = K_FMU2 if c.version == 2 else K_FMU3
    node.dostep = _addr(c._do)
    if c.version == 2:
        node.boolstatus = _addr(c._slave.dll.fmi2GetBooleanStatus)
    node.gin, node.n_gin = ctypes.addressof(gin), len(gin)
    node.gout, node.n_gout = ctypes.addressof(gout), len(gout)
    node.u = u.ctypes.data if len(u) else 0
    node.y = y.ctypes.data if len(y) else 0
    return True


def ss_block(spec: StateSpace, n_in: int, n_out: int):
    """A ``tb_ss`` for ``spec`` with its input and output arrays: (struct, u, y, what must
    be kept alive), or None when it cannot stand for the component (numpy's BLAS not found,
    a non-contiguous matrix, not one output, inputs not the block's)."""
    blas = numpy_blas()
    if blas is None or not contiguous(*spec.arrays()) or n_out != 1 or n_in != spec.n_y:
        return None
    nx, ny = spec.n_x, spec.n_y
    cz = np.concatenate([spec.Cz, spec.D]) if spec.split else spec.Cz
    z, t1, t2, u, y = (np.zeros(n) for n in (nx + ny, nx, nx, ny, 1))
    ss = _SS(nx, ny, int(spec.split), int(spec.correction == "clipped"),
             {None: 0, "copy": 1, "gain": 2}[spec.init], 0, float(spec.yoff),
             float(spec.lo), float(spec.hi))
    arrays = {"u0": spec.u0, "Cz": cz, "A": spec.Az, "B": spec.B, "G": spec.G,
              "M": spec.M, "z": z, "t1": t1, "t2": t2}
    for f, a in arrays.items():
        setattr(ss, f, a.ctypes.data if a is not None and a.size else 0)
    ss.ddot, ss.dgemv = blas
    return ss, u, y, [ss, *arrays.values(), u, y]


def layout(lib) -> tuple[list[int], list[int]]:
    """sizeof tb_node, tb_engine, tb_io, tb_ss: as compiled, and of their ctypes mirrors."""
    sizes = (_I64 * 4)()
    lib.tb_struct_sizes(sizes)
    return list(sizes), [ctypes.sizeof(t) for t in (_Node, _Engine, _Io, _SS)]


def check_layout(lib) -> None:
    """Raise RuntimeError when a ctypes mirror here differs in size from its C structure
    (an edit to one side only would have the loop read the wrong fields)."""
    sizes, mine = layout(lib)
    if sizes != mine:
        raise RuntimeError(f"tbnative.c structure sizes {list(sizes)} (tb_node, tb_engine, "
                           f"tb_io, tb_ss) differ from testbench/native.py's {mine}")


class Engine:
    """The compiled loop over one algorithm's plan and one bus (module docstring)."""

    def __init__(self, algorithm, bus: np.ndarray, lib=None):
        self.lib = lib or library()
        if not getattr(self.lib, "_layout_checked", False):
            check_layout(self.lib)
            self.lib._layout_checked = True
        self.algorithm = alg = algorithm
        system = alg.system
        self.bus = bus
        self.snap = np.zeros_like(bus)
        self.dt_ns = alg.dt_ns
        self._keep: list = []  # arrays and blocks the C structures point into
        n = len(alg._plan)
        self.nodes = (_Node * n)()
        self.python: dict[int, tuple] = {}
        self.n_native = 0
        for i, ((c, step, in_idx, out_idx, m), node) in enumerate(zip(alg._plan, self.nodes)):
            idx = np.ascontiguousarray(system.in_idx[c.name], dtype=np.int64)
            self._keep.append(idx)
            out = system.out_idx[c.name]
            node.divider, node.n_in, node.n_out = m, len(idx), len(out)
            node.in_idx = idx.ctypes.data if len(idx) else 0
            node.out0 = int(out[0]) if len(out) else 0
            if self._declare(c, node):
                self.n_native += 1
            else:
                node.kind = K_PY
                view = bus[out_idx]
                self.python[i] = (c, step, in_idx, out_idx, m, view, np.ones(len(out)))
        ext = np.ascontiguousarray(system.external_idx, dtype=np.int64)
        self._keep.append(ext)
        self.n_ext = len(ext)
        self.n_bus = system.size
        self.exc: BaseException | None = None
        self._cb = _CALLBACK(self._python_step)
        e = _Engine(n, int(alg.kind == "jacobi"), self.n_bus, self.n_ext,
                    ctypes.addressof(self.nodes), ext.ctypes.data if len(ext) else 0,
                    self.dt_ns, bus.ctypes.data, self.snap.ctypes.data, self._cb)
        self.struct = e
        self._ptr = ctypes.addressof(e)
        self.rows = np.zeros((BLOCK_STEPS, self.n_bus))
        self._ext_block = np.zeros((BLOCK_STEPS, max(self.n_ext, 1)))

    def _declare(self, c, node: _Node) -> bool:
        if _fmu_node(c, node, self._keep):
            return True
        spec = getattr(c, "native", None)
        spec = spec() if callable(spec) else None
        if isinstance(spec, StateSpace):
            return self._state_space(spec, node)
        if isinstance(spec, (Quantiser, Saturation)):
            a, b = ((spec.resolution, spec.resolution) if isinstance(spec, Quantiser)
                    else (spec.lo, spec.hi))
            p1, p2 = (np.ascontiguousarray(x, dtype=np.float64) for x in (a, b))
            if len(p1) != node.n_out or node.n_in != node.n_out:
                return False
            u = np.zeros(node.n_in)
            self._keep += [p1, p2, u]
            node.kind = K_QUANT if isinstance(spec, Quantiser) else K_SAT
            node.p1, node.p2, node.u = p1.ctypes.data, p2.ctypes.data, u.ctypes.data
            return True
        return False

    def _state_space(self, spec: StateSpace, node: _Node) -> bool:
        block = ss_block(spec, node.n_in, node.n_out)
        if block is None:
            return False
        ss, u, y, keep = block
        self._keep += keep
        node.kind, node.ss = K_SS, ctypes.addressof(ss)
        node.u, node.y = u.ctypes.data, y.ctypes.data
        return True

    def _python_step(self, i: int, k: int) -> int:
        """A Python component's step, as Algorithm.step makes it (called from tb_run)."""
        c, step, in_idx, out_idx, m, view, one = self.python[i]
        t_ns = k * self.dt_ns
        src = self.snap if self.struct.jacobi else self.bus
        try:
            self.algorithm.current = c.name
            self.bus[out_idx] = y = step(t_ns, self.dt_ns * m, src[in_idx])
            if not math.isfinite(view @ one):
                self.algorithm._non_finite(c, view, y, t_ns, "step")
        except BaseException as e:  # noqa: BLE001 - raised again by run() on return
            self.exc = e
            return 1
        return 0

    def run(self, k0: int, k1: int, externals) -> tuple[int, BaseException | None]:
        """Steps [k0, k1) (at most BLOCK_STEPS); the bus after each is in ``rows[:n]``.
        Returns (n completed, the fault of step k0 + n or None)."""
        ext = 0
        if self.n_ext:
            blk = _rows(externals, k0, k1)
            if not (blk.flags.c_contiguous and blk.dtype == np.float64):
                self._ext_block[: k1 - k0] = blk
                blk = self._ext_block
            ext = blk.ctypes.data
        n = self.lib.tb_run(self._ptr, k0, k1, ext, self.rows.ctypes.data)
        self._held()
        if n == k1 - k0:
            self.algorithm.current = None  # as after Algorithm.step: between steps, the master
            return n, None
        return n, self._fault(k0 + n)

    def _held(self) -> None:
        for i, node in enumerate(self.nodes):
            if node.newly_held:
                node.newly_held = 0
                self.algorithm._plan[i][0]._hold(node.held_t)

    def _fault(self, k: int) -> BaseException:
        e, alg = self.struct, self.algorithm
        c = alg._plan[e.err_node][0]
        alg.current = c.name
        t_ns = k * self.dt_ns
        if e.err_code == E_PY:
            exc, self.exc = self.exc, None
            return exc
        if e.err_code == E_FMI:
            fmi = "fmi2" if self.nodes[e.err_node].kind == K_FMU2 else "fmi3"
            fn = fmi + "DoStep" if e.err_fn == 1 else \
                (c._in if e.err_fn == 0 else c._outio).groups[e.err_group].name
            try:
                c._check(fn, e.err_status, t_ns)
            except ComponentError as err:
                return err
            return ComponentError(c.name, f"{fn} returned {e.err_status}")
        if e.err_code == E_SS:
            return ComponentError(c.name, getattr(c, "non_finite_message", "non-finite "
                                  "output {output} at t = {t:.6f} s").format(
                                      output=c.outputs[0], t=t_ns * 1e-9))
        view = self.bus[alg._plan[e.err_node][3]]
        try:
            alg._non_finite(c, view, view.copy(), t_ns, "step")
        except ComponentError as err:
            return err
        return ComponentError(c.name, f"non-finite output at t = {t_ns * 1e-9:.6f} s")


def _rows(externals, k0: int, k1: int) -> np.ndarray:
    """Rows k0..k1-1 of the externals (an array, or a schedule stream with ``block``)."""
    block = getattr(externals, "block", None)
    if block is not None:
        return block(k0, k1)
    return np.asarray(externals[k0:k1], dtype=np.float64)


def block_end(externals, k: int, k_end: int) -> int:
    """The end of the next block from step k: at most BLOCK_STEPS, and not past the chunk
    a schedule stream holds (so its rows are one slice)."""
    end = min(k + BLOCK_STEPS, k_end)
    chunk = getattr(externals, "chunk", None)
    if chunk:
        end = min(end, (k // chunk + 1) * chunk)
    return end


__all__ = ["BLOCK_STEPS", "Engine", "block_end", "ss_block"]
