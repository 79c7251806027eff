"""The HZD controller's per-sample arithmetic in C, with the bits of its Python code.

    python -m controllers.hzd_native          # build build/native/libhzd.so if missing or stale

``controllers/hzd.py`` steps through :func:`library` when it loads (one ctypes call per sample
instead of ~40 µs of Python: the observer's model prediction and correction, the generated
output terms, ψ_α and the torques). The C source is generated here: the model's functions
(``mass``, ``bias``, ``hzd_terms``) translated from the generated Python of
``plant_models/biped/biped_numeric.py`` expression by expression (:func:`translate`), and the
step itself (``_STEP``), a line-for-line copy of ``HzdController._estimate``/``step``.

Same bits as the Python path, by construction and checked (tests/test_hzd_native.py):

- every expression keeps Python's evaluation tree (fully parenthesised, left to right), and
  is compiled ``-O2 -ffp-contract=off -fno-fast-math`` (no fused multiply-add, no
  reassociation) and ``-fno-builtin`` (``pow``, ``sin``, ``cos`` are the C library's calls,
  the same glibc functions CPython's ``**`` and ``math.sin``/``math.cos`` call);
- ``a ** b`` is ``py_pow``: CPython's ``float_pow`` for finite operands (b = 0 → 1, a = 0,
  a < 0 with an integral b by |a| and the sign, a = 1), then ``pow``;
- constants Python folds (``1/4``, ``-1/2``, ``5/4``) are folded by the C compiler from the
  same IEEE operations on the same doubles.

What C does not do, Python does, from the same state: the first sample (no estimate yet), a
sample at which the observer sees an impact (the impact map is numpy's linear algebra), and a
sample whose torque is not finite (so the fault and its message are the Python path's).
``step`` returns 1 for those before changing any state; ``hzd.py`` then runs its Python step.
When gcc or the build is missing, :func:`library` returns None and hzd.py stays in Python.
"""

from __future__ import annotations

import ast
import ctypes
import logging
import sys
from pathlib import Path

from testbench.native_build import compile_shared

log = logging.getLogger("controllers.hzd_native")

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "plant_models" / "biped" / "biped_numeric.py"
SOURCE = ROOT / "build" / "native" / "hzd.c"
LIBRARY = ROOT / "build" / "native" / "libhzd.so"
CFLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin",
          "-std=c11", "-Wall", "-fvisibility=hidden")

#: layout of the state vector shared with hzd.py (doubles)
XH, UH, A, P, IN, T, K, EPS, ALPHA, LIM, POLE, WARMUP, PLANT, HAS, OUT = (
    0, 6, 8, 17, 23, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38)
SIZE = OUT + 7

_MATH = {"sin": "sin", "cos": "cos", "sqrt": "sqrt", "tan": "tan", "exp": "exp", "log": "log"}
_OPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}


def _expr(node: ast.AST) -> str:
    """C for one expression of the generated module, parenthesised as Python evaluates it."""
    if isinstance(node, ast.BinOp):
        left, right = _expr(node.left), _expr(node.right)
        if isinstance(node.op, ast.Pow):
            return f"py_pow({left}, {right})"
        return f"({left} {_OPS[type(node.op)]} {right})"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return f"(-{_expr(node.operand)})"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.UAdd):
        return _expr(node.operand)
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return repr(float(node.value))  # the same double Python converts an int to
    if isinstance(node, ast.Name):
        return node.id
    if (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)
            and isinstance(node.slice, ast.Constant) and type(node.slice.value) is int):
        return f"{node.value.id}[{node.slice.value}]"
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and isinstance(node.func.value, ast.Name) and node.func.value.id == "math"
            and node.func.attr in _MATH and len(node.args) == 1 and not node.keywords):
        return f"{_MATH[node.func.attr]}({_expr(node.args[0])})"
    raise ValueError(f"{GENERATED.name}: cannot translate {ast.dump(node)[:80]}")


