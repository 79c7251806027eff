/* model.h -- the contract between the shared FMI 2.0 framework (fmi2_framework.c) and one model.
 *
 * Models never edit this file or the framework. A model folder supplies model.c, which
 * implements the "required" functions below, and a Python variable list from which
 * plant_models/build.py generates both modelDescription.xml and model_vars.h, so value
 * references in the XML and in C cannot disagree.
 *
 * model_vars.h (generated) defines:
 *   MODEL_IDENTIFIER_STR, MODEL_GUID           strings matching modelDescription.xml
 *   N_REALS, N_STATES, N_EVENT_INDICATORS      counts
 *   MODEL_HAS_CS_STEP, MODEL_HAS_EVENT_UPDATE  0/1: does model.c provide the optional hooks
 *   VR_<name>                                  the value reference of every Real variable
 *   under FMU_FRAMEWORK_TABLES: start values, causality, state and derivative tables.
 *
 * All variables are Reals; the value reference of a Real is its index in ModelInstance.r.
 * Every model must declare a parameter called internal_step (s): the co-simulation sub-step.
 *
 * Call sequence seen by a model:
 *   model_initialize      once per exitInitializationMode (and lazily when a master reads
 *                         values during Initialization Mode): check parameters, set the states
 *                         from the parameters. Return fmi2Error (after fmu_log) to refuse.
 *   model_derivatives     any number of times, with any trial state x (RK4 stages, ME solver).
 *   model_outputs         after the states changed: compute outputs/locals that are not
 *                         states or derivatives (the framework fills the derivatives itself).
 * None of these may keep hidden state between calls except in ModelInstance.
 */
#ifndef PLANT_MODEL_H
#define PLANT_MODEL_H

#include <stddef.h>

#include "fmi2Functions.h"
#include "model_vars.h"

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INITIALIZATION = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,  /* co-simulation */
    ST_EVENT = 1 << 3,          /* model exchange */
    ST_CONTINUOUS = 1 << 4,     /* model exchange */
    ST_TERMINATED = 1 << 5,
    ST_ERROR = 1 << 6
} ModelState;

typedef struct ModelInstance {
    double r[N_REALS];  /* every Real, indexed by value reference */
    double time;        /* s */
    ModelState state;
    fmi2Type type;
    int logging_on;
    int dirty;          /* states, inputs or parameters changed since outputs were computed */
    char *instance_name;
    fmi2CallbackFunctions callbacks;
} ModelInstance;

/* ---- required of every model (model.c) ---- */
fmi2Status model_initialize(ModelInstance *m);
void model_derivatives(const ModelInstance *m, const double *x, double *dx);
void model_outputs(ModelInstance *m);
#if N_EVENT_INDICATORS > 0
void model_event_indicators(const ModelInstance *m, const double *x, double *z);
#endif

/* ---- optional hooks, enabled by flags in the model's variable list ---- */
#if MODEL_HAS_CS_STEP
/* Advance the states in m->r from m->time by h (inputs held), e.g. RK4 with impact location
 * and an impact map. The framework checks the result for non-finite values afterwards. */
fmi2Status model_cs_step(ModelInstance *m, double h);
#endif
#if MODEL_HAS_EVENT_UPDATE
/* Model exchange: handle an event in fmi2NewDiscreteStates (e.g. apply an impact map).
 * Set *states_changed when the continuous states were re-initialised. */
fmi2Status model_event_update(ModelInstance *m, int *states_changed);
#endif

/* ---- framework services a model may call ---- */
/* printf-style log; messages with status >= fmi2Error are always passed on. */
void fmu_log(const ModelInstance *m, fmi2Status status, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
/* states <-> r, in the order of the state table */
void fmu_get_states(const ModelInstance *m, double *x);
void fmu_set_states(ModelInstance *m, const double *x);
/* one classic RK4 step of length h on the states in m->r (inputs held) */
void fmu_rk4_step(ModelInstance *m, double h);

#endif
