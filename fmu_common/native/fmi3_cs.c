/*
 * fmi3_cs.c - the FMI 3.0 co-simulation face of the native FMUs' layer: every fmi3 function, each
 * translating to the version-free core (fmu_layer.c), as fmi2_cs.c does for FMI 2.0, so the same
 * model (fmu_model.h) behaves the same under either standard: the same call-order and non-finite
 * checks, the same refusals and messages, the same FMU state.
 *
 * The variables' FMI 2.0 types map to FMI 3.0's: Real -> Float64, Integer -> Int32, Boolean ->
 * Boolean, String -> String; a value reference of any other type is refused like a wrong type.
 * Co-simulation only, without event mode, intermediate update or early return: the Model Exchange
 * and Scheduled Execution functions, clocks, configuration mode and derivatives are there (every
 * host may look them up) and answer fmi3Error with the reason logged.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3_abi.h"
#include "fmu_layer.h"

#define EXPORT FMI3_EXPORT
#define IN(c) ((FmuInstance *)(c))

/* the host's logMessage takes the message as it is (no format) */
static void emit3(const FmuInstance *in, int st, const char *cat, const char *msg) {
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)in->host_fn;
    if (log) log(in->host_env, (fmi3Status)st, cat, msg);
}

static fmi3Status refuse(fmi3Instance c, const char *what) {
    if (c) fmu_log(IN(c), fmi2Error, "%s", what);
    return fmi3Error;
}

/* ------------------------------------------------------------------ lifecycle */
EXPORT const char *fmi3GetVersion(void) { return "3.0"; }

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)n;
    (void)cat;
    if (!c) return fmi3Error;
    IN(c)->logging = on;
    return fmi3OK;
}

EXPORT fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                                fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean event_mode,
                                                fmi3Boolean early_return, const fmi3ValueReference required[],
                                                size_t n_required, fmi3InstanceEnvironment env,
                                                fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    (void)resources, (void)visible, (void)early_return, (void)required, (void)upd;
    FmuInstance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.emit = emit3;
    tmp.host_env = env;
    tmp.host_fn = (void (*)(void))log;
    tmp.logging = logging;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : "?");
    if (!token || strcmp(token, FMU_MODEL.guid) != 0) {
        fmu_log(&tmp, fmi2Error, "fmi3InstantiateCoSimulation: instantiation token %s does not match this FMU's %s",
                token ? token : "(null)", FMU_MODEL.guid);
        return NULL;
    }
    if (event_mode) {
        fmu_log(&tmp, fmi2Error, "fmi3InstantiateCoSimulation: event mode is not supported (hasEventMode=false)");
        return NULL;
    }
    if (n_required) {
        fmu_log(&tmp, fmi2Error, "fmi3InstantiateCoSimulation: no intermediate variables are provided");
        return NULL;
    }
    return fmu_instantiate(&tmp);
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                                 fmi3Boolean visible, fmi3Boolean logging,
                                                 fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)name, (void)token, (void)resources, (void)visible, (void)logging;
    if (log) log(env, fmi3Error, "logStatusError", "this FMU supports co-simulation only");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                                      fmi3Boolean visible, fmi3Boolean logging,
                                                      fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                                      fmi3ClockUpdateCallback clock,
                                                      fmi3LockPreemptionCallback lock,
                                                      fmi3UnlockPreemptionCallback unlock) {
    (void)name, (void)token, (void)resources, (void)visible, (void)logging, (void)clock, (void)lock, (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "this FMU supports co-simulation only");
    return NULL;
}

EXPORT void fmi3FreeInstance(fmi3Instance c) { fmu_free(IN(c)); }

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
                                              fmi3Boolean sd, fmi3Float64 t1) {
    (void)td, (void)tol, (void)sd, (void)t1;
    if (!c) return fmi3Error;
    FMU_MODE(IN(c))->last_time = t0;
    return fmi3OK;
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    return c ? (fmi3Status)fmu_exit_initialization(IN(c)) : fmi3Error;
}

EXPORT fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    return refuse(c, "fmi3EnterEventMode: event mode is not supported (hasEventMode=false)");
}

