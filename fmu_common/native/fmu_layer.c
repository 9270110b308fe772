/*
 * fmu_layer.c - the FMI layer's core (contract in fmu_layer.h), shared by the FMI 2.0 face
 * (fmi2_cs.c) and the FMI 3.0 face (fmi3_cs.c). Nothing of a model lives here: the model is
 * FMU_MODEL; nothing of an FMI version either: the faces translate.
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

#include "fmu_layer.h"

#define SNAPSHOT_MAGIC "IMPCFMU2"
#define ALIGN16(n) (((n) + 15u) & ~(size_t)15u)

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

void fmu_log(const FmuInstance *in, fmi2Status st, const char *fmt, ...) {
    if (!in || !in->emit) return;
    if (st <= fmi2Warning && !in->logging) return;
    char raw[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    const char *cat = st == fmi2OK ? "logAll" : st == fmi2Warning ? "logStatusWarning"
                    : st == fmi2Discard ? "logStatusDiscard" : "logStatusError";
    in->emit(in, (int)st, cat, raw);
}

#define ERR(in, ...) fmu_log((in), fmi2Error, __VA_ARGS__)

void fmu_start_values(FmuInstance *in) {
    memset(in->state, 0, in->size);
    double *v = FMU_VALS(in);
    for (unsigned i = 0; i < FMU_MODEL.n_vars; i++) v[i] = FMU_MODEL.vars[i].start;
    FMU_MODEL.start(FMU_DATA(in), v);
}

FmuInstance *fmu_instantiate(const FmuInstance *tmp) {
    FmuInstance *in = calloc(1, sizeof *in);
    if (!in) {
        ERR(tmp, "instantiate: out of memory");
        return NULL;
    }
    *in = *tmp;
    in->off_vals = ALIGN16(sizeof(FmuMode));
    in->off_data = ALIGN16(in->off_vals + FMU_MODEL.n_vars * sizeof(double));
    in->size = ALIGN16(in->off_data + FMU_MODEL.data_size);
    in->state = calloc(1, in->size);
    in->backup = calloc(1, in->size);
    if (!in->state || !in->backup) {
        ERR(tmp, "instantiate: out of memory");
        free(in->state);
        free(in->backup);
        free(in);
        return NULL;
    }
    fmu_start_values(in);
    return in;
}

void fmu_free(FmuInstance *in) {
    if (!in) return;
    free(in->state);
    free(in->backup);
    free(in);
}

int fmu_exit_initialization(FmuInstance *in) {
    FmuMode *m = FMU_MODE(in);
    if (FMU_MODEL.init(FMU_DATA(in), FMU_VALS(in), in) != 0) {
        m->initialized = 0;
        m->init_failed = 1;
        return fmi2Error;
    }
    m->initialized = 1;
    m->init_failed = 0;
    m->terminated = 0;
    return fmi2OK;
}

void fmu_terminate(FmuInstance *in) {
    FmuMode *m = FMU_MODE(in);
    m->initialized = 0;
    m->terminated = 1;
}

/* ------------------------------------------------------------------ values */
static const char *const TYPE_NAME[] = {"Real", "Integer", "Boolean", "String"};

int fmu_access(const FmuInstance *in, unsigned vr, FmuType type, int set) {
    if (vr >= FMU_MODEL.n_vars) {
        ERR(in, "unknown value reference %u: ignored", vr);
    } else if (FMU_MODEL.vars[vr].type != type) {
        ERR(in, "value reference %u ('%s') is not of type %s: ignored", vr, FMU_MODEL.vars[vr].name, TYPE_NAME[type]);
    } else if (set && FMU_MODEL.vars[vr].causality == FMU_OUTPUT) {
        ERR(in, "setting output '%s' refused: outputs are computed by the FMU", FMU_MODEL.vars[vr].name);
    } else {
        return 1;
    }
    return 0;
}

void fmu_set_string(FmuInstance *in, unsigned vr, const char *s) {
    const char *const *ch = FMU_MODEL.vars[vr].choices;
    int k = 0;
    while (ch[k] && !(s && strcmp(ch[k], s) == 0)) k++;
    FMU_VALS(in)[vr] = ch[k] ? (double)k : -1.0; /* not a choice: the model's init refuses it */
}

const char *fmu_get_string(const FmuInstance *in, unsigned vr) {
    const double v = FMU_VALS(in)[vr];
    return v >= 0.0 ? FMU_MODEL.vars[vr].choices[(int)v] : "";
}

