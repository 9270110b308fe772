/*
 * chost3.c - a minimal FMI 3.0 co-simulation host in C, for the tests: chost.c's twin for FMI 3.0
 * (the same arguments, environment variables and output), so that one FMU's FMI 2.0 and FMI 3.0
 * faces, and one FMU's binaries for several platforms (x86-64 Linux, Windows under wine, aarch64
 * Linux under qemu-aarch64), can be compared line for line.
 *
 *   chost3 BINARY RESOURCE_PATH TOKEN STEP_S NSTEPS [VR=VALUE ...] [VR ...]
 *
 * loads the binary, fmi3InstantiateCoSimulation (logging on, messages to stderr), enters
 * initialisation at t = 0, sets each VR=VALUE Float64 input, exits initialisation, does NSTEPS
 * steps of STEP_S seconds, prints the listed Float64 outputs (iVR: Int32) as "vr=value" (%.17g),
 * terminates, frees and exits 0; any failure exits 1-4. CHOST_TRACE=1 and CHOST_X87_PC=53|64 as in
 * chost.c.
 *
 * Portable C99 (with host_lib.h beside it): cc -std=c99 -o chost3 chost3.c -ldl (or a cross compiler;
 * MinGW without -ldl)
 */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "host_lib.h"

typedef void *Inst;
typedef void (*LogFn)(void *env, int status, const char *category, const char *message);
typedef Inst (*InstFn)(const char *, const char *, const char *, bool, bool, bool, bool, const uint32_t *, size_t,
                       void *, LogFn, void *);
typedef int (*EnterFn)(Inst, bool, double, double, bool, double);
typedef int (*CompFn)(Inst);
typedef int (*StepFn)(Inst, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*GetF64Fn)(Inst, const uint32_t *, size_t, double *, size_t);
typedef int (*SetF64Fn)(Inst, const uint32_t *, size_t, const double *, size_t);
typedef int (*GetI32Fn)(Inst, const uint32_t *, size_t, int32_t *, size_t);
typedef void (*FreeFn)(Inst);

static void logger(void *env, int status, const char *cat, const char *msg) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", status, cat, msg);
}

static int print_outputs(Inst c, GetF64Fn get_f, GetI32Fn get_i, int argc, char **argv, char sep) {
    for (int i = 6; i < argc; i++) {
        if (strchr(argv[i], '=')) continue;
        const int is_int = argv[i][0] == 'i';
        uint32_t vr = (uint32_t)strtoul(argv[i] + is_int, NULL, 10);
        if (is_int) {
            int32_t v;
            if (get_i(c, &vr, 1, &v, 1) > 1) return 4;
            printf("i%u=%d%c", (unsigned)vr, (int)v, sep);
        } else {
            double v;
            if (get_f(c, &vr, 1, &v, 1) > 1) return 4;
            printf("%u=%.17g%c", (unsigned)vr, v, sep);
        }
    }
    return 0;
}


int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: chost3 BINARY RESOURCE_PATH TOKEN STEP_S NSTEPS [VR=VALUE ...] [VR ...]\n");
        return 1;
    }
    Lib lib = lib_open(argv[1]);
    if (!lib) {
        fprintf(stderr, "loading %s: %s\n", argv[1], lib_error());
        return 2;
    }
    SYM(inst, InstFn, "fmi3InstantiateCoSimulation")
    SYM(enter, EnterFn, "fmi3EnterInitializationMode")
    SYM(exit_init, CompFn, "fmi3ExitInitializationMode")
    SYM(step, StepFn, "fmi3DoStep")
    SYM(get_f, GetF64Fn, "fmi3GetFloat64")
    SYM(set_f, SetF64Fn, "fmi3SetFloat64")
    SYM(get_i, GetI32Fn, "fmi3GetInt32")
    SYM(term, CompFn, "fmi3Terminate")
    SYM(free_inst, FreeFn, "fmi3FreeInstance")
    const char *pc = getenv("CHOST_X87_PC");
    if (pc && pc[0]) set_x87_precision(atoi(pc));
    const char *tr = getenv("CHOST_TRACE");
    const int trace = tr && tr[0] == '1';
    Inst c = inst("chost3", argv[3], argv[2], false, true, false, false, NULL, 0, NULL, logger, NULL);
    if (!c) {
        fprintf(stderr, "fmi3InstantiateCoSimulation failed\n");
        return 3;
    }
    const double h = atof(argv[4]);
    const int n = atoi(argv[5]);
    if (enter(c, false, 0.0, 0.0, false, 0.0) > 1) return 4;
    for (int i = 6; i < argc; i++) {
        const char *eq = strchr(argv[i], '=');
        if (!eq) continue;
        uint32_t vr = (uint32_t)strtoul(argv[i], NULL, 10);
        double v = strtod(eq + 1, NULL);
        if (set_f(c, &vr, 1, &v, 1) > 1) return 4;
    }
    if (exit_init(c) > 1) {
        fprintf(stderr, "initialisation failed\n");
        return 4;
    }
    for (int k = 0; k < n; k++) {
        bool ev = false, stop = false, early = false;
        double last = 0.0;
        const int st = step(c, k * h, h, true, &ev, &stop, &early, &last);
        if (st > 1) {
            fprintf(stderr, "fmi3DoStep failed at step %d\n", k);
            return 4;
        }
        if (trace) {
            printf("%d status=%d ", k, st);
            if (print_outputs(c, get_f, get_i, argc, argv, ' ')) return 4;
            printf("\n");
        }
    }
    if (!trace && print_outputs(c, get_f, get_i, argc, argv, '\n')) return 4;
    fflush(stdout);
    term(c);
    free_inst(c);
    lib_close(lib);
    return 0;
}
