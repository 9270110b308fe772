/*
 * fmi2_cs.c - the FMI 2.0 co-simulation face of the native FMUs' layer: every fmi2 function, each
 * translating to the version-free core (fmu_layer.c; the contract a model fills in is fmu_model.h).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_layer.h"

#define EXPORT FMI2_EXPORT
#define IN(c) ((FmuInstance *)(c))

/* the host's logger takes a printf format: '%' escaped */
static void emit2(const FmuInstance *in, int st, const char *cat, const char *msg) {
    const fmi2CallbackFunctions *cb = in->host;
    if (!cb || !cb->logger) return;
    char esc[2048];
    fmi2_escape_percent(msg, esc, sizeof esc);
    cb->logger(cb->componentEnvironment, in->name, (fmi2Status)st, cat, esc);
}

/* ------------------------------------------------------------------ lifecycle */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources;
    (void)visible;
    static const fmi2CallbackFunctions none = {0};
    FmuInstance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.emit = emit2;
    tmp.host = cb ? cb : &none;
    tmp.logging = logging;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : "?");
    if (type != fmi2CoSimulation) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, FMU_MODEL.guid) != 0) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match this FMU's %s", guid ? guid : "(null)",
                FMU_MODEL.guid);
        return NULL;
    }
    fmi2CallbackFunctions *copy = calloc(1, sizeof *copy); /* the instance's own copy of the callbacks */
    if (!copy) return NULL;
    *copy = *(const fmi2CallbackFunctions *)tmp.host;
    tmp.host = copy;
    FmuInstance *in = fmu_instantiate(&tmp);
    if (!in) free(copy);
    return in;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free((void *)IN(c)->host);
    fmu_free(IN(c));
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n;
    (void)cat;
    if (!c) return fmi2Error;
    IN(c)->logging = on;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                                      fmi2Real t1) {
    (void)td;
    (void)tol;
    (void)sd;
    (void)t1;
    if (!c) return fmi2Error;
    FMU_MODE(IN(c))->last_time = t0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return c ? (fmi2Status)fmu_exit_initialization(IN(c)) : fmi2Error;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    fmu_terminate(IN(c));
    return fmi2OK;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    fmu_start_values(IN(c));
    return fmi2OK;
}

/* ------------------------------------------------------------------ values */
/* fmi2Set<T> / fmi2Get<T>: each value by the core's access rule; a refused one is ignored (fmi2Warning;
 * a refused get gives the type's neutral value) */
#define SETTER(name, ctype, kind, conv)                                                                    \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, const ctype v[]) {    \
        if (!c) return fmi2Error;                                                                          \
        fmi2Status st = fmi2OK;                                                                            \
        double *vals = FMU_VALS(IN(c));                                                                    \
        for (size_t i = 0; i < n; i++) {                                                                   \
            if (fmu_access(IN(c), vr[i], kind, 1)) vals[vr[i]] = conv;                                     \
            else st = fmi2Warning;                                                                         \
        }                                                                                                  \
        return st;                                                                                         \
    }
#define GETTER(name, ctype, kind, conv, bad)                                                               \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, ctype v[]) {          \
        if (!c) return fmi2Error;                                                                          \
        fmi2Status st = fmi2OK;                                                                            \
        const double *vals = FMU_VALS(IN(c));                                                              \
        (void)vals;                                                                                        \
        for (size_t i = 0; i < n; i++) {                                                                   \
            if (fmu_access(IN(c), vr[i], kind, 0)) v[i] = conv;                                            \
            else v[i] = bad, st = fmi2Warning;                                                             \
        }                                                                                                  \
        return st;                                                                                         \
    }
