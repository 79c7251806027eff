/* tbnative: the compiled stepping loop of testbench (testbench/native.py loads it with ctypes).
 *
 * One call, tb_run, advances a system over steps [k0, k1) exactly as testbench/algorithm.py
 * does (Gauss-Seidel or Jacobi, integer-ns time, per-component rate dividers), writing the
 * external inputs of each step from a table and copying the bus after each step into a row
 * buffer for the observers. Node kinds are generic: an FMI 2 / FMI 3 co-simulation FMU called
 * through its own function pointers, a linear state-space block (tb_ss_step, also called on
 * its own products through numpy's BLAS), a quantiser, a saturation,
 * and a Python component, called back through a function pointer. It knows no robot.
 *
 * Floating point: compiled with -ffp-contract=off and without -ffast-math, so every product
 * and sum written here is one IEEE operation in the order written (no FMA): the order of the
 * numpy expressions of the Python components it stands for (testbench/native_blocks.py).
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define EXPORT __attribute__((visibility("default")))

/* ------------------------------------------------------------------ linear state space */
/* The products go through the BLAS numpy itself calls for ``@`` (scipy-openblas, ILP64),
 * with the arguments numpy passes (matmul: a C-contiguous matrix @ vector is
 * dgemv(ColMajor, Trans, n, m, 1, A, n, x, 1, 0, y, 1); vector @ vector is ddot), so the
 * block computes what the component's own numpy step computes, bit for bit, whatever the
 * CPU's BLAS kernel; the elementwise parts are single IEEE operations in numpy's order. */
typedef double (*ddotT)(int64_t, const double *, int64_t, const double *, int64_t);
typedef void (*dgemvT)(int, int, int64_t, int64_t, double, const double *, int64_t,
                       const double *, int64_t, double, double *, int64_t);
enum { CblasColMajor = 102, CblasTrans = 112 };

typedef struct {
    int32_t n_x, n_y;
    int32_t split;      /* 0: v = dot(Cz, z), x+ = Az z over z = [x; y]; 1: C x + D y, A x + B y */
    int32_t clipped;    /* 0: x+ += G (out - yoff); 1: x+ += G (out - v) when out != v */
    int32_t init;       /* 0: none; 1: x = (y, 0...) at the first step; 2: x = M y if y finite */
    int32_t started;
    double yoff, lo, hi;
    const double *u0;   /* n_y */
    const double *Cz;   /* split: C (n_x) then D (n_y); else Cz (n_x + n_y) */
    const double *A;    /* split: A (n_x x n_x); else Az (n_x x (n_x + n_y)) */
    const double *B;    /* split: B (n_x x n_y) */
    const double *G;    /* n_x */
    const double *M;    /* n_x x n_y */
    double *z;          /* n_x + n_y: x then y */
    double *t1, *t2;    /* n_x work */
    void *ddot, *dgemv;
} tb_ss;

static void gemv(const tb_ss *s, const double *A, int64_t m, int64_t n, const double *x,
                 double *y)
{
    ((dgemvT)s->dgemv)(CblasColMajor, CblasTrans, n, m, 1.0, A, n, x, 1, 0.0, y, 1);
}

/* 0, or 1 when the output is not finite before clipping */
EXPORT int32_t tb_ss_step(tb_ss *s, const double *u, double *out)
{
    const int64_t nx = s->n_x, ny = s->n_y;
    double *x = s->z, *y = s->z + nx;
    const ddotT dot = (ddotT)s->ddot;
    for (int64_t j = 0; j < ny; j++)
        y[j] = u[j] - s->u0[j];
    if (!s->started) {
        s->started = 1;
        if (s->init == 1) {
            memset(x, 0, sizeof(double) * (size_t)nx);
            for (int64_t j = 0; j < ny && j < nx; j++)
                x[j] = y[j];
        } else if (s->init == 2) {
            bool finite = true;
            for (int64_t j = 0; j < ny; j++)
                finite = finite && isfinite(y[j]);
            if (finite) {
                gemv(s, s->M, nx, ny, y, s->t1);
                memcpy(x, s->t1, sizeof(double) * (size_t)nx);
            }
        }
    }
    double v = s->split ? dot(nx, s->Cz, 1, x, 1) + dot(ny, s->Cz + nx, 1, y, 1)
                        : dot(nx + ny, s->Cz, 1, s->z, 1);
    v = s->yoff + v;
    if (!isfinite(v))
        return 1;
    const double o = v > s->hi ? s->hi : (v < s->lo ? s->lo : v);
    *out = o;
    if (s->split) {
        gemv(s, s->A, nx, nx, x, s->t1);
        gemv(s, s->B, nx, ny, y, s->t2);
        for (int64_t i = 0; i < nx; i++)
            s->t1[i] = s->t1[i] + s->t2[i];
    } else {
        gemv(s, s->A, nx, nx + ny, s->z, s->t1);
    }
    if (!s->clipped || o != v) {
        const double d = s->clipped ? o - v : o - s->yoff;
        for (int64_t i = 0; i < nx; i++)
            s->t1[i] = s->t1[i] + s->G[i] * d;
    }
    memcpy(x, s->t1, sizeof(double) * (size_t)nx);
    return 0;
}

