/* In-C timing of impc_step (the exported imitation network, python -m cosim export-c), for
 * benchmarks/bench_speed.py.
 *
 *   bench_speed_harness INPUTS OUT
 *
 * INPUTS: N x 5 float64 (torque_ref_Nm, torque_Nm, p_man_kPa, nox_ppm, speed_rpm), raw,
 * native byte order. Steps the network over them twice from a zeroed state: once timing each
 * call with clock_gettime(CLOCK_MONOTONIC) (writes N float64 nanoseconds to OUT), once as a
 * plain loop with one clock read before and after (printed: total ns and ns per step). The
 * per-call figures include one clock read (~20 ns); the plain loop does not. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "imitation_net.h"

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s INPUTS OUT\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "rb");
    if (!f) {
        perror(argv[1]);
        return 1;
    }
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    size_t n = (size_t)bytes / (5 * sizeof(double));
    double *in = malloc(n * 5 * sizeof(double));
    double *dt = malloc(n * sizeof(double));
    if (!in || !dt || fread(in, sizeof(double), n * 5, f) != n * 5) {
        fprintf(stderr, "cannot read %zu inputs from %s\n", n, argv[1]);
        return 1;
    }
    fclose(f);
    impc_state s;
    double out[3], sink = 0.0;
    impc_reset(&s);
    for (size_t k = 0; k < n && k < 1000; k++) { /* warm-up */
        impc_step(&s, in + 5 * k, out);
    }
    impc_reset(&s);
    for (size_t k = 0; k < n; k++) {
        double t0 = now_ns();
        impc_step(&s, in + 5 * k, out);
        dt[k] = now_ns() - t0;
        sink += out[0];
    }
    impc_reset(&s);
    double t0 = now_ns();
    for (size_t k = 0; k < n; k++) {
        impc_step(&s, in + 5 * k, out);
        sink += out[0];
    }
    double total = now_ns() - t0;
    FILE *g = fopen(argv[2], "wb");
    if (!g || fwrite(dt, sizeof(double), n, g) != n) {
        perror(argv[2]);
        return 1;
    }
    fclose(g);
    printf("%zu %.0f %.3f %g\n", n, total, total / (double)n, sink);
    free(in);
    free(dt);
    return 0;
}