def translate(source: str, names: tuple[str, ...] = ("mass", "bias", "hzd_terms")) -> str:
    """C functions ``static void NAME(const double *args..., double *out)`` for the generated
    Python functions ``names`` (assignments to locals, then ``return [..]``)."""
    tree = ast.parse(source)
    out = []
    for fn in tree.body:
        if not isinstance(fn, ast.FunctionDef) or fn.name not in names:
            continue
        args = ", ".join(f"const double *{a.arg}" for a in fn.args.args)
        lines = [f"static void {fn.name}({args}, double *out) {{"]
        for st in fn.body:
            if isinstance(st, ast.Assign) and len(st.targets) == 1 and \
                    isinstance(st.targets[0], ast.Name):
                lines.append(f"    const double {st.targets[0].id} = {_expr(st.value)};")
            elif isinstance(st, ast.Return) and isinstance(st.value, ast.List):
                lines += [f"    out[{i}] = {_expr(e)};" for i, e in enumerate(st.value.elts)]
            else:
                raise ValueError(f"{GENERATED.name}: {fn.name}: cannot translate "
                                 f"{ast.dump(st)[:80]}")
        out.append("\n".join(lines) + "\n}\n")
    if len(out) != len(names):
        raise ValueError(f"{GENERATED.name}: expected functions {names}")
    return "\n".join(out)


_HEAD = r"""/* GENERATED by controllers/hzd_native.py from plant_models/biped/biped_numeric.py and
   controllers/hzd.py -- do not edit. */
#include <math.h>

/* CPython's float_pow for finite operands (Objects/floatobject.c), then the C library's pow */
static double py_pow(double iv, double iw) {
    int negate = 0;
    if (iw == 0.0) return 1.0;
    if (iv == 0.0) {
        int odd = (fmod(fabs(iw), 2.0) == 1.0);
        return odd ? iv : 0.0;
    }
    if (iv < 0.0) {
        iv = -iv;
        negate = (fmod(fabs(iw), 2.0) == 1.0);
    }
    if (iv == 1.0) return negate ? -1.0 : 1.0;
    double ix = pow(iv, iw);
    return negate ? -ix : ix;
}
"""

