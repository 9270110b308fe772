/*
 * chost.c - a minimal FMI 2.0 co-simulation host in C, for the tests
 * (tests/test_hosts.py compiles and runs it with a clean environment).
 *
 *   chost BINARY RESOURCES_URI GUID STEP_S NSTEPS [VR=VALUE ...] [VR ...]
 *
 * loads the FMU's binary (dlopen; LoadLibrary on Windows, where it also runs under wine),
 * instantiates (logging on, messages to stderr), sets up the experiment, sets each VR=VALUE
 * real input, initialises, does NSTEPS steps of STEP_S seconds, prints the listed real value
 * references' final values (one "vr=value" per line, %.17g), terminates, frees, and exits 0;
 * any failure exits 1-4. With the environment variable CHOST_NO_FREE=1 it exits right after
 * the last step, without fmi2Terminate / fmi2FreeInstance / unloading the library.
 *
 * An output argument iVR is an Integer (fmi2GetInteger). CHOST_TRACE=1 prints the listed outputs
 * after every step (one line per step: "step vr=value ..."), not only at the end, and the status of
 * each fmi2DoStep. CHOST_X87_PC=53 or 64 sets the x87 FPU's precision control to 53 or 64 bits
 * after loading the library and before instantiating (x86 with GCC: the floating-point state a
 * host may leave; the FMU's results must not depend on it).
 *
 * Portable C99: cc -std=c99 -o chost chost.c -ldl, or
 * x86_64-w64-mingw32-gcc -std=c99 -D__USE_MINGW_ANSI_STDIO=1 -o chost.exe chost.c
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "host_lib.h"

typedef void *Comp;
typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*alloc)(size_t, size_t);
    void (*free)(void *);
    void *step_finished;
    void *env;
} Callbacks;

static void logger(void *env, const char *inst, int status, const char *cat, const char *msg, ...) {
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s %d %s] ", inst, status, cat);
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

typedef Comp (*InstFn)(const char *, int, const char *, const char *, const Callbacks *, int, int);
typedef int (*SetupFn)(Comp, int, double, double, int, double);
typedef int (*CompFn)(Comp);
typedef int (*StepFn)(Comp, double, double, int);
typedef int (*GetRealFn)(Comp, const unsigned *, size_t, double *);
typedef int (*SetRealFn)(Comp, const unsigned *, size_t, const double *);
typedef int (*GetIntFn)(Comp, const unsigned *, size_t, int *);
typedef void (*FreeFn)(Comp);

/* print the output arguments (those without '='): "vr=value" (reals, %.17g) or "ivr=value" */
static int print_outputs(Comp c, GetRealFn get_real, GetIntFn get_int, int argc, char **argv, char sep) {
    for (int i = 6; i < argc; i++) {
        if (strchr(argv[i], '=')) continue;
        const int is_int = argv[i][0] == 'i';
        unsigned vr = (unsigned)strtoul(argv[i] + is_int, NULL, 10);
        if (is_int) {
            int v;
            if (get_int(c, &vr, 1, &v) > 1) return 4;
            printf("i%u=%d%c", vr, v, sep);
        } else {
            double v;
            if (get_real(c, &vr, 1, &v) > 1) return 4;
            printf("%u=%.17g%c", vr, v, sep);
        }
    }
    return 0;
}


int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: chost BINARY RESOURCES_URI GUID STEP_S NSTEPS [VR=VALUE ...] [VR ...]\n");
        return 1;
    }
    Lib lib = lib_open(argv[1]);
    if (!lib) {
        fprintf(stderr, "loading %s: %s\n", argv[1], lib_error());
        return 2;
    }
    SYM(inst, InstFn, "fmi2Instantiate")
    SYM(setup, SetupFn, "fmi2SetupExperiment")
    SYM(enter, CompFn, "fmi2EnterInitializationMode")
    SYM(exit_init, CompFn, "fmi2ExitInitializationMode")
    SYM(step, StepFn, "fmi2DoStep")
    SYM(get_real, GetRealFn, "fmi2GetReal")
    SYM(set_real, SetRealFn, "fmi2SetReal")
    SYM(get_int, GetIntFn, "fmi2GetInteger")
    SYM(term, CompFn, "fmi2Terminate")
    SYM(free_inst, FreeFn, "fmi2FreeInstance")
    const char *pc = getenv("CHOST_X87_PC");
    if (pc && pc[0]) set_x87_precision(atoi(pc));
    const char *tr = getenv("CHOST_TRACE");
    const int trace = tr && tr[0] == '1';
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    Comp c = inst("chost", 1, argv[3], argv[2], &cb, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 3;
    }
    double h = atof(argv[4]);
    int n = atoi(argv[5]);
    if (setup(c, 0, 0.0, 0.0, 0, 0.0) > 1 || enter(c) > 1) {
        fprintf(stderr, "initialisation failed\n");
        return 4;
    }
    for (int i = 6; i < argc; i++) {
        const char *eq = strchr(argv[i], '=');
        if (!eq) continue;
        unsigned vr = (unsigned)strtoul(argv[i], NULL, 10);
        double v = strtod(eq + 1, NULL);
        if (set_real(c, &vr, 1, &v) > 1) return 4;
    }
    if (exit_init(c) > 1) {
        fprintf(stderr, "initialisation failed\n");
        return 4;
    }
    for (int k = 0; k < n; k++) {
        const int st = step(c, k * h, h, 1);
        if (st > 1) {
            fprintf(stderr, "fmi2DoStep failed at step %d\n", k);
            return 4;
        }
        if (trace) {
            printf("%d status=%d ", k, st);
            if (print_outputs(c, get_real, get_int, argc, argv, ' ')) return 4;
            printf("\n");
        }
    }
    if (!trace && print_outputs(c, get_real, get_int, argc, argv, '\n')) return 4;
    fflush(stdout);
    const char *nofree = getenv("CHOST_NO_FREE");
    if (nofree && nofree[0] == '1') return 0;
    term(c);
    free_inst(c);
    lib_close(lib);
    return 0;
}