EXPORT fmi3Status fmi3EnterStepMode(fmi3Instance c) { return c ? fmi3OK : fmi3Error; }

EXPORT fmi3Status fmi3Terminate(fmi3Instance c) {
    if (!c) return fmi3Error;
    fmu_terminate(IN(c));
    return fmi3OK;
}

EXPORT fmi3Status fmi3Reset(fmi3Instance c) {
    if (!c) return fmi3Error;
    fmu_start_values(IN(c));
    return fmi3OK;
}

/* ------------------------------------------------------------------ values */
static int count_ok(fmi3Instance c, size_t nvr, size_t nv) {
    if (nv == nvr) return 1;
    fmu_log(IN(c), fmi2Error, "%lu values given for %lu value references: every variable is a scalar",
            (unsigned long)nv, (unsigned long)nvr);
    return 0;
}

/* fmi3Set<T> / fmi3Get<T> of the four types the models have: each value by the core's access rule; a
 * refused one is ignored (fmi3Warning; a refused get gives the type's neutral value), as in FMI 2.0 */
#define SETTER(name, ctype, kind, conv)                                                                    \
    EXPORT fmi3Status name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const ctype v[],     \
                           size_t nv) {                                                                    \
        if (!c) return fmi3Error;                                                                          \
        if (!count_ok(c, nvr, nv)) return fmi3Error;                                                       \
        fmi3Status st = fmi3OK;                                                                            \
        double *vals = FMU_VALS(IN(c));                                                                    \
        for (size_t i = 0; i < nvr; i++) {                                                                 \
            if (fmu_access(IN(c), vr[i], kind, 1)) vals[vr[i]] = conv;                                     \
            else st = fmi3Warning;                                                                         \
        }                                                                                                  \
        return st;                                                                                         \
    }
#define GETTER(name, ctype, kind, conv, bad)                                                               \
    EXPORT fmi3Status name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, ctype v[], size_t nv) { \
        if (!c) return fmi3Error;                                                                          \
        if (!count_ok(c, nvr, nv)) return fmi3Error;                                                       \
        fmi3Status st = fmi3OK;                                                                            \
        const double *vals = FMU_VALS(IN(c));                                                              \
        (void)vals;                                                                                        \
        for (size_t i = 0; i < nvr; i++) {                                                                 \
            if (fmu_access(IN(c), vr[i], kind, 0)) v[i] = conv;                                            \
            else v[i] = bad, st = fmi3Warning;                                                             \
        }                                                                                                  \
        return st;                                                                                         \
    }
SETTER(fmi3SetFloat64, fmi3Float64, FMU_REAL, v[i]) /* non-finite: rejected at doStep */
SETTER(fmi3SetInt32, fmi3Int32, FMU_INTEGER, (double)v[i])
SETTER(fmi3SetBoolean, fmi3Boolean, FMU_BOOLEAN, v[i] ? 1.0 : 0.0)
#define GET_FLOAT64(vr) ((vr) == FMU_MODEL.n_vars ? FMU_MODE(IN(c))->last_time : vals[vr])
/* the independent variable time (value reference n_vars, declared by the modelDescription only) reads too */
#define FLOAT64_OK(c, vr) ((vr) == FMU_MODEL.n_vars || fmu_access(IN(c), (vr), FMU_REAL, 0))
EXPORT fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[],
                                 size_t nv) {
    if (!c) return fmi3Error;
    if (!count_ok(c, nvr, nv)) return fmi3Error;
    fmi3Status st = fmi3OK;
    const double *vals = FMU_VALS(IN(c));
    for (size_t i = 0; i < nvr; i++) {
        if (FLOAT64_OK(c, vr[i])) v[i] = GET_FLOAT64(vr[i]);
        else v[i] = NAN, st = fmi3Warning;
    }
    return st;
}
GETTER(fmi3GetInt32, fmi3Int32, FMU_INTEGER, (fmi3Int32)vals[vr[i]], 0)
GETTER(fmi3GetBoolean, fmi3Boolean, FMU_BOOLEAN, vals[vr[i]] != 0.0, false)
GETTER(fmi3GetString, fmi3String, FMU_STRING, fmu_get_string(IN(c), vr[i]), "")