_STEP = r"""
static void solve3(const double *d, const double *b, double *x) {
    const double c00 = d[4] * d[8] - d[5] * d[7];
    const double c01 = d[5] * d[6] - d[3] * d[8];
    const double c02 = d[3] * d[7] - d[4] * d[6];
    const double det = d[0] * c00 + d[1] * c01 + d[2] * c02;
    const double c10 = d[2] * d[7] - d[1] * d[8];
    const double c11 = d[0] * d[8] - d[2] * d[6];
    const double c12 = d[1] * d[6] - d[0] * d[7];
    const double c20 = d[1] * d[5] - d[2] * d[4];
    const double c21 = d[2] * d[3] - d[0] * d[5];
    const double c22 = d[0] * d[4] - d[1] * d[3];
    x[0] = (c00 * b[0] + c10 * b[1] + c20 * b[2]) / det;
    x[1] = (c01 * b[0] + c11 * b[1] + c21 * b[2]) / det;
    x[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det;
}

static double psi_alpha(double x1, double x2, double alpha) {
    const double s2 = copysign(py_pow(fabs(x2), alpha), x2);
    const double phi = x1 + copysign(py_pow(fabs(x2), 2.0 - alpha), x2) / (2.0 - alpha);
    return -s2 - copysign(py_pow(fabs(phi), alpha / (2.0 - alpha)), phi);
}

/* One controller sample on the state vector s (layout: hzd_native.py); 0: done, the outputs
   at s[OUT..OUT+6]; 1: nothing changed, the Python step must do this sample. */
__attribute__((visibility("default"))) int hzd_step(double *s) {
    const double *th = s + IN;
    const double T = s[T_];
    double x[6];
    const int observer = (s[PLANT] == 0.0);
    if (observer) {
        const double *xh = s + XH;
        double d[9], b[3], acc[3];
        if (s[HAS] == 0.0) return 1;
        mass(xh, s + P, d);
        bias(xh, s + UH, s + P, b);
        solve3(d, b, acc);
        for (int i = 0; i < 3; i++) x[i] = xh[i] + T * xh[3 + i] + 0.5 * T * T * acc[i];
        for (int i = 0; i < 3; i++) x[3 + i] = xh[3 + i] + T * acc[i];
        if (fabs(th[0] - x[0]) > 0.2 && fabs(th[0] - x[1]) < 0.2) return 1;
        const double p = s[POLE];
        const double k1 = 1.0 - p * p, k2 = py_pow(1.0 - p, 2.0) / T;
        for (int i = 0; i < 3; i++) {
            const double e = th[i] - x[i];
            x[i] += k1 * e;
            x[3 + i] += k2 * e;
        }
    } else {
        for (int i = 0; i < 6; i++) x[i] = th[i];
    }
    const double k = s[K] + 1.0;
    double h[10];
    hzd_terms(x, s + A, s + P, h);
    const double eps = s[EPS], alpha = s[ALPHA];
    const double v1 = psi_alpha(h[0], eps * h[2], alpha) / py_pow(eps, 2.0) - h[8];
    const double v2 = psi_alpha(h[1], eps * h[3], alpha) / py_pow(eps, 2.0) - h[9];
    const double det = h[4] * h[7] - h[5] * h[6];
    const double u1 = (h[7] * v1 - h[5] * v2) / det;
    const double u2 = (h[4] * v2 - h[6] * v1) / det;
    if (!(isfinite(u1) && isfinite(u2))) return 1;
    const double lim = s[LIM];
    const int warm = observer && k <= s[WARMUP];
    double *out = s + OUT;
    /* Python's min(max(u, -lim), lim): max keeps the first of equals, so does min */
    const double m1 = (-lim > u1) ? -lim : u1, m2 = (-lim > u2) ? -lim : u2;
    out[0] = warm ? 0.0 : ((lim < m1) ? lim : m1);
    out[1] = warm ? 0.0 : ((lim < m2) ? lim : m2);
    out[2] = h[0];
    out[3] = h[1];
    for (int i = 0; i < 3; i++) out[4 + i] = x[3 + i];
    if (observer) for (int i = 0; i < 6; i++) s[XH + i] = x[i];
    s[UH] = out[0];
    s[UH + 1] = out[1];
    s[K] = k;
    return 0;
}
"""


def c_source() -> str:
    """The library's whole C source."""
    defs = "".join(f"#define {n} {v}\n" for n, v in (
        ("XH", XH), ("UH", UH), ("A", A), ("P", P), ("IN", IN), ("T_", T), ("K", K),
        ("EPS", EPS), ("ALPHA", ALPHA), ("LIM", LIM), ("POLE", POLE), ("WARMUP", WARMUP),
        ("PLANT", PLANT), ("HAS", HAS), ("OUT", OUT)))
    return _HEAD + defs + "\n" + translate(GENERATED.read_text()) + _STEP


def build(force: bool = False) -> Path:
    """Write the C source and compile it when it changed or the library is missing; the
    library's path. RuntimeError with gcc's message when compiling fails."""
    src = c_source()

    def fresh() -> bool:  # under the build lock: up to date, or the new source written
        if not force and LIBRARY.exists() and SOURCE.exists() and SOURCE.read_text() == src:
            return True
        SOURCE.write_text(src)
        return False

    return compile_shared(SOURCE, LIBRARY, CFLAGS, fresh)


_fn = None
_tried = False


def library():
    """``hzd_step`` as a ctypes function of one pointer (built on first use if needed), or
    None (no gcc, a failed build: the Python path, with one warning)."""
    global _fn, _tried
    if _tried:
        return _fn
    _tried = True
    try:
        lib = ctypes.CDLL(str(build()))
    except (RuntimeError, OSError) as e:
        log.warning("HZD controller in Python (no compiled step: %s)", e)
        return None
    fn = lib.hzd_step
    fn.argtypes = (ctypes.c_void_p,)
    fn.restype = ctypes.c_int
    _fn = fn
    return fn


if __name__ == "__main__":
    print(build(force="--force" in sys.argv[1:]))