/* ------------------------------------------------------------------ FMI function types */
/* Every fmi2Set/Get<Type> has one shape, (instance, vrs, nvr, values), and every fmi3 one
 * (instance, vrs, nvr, values, nValues), whatever the element type of ``values``. */
typedef int (*fmi2IoT)(void *, const uint32_t *, size_t, void *);
typedef int (*fmi3IoT)(void *, const uint32_t *, size_t, void *, size_t);
typedef int (*fmi2DoStepT)(void *, double, double, int);
typedef int (*fmi2GetBooleanStatusT)(void *, int, int *);
typedef int (*fmi3DoStepT)(void *, double, double, bool, bool *, bool *, bool *, double *);

enum { K_PY = 0, K_FMU2 = 1, K_FMU3 = 2, K_SS = 3, K_QUANT = 4, K_SAT = 5 };
enum { E_NONE = 0, E_FMI = 1, E_NONFINITE = 2, E_SS = 3, E_PY = 4 };
enum { F_SET = 0, F_DOSTEP = 1, F_GET = 2 };
/* element types of an FMU value buffer: T_BOOL_INT is fmi2Boolean (int), T_BOOL fmi3Boolean */
enum { T_F64 = 0, T_F32, T_I8, T_U8, T_I16, T_U16, T_I32, T_U32, T_I64, T_U64, T_BOOL_INT,
       T_BOOL };

/* One fmiSet/fmiGet call per step: one FMI type's variables (testbench/fmu_vars.py TypedIO
 * group). The selected elements move between the node's float64 values (u or y, io_idx)
 * and the group's buffer (buf_idx) as the Python path moves them: floats as they are (Float32
 * rounded by the cast), Booleans as v != 0, integers as rint(v) cast to the type; back as
 * the type's value in float64. ``direct``: buf is u / y itself, nothing to convert. */
typedef struct {
    void *fn;
    const uint32_t *vr;
    size_t nvr;             /* value references */
    void *buf;
    size_t nval;            /* values in buf (FMI 3: array elements count) */
    int32_t type, m, direct;
    const int64_t *buf_idx, *io_idx;  /* m positions in buf, in u / y */
} tb_io;

static void io_put(const tb_io *g, const double *u)
{
    const int64_t *b = g->buf_idx, *x = g->io_idx;
    for (int32_t j = 0; j < g->m; j++) {
        const double v = u[x[j]];
        switch (g->type) {
        case T_F64: ((double *)g->buf)[b[j]] = v; break;
        case T_F32: ((float *)g->buf)[b[j]] = (float)v; break;
        case T_I8: ((int8_t *)g->buf)[b[j]] = (int8_t)rint(v); break;
        case T_U8: ((uint8_t *)g->buf)[b[j]] = (uint8_t)rint(v); break;
        case T_I16: ((int16_t *)g->buf)[b[j]] = (int16_t)rint(v); break;
        case T_U16: ((uint16_t *)g->buf)[b[j]] = (uint16_t)rint(v); break;
        case T_I32: ((int32_t *)g->buf)[b[j]] = (int32_t)rint(v); break;
        case T_U32: ((uint32_t *)g->buf)[b[j]] = (uint32_t)rint(v); break;
        case T_I64: ((int64_t *)g->buf)[b[j]] = (int64_t)rint(v); break;
        case T_U64: ((uint64_t *)g->buf)[b[j]] = (uint64_t)rint(v); break;
        case T_BOOL_INT: ((int *)g->buf)[b[j]] = v != 0.0; break;
        case T_BOOL: ((bool *)g->buf)[b[j]] = v != 0.0; break;
        }
    }
}

