/* framework.h -- internals shared by the framework's own files. Models include model.h only. */
#ifndef PLANT_FRAMEWORK_H
#define PLANT_FRAMEWORK_H

#include "model.h"

#define ST_ANY_ME (ST_EVENT | ST_CONTINUOUS)
#define ST_RUNNING (ST_STEP_COMPLETE | ST_ANY_ME)
#define ST_READABLE (ST_INITIALIZATION | ST_RUNNING | ST_TERMINATED | ST_ERROR)

/* 1 if m is non-NULL and in one of `states`; else logs (when it can) and returns 0 */
int fmu_allowed(ModelInstance *m, const char *function, int states);
/* logs "<function>: not supported (<why>)" and returns fmi2Error */
fmi2Status fmu_unsupported(ModelInstance *m, const char *function, const char *why);
int fmu_all_finite(const double *v, size_t n);

#endif
