/*
 * imitation_fmu.c - ImitationMPCNative.fmu: an FMI 2.0 co-simulation FMU in C around the
 * generated network code (imitation_net.c, from `python -m cosim export-c`). It needs no
 * Python: libc and libm only.
 *
 * Same variables, value references and behaviour as the Python ImitationMPC.fmu
 * (fmu_vars.h is generated from that FMU's modelDescription.xml by `python -m cosim build`):
 *  - doStep before initialisation / after terminate, a step size <= 0 or not finite, or a
 *    non-finite input returns fmi2Discard with the reason logged, and the state (LSTM and
 *    outputs) stays as it was;
 *  - setting an output or an unknown value reference is refused (logged, value ignored,
 *    fmi2Warning);
 *  - the LSTM state is zeroed at exitInitializationMode and fmi2Reset, and saved with the
 *    FMU state (get/set/free and serialisation);
 *  - every message goes to the host's logger with '%' written '%%' (it is a format string).
 *
 * Build: cc -std=c99 -O2 -fPIC -shared -o ImitationMPCNative.so imitation_fmu.c imitation_net.c -lm
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2_abi.h"
#include "fmu_vars.h"
#include "imitation_net.h"

#define EXPORT FMI2_EXPORT

/* What the FMU state holds: every variable value, the network state, the mode. */
typedef struct {
    double vals[FMU_N_VARS];
    impc_state net;
    int initialized;
    int terminated;
    double last_time;
} Snapshot;

typedef struct {
    fmi2CallbackFunctions cb;
    char name[256];
    int logging;
    Snapshot s;
} Instance;

#define SNAPSHOT_MAGIC "IMPCNAT1"

static void logmsg(const Instance *in, fmi2Status st, const char *cat, const char *fmt, ...) {
    if (!in || !in->cb.logger) return;
    if (st == fmi2OK && !in->logging) return;
    char raw[1024], esc[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    fmi2_escape_percent(raw, esc, sizeof esc);
    in->cb.logger(in->cb.componentEnvironment, in->name, st, cat, esc);
}

#define ERR(in, ...) logmsg((in), fmi2Error, "logStatusError", __VA_ARGS__)

static void start_values(Snapshot *s) {
    memset(s, 0, sizeof *s);
    for (int i = 0; i < FMU_N_VARS; i++) s->vals[i] = FMU_START[i];
    impc_reset(&s->net);
}

static double now_ms(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* ------------------------------------------------------------------ lifecycle */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources;
    (void)visible;
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    if (cb) tmp.cb = *cb;
    snprintf(tmp.name, sizeof tmp.name, "%s", name ? name : "?");
    if (type != fmi2CoSimulation) {
        ERR(&tmp, "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, FMU_GUID) != 0) {
        ERR(&tmp, "fmi2Instantiate: GUID %s does not match this FMU's %s", guid ? guid : "(null)", FMU_GUID);
        return NULL;
    }
    Instance *in = calloc(1, sizeof *in);
    if (!in) {
        ERR(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *in = tmp;
    in->logging = logging;
    start_values(&in->s);
    return in;
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n;
    (void)cat;
    if (!c) return fmi2Error;
    ((Instance *)c)->logging = on;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                                      fmi2Real t1) {
    (void)td;
    (void)tol;
    (void)sd;
    (void)t1;
    if (!c) return fmi2Error;
    ((Instance *)c)->s.last_time = t0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    Instance *in = c;
    impc_reset(&in->s.net); /* the state the network was trained from */
    in->s.initialized = 1;
    in->s.terminated = 0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    Instance *in = c;
    in->s.initialized = 0;
    in->s.terminated = 1;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    start_values(&((Instance *)c)->s);
    return fmi2OK;
}

/* ------------------------------------------------------------------ values */
static int is_output(fmi2ValueReference vr) {
    for (int k = 0; k < FMU_N_OUT; k++)
        if (FMU_OUT_VR[k] == vr) return 1;
    return vr == FMU_TIME_VR;
}

/* Is vr one of this FMU's variables? If not, log it (the value is ignored: fmi2Warning). */
static int known_vr(const Instance *in, fmi2ValueReference vr, fmi2Status *st) {
    if (vr < FMU_N_VARS) return 1;
    ERR(in, "unknown value reference %u: ignored", vr);
    *st = fmi2Warning;
    return 0;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    if (!c) return fmi2Error;
    Instance *in = c;
    fmi2Status st = fmi2OK;
    for (size_t i = 0; i < n; i++) {
        if (!known_vr(in, vr[i], &st)) continue;
        if (is_output(vr[i])) {
            ERR(in, "fmi2Set* on output '%s' refused: outputs are computed by the FMU", FMU_NAMES[vr[i]]);
            st = fmi2Warning;
        } else {
            in->s.vals[vr[i]] = v[i]; /* checked at doStep: a non-finite input is rejected there */
        }
    }
    return st;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    if (!c) return fmi2Error;
    Instance *in = c;
    fmi2Status st = fmi2OK;
    for (size_t i = 0; i < n; i++) v[i] = known_vr(in, vr[i], &st) ? in->s.vals[vr[i]] : NAN;
    return st;
}

static fmi2Status no_such(fmi2Component c, size_t n, const char *type) {
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    ERR((Instance *)c, "this FMU has no %s variables: %zu value reference(s) ignored", type, n);
    return fmi2Warning;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)vr;
    for (size_t i = 0; i < n; i++) v[i] = 0;
    return no_such(c, n, "Integer");
}
EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr;
    for (size_t i = 0; i < n; i++) v[i] = 0;
    return no_such(c, n, "Boolean");
}
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr;
    for (size_t i = 0; i < n; i++) v[i] = "";
    return no_such(c, n, "String");
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)vr;
    (void)v;
    return no_such(c, n, "Integer");
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr;
    (void)v;
    return no_such(c, n, "Boolean");
}
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr;
    (void)v;
    return no_such(c, n, "String");
}