EXPORT fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3String v[],
                                size_t nv) {
    if (!c) return fmi3Error;
    if (!count_ok(c, nvr, nv)) return fmi3Error;
    fmi3Status st = fmi3OK;
    for (size_t i = 0; i < nvr; i++) {
        if (fmu_access(IN(c), vr[i], FMU_STRING, 1)) fmu_set_string(IN(c), vr[i], v[i]);
        else st = fmi3Warning;
    }
    return st;
}

/* the types no variable has: any value reference is refused, as one of the wrong type */
static fmi3Status no_such_type(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const char *type) {
    if (!c) return fmi3Error;
    for (size_t i = 0; i < nvr; i++)
        fmu_log(IN(c), fmi2Error, "value reference %u is not of type %s (this FMU has none): ignored", vr[i], type);
    return nvr ? fmi3Warning : fmi3OK;
}
#define NO_SUCH_TYPE(T)                                                                                      \
    EXPORT fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T v[],   \
                                 size_t nv) {                                                              \
        (void)v, (void)nv;                                                                                 \
        return no_such_type(c, vr, nvr, #T);                                                               \
    }                                                                                                      \
    EXPORT fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,                \
                                 const fmi3##T v[], size_t nv) {                                           \
        (void)v, (void)nv;                                                                                 \
        return no_such_type(c, vr, nvr, #T);                                                               \
    }
NO_SUCH_TYPE(Float32)
NO_SUCH_TYPE(Int8)
NO_SUCH_TYPE(UInt8)
NO_SUCH_TYPE(Int16)
NO_SUCH_TYPE(UInt16)
NO_SUCH_TYPE(UInt32)
NO_SUCH_TYPE(Int64)
NO_SUCH_TYPE(UInt64)

EXPORT fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t sizes[],
                                fmi3Binary v[], size_t nv) {
    (void)sizes, (void)v, (void)nv;
    return no_such_type(c, vr, nvr, "Binary");
}
EXPORT fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[],
                                const fmi3Binary v[], size_t nv) {
    (void)sizes, (void)v, (void)nv;
    return no_such_type(c, vr, nvr, "Binary");
}
EXPORT fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock v[]) {
    (void)v;
    return no_such_type(c, vr, nvr, "Clock");
}
EXPORT fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock v[]) {
    (void)v;
    return no_such_type(c, vr, nvr, "Clock");
}

/* every output depends on no input directly (ModelStructure: dependencies="") */
EXPORT fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) {
    if (!c || !n) return fmi3Error;
    if (vr >= FMU_MODEL.n_vars) return refuse(c, "fmi3GetNumberOfVariableDependencies: unknown value reference");
    *n = 0;
    return fmi3OK;
}
EXPORT fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dep, size_t ei_dep[],
                                              fmi3ValueReference indep[], size_t ei_indep[],
                                              fmi3DependencyKind kinds[], size_t n) {
    (void)dep, (void)ei_dep, (void)indep, (void)ei_indep, (void)kinds;
    if (!c) return fmi3Error;
    return n ? refuse(c, "fmi3GetVariableDependencies: no output has a dependency") : fmi3OK;
}

/* ------------------------------------------------------------------ stepping */
EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noprior,
                             fmi3Boolean *event_needed, fmi3Boolean *terminate, fmi3Boolean *early,
                             fmi3Float64 *last_time) {
    (void)noprior;
    if (!c) return fmi3Error;
    const fmi3Status st = (fmi3Status)fmu_do_step(IN(c), t, h);
    if (event_needed) *event_needed = false;
    if (terminate) *terminate = false;
    if (early) *early = false;
    if (last_time) *last_time = st == fmi3OK ? t + h : t;
    return st;
}

EXPORT fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                           const fmi3Int32 orders[], fmi3Float64 v[], size_t nv) {
    (void)vr, (void)orders, (void)v, (void)nv;
    if (!c) return fmi3Error;
    return nvr ? refuse(c, "output derivatives are not provided (maxOutputDerivativeOrder=0)") : fmi3OK;
}