static void io_take(const tb_io *g, double *y)
{
    const int64_t *b = g->buf_idx, *x = g->io_idx;
    for (int32_t j = 0; j < g->m; j++) {
        double v = 0.0;
        switch (g->type) {
        case T_F64: v = ((const double *)g->buf)[b[j]]; break;
        case T_F32: v = (double)((const float *)g->buf)[b[j]]; break;
        case T_I8: v = (double)((const int8_t *)g->buf)[b[j]]; break;
        case T_U8: v = (double)((const uint8_t *)g->buf)[b[j]]; break;
        case T_I16: v = (double)((const int16_t *)g->buf)[b[j]]; break;
        case T_U16: v = (double)((const uint16_t *)g->buf)[b[j]]; break;
        case T_I32: v = (double)((const int32_t *)g->buf)[b[j]]; break;
        case T_U32: v = (double)((const uint32_t *)g->buf)[b[j]]; break;
        case T_I64: v = (double)((const int64_t *)g->buf)[b[j]]; break;
        case T_U64: v = (double)((const uint64_t *)g->buf)[b[j]]; break;
        case T_BOOL_INT: v = (double)((const int *)g->buf)[b[j]]; break;
        case T_BOOL: v = ((const bool *)g->buf)[b[j]] ? 1.0 : 0.0; break;
        }
        y[x[j]] = v;
    }
}

typedef struct {
    int32_t kind, divider, n_in, n_out;
    const int64_t *in_idx;  /* n_in bus slots */
    int64_t out0;           /* the outputs are one run of bus slots from here */
    double *u, *y;          /* n_in, n_out float64 values (an FMU's: its own arrays) */
    /* FMU */
    void *comp, *dostep, *boolstatus;
    tb_io *gin, *gout;      /* the set calls, the get calls, in the Python path's order */
    int32_t n_gin, n_gout;
    int32_t held, newly_held;
    double held_t;
    /* the others */
    tb_ss *ss;
    const double *p1, *p2;  /* quantiser: resolution (0: none); saturation: lo, hi */
} tb_node;

typedef int32_t (*tb_pycb)(int32_t node, int64_t k);

typedef struct {
    int32_t n_nodes, jacobi, n_bus, n_ext;
    tb_node *nodes;
    const int64_t *ext_idx;
    int64_t dt_ns;
    double *bus, *snap;
    tb_pycb pycb;
    int32_t err_code, err_node, err_status, err_fn;
    int64_t err_k;
    int32_t err_group;      /* F_SET / F_GET: which group's call had the worst status */
} tb_engine;

static int fail(tb_engine *e, int32_t code, int32_t node, int64_t k, int32_t status, int32_t fn)
{
    e->err_code = code;
    e->err_node = node;
    e->err_k = k;
    e->err_status = status;
    e->err_fn = fn;
    return -1;
}

/* Every group's call, as TypedIO.write / read make them (all of them, whatever a status);
 * the worst status and the first group that returned it. */
static int io_calls(tb_node *n, int32_t v3, int32_t set, int32_t *where)
{
    tb_io *gs = set ? n->gin : n->gout;
    const int32_t ng = set ? n->n_gin : n->n_gout;
    int worst = 0;
    for (int32_t i = 0; i < ng; i++) {
        tb_io *g = &gs[i];
        if (set && !g->direct)
            io_put(g, n->u);
        const int st = v3 ? ((fmi3IoT)g->fn)(n->comp, g->vr, g->nvr, g->buf, g->nval)
                          : ((fmi2IoT)g->fn)(n->comp, g->vr, g->nvr, g->buf);
        if (st > worst) {
            worst = st;
            *where = i;
        }
        if (!set && !g->direct)
            io_take(g, n->y);
    }
    return worst;
}

/* The FMU ended the simulation (fmi2Terminated / fmi3 terminateSimulation): its outputs are
 * held from now on; the first time, at time t (s), which Python reports. */
static void hold(tb_node *n, double t)
{
    if (!n->held) {
        n->newly_held = 1;
        n->held_t = t;
    }
    n->held = 1;
}

static int step_fmu2(tb_engine *e, tb_node *n, int32_t i, int64_t k, int64_t t_ns, int64_t h_ns)
{
    int st;
    if (n->n_in) {
        st = io_calls(n, 0, 1, &e->err_group);
        if (st > 1)
            return fail(e, E_FMI, i, k, st, F_SET);
    }
    st = ((fmi2DoStepT)n->dostep)(n->comp, (double)t_ns * 1e-9, (double)h_ns * 1e-9, 1);
    if (st) {
        int ended = 0;
        if (st == 2) {  /* Discard: did the FMU end the simulation (fmi2Terminated = 3)? */
            int flag = 0;
            if (!((fmi2GetBooleanStatusT)n->boolstatus)(n->comp, 3, &flag) && flag) {
                ended = 1;
                hold(n, (double)(t_ns + h_ns) * 1e-9);
            }
        }
        if (!ended && st > 1)
            return fail(e, E_FMI, i, k, st, F_DOSTEP);
    }
    st = io_calls(n, 0, 0, &e->err_group);
    if (st > 1)
        return fail(e, E_FMI, i, k, st, F_GET);
    return 0;
}

