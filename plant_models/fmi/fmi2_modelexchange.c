/* fmi2_modelexchange.c -- the FMI 2.0 model-exchange functions of the shared framework.
 * The environment integrates; the FMU evaluates model_derivatives at the states it is given.
 * Events: model_event_indicators, and model_event_update in fmi2NewDiscreteStates, when the
 * model declares them (model_vars.h); the leg has none.
 */
#include "framework.h"

/* ------------------------------------------------------------------ model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2EnterEventMode", ST_ANY_ME)) return fmi2Error;
    m->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2NewDiscreteStates", ST_EVENT)) return fmi2Error;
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
    if (!fmu_allowed(m, "fmi2EnterContinuousTimeMode", ST_EVENT)) return fmi2Error;
    m->state = ST_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    ModelInstance *m = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!fmu_allowed(m, "fmi2CompletedIntegratorStep", ST_CONTINUOUS)) return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2SetTime", ST_ANY_ME)) return fmi2Error;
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
    if (!fmu_allowed(m, "fmi2SetContinuousStates", ST_ANY_ME)) return fmi2Error;
    if (!check_nx(m, "fmi2SetContinuousStates", nx, N_STATES)) return fmi2Error;
    fmu_set_states(m, x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2GetDerivatives", ST_ANY_ME | ST_TERMINATED)) return fmi2Error;
    if (!check_nx(m, "fmi2GetDerivatives", nx, N_STATES)) return fmi2Error;
    double x[N_STATES];
    fmu_get_states(m, x);
    model_derivatives(m, x, dx);
    if (!fmu_all_finite(dx, N_STATES)) {
        fmu_log(m, fmi2Error, "fmi2GetDerivatives: non-finite derivative at t = %g s", m->time);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t ni) {
    ModelInstance *m = c;
    if (!fmu_allowed(m, "fmi2GetEventIndicators", ST_ANY_ME | ST_TERMINATED)) return fmi2Error;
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
    if (!fmu_allowed(m, "fmi2GetContinuousStates", ST_READABLE)) return fmi2Error;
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