/* ------------------------------------------------------------------ stepping */
int fmu_do_step(FmuInstance *in, double t, double h) {
    FmuMode *m = FMU_MODE(in);
    if (!m->initialized) {
        ERR(in, "doStep rejected at t=%g: %s", t,
            m->init_failed ? "initialisation failed (see the message at exitInitializationMode)"
            : m->terminated ? "doStep called after terminate (reset and initialise the instance first)"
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
    const double *vals = FMU_VALS(in);
    for (unsigned k = 0; k < FMU_MODEL.n_vars; k++) {
        if (FMU_MODEL.vars[k].causality == FMU_INPUT && !isfinite(vals[k])) {
            ERR(in, "doStep rejected at t=%.6g s: ValueError: input %s = %g is not a finite number", t,
                FMU_MODEL.vars[k].name, vals[k]);
            return fmi2Discard;
        }
    }
    memcpy(in->backup, in->state, in->size);
    if (FMU_MODEL.step(FMU_DATA(in), FMU_VALS(in), t, h, in) != 0) {
        memcpy(in->state, in->backup, in->size); /* the refused step leaves no trace */
        return fmi2Discard;
    }
    FMU_MODE(in)->last_time = t + h;
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state */
/* An FMU state: a copy of the instance's state block, with its size for the checks. */
typedef struct {
    size_t size;
    unsigned char bytes[];
} Saved;

int fmu_get_state(FmuInstance *in, void **state) {
    Saved *s = *state;
    if (s && s->size != in->size) {
        ERR(in, "getFMUState: the state given is not one of this FMU");
        return fmi2Error;
    }
    if (!s) s = malloc(sizeof *s + in->size);
    if (!s) {
        ERR(in, "getFMUState: out of memory");
        return fmi2Error;
    }
    s->size = in->size;
    memcpy(s->bytes, in->state, in->size);
    *state = s;
    return fmi2OK;
}

int fmu_set_state(FmuInstance *in, const void *state) {
    const Saved *s = state;
    if (!s || s->size != in->size) {
        ERR(in, "setFMUState: no state of this FMU given");
        return fmi2Error;
    }
    memcpy(in->state, s->bytes, in->size);
    return fmi2OK;
}

void fmu_free_state(void **state) {
    if (state) {
        free(*state);
        *state = NULL;
    }
}

size_t fmu_serialized_size(const FmuInstance *in) { return sizeof(SNAPSHOT_MAGIC) + 37 + in->size; }

int fmu_serialize(FmuInstance *in, const void *state, char *b, size_t n) {
    const Saved *s = state;
    if (!s || s->size != in->size || n < fmu_serialized_size(in)) {
        ERR(in, "serializeFMUState: no state of this FMU, or a buffer of %lu bytes too small", (unsigned long)n);
        return fmi2Error;
    }
    char tag[37] = {0};
    snprintf(tag, sizeof tag, "%s", FMU_MODEL.guid);
    memcpy(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC));
    memcpy(b + sizeof(SNAPSHOT_MAGIC), tag, sizeof tag);
    memcpy(b + sizeof(SNAPSHOT_MAGIC) + sizeof tag, s->bytes, in->size);
    return fmi2OK;
}

int fmu_deserialize(FmuInstance *in, const char *b, size_t n, void **state) {
    char tag[37] = {0};
    snprintf(tag, sizeof tag, "%s", FMU_MODEL.guid);
    if (n != fmu_serialized_size(in) || memcmp(b, SNAPSHOT_MAGIC, sizeof(SNAPSHOT_MAGIC)) != 0
        || memcmp(b + sizeof(SNAPSHOT_MAGIC), tag, sizeof tag) != 0) {
        ERR(in, "deserializeFMUState: not a state of this FMU (%lu bytes)", (unsigned long)n);
        return fmi2Error;
    }
    const unsigned char *bytes = (const unsigned char *)b + sizeof(SNAPSHOT_MAGIC) + sizeof tag;
    if (*state && ((Saved *)*state)->size != in->size) {
        ERR(in, "deserializeFMUState: the state given is not one of this FMU");
        return fmi2Error;
    }
    Saved *out = malloc(sizeof *out + in->size); /* checked before it replaces anything */
    if (!out) return fmi2Error;
    memcpy(out->bytes, bytes, in->size);
    if (FMU_MODEL.check(out->bytes + in->off_data) != 0) {
        ERR(in, "deserializeFMUState: the serialized model state is not valid (not finite)");
        free(out);
        return fmi2Error;
    }
    free(*state);
    out->size = in->size;
    *state = out;
    return fmi2OK;
}
