/* model.c -- the five-DOF biped on the shared FMI 2.0 framework (../fmi/model.h).
 *
 * States x = [theta1, theta2, theta3, omega1, omega2, omega3] (rad, rad/s), inputs u1, u2
 * (N.m). Swing-phase physics and the impact matrices are in biped_generated.h (written by
 * derive.py from the sympy model); this file solves the small linear systems, and in
 * co-simulation locates the impact theta1 = theta1d inside the step:
 *
 *   each RK4 sub-step x0 -> x1 of length hs: if g(x0) < 0 <= g(x1), g = theta1 - theta1d,
 *   find s in (0, hs] with g(RK4(x0, s)) = 0 (Illinois regula falsi, bracket kept, to
 *   1e-13 s), apply the impact map and the leg swap (eq. 5) to RK4(x0, s), and integrate
 *   the rest hs - s of the sub-step from there.
 *
 * The located time is exact for the integrator's own solution (a polynomial in s); its
 * distance from the true crossing is the RK4 error, O(hs^5).
 * Model exchange exposes g as the event indicator and applies the same map in
 * fmi2NewDiscreteStates.
 */
#include <math.h>

#include "model.h"
#include "biped_generated.h"

_Static_assert(N_STATES == 6, "x = [theta1..3, omega1..3] as in biped_generated.h");

static const fmi2ValueReference param_vr[BIPED_N_PARAMS] = {VR_m, VR_MH, VR_MT, VR_r, VR_l, VR_g};

static void gather_params(const ModelInstance *m, double *p) {
    for (int i = 0; i < BIPED_N_PARAMS; i++) p[i] = m->r[param_vr[i]];
}

/* Gaussian elimination with partial pivoting, A (n x n, row-major) and b overwritten. */
static int solve(int n, double *A, double *b, double *x) {
    for (int k = 0; k < n; k++) {
        int piv = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(A[i * n + k]) > fabs(A[piv * n + k])) piv = i;
        if (A[piv * n + k] == 0.0) return 0;
        if (piv != k) {
            for (int j = 0; j < n; j++) {
                double t = A[k * n + j];
                A[k * n + j] = A[piv * n + j];
                A[piv * n + j] = t;
            }
            double t = b[k];
            b[k] = b[piv];
            b[piv] = t;
        }
        for (int i = k + 1; i < n; i++) {
            double f = A[i * n + k] / A[k * n + k];
            for (int j = k; j < n; j++) A[i * n + j] -= f * A[k * n + j];
            b[i] -= f * b[k];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (int j = i + 1; j < n; j++) s -= A[i * n + j] * x[j];
        x[i] = s / A[i * n + i];
    }
    return 1;
}

fmi2Status model_initialize(ModelInstance *m) {
    const double *r = m->r;
    static const fmi2ValueReference positive[] = {VR_m, VR_MH, VR_MT, VR_r, VR_l};
    static const char *const positive_name[] = {"m", "MH", "MT", "r", "l"};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        if (!(r[positive[i]] > 0.0)) {
            fmu_log(m, fmi2Error, "parameter %s = %g must be > 0", positive_name[i], r[positive[i]]);
            return fmi2Error;
        }
    }
    if (!(r[VR_theta1d] > 0.0 && r[VR_theta1d] < 1.5707963267948966)) {
        fmu_log(m, fmi2Error, "parameter theta1d = %g rad must be in (0, pi/2)", r[VR_theta1d]);
        return fmi2Error;
    }
    const double x0[6] = {r[VR_theta1_0], r[VR_theta2_0], r[VR_theta3_0],
                          r[VR_omega1_0], r[VR_omega2_0], r[VR_omega3_0]};
    fmu_set_states(m, x0);
    /* no impact yet: counter and last-impact outputs start at 0 */
    m->r[VR_impacts] = 0.0;
    m->r[VR_t_impact] = 0.0;
    m->r[VR_omega1_minus] = 0.0;
    m->r[VR_force_ratio] = 0.0;
    m->r[VR_swing_foot_vz] = 0.0;
    return fmi2OK;
}

static void derivatives(const double *p, const double *u, const double *x, double *dx) {
    double D[9], b[3];
    biped_mass(x, p, D);
    biped_bias(x, u, p, b);
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    if (!solve(3, D, b, dx + 3)) dx[3] = dx[4] = dx[5] = NAN;
}

void model_derivatives(const ModelInstance *m, const double *x, double *dx) {
    double p[BIPED_N_PARAMS];
    gather_params(m, p);
    const double u[2] = {m->r[VR_u1], m->r[VR_u2]};
    derivatives(p, u, x, dx);
}

void model_outputs(ModelInstance *m) { (void)m; /* the impact outputs are set at the impact */ }

void model_event_indicators(const ModelInstance *m, const double *x, double *z) {
    z[0] = x[0] - m->r[VR_theta1d];
}