static int step_fmu3(tb_engine *e, tb_node *n, int32_t i, int64_t k, int64_t t_ns, int64_t h_ns)
{
    int st;
    if (n->n_in) {
        st = io_calls(n, 1, 1, &e->err_group);
        if (st > 1)
            return fail(e, E_FMI, i, k, st, F_SET);
    }
    bool ev = false, term = false, early = false;
    double last = 0.0;
    st = ((fmi3DoStepT)n->dostep)(n->comp, (double)t_ns * 1e-9, (double)h_ns * 1e-9, true,
                                  &ev, &term, &early, &last);
    if (term && st < 2)
        hold(n, last);
    if (st) {
        int ended = 0;
        if (st == 2 && term) {
            ended = 1;
            hold(n, (double)(t_ns + h_ns) * 1e-9);
        }
        if (!ended && st > 1)
            return fail(e, E_FMI, i, k, st, F_DOSTEP);
    }
    st = io_calls(n, 1, 0, &e->err_group);
    if (st > 1)
        return fail(e, E_FMI, i, k, st, F_GET);
    return 0;
}

/* Advance steps [k0, k1). ext: (k1 - k0) x n_ext rows (NULL when n_ext is 0); rows:
 * (k1 - k0) x n_bus, the bus after each step (NULL: not kept). Returns the number of steps
 * completed; when it is short of k1 - k0, err_* say why (the step err_k did not complete). */
EXPORT int64_t tb_run(tb_engine *e, int64_t k0, int64_t k1, const double *ext, double *rows)
{
    double *bus = e->bus;
    e->err_code = E_NONE;
    for (int64_t k = k0; k < k1; k++) {
        const int64_t r = k - k0;
        if (e->n_ext) {
            const double *x = ext + (size_t)r * (size_t)e->n_ext;
            for (int32_t j = 0; j < e->n_ext; j++)
                bus[e->ext_idx[j]] = x[j];
        }
        const double *src = bus;
        if (e->jacobi) {
            memcpy(e->snap, bus, sizeof(double) * (size_t)e->n_bus);
            src = e->snap;
        }
        const int64_t t_ns = k * e->dt_ns;
        for (int32_t i = 0; i < e->n_nodes; i++) {
            tb_node *n = &e->nodes[i];
            const int32_t m = n->divider;
            if (m != 1 && k % m != 0)
                continue;
            if (n->kind == K_PY) {
                if (e->pycb(i, k))
                    return fail(e, E_PY, i, k, 0, 0), r;
                continue;
            }
            const int64_t h_ns = e->dt_ns * m;
            double *out = bus + n->out0;
            for (int32_t j = 0; j < n->n_in; j++)
                n->u[j] = src[n->in_idx[j]];
            switch (n->kind) {
            case K_FMU2:
            case K_FMU3:
                if (!n->held) {
                    int rc = n->kind == K_FMU2 ? step_fmu2(e, n, i, k, t_ns, h_ns)
                                               : step_fmu3(e, n, i, k, t_ns, h_ns);
                    if (rc)
                        return r;
                }
                memcpy(out, n->y, sizeof(double) * (size_t)n->n_out);
                break;
            case K_SS: {
                int32_t rc = tb_ss_step(n->ss, n->u, n->y);
                if (rc)
                    return fail(e, E_SS, i, k, rc - 1, 0), r;
                memcpy(out, n->y, sizeof(double) * (size_t)n->n_out);
                break;
            }
            case K_QUANT:
                for (int32_t j = 0; j < n->n_out; j++) {
                    const double q = n->p1[j];
                    out[j] = q > 0 ? rint(n->u[j] / q) * q : n->u[j];
                }
                break;
            case K_SAT:
                for (int32_t j = 0; j < n->n_out; j++) {
                    const double v = n->u[j];
                    out[j] = v > n->p2[j] ? n->p2[j] : (v < n->p1[j] ? n->p1[j] : v);
                }
                break;
            }
            for (int32_t j = 0; j < n->n_out; j++)
                if (!isfinite(out[j]))
                    return fail(e, E_NONFINITE, i, k, 0, 0), r;
        }
        if (rows)
            memcpy(rows + (size_t)r * (size_t)e->n_bus, bus, sizeof(double) * (size_t)e->n_bus);
    }
    return k1 - k0;
}

EXPORT int32_t tb_abi_version(void) { return 3; }

/* sizeof each structure testbench/native.py mirrors with ctypes (checked there once) */
EXPORT void tb_struct_sizes(int64_t out[4])
{
    out[0] = (int64_t)sizeof(tb_node);
    out[1] = (int64_t)sizeof(tb_engine);
    out[2] = (int64_t)sizeof(tb_io);
    out[3] = (int64_t)sizeof(tb_ss);
}