/* ------------------------------------------------------------------ stepping */
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noprior) {
    (void)noprior;
    if (!c) return fmi2Error;
    Instance *in = c;
    if (!in->s.initialized) {
        ERR(in, "doStep rejected at t=%g: %s", t,
            in->s.terminated ? "doStep called after fmi2Terminate (reset and initialise the instance first)"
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
    double u[IMPC_N_IN], y[IMPC_N_OUT];
    for (int k = 0; k < IMPC_N_IN; k++) {
        u[k] = in->s.vals[FMU_IN_VR[k]];
        if (!isfinite(u[k])) {
            ERR(in, "doStep rejected at t=%.6g s: ValueError: input %s = %g is not a finite number", t,
                FMU_NAMES[FMU_IN_VR[k]], u[k]);
            return fmi2Discard;
        }
    }
    const double t0 = now_ms();
    impc_step(&in->s.net, u, y);
    for (int k = 0; k < IMPC_N_OUT; k++) in->s.vals[FMU_OUT_VR[k]] = y[k];
    in->s.vals[FMU_TIME_VR] = now_ms() - t0;
    in->s.last_time = t + h;
    return fmi2OK;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    ERR((Instance *)c, "fmi2CancelStep: doStep is synchronous, nothing to cancel");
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
STATUS_GETTER(fmi2GetRealStatus, fmi2Real, fmi2LastSuccessfulTime, ((Instance *)c)->s.last_time)
STATUS_GETTER(fmi2GetIntegerStatus, fmi2Integer, (fmi2StatusKind)-1, 0) /* no integer status kind */
STATUS_GETTER(fmi2GetBooleanStatus, fmi2Boolean, fmi2Terminated, ((Instance *)c)->s.terminated)
STATUS_GETTER(fmi2GetStringStatus, fmi2String, fmi2PendingStatus, "") /* fmi2PendingStatus: never pending */

static fmi2Status unsupported(fmi2Component c, size_t n, const char *what) {
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    ERR((Instance *)c, "%s", what);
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
    if (!c || !state) return fmi2Error;
    Snapshot *s = *state ? *state : malloc(sizeof *s);
    if (!s) {
        ERR((Instance *)c, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    *s = ((Instance *)c)->s;
    *state = s;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!c || !state) {
        ERR((Instance *)c, "fmi2SetFMUstate: no state given");
        return fmi2Error;
    }
    ((Instance *)c)->s = *(const Snapshot *)state;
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

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state;
    if (!c || !size) return fmi2Error;
    *size = sizeof(SNAPSHOT_MAGIC) + sizeof(Snapshot);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte b[], size_t n) {
    if (!c || !state || n < sizeof(SNAPSHOT_MAGIC) + sizeof(Snapshot)) {
        ERR((Instance *)c, "fmi2SerializeFMUstate: buffer of %zu bytes too small", n);
        return fmi2Error;
    }
    memcpy(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC));
    memcpy(b + sizeof(SNAPSHOT_MAGIC), state, sizeof(Snapshot));
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state) {
    if (!c || !state) return fmi2Error;
    if (n != sizeof(SNAPSHOT_MAGIC) + sizeof(Snapshot) || memcmp(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC)) != 0) {
        ERR((Instance *)c, "fmi2DeSerializeFMUstate: not a state of this FMU (%zu bytes)", n);
        return fmi2Error;
    }
    Snapshot s;
    memcpy(&s, b + sizeof(SNAPSHOT_MAGIC), sizeof s);
    for (int j = 0; j < IMPC_N_HIDDEN; j++) {
        if (!isfinite(s.net.h[j]) || !isfinite(s.net.c[j])) {
            ERR((Instance *)c, "fmi2DeSerializeFMUstate: the serialized LSTM state is not finite");
            return fmi2Error;
        }
    }
    Snapshot *out = *state ? *state : malloc(sizeof *out);
    if (!out) return fmi2Error;
    *out = s;
    *state = out;
    return fmi2OK;
}