#define DERIVATIVE(name)                                                                                     \
    EXPORT fmi3Status name(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], \
                           size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) { \
        (void)u, (void)nu, (void)k, (void)nk, (void)seed, (void)ns, (void)sens, (void)nsens;                  \
        return refuse(c, #name ": derivatives are not provided");                                          \
    }
DERIVATIVE(fmi3GetDirectionalDerivative)
DERIVATIVE(fmi3GetAdjointDerivative)

/* ------------------------------------------------------------------ FMU state */
EXPORT fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    return c && state ? (fmi3Status)fmu_get_state(IN(c), state) : fmi3Error;
}

EXPORT fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    return c ? (fmi3Status)fmu_set_state(IN(c), state) : fmi3Error;
}

EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    (void)c;
    fmu_free_state(state);
    return fmi3OK;
}

EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    (void)state;
    if (!c || !size) return fmi3Error;
    *size = fmu_serialized_size(IN(c));
    return fmi3OK;
}

EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte b[], size_t n) {
    return c ? (fmi3Status)fmu_serialize(IN(c), state, (char *)b, n) : fmi3Error;
}

EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t n, fmi3FMUState *state) {
    return c && state ? (fmi3Status)fmu_deserialize(IN(c), (const char *)b, n, state) : fmi3Error;
}

/* ------------------------------------------------------------------ what this FMU does not do */
#if defined(__GNUC__)
#pragma GCC diagnostic ignored "-Wunused-parameter" /* the refused functions read none of their arguments */
#endif
#define REFUSED(name, msg, ...)                                                                              \
    EXPORT fmi3Status name(fmi3Instance c, __VA_ARGS__) { return refuse(c, #name ": " msg); }
#define REFUSED0(name, msg)                                                                                  \
    EXPORT fmi3Status name(fmi3Instance c) { return refuse(c, #name ": " msg); }
#define CS_ONLY "this FMU supports co-simulation only"
#define NO_CLOCKS "this FMU has no clocks"
REFUSED0(fmi3EnterConfigurationMode, "this FMU has no structural parameters")
REFUSED0(fmi3ExitConfigurationMode, "this FMU has no structural parameters")
REFUSED0(fmi3EvaluateDiscreteStates, "event mode is not supported")
REFUSED(fmi3UpdateDiscreteStates, "event mode is not supported", fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d,
        fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g)
REFUSED(fmi3GetIntervalDecimal, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[],
        fmi3IntervalQualifier q[])
REFUSED(fmi3GetIntervalFraction, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[],
        fmi3UInt64 b[], fmi3IntervalQualifier q[])
REFUSED(fmi3GetShiftDecimal, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[])
REFUSED(fmi3GetShiftFraction, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[], fmi3UInt64 b[])
REFUSED(fmi3SetIntervalDecimal, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[])
REFUSED(fmi3SetIntervalFraction, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[],
        const fmi3UInt64 b[])
REFUSED(fmi3SetShiftDecimal, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[])
REFUSED(fmi3SetShiftFraction, NO_CLOCKS, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[],
        const fmi3UInt64 b[])
REFUSED(fmi3ActivateModelPartition, CS_ONLY, fmi3ValueReference clock, fmi3Float64 t)
REFUSED0(fmi3EnterContinuousTimeMode, CS_ONLY)
REFUSED(fmi3CompletedIntegratorStep, CS_ONLY, fmi3Boolean noprior, fmi3Boolean *a, fmi3Boolean *b)
REFUSED(fmi3SetTime, CS_ONLY, fmi3Float64 t)
REFUSED(fmi3SetContinuousStates, CS_ONLY, const fmi3Float64 x[], size_t n)
REFUSED(fmi3GetContinuousStateDerivatives, CS_ONLY, fmi3Float64 dx[], size_t n)
REFUSED(fmi3GetEventIndicators, CS_ONLY, fmi3Float64 z[], size_t n)
REFUSED(fmi3GetContinuousStates, CS_ONLY, fmi3Float64 x[], size_t n)
REFUSED(fmi3GetNominalsOfContinuousStates, CS_ONLY, fmi3Float64 x[], size_t n)
REFUSED(fmi3GetNumberOfEventIndicators, CS_ONLY, size_t *n)
REFUSED(fmi3GetNumberOfContinuousStates, CS_ONLY, size_t *n)
