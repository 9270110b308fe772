/*
 * fmu_layer.h - the FMI layer's core, which knows no FMI version: one instance (its variables, its
 * model's data, its mode, the backup that undoes a refused step), value access by reference and
 * type, the checks on each step, and the FMU state (copy, restore, serialise). Its two faces,
 * fmi2_cs.c (FMI 2.0) and fmi3_cs.c (FMI 3.0), are the exported functions of one standard each:
 * they translate arguments and statuses and call in here; a model sees neither (fmu_model.h).
 *
 * Statuses are FMI 2.0's values, which FMI 3.0's equal: 0 OK, 1 Warning, 2 Discard, 3 Error.
 */
#ifndef IMPC_FMU_LAYER_H
#define IMPC_FMU_LAYER_H

#include <stddef.h>

#include "fmu_model.h"

/* The host's logger, as a face wraps it: one finished message (no format), its status and category. */
typedef void (*FmuEmit)(const FmuInstance *in, int status, const char *category, const char *message);

/* The mode of an instance (saved with the FMU state). */
typedef struct {
    int initialized;
    int terminated;
    int init_failed;
    double last_time;
} FmuMode;

struct FmuInstance {
    FmuEmit emit;     /* the face's logger */
    const void *host; /* the face's host callbacks (fmi2CallbackFunctions, or FMI 3.0's environment) */
    void *host_env;
    void (*host_fn)(void); /* the face's host function (FMI 3.0's logMessage), as a generic function pointer */
    char name[256];
    int logging;
    size_t off_vals, off_data, size; /* the state block: FmuMode | vals | model data */
    unsigned char *state;
    unsigned char *backup; /* the state before the running doStep (restored when it refuses) */
};

#define FMU_MODE(in) ((FmuMode *)(in)->state)
#define FMU_VALS(in) ((double *)((in)->state + (in)->off_vals))
#define FMU_DATA(in) ((void *)((in)->state + (in)->off_data))

/* A new instance with the start values (NULL, logged through tmp's logger, when out of memory);
 * tmp holds the face's logger, the host's callbacks, the name and the logging flag. */
FmuInstance *fmu_instantiate(const FmuInstance *tmp);
void fmu_free(FmuInstance *in);
/* every variable back to its start value, the model data from them (fmiReset, and at instantiation) */
void fmu_start_values(FmuInstance *in);
/* exitInitializationMode: the model's init; 0 ok, else 3 (Error, logged by the model) */
int fmu_exit_initialization(FmuInstance *in);
void fmu_terminate(FmuInstance *in);

/* May vr be read (set = 0) or written (set = 1) as type? If not, log why and return 0. */
int fmu_access(const FmuInstance *in, unsigned vr, FmuType type, int set);
/* fmiSetString's rule: the value held is the index of s among the variable's choices, -1 if none */
void fmu_set_string(FmuInstance *in, unsigned vr, const char *s);
/* the String value of vr ("" before a valid one is set) */
const char *fmu_get_string(const FmuInstance *in, unsigned vr);

/* one communication step from t of h seconds: the checks, the model's step, the backup; 0 OK or
 * 2 (Discard: refused, logged, nothing changed) */
int fmu_do_step(FmuInstance *in, double t, double h);

/* FMU state: an opaque copy of the instance's state block */
int fmu_get_state(FmuInstance *in, void **state);
int fmu_set_state(FmuInstance *in, const void *state);
void fmu_free_state(void **state);
size_t fmu_serialized_size(const FmuInstance *in);
int fmu_serialize(FmuInstance *in, const void *state, char *bytes, size_t n);
int fmu_deserialize(FmuInstance *in, const char *bytes, size_t n, void **state);

#endif
