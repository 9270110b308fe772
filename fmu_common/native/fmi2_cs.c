/*
 * fmi2_cs.c - the FMI 2.0 co-simulation functions, once, for every native FMU of this project
 * (the contract is in fmi2_cs.h). Nothing of a model lives here: the model is FMU_MODEL.
 */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L
#endif
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifdef _WIN32
#include <windows.h>
#else
#include <time.h>
#endif

#include "fmi2_cs.h"

#define EXPORT FMI2_EXPORT
#define SNAPSHOT_MAGIC "IMPCFMU2"
#define ALIGN16(n) (((n) + 15u) & ~(size_t)15u)

/* The mode of an instance (saved with the FMU state). */
typedef struct {
    int initialized;
    int terminated;
    int init_failed;
    double last_time;
} Mode;

struct FmuInstance {
    fmi2CallbackFunctions cb;
    char name[256];
    int logging;
    size_t off_vals, off_data, size; /* the state block: Mode | vals | model data */
    unsigned char *state;
    unsigned char *backup; /* the state before the running doStep (restored when it refuses) */
};

#define MODE(in) ((Mode *)(in)->state)
#define VALS(in) ((double *)((in)->state + (in)->off_vals))
#define DATA(in) ((void *)((in)->state + (in)->off_data))

double fmu_now_ms(void) {
#ifdef _WIN32
    LARGE_INTEGER f, c;
    QueryPerformanceFrequency(&f);
    QueryPerformanceCounter(&c);
    return (double)c.QuadPart * 1e3 / (double)f.QuadPart;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
#endif
}

static void vlog(const FmuInstance *in, fmi2Status st, const char *fmt, va_list ap) {
    if (!in || !in->cb.logger) return;
    if (st <= fmi2Warning && !in->logging) return;
    char raw[1024], esc[2048];
    vsnprintf(raw, sizeof raw, fmt, ap);
    fmi2_escape_percent(raw, esc, sizeof esc);
    const char *cat = st == fmi2OK ? "logAll" : st == fmi2Warning ? "logStatusWarning"
                    : st == fmi2Discard ? "logStatusDiscard" : "logStatusError";
    in->cb.logger(in->cb.componentEnvironment, in->name, st, cat, esc);
}

void fmu_log(const FmuInstance *in, fmi2Status st, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(in, st, fmt, ap);
    va_end(ap);
}

#define ERR(in, ...) fmu_log((in), fmi2Error, __VA_ARGS__)

static void start_values(FmuInstance *in) {
    memset(in->state, 0, in->size);
    double *v = VALS(in);
    for (unsigned i = 0; i < FMU_MODEL.n_vars; i++) v[i] = FMU_MODEL.vars[i].start;
    FMU_MODEL.start(DATA(in), v);
}

