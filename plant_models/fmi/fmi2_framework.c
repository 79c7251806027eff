/* fmi2_framework.c -- the core of the shared FMI 2.0 framework: logging, instance lifecycle,
 * Real variable access and the co-simulation step, on top of the model contract in model.h.
 * fmi2_modelexchange.c adds model exchange and fmi2_refused.c the declined functions, so one
 * binary serves both interfaces. Models never edit these files.
 *
 * Co-simulation: fmi2DoStep holds the inputs over the step and takes
 * n = ceil(h / internal_step - 1e-9) equal classic-RK4 sub-steps (or calls model_cs_step when
 * the model provides one). The 1e-9 keeps h = 10 * internal_step from becoming 11 sub-steps
 * through rounding. A non-finite state afterwards is an fmi2Error with a logged message and
 * the last finite state kept, so the master can report a component fault and still read it.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FMU_FRAMEWORK_TABLES
#include "framework.h"

/* ------------------------------------------------------------------ logging and checks */

static void log_text(const ModelInstance *m, fmi2Status status, const char *text) {
    if (!m->callbacks.logger || (!m->logging_on && status < fmi2Error)) return;
    /* the logger treats its message as a printf format: escape '%' */
    char safe[1024];
    size_t j = 0;
    for (size_t i = 0; text[i] && j + 2 < sizeof safe; i++) {
        if (text[i] == '%') safe[j++] = '%';
        safe[j++] = text[i];
    }
    safe[j] = '\0';
    const char *category = status >= fmi2Error ? "logStatusError" : "logAll";
    m->callbacks.logger(m->callbacks.componentEnvironment, m->instance_name, status, category,
                        safe);
}

