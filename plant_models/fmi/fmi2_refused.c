/* fmi2_refused.c -- FMI 2.0 functions this framework declines, each with a logged reason:
 * no Integer/Boolean/String variables, no FMU state (canGetAndSetFMUstate="false"), no
 * directional derivatives, no input interpolation, and no asynchronous steps (so
 * fmi2CancelStep and fmi2Get*Status have nothing to report).
 */
#include "framework.h"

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
    return fmu_unsupported(c, "fmi2GetFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    (void)s;
    return fmu_unsupported(c, "fmi2SetFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return fmu_unsupported(c, "fmi2FreeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)s;
    (void)size;
    return fmu_unsupported(c, "fmi2SerializedFMUstateSize", NO_FMU_STATE);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s;
    (void)b;
    (void)n;
    return fmu_unsupported(c, "fmi2SerializeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)b;
    (void)n;
    (void)s;
    return fmu_unsupported(c, "fmi2DeSerializeFMUstate", NO_FMU_STATE);
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vu[],
                                        size_t nu, const fmi2ValueReference vk[], size_t nk,
                                        const fmi2Real dvk[], fmi2Real dvu[]) {
    (void)vu, (void)nu, (void)vk, (void)nk, (void)dvk, (void)dvu;
    return fmu_unsupported(c, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative=false");
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return fmu_unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs=false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return fmu_unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder=0");
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return fmu_unsupported(c, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending");
}

#define NO_STATUS(fn, T)                                                     \
    fmi2Status fn(fmi2Component c, const fmi2StatusKind s, T *value) {       \
        (void)s;                                                             \
        (void)value;                                                         \
        return fmu_unsupported(c, #fn, "fmi2DoStep never returns fmi2Pending");  \
    }
NO_STATUS(fmi2GetStatus, fmi2Status)
NO_STATUS(fmi2GetRealStatus, fmi2Real)
NO_STATUS(fmi2GetIntegerStatus, fmi2Integer)
NO_STATUS(fmi2GetBooleanStatus, fmi2Boolean)
NO_STATUS(fmi2GetStringStatus, fmi2String)
