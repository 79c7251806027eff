/* fmi2_framework.c -- the whole FMI 2.0 API (co-simulation and model exchange in one binary)
 * on top of the small model contract in model.h. Models never edit this file.
 *
 * Co-simulation: fmi2DoStep holds the inputs over the step and takes
 * n = ceil(h / internal_step - 1e-9) equal classic-RK4 sub-steps (or calls model_cs_step when
 * the model provides one). The 1e-9 keeps h = 10 * internal_step from becoming 11 sub-steps
 * through rounding. A non-finite state afterwards is an fmi2Error with a logged message and
 * the last finite state kept, so the master can report a component fault and still read it.
 * FMU state (get/set/serialize) is not supported: canGetAndSetFMUstate="false".
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FMU_FRAMEWORK_TABLES
#include "model.h"

#define ST_ANY_ME (ST_EVENT | ST_CONTINUOUS)
#define ST_RUNNING (ST_STEP_COMPLETE | ST_ANY_ME)
#define ST_READABLE (ST_INITIALIZATION | ST_RUNNING | ST_TERMINATED | ST_ERROR)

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
static int allowed(ModelInstance *m, const char *function, int states) {
    if (!m) return 0;
    if (!(m->state & states)) {
        fmu_log(m, fmi2Error, "%s: not allowed in the current state (%d)", function,
                (int)m->state);
        return 0;
    }
    return 1;
}

static fmi2Status unsupported(ModelInstance *m, const char *function, const char *why) {
    if (m) fmu_log(m, fmi2Error, "%s: not supported (%s)", function, why);
    return fmi2Error;
}

static int all_finite(const double *v, size_t n) {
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
    if (!allowed(m, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    m->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    m->state = ST_INITIALIZATION;
    m->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2ExitInitializationMode", ST_INITIALIZATION)) return fmi2Error;
    if (initialize(m) != fmi2OK) {
        m->state = ST_ERROR;
        return fmi2Error;
    }
    m->state = m->type == fmi2CoSimulation ? ST_STEP_COMPLETE : ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2Terminate", ST_RUNNING)) return fmi2Error;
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
    if (!allowed(m, "fmi2GetReal", ST_READABLE)) return fmi2Error;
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
    if (!allowed(m, "fmi2SetReal", ST_INSTANTIATED | ST_INITIALIZATION | ST_RUNNING))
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
#define NO_VARIABLES_OF_TYPE(fn, T)                                                     \
    fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, T value[]) { \
        ModelInstance *m = c;                                                           \
        (void)vr;                                                                       \
        (void)value;                                                                    \
        if (!m) return fmi2Error;                                                       \
        if (nvr == 0) return fmi2OK;                                                    \
        fmu_log(m, fmi2Error, #fn ": unknown value reference %u", (unsigned)vr[0]);     \
        return fmi2Error;                                                               \
    }
NO_VARIABLES_OF_TYPE(fmi2GetInteger, fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String)
NO_VARIABLES_OF_TYPE(fmi2SetInteger, const fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, const fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2SetString, const fmi2String)

/* ------------------------------------------------------------------ FMU state: unsupported */

#define NO_FMU_STATE "canGetAndSetFMUstate=false"
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return unsupported(c, "fmi2GetFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    (void)s;
    return unsupported(c, "fmi2SetFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return unsupported(c, "fmi2FreeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)s;
    (void)size;
    return unsupported(c, "fmi2SerializedFMUstateSize", NO_FMU_STATE);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s;
    (void)b;
    (void)n;
    return unsupported(c, "fmi2SerializeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)b;
    (void)n;
    (void)s;
    return unsupported(c, "fmi2DeSerializeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vu[],
                                        size_t nu, const fmi2ValueReference vk[], size_t nk,
                                        const fmi2Real dvk[], fmi2Real dvu[]) {
    (void)vu, (void)nu, (void)vk, (void)nk, (void)dvk, (void)dvu;
    return unsupported(c, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative=false");
}

/* ------------------------------------------------------------------ model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2EnterEventMode", ST_ANY_ME)) return fmi2Error;
    m->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2NewDiscreteStates", ST_EVENT)) return fmi2Error;
    int states_changed = 0;
#if MODEL_HAS_EVENT_UPDATE
    if (model_event_update(m, &states_changed) != fmi2OK) return fmi2Error;
#endif
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = states_changed ? fmi2True : fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2EnterContinuousTimeMode", ST_EVENT)) return fmi2Error;
    m->state = ST_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    ModelInstance *m = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(m, "fmi2CompletedIntegratorStep", ST_CONTINUOUS)) return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2SetTime", ST_ANY_ME)) return fmi2Error;
    m->time = time;
    m->dirty = 1;
    return fmi2OK;
}

static int check_nx(ModelInstance *m, const char *function, size_t n, size_t expected) {
    if (n == expected) return 1;
    fmu_log(m, fmi2Error, "%s: got %zu values, the model has %zu", function, n, expected);
    return 0;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2SetContinuousStates", ST_ANY_ME)) return fmi2Error;
    if (!check_nx(m, "fmi2SetContinuousStates", nx, N_STATES)) return fmi2Error;
    fmu_set_states(m, x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2GetDerivatives", ST_ANY_ME | ST_TERMINATED)) return fmi2Error;
    if (!check_nx(m, "fmi2GetDerivatives", nx, N_STATES)) return fmi2Error;
    double x[N_STATES];
    fmu_get_states(m, x);
    model_derivatives(m, x, dx);
    if (!all_finite(dx, N_STATES)) {
        fmu_log(m, fmi2Error, "fmi2GetDerivatives: non-finite derivative at t = %g s", m->time);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t ni) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2GetEventIndicators", ST_ANY_ME | ST_TERMINATED)) return fmi2Error;
    if (!check_nx(m, "fmi2GetEventIndicators", ni, N_EVENT_INDICATORS)) return fmi2Error;
#if N_EVENT_INDICATORS > 0
    double x[N_STATES];
    fmu_get_states(m, x);
    model_event_indicators(m, x, z);
#else
    (void)z;
#endif
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    ModelInstance *m = c;
    if (!allowed(m, "fmi2GetContinuousStates", ST_READABLE)) return fmi2Error;
    if (!check_nx(m, "fmi2GetContinuousStates", nx, N_STATES)) return fmi2Error;
    fmu_get_states(m, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    ModelInstance *m = c;
    if (!m) return fmi2Error;
    if (!check_nx(m, "fmi2GetNominalsOfContinuousStates", nx, N_STATES)) return fmi2Error;
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs=false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder=0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ModelInstance *m = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(m, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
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
    if (status < fmi2Error && !all_finite(x, N_STATES)) {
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

fmi2Status fmi2CancelStep(fmi2Component c) {
    return unsupported(c, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending");
}

#define NO_STATUS(fn, T)                                                     \
    fmi2Status fn(fmi2Component c, const fmi2StatusKind s, T *value) {       \
        (void)s;                                                             \
        (void)value;                                                         \
        return unsupported(c, #fn, "fmi2DoStep never returns fmi2Pending");  \
    }
NO_STATUS(fmi2GetStatus, fmi2Status)
NO_STATUS(fmi2GetRealStatus, fmi2Real)
NO_STATUS(fmi2GetIntegerStatus, fmi2Integer)
NO_STATUS(fmi2GetBooleanStatus, fmi2Boolean)
NO_STATUS(fmi2GetStringStatus, fmi2String)