/* ------------------------------------------------------------------ lifecycle */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources;
    (void)visible;
    FmuInstance tmp;
    memset(&tmp, 0, sizeof tmp);
    if (cb) tmp.cb = *cb;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : "?");
    if (type != fmi2CoSimulation) {
        ERR(&tmp, "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, FMU_MODEL.guid) != 0) {
        ERR(&tmp, "fmi2Instantiate: GUID %s does not match this FMU's %s", guid ? guid : "(null)", FMU_MODEL.guid);
        return NULL;
    }
    FmuInstance *in = calloc(1, sizeof *in);
    if (!in) {
        ERR(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *in = tmp;
    in->logging = logging;
    in->off_vals = ALIGN16(sizeof(Mode));
    in->off_data = ALIGN16(in->off_vals + FMU_MODEL.n_vars * sizeof(double));
    in->size = ALIGN16(in->off_data + FMU_MODEL.data_size);
    in->state = calloc(1, in->size);
    in->backup = calloc(1, in->size);
    if (!in->state || !in->backup) {
        ERR(&tmp, "fmi2Instantiate: out of memory");
        free(in->state);
        free(in->backup);
        free(in);
        return NULL;
    }
    start_values(in);
    return in;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    FmuInstance *in = c;
    if (!in) return;
    free(in->state);
    free(in->backup);
    free(in);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n;
    (void)cat;
    if (!c) return fmi2Error;
    ((FmuInstance *)c)->logging = on;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                                      fmi2Real t1) {
    (void)td;
    (void)tol;
    (void)sd;
    (void)t1;
    if (!c) return fmi2Error;
    MODE((FmuInstance *)c)->last_time = t0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    Mode *m = MODE(in);
    if (FMU_MODEL.init(DATA(in), VALS(in), in) != 0) {
        m->initialized = 0;
        m->init_failed = 1;
        return fmi2Error;
    }
    m->initialized = 1;
    m->init_failed = 0;
    m->terminated = 0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    Mode *m = MODE((FmuInstance *)c);
    m->initialized = 0;
    m->terminated = 1;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    start_values(c);
    return fmi2OK;
}

/* ------------------------------------------------------------------ values */
static const char *const TYPE_NAME[] = {"Real", "Integer", "Boolean", "String"};

/* Can vr be accessed as type? If not, log why (the value is ignored: fmi2Warning). */
static int access_ok(const FmuInstance *in, fmi2ValueReference vr, FmuType type, int set, fmi2Status *st) {
    if (vr >= FMU_MODEL.n_vars) {
        ERR(in, "unknown value reference %u: ignored", vr);
    } else if (FMU_MODEL.vars[vr].type != type) {
        ERR(in, "value reference %u ('%s') is not of type %s: ignored", vr, FMU_MODEL.vars[vr].name, TYPE_NAME[type]);
    } else if (set && FMU_MODEL.vars[vr].causality == FMU_OUTPUT) {
        ERR(in, "fmi2Set* on output '%s' refused: outputs are computed by the FMU", FMU_MODEL.vars[vr].name);
    } else {
        return 1;
    }
    *st = fmi2Warning;
    return 0;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    double *vals = VALS(in);
    for (size_t i = 0; i < n; i++)
        if (access_ok(in, vr[i], FMU_REAL, 1, &st)) vals[vr[i]] = v[i]; /* non-finite: rejected at doStep */
    return st;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    double *vals = VALS(in);
    for (size_t i = 0; i < n; i++)
        if (access_ok(in, vr[i], FMU_INTEGER, 1, &st)) vals[vr[i]] = (double)v[i];
    return st;
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    double *vals = VALS(in);
    for (size_t i = 0; i < n; i++)
        if (access_ok(in, vr[i], FMU_BOOLEAN, 1, &st)) vals[vr[i]] = v[i] ? 1.0 : 0.0;
    return st;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    const double *vals = VALS(in);
    for (size_t i = 0; i < n; i++) v[i] = access_ok(in, vr[i], FMU_REAL, 0, &st) ? vals[vr[i]] : NAN;
    return st;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    const double *vals = VALS(in);
    for (size_t i = 0; i < n; i++) v[i] = access_ok(in, vr[i], FMU_INTEGER, 0, &st) ? (fmi2Integer)vals[vr[i]] : 0;
    return st;
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    const double *vals = VALS(in);
    for (size_t i = 0; i < n; i++) v[i] = access_ok(in, vr[i], FMU_BOOLEAN, 0, &st) ? vals[vr[i]] != 0.0 : 0;
    return st;
}

EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    const double *vals = VALS(in);
    for (size_t i = 0; i < n; i++) {
        v[i] = "";
        if (access_ok(in, vr[i], FMU_STRING, 0, &st) && vals[vr[i]] >= 0.0)
            v[i] = FMU_MODEL.vars[vr[i]].choices[(int)vals[vr[i]]];
    }
    return st;
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    fmi2Status st = fmi2OK;
    double *vals = VALS(in);
    for (size_t i = 0; i < n; i++) {
        if (!access_ok(in, vr[i], FMU_STRING, 1, &st)) continue;
        const char *const *ch = FMU_MODEL.vars[vr[i]].choices;
        int k = 0;
        while (ch[k] && !(v[i] && strcmp(ch[k], v[i]) == 0)) k++;
        vals[vr[i]] = ch[k] ? (double)k : -1.0; /* not a choice: the model's init refuses it */
    }
    return st;
}

/* ------------------------------------------------------------------ stepping */
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noprior) {
    (void)noprior;
    if (!c) return fmi2Error;
    FmuInstance *in = c;
    Mode *m = MODE(in);
    if (!m->initialized) {
        ERR(in, "doStep rejected at t=%g: %s", t,
            m->init_failed ? "initialisation failed (see the message at exitInitializationMode)"
            : m->terminated ? "doStep called after fmi2Terminate (reset and initialise the instance first)"
                            : "doStep called before exitInitializationMode");
        return fmi2Discard;
    }
    if (!(isfinite(h) && h > 0.0)) {
        ERR(in, "doStep rejected: communication step size %g s must be > 0", h);
        return fmi2Discard;
    }
    if (!isfinite(t)) {
        ERR(in, "doStep rejected: current time %g is not finite", t);
        return fmi2Discard;
    }
    const double *vals = VALS(in);
    for (unsigned k = 0; k < FMU_MODEL.n_vars; k++) {
        if (FMU_MODEL.vars[k].causality == FMU_INPUT && !isfinite(vals[k])) {
            ERR(in, "doStep rejected at t=%.6g s: ValueError: input %s = %g is not a finite number", t,
                FMU_MODEL.vars[k].name, vals[k]);
            return fmi2Discard;
        }
    }
    memcpy(in->backup, in->state, in->size);
    if (FMU_MODEL.step(DATA(in), VALS(in), t, h, in) != 0) {
        memcpy(in->state, in->backup, in->size); /* the refused step leaves no trace */
        return fmi2Discard;
    }
    MODE(in)->last_time = t + h;
    return fmi2OK;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    ERR((FmuInstance *)c, "fmi2CancelStep: doStep is synchronous, nothing to cancel");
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
STATUS_GETTER(fmi2GetRealStatus, fmi2Real, fmi2LastSuccessfulTime, MODE((FmuInstance *)c)->last_time)
STATUS_GETTER(fmi2GetIntegerStatus, fmi2Integer, (fmi2StatusKind)-1, 0) /* no integer status kind */
STATUS_GETTER(fmi2GetBooleanStatus, fmi2Boolean, fmi2Terminated, MODE((FmuInstance *)c)->terminated)
STATUS_GETTER(fmi2GetStringStatus, fmi2String, fmi2PendingStatus, "") /* fmi2PendingStatus: never pending */

static fmi2Status unsupported(fmi2Component c, size_t n, const char *what) {
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    ERR((FmuInstance *)c, "%s", what);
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
/* An FMU state: a copy of the instance's state block, with its size for the checks. */
typedef struct {
    size_t size;
    unsigned char bytes[];
} Saved;

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    if (!c || !state) return fmi2Error;
    FmuInstance *in = c;
    Saved *s = *state;
    if (s && s->size != in->size) {
        ERR(in, "fmi2GetFMUstate: the state given is not one of this FMU");
        return fmi2Error;
    }
    if (!s) s = malloc(sizeof *s + in->size);
    if (!s) {
        ERR(in, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    s->size = in->size;
    memcpy(s->bytes, in->state, in->size);
    *state = s;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    FmuInstance *in = c;
    const Saved *s = state;
    if (!c || !s || s->size != in->size) {
        ERR(in, "fmi2SetFMUstate: no state of this FMU given");
        return fmi2Error;
    }
    memcpy(in->state, s->bytes, in->size);
    return fmi2OK;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state) {
        free(*state);
        *state = NULL;
    }
    return fmi2OK;
}

static size_t serialized_size(const FmuInstance *in) { return sizeof(SNAPSHOT_MAGIC) + 37 + in->size; }

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state;
    if (!c || !size) return fmi2Error;
    *size = serialized_size(c);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte b[], size_t n) {
    FmuInstance *in = c;
    const Saved *s = state;
    if (!c || !s || s->size != in->size || n < serialized_size(in)) {
        ERR(in, "fmi2SerializeFMUstate: no state of this FMU, or a buffer of %lu bytes too small", (unsigned long)n);
        return fmi2Error;
    }
    char tag[37] = {0};
    snprintf(tag, sizeof tag, "%s", FMU_MODEL.guid);
    memcpy(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC));
    memcpy(b + sizeof(SNAPSHOT_MAGIC), tag, sizeof tag);
    memcpy(b + sizeof(SNAPSHOT_MAGIC) + sizeof tag, s->bytes, in->size);
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state) {
    if (!c || !state) return fmi2Error;
    FmuInstance *in = c;
    char tag[37] = {0};
    snprintf(tag, sizeof tag, "%s", FMU_MODEL.guid);
    if (n != serialized_size(in) || memcmp(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC)) != 0
        || memcmp(b + sizeof(SNAPSHOT_MAGIC), tag, sizeof tag) != 0) {
        ERR(in, "fmi2DeSerializeFMUstate: not a state of this FMU (%lu bytes)", (unsigned long)n);
        return fmi2Error;
    }
    const unsigned char *bytes = (const unsigned char *)b + sizeof(SNAPSHOT_MAGIC) + sizeof tag;
    if (*state && ((Saved *)*state)->size != in->size) {
        ERR(in, "fmi2DeSerializeFMUstate: the state given is not one of this FMU");
        return fmi2Error;
    }
    Saved *out = malloc(sizeof *out + in->size); /* checked before it replaces anything */
    if (!out) return fmi2Error;
    memcpy(out->bytes, bytes, in->size);
    if (FMU_MODEL.check(out->bytes + in->off_data) != 0) {
        ERR(in, "fmi2DeSerializeFMUstate: the serialized model state is not valid (not finite)");
        free(out);
        return fmi2Error;
    }
    free(*state);
    out->size = in->size;
    *state = out;
    return fmi2OK;
}