SETTER(fmi2SetReal, fmi2Real, FMU_REAL, v[i]) /* non-finite: rejected at doStep */
SETTER(fmi2SetInteger, fmi2Integer, FMU_INTEGER, (double)v[i])
SETTER(fmi2SetBoolean, fmi2Boolean, FMU_BOOLEAN, v[i] ? 1.0 : 0.0)
GETTER(fmi2GetReal, fmi2Real, FMU_REAL, vals[vr[i]], NAN)
GETTER(fmi2GetInteger, fmi2Integer, FMU_INTEGER, (fmi2Integer)vals[vr[i]], 0)
GETTER(fmi2GetBoolean, fmi2Boolean, FMU_BOOLEAN, vals[vr[i]] != 0.0, 0)
GETTER(fmi2GetString, fmi2String, FMU_STRING, fmu_get_string(IN(c), vr[i]), "")

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    if (!c) return fmi2Error;
    fmi2Status st = fmi2OK;
    for (size_t i = 0; i < n; i++) {
        if (fmu_access(IN(c), vr[i], FMU_STRING, 1)) fmu_set_string(IN(c), vr[i], v[i]);
        else st = fmi2Warning;
    }
    return st;
}

/* ------------------------------------------------------------------ stepping */
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noprior) {
    (void)noprior;
    return c ? (fmi2Status)fmu_do_step(IN(c), t, h) : fmi2Error;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    fmu_log(IN(c), fmi2Error, "fmi2CancelStep: doStep is synchronous, nothing to cancel");
    return fmi2Error;
}

/* The status getters: (name, value type, the one kind answered, its value); other kinds: fmi2Discard. */
#define STATUS_GETTER(name, type, kind, value)                                                               \
    EXPORT fmi2Status name(fmi2Component c, const fmi2StatusKind k, type *v) {                               \
        if (!c) return fmi2Error;                                                                            \
        if (k != (kind)) return fmi2Discard;                                                                 \
        *v = (value);                                                                                        \
        return fmi2OK;                                                                                       \
    }
STATUS_GETTER(fmi2GetStatus, fmi2Status, fmi2DoStepStatus, fmi2OK) /* doStep is synchronous */
STATUS_GETTER(fmi2GetRealStatus, fmi2Real, fmi2LastSuccessfulTime, FMU_MODE(IN(c))->last_time)
STATUS_GETTER(fmi2GetIntegerStatus, fmi2Integer, (fmi2StatusKind)-1, 0) /* no integer status kind */
STATUS_GETTER(fmi2GetBooleanStatus, fmi2Boolean, fmi2Terminated, FMU_MODE(IN(c))->terminated)
STATUS_GETTER(fmi2GetStringStatus, fmi2String, fmi2PendingStatus, "") /* fmi2PendingStatus: never pending */

static fmi2Status unsupported(fmi2Component c, size_t n, const char *what) {
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    fmu_log(IN(c), fmi2Error, "%s", what);
    return fmi2Error;
}
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr, (void)o, (void)v;
    return unsupported(c, n, "input derivatives are not supported (canInterpolateInputs=false)");
}
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer o[], fmi2Real v[]) {
    (void)vr, (void)o, (void)v;
    return unsupported(c, n, "output derivatives are not provided (maxOutputDerivativeOrder=0)");
}
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference k[], size_t nk, const fmi2Real dk[],
                                               fmi2Real du[]) {
    (void)u, (void)k, (void)nk, (void)dk, (void)du;
    return unsupported(c, nu ? nu : 1, "directional derivatives are not provided (providesDirectionalDerivative=false)");
}

/* ------------------------------------------------------------------ FMU state */
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    return c && state ? (fmi2Status)fmu_get_state(IN(c), state) : fmi2Error;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    return c ? (fmi2Status)fmu_set_state(IN(c), state) : fmi2Error;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    fmu_free_state(state);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state;
    if (!c || !size) return fmi2Error;
    *size = fmu_serialized_size(IN(c));
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte b[], size_t n) {
    return c ? (fmi2Status)fmu_serialize(IN(c), state, b, n) : fmi2Error;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state) {
    return c && state ? (fmi2Status)fmu_deserialize(IN(c), b, n, state) : fmi2Error;
}
