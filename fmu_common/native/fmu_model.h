/*
 * fmu_model.h - what a native FMU's model provides to the FMI layer shared by every native FMU of
 * this project, and what the layer offers it.
 *
 * The layer (fmu_layer.c, with its two faces: fmi2_cs.c for FMI 2.0 and fmi3_cs.c for FMI 3.0
 * co-simulation) implements every FMI function once (instantiation, call order, value access by
 * value reference and type, the checks on each doStep, FMU state get/set/free/serialise,
 * reset, logging); a model only fills in an FmuModel: its variable table (generated into
 * fmu_vars.h from the Python twin's declarations), the size of its own data, and four
 * functions. The same model source compiles under either face. The layer guarantees, for every
 * model and in both FMI versions (the FMI 2.0 names below; FMI 3.0's are the same with fmi3):
 *
 *  - doStep before exitInitializationMode or after fmi2Terminate, a step size that is not a
 *    finite number > 0, a current time that is not finite, or an input that is not finite:
 *    fmi2Discard with the reason logged, nothing changed;
 *  - a model step that refuses (returns non-zero after logging why): fmi2Discard and the whole
 *    state (variables and model data) restored to what it was before the call;
 *  - fmi2Set* on an output, on an unknown value reference or with the wrong type: refused,
 *    logged, fmi2Warning, the value ignored;
 *  - FMU state = every variable value + the model data + the mode, copied (and serialised as
 *    bytes with a magic tag and the FMU's GUID checked on the way back).
 *
 * Portable C99 (libc; on Windows QueryPerformanceCounter for the timer).
 */
#ifndef IMPC_FMU_MODEL_H
#define IMPC_FMU_MODEL_H

#include <stddef.h>

#include "fmi2_abi.h"

typedef enum { FMU_REAL, FMU_INTEGER, FMU_BOOLEAN, FMU_STRING } FmuType;
typedef enum { FMU_INPUT, FMU_OUTPUT, FMU_PARAMETER, FMU_LOCAL } FmuCausality;

/* One variable; its value reference is its index in the table. */
typedef struct {
    const char *name;
    FmuType type;
    FmuCausality causality;
    double start; /* Integer and Boolean values are held as doubles too (exact) */
    /* String variables take one of a fixed list of values (NULL-terminated); the value held is its index,
     * -1 after fmi2SetString of a string not in the list (the model's init then refuses, naming it) */
    const char *const *choices;
} FmuVar;

/* The instance, as a model sees it: only for messages (fmu_log). */
typedef struct FmuInstance FmuInstance;

/* Send a message to the host's logger (printf-style; for an FMI 2.0 host '%' in the result is
 * escaped). fmi2OK and fmi2Warning messages go out only with logging on, errors always. The
 * status values are FMI 2.0's, which FMI 3.0's equal (OK, Warning, Discard, Error, Fatal). */
void fmu_log(const FmuInstance *in, fmi2Status status, const char *fmt, ...);

/* A monotonic clock in milliseconds (for solve-time outputs). */
double fmu_now_ms(void);

/* What a model provides (one per FMU: each model's .c defines FMU_MODEL). */
typedef struct {
    const char *guid;
    const FmuVar *vars;
    unsigned n_vars;
    size_t data_size; /* bytes of the model's own state, copied with the FMU state */
    /* instantiate and fmi2Reset: vals hold the start values; set the model data from them */
    void (*start)(void *data, double *vals);
    /* exitInitializationMode: build the model from its parameters; 0 ok, else log why and
     * return non-zero (the instance then refuses every doStep until it is reset) */
    int (*init)(void *data, double *vals, const FmuInstance *in);
    /* one communication step; inputs are finite and h > 0 (checked by the layer). 0 ok, else
     * log why and return non-zero: the layer restores the state and returns fmi2Discard */
    int (*step)(void *data, double *vals, double t, double h, const FmuInstance *in);
    /* is a deserialised model state plausible (e.g. finite)? 0 yes */
    int (*check)(const void *data);
} FmuModel;

extern const FmuModel FMU_MODEL;

#endif
