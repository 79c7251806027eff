/* model.c -- the underactuated leg on top of the shared FMI 2.0 framework (../fmi/model.h).
 *
 * States x = [theta1, theta2, omega1, omega2] (rad, rad/s), inputs u = [tau_knee, d1, d2]
 * (N.m). The physics is entirely in leg_generated.h, written by derive.py from the sympy
 * Lagrangian; this file only maps FMU variables to the generated functions' arrays.
 * Value references (VR_*) come from model_vars.h, generated from variables.py.
 */
#include <math.h>

#include "model.h"
#include "leg_generated.h"

_Static_assert(N_STATES == 4, "x = [theta1, theta2, omega1, omega2] as in leg_generated.h");

/* p[] in derive.PARAM_NAMES order, the order leg_generated.h indexes */
static const fmi2ValueReference param_vr[LEG_N_PARAMS] = {
    VR_L1, VR_Lc1x, VR_Lc1y, VR_Lc2, VR_M1, VR_M2, VR_I1, VR_I2, VR_Im, VR_n, VR_g,
};

static void gather_params(const ModelInstance *m, double *p) {
    for (int i = 0; i < LEG_N_PARAMS; i++) p[i] = m->r[param_vr[i]];
}

fmi2Status model_initialize(ModelInstance *m) {
    const double *r = m->r;
    /* a non-positive mass or inertia makes the mass matrix singular or indefinite */
    static const fmi2ValueReference positive[] = {VR_M1, VR_M2, VR_I1, VR_I2, VR_L1, VR_n};
    static const char *const positive_name[] = {"M1", "M2", "I1", "I2", "L1", "n"};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        if (!(r[positive[i]] > 0.0)) {
            fmu_log(m, fmi2Error, "parameter %s = %g must be > 0", positive_name[i],
                    r[positive[i]]);
            return fmi2Error;
        }
    }
    if (!(r[VR_Im] >= 0.0)) {
        fmu_log(m, fmi2Error, "parameter Im = %g must be >= 0", r[VR_Im]);
        return fmi2Error;
    }
    const double x0[4] = {r[VR_theta1_0], r[VR_theta2_0], r[VR_omega1_0], r[VR_omega2_0]};
    fmu_set_states(m, x0);
    return fmi2OK;
}

void model_derivatives(const ModelInstance *m, const double *x, double *dx) {
    double p[LEG_N_PARAMS];
    gather_params(m, p);
    const double u[3] = {m->r[VR_tau_knee], m->r[VR_d1], m->r[VR_d2]};
    leg_derivatives(p, x, u, dx);
}

void model_outputs(ModelInstance *m) {
    double p[LEG_N_PARAMS], x[N_STATES];
    gather_params(m, p);
    fmu_get_states(m, x);
    m->r[VR_com_x] = leg_com_x(p, x);
}