/* x (pre-impact) -> x (post-impact, legs swapped); records the impact outputs at time t */
static int apply_impact(ModelInstance *m, double *x, double t) {
    double p[BIPED_N_PARAMS], De[25], E[10], A[49], b[7], sol[7];
    gather_params(m, p);
    biped_impact_De(x, p, De);
    biped_impact_E(x, p, E);
    const double qd[5] = {x[3], x[4], x[5], 0.0, 0.0};
    for (int i = 0; i < 7; i++)
        for (int j = 0; j < 7; j++) A[i * 7 + j] = 0.0;
    for (int i = 0; i < 5; i++) {
        b[i] = 0.0;
        for (int j = 0; j < 5; j++) {
            A[i * 7 + j] = De[i * 5 + j];
            b[i] += De[i * 5 + j] * qd[j];
        }
        A[i * 7 + 5] = -E[0 * 5 + i];
        A[i * 7 + 6] = -E[1 * 5 + i];
        A[5 * 7 + i] = E[0 * 5 + i];
        A[6 * 7 + i] = E[1 * 5 + i];
    }
    b[5] = b[6] = 0.0;
    if (!solve(7, A, b, sol)) return 0;
    m->r[VR_impacts] += 1.0;
    m->r[VR_t_impact] = t;
    m->r[VR_omega1_minus] = x[3];
    m->r[VR_force_ratio] = fabs(sol[5] / sol[6]);
    m->r[VR_swing_foot_vz] = sol[4];
    const double th1 = x[0];
    x[0] = x[1];
    x[1] = th1;
    x[3] = sol[1];
    x[4] = sol[0];
    x[5] = sol[2];
    return 1;
}

static void rk4(const double *p, const double *u, const double *x, double h, double *out) {
    double k1[6], k2[6], k3[6], k4[6], xt[6];
    derivatives(p, u, x, k1);
    for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * h * k1[i];
    derivatives(p, u, xt, k2);
    for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * h * k2[i];
    derivatives(p, u, xt, k3);
    for (int i = 0; i < 6; i++) xt[i] = x[i] + h * k3[i];
    derivatives(p, u, xt, k4);
    for (int i = 0; i < 6; i++) out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* s in (0, hs] where theta1 of RK4(x0, s) reaches theta1d, given g(0) < 0 <= g(hs) */
static double locate(const double *p, const double *u, const double *x0, double hs, double g0,
                     double g1, double th1d) {
    double a = 0.0, b = hs, ga = g0, gb = g1, xs[6];
    int side = 0;
    for (int it = 0; it < 200 && b - a > 1e-13; it++) {
        double s = (a * gb - b * ga) / (gb - ga);
        if (!(s > a && s < b)) s = 0.5 * (a + b);
        rk4(p, u, x0, s, xs);
        double gs = xs[0] - th1d;
        if (gs < 0.0) {
            a = s;
            ga = gs;
            if (side == -1) gb *= 0.5;  /* Illinois: halve the stale end */
            side = -1;
        } else {
            b = s;
            gb = gs;
            if (side == 1) ga *= 0.5;
            side = 1;
        }
        if (gs == 0.0) break;
    }
    return b;  /* the end with g >= 0: the impact is never missed by rounding */
}

fmi2Status model_cs_step(ModelInstance *m, double h) {
    double p[BIPED_N_PARAMS], x[6], x1[6];
    gather_params(m, p);
    const double u[2] = {m->r[VR_u1], m->r[VR_u2]};
    const double th1d = m->r[VR_theta1d];
    const double t0 = m->time;
    const double nsub = ceil(h / m->r[VR_internal_step] - 1e-9);
    if (nsub > 1e9) {
        fmu_log(m, fmi2Error, "fmi2DoStep: %g sub-steps of internal_step = %g s", nsub,
                m->r[VR_internal_step]);
        return fmi2Error;
    }
    const long n = nsub < 1.0 ? 1 : (long)nsub;
    fmu_get_states(m, x);
    for (long k = 0; k < n; k++) {
        double t = t0 + h * (double)k / (double)n;
        const double t_end = t0 + h * (double)(k + 1) / (double)n;
        double left = t_end - t;
        for (int guard = 0; left > 0.0 && guard < 8; guard++) {
            rk4(p, u, x, left, x1);
            const double g0 = x[0] - th1d, g1 = x1[0] - th1d;
            if (!(g0 < 0.0 && g1 >= 0.0)) {
                for (int i = 0; i < 6; i++) x[i] = x1[i];
                break;
            }
            const double s = locate(p, u, x, left, g0, g1, th1d);
            rk4(p, u, x, s, x1);
            for (int i = 0; i < 6; i++) x[i] = x1[i];
            if (!apply_impact(m, x, t + s)) {
                fmu_log(m, fmi2Error, "impact at t = %.12g s: singular impact equations", t + s);
                return fmi2Error;
            }
            t += s;
            left = t_end - t;
        }
    }
    fmu_set_states(m, x);
    return fmi2OK;
}

fmi2Status model_event_update(ModelInstance *m, int *states_changed) {
    double x[6];
    fmu_get_states(m, x);
    *states_changed = 0;
    /* an event at the guard with theta1 increasing is an impact (ME: the solver located it) */
    if (x[0] - m->r[VR_theta1d] >= -1e-9 && x[3] > 0.0) {
        if (!apply_impact(m, x, m->time)) {
            fmu_log(m, fmi2Error, "impact at t = %.12g s: singular impact equations", m->time);
            return fmi2Error;
        }
        fmu_set_states(m, x);
        *states_changed = 1;
    }
    return fmi2OK;
}