void fmu_log(const ModelInstance *m, fmi2Status status, const char *fmt, ...) {
    char text[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    log_text(m, status, text);
}

/* Every entry point starts here: a NULL instance or a call in the wrong state is an error. */
int fmu_allowed(ModelInstance *m, const char *function, int states) {
    if (!m) return 0;
    if (!((int)m->state & states)) {
        fmu_log(m, fmi2Error, "%s: not allowed in the current state (%d)", function,
                (int)m->state);
        return 0;
    }
    return 1;
}

fmi2Status fmu_unsupported(ModelInstance *m, const char *function, const char *why) {
    if (m) fmu_log(m, fmi2Error, "%s: not supported (%s)", function, why);
    return fmi2Error;
}

int fmu_all_finite(const double *v, size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* ------------------------------------------------------------------ services for models */

void fmu_get_states(const ModelInstance *m, double *x) {
    for (int i = 0; i < N_STATES; i++) x[i] = m->r[model_state_vr[i]];
}

void fmu_set_states(ModelInstance *m, const double *x) {
    for (int i = 0; i < N_STATES; i++) m->r[model_state_vr[i]] = x[i];
    m->dirty = 1;
}

void fmu_rk4_step(ModelInstance *m, double h) {
    double x[N_STATES], xt[N_STATES], k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES];
    fmu_get_states(m, x);
    model_derivatives(m, x, k1);
    for (int i = 0; i < N_STATES; i++) xt[i] = x[i] + 0.5 * h * k1[i];
    model_derivatives(m, xt, k2);
    for (int i = 0; i < N_STATES; i++) xt[i] = x[i] + 0.5 * h * k2[i];
    model_derivatives(m, xt, k3);
    for (int i = 0; i < N_STATES; i++) xt[i] = x[i] + h * k3[i];
    model_derivatives(m, xt, k4);
    for (int i = 0; i < N_STATES; i++)
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    fmu_set_states(m, x);
}

/* derivatives into their own variables, then the model's other outputs */
static void update_outputs(ModelInstance *m) {
    double x[N_STATES], dx[N_STATES];
    fmu_get_states(m, x);
    model_derivatives(m, x, dx);
    for (int i = 0; i < N_STATES; i++) m->r[model_derivative_vr[i]] = dx[i];
    model_outputs(m);
    m->dirty = 0;
}

/* parameters -> states -> outputs; used at exitInitializationMode and for reads before it */
static fmi2Status initialize(ModelInstance *m) {
    for (int vr = 0; vr < N_REALS; vr++) {
        if (model_real_causality[vr] != CAUSALITY_PARAMETER) continue;
        if (!isfinite(m->r[vr])) {
            fmu_log(m, fmi2Error, "parameter %s = %g is not finite", model_real_name[vr], m->r[vr]);
            return fmi2Error;
        }
    }
    if (!(m->r[VR_internal_step] > 0.0)) {
        fmu_log(m, fmi2Error, "parameter internal_step = %g s must be > 0", m->r[VR_internal_step]);
        return fmi2Error;
    }
    if (model_initialize(m) != fmi2OK) return fmi2Error;
    update_outputs(m);
    return fmi2OK;
}

/* ------------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    ModelInstance *m = c;
    if (!m) return fmi2Error;
    m->logging_on = loggingOn ? 1 : 0;
    for (size_t i = 0; i < nCategories; i++) {
        if (strcmp(categories[i], "logAll") && strcmp(categories[i], "logStatusError"))
            fmu_log(m, fmi2Warning, "unknown log category %s ignored", categories[i]);
    }
    return fmi2OK;
}

static void set_start_values(ModelInstance *m) {
    memcpy(m->r, model_real_start, sizeof m->r);
    m->time = 0.0;
    m->state = ST_INSTANTIATED;
    m->dirty = 1;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !instanceName) return NULL;
    ModelInstance probe = {.callbacks = *functions, .instance_name = (char *)instanceName};
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID)) {
        fmu_log(&probe, fmi2Error, "fmi2Instantiate: GUID %s does not match %s (this binary)",
                fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        fmu_log(&probe, fmi2Error, "fmi2Instantiate: unknown fmuType %d", (int)fmuType);
        return NULL;
    }
    ModelInstance *m = calloc(1, sizeof *m);
    char *name = malloc(strlen(instanceName) + 1);
    if (!m || !name) {
        free(m);
        free(name);
        fmu_log(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    strcpy(name, instanceName);
    m->instance_name = name;
    m->callbacks = *functions;
    m->type = fmuType;
    m->logging_on = loggingOn ? 1 : 0;
    set_start_values(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    ModelInstance *m = c;
    if (!m) return;
    free(m->instance_name);
    free(m);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ModelInstance *m = c;
    (void)toleranceDefined;  /* fixed-step integrator: the tolerance does not apply */
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!fmu_allowed(m, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    m->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    m->state = ST_INITIALIZATION;
    m->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2ExitInitializationMode", ST_INITIALIZATION)) return fmi2Error;
    if (initialize(m) != fmi2OK) {
        m->state = ST_ERROR;
        return fmi2Error;
    }
    m->state = m->type == fmi2CoSimulation ? ST_STEP_COMPLETE : ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2Terminate", ST_RUNNING)) return fmi2Error;
    m->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    ModelInstance *m = c;
    if (!m) return fmi2Error;
    set_start_values(m);
    return fmi2OK;
}

/* ------------------------------------------------------------------ variable access */

static int check_vrs(ModelInstance *m, const char *function, const fmi2ValueReference vr[],
                     size_t nvr) {
    if (nvr > 0 && !vr) {
        fmu_log(m, fmi2Error, "%s: vr is NULL", function);
        return 0;
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_REALS) {
            fmu_log(m, fmi2Error, "%s: unknown value reference %u", function, (unsigned)vr[i]);
            return 0;
        }
    }
    return 1;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2GetReal", ST_READABLE)) return fmi2Error;
    if (!check_vrs(m, "fmi2GetReal", vr, nvr)) return fmi2Error;
    if (m->dirty) {
        /* in Initialization Mode the states still follow the parameters */
        if (m->state == ST_INITIALIZATION) {
            if (initialize(m) != fmi2OK) return fmi2Error;
        } else if (m->state != ST_ERROR) {
            update_outputs(m);
        }
    }
    for (size_t i = 0; i < nvr; i++) value[i] = m->r[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2SetReal", ST_INSTANTIATED | ST_INITIALIZATION | ST_RUNNING))
        return fmi2Error;
    if (!check_vrs(m, "fmi2SetReal", vr, nvr)) return fmi2Error;
    int before_start = m->state & (ST_INSTANTIATED | ST_INITIALIZATION);
    for (size_t i = 0; i < nvr; i++) {
        int kind = model_real_causality[vr[i]];
        if (!(kind == CAUSALITY_INPUT || (kind == CAUSALITY_PARAMETER && before_start))) {
            fmu_log(m, fmi2Error, "fmi2SetReal: %s cannot be set %s", model_real_name[vr[i]],
                    kind == CAUSALITY_PARAMETER ? "after initialization (fixed parameter)"
                                                : "(not an input or parameter)");
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) m->r[vr[i]] = value[i];
    m->dirty = 1;
    return fmi2OK;
}

/* there are no Integer, Boolean or String variables: any value reference is unknown */
/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ModelInstance *m = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!fmu_allowed(m, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    const double h = communicationStepSize;
    if (!(h >= 0.0) || !isfinite(h)) {
        fmu_log(m, fmi2Error, "fmi2DoStep: communication step size %g s must be >= 0", h);
        return fmi2Error;
    }
    double x0[N_STATES];
    fmu_get_states(m, x0);
    /* the master's clock is authoritative: no drift from summing step sizes here */
    m->time = currentCommunicationPoint;
    fmi2Status status = fmi2OK;
#if MODEL_HAS_CS_STEP
    if (h > 0.0) status = model_cs_step(m, h);
#else
    const double n = ceil(h / m->r[VR_internal_step] - 1e-9);
    if (n > 1e9) {
        fmu_log(m, fmi2Error, "fmi2DoStep: %g sub-steps of internal_step = %g s for h = %g s",
                n, m->r[VR_internal_step], h);
        return fmi2Error;
    }
    const long steps = n < 1.0 ? 1 : (long)n;
    for (long k = 0; h > 0.0 && k < steps; k++) {
        fmu_rk4_step(m, h / (double)steps);
        m->time = currentCommunicationPoint + h * (double)(k + 1) / (double)steps;
    }
#endif
    double x[N_STATES];
    fmu_get_states(m, x);
    if (status < fmi2Error && !fmu_all_finite(x, N_STATES)) {
        fmu_log(m, fmi2Error,
                "fmi2DoStep: non-finite state in the step from t = %.9g s (h = %g s); "
                "last finite state kept", currentCommunicationPoint, h);
        status = fmi2Error;
    }
    if (status >= fmi2Error) {
        fmu_set_states(m, x0);
        m->time = currentCommunicationPoint;
        update_outputs(m);
        m->state = ST_ERROR;
        return status;
    }
    m->time = currentCommunicationPoint + h;
    update_outputs(m);
    return status;
}

