/*
 * vm_check.c - vec_math.h's functions over fixed arguments, for tests/test_vec_math.py.
 *
 *   vm_check [53|64]
 *
 * sets the x87 precision control to 53 or 64 bits first where given (x86 and x86-64 with GCC: the
 * state a host process may leave; our code must not depend on it), then prints, per function, the
 * FNV-1a hash of its results' bits over about 10^6 arguments drawn by a fixed xorshift (the whole
 * range where the function is defined, its edges, subnormals, zeros, infinities and NaN), through
 * the array functions (vec_*: AVX2 where the CPU has it) and the scalar ones (vm_*), and, with
 * -DVM_CHECK_LIBM, the largest distance in ulp to libm's (pow's over [1e-9, 1e9], where its own
 * error bound, |0.37 ln x| + 1 ulp, is below 9). One line per function:
 *   NAME HASH_ARRAY HASH_SCALAR ULP_TO_LIBM
 * vm_check dump DIR writes instead, per function, DIR/NAME.f64: the first DUMP arguments and then
 * their scalar results, raw doubles (fmu_common/vec_math.py, the Python twin, is compared with them)
 * Compile: cc -std=c99 -O2 -ffp-contract=off -fno-math-errno -I fmu_common/native vm_check.c [-lm]
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "vec_math.h"
#include "host_lib.h"

enum { N = 1 << 20, DUMP = 1 << 16 };
static double X[N], Y[N], Z[N];
static uint64_t rng_s = 88172645463325252ull;

static double uniform(void) {
    rng_s ^= rng_s << 13;
    rng_s ^= rng_s >> 7;
    rng_s ^= rng_s << 17;
    return (double)(rng_s >> 11) * (1.0 / 9007199254740992.0);
}

static uint64_t fnv(const double *y, int n) {
    uint64_t h = 1469598103934665603ull;
    for (int i = 0; i < n; i++) {
        uint64_t b = vm_bits(y[i]);
        if (y[i] != y[i]) b = 0x7ff8000000000000ull; /* NaN: any NaN */
        for (int k = 0; k < 8; k++) {
            h ^= (b >> (8 * k)) & 0xff;
            h *= 1099511628211ull;
        }
    }
    return h;
}

#ifdef VM_CHECK_LIBM
#include <math.h>
static double ulps(double a, double ref) {
    if (a == ref || (a != a && ref != ref)) return 0.0;
    if (!isfinite(a) || !isfinite(ref)) return 1e300;
    const double u = ref == 0.0 ? 4.9406564584124654e-324 : nextafter(fabs(ref), INFINITY) - fabs(ref);
    return fabs(a - ref) / u;
}
static double libm(int f, double x) {
    switch (f) {
        case 0: return exp(x);
        case 1: return log(x);
        case 2: return sin(x);
        case 3: return cos(x);
        case 4: return 1.0 / (1.0 + exp(-x));
        case 5: return tanh(x);
        default: return pow(x, 0.37);
    }
}
#endif

static void fill(int f) {
    for (int i = 0; i < N; i++) {
        const double u = uniform();
        switch (f) {
            case 0: X[i] = -760.0 + 1480.0 * u; break;                 /* exp */
            case 1: X[i] = vm_exp(-750.0 + 1460.0 * u); break;        /* log: 1e-326 .. 1e308 */
            case 2: case 3: X[i] = -2000.0 + 4000.0 * u; break;       /* sin, cos */
            case 4: case 5: X[i] = i % 2 ? -45.0 + 90.0 * u : (u - 0.5) * vm_exp(-700.0 * uniform()); break;
            default: X[i] = vm_exp(-20.0 + 40.0 * u); break;           /* pow(x, 0.37) */
        }
    }
    static const double odd[] = {0.0, -0.0, 1.0, -1.0, 709.78, 709.79, -745.1, -708.5, 5e-324, 2.2250738585072014e-308,
                                 1e-310, 20.0, -20.0, 40.0, 1e300, -1e300};
    const int no = (int)(sizeof odd / sizeof odd[0]);
    for (int i = 0; i < no; i++) X[i] = odd[i];
    X[no] = HUGE_VAL;
    X[no + 1] = -HUGE_VAL;
    X[no + 2] = NAN;
}

int main(int argc, char **argv) {
    const char *dump = argc > 2 && strcmp(argv[1], "dump") == 0 ? argv[2] : NULL;
    if (argc > 1 && !dump) set_x87_precision(atoi(argv[1]));
    static const char *name[] = {"exp", "log", "sin", "cos", "sigmoid", "tanh", "pow"};
    for (int f = 0; f < 7; f++) {
        fill(f);
        double s, c;
        switch (f) {
            case 0: vec_exp(X, Y, N); for (int i = 0; i < N; i++) Z[i] = vm_exp(X[i]); break;
            case 1: vec_log(X, Y, N); for (int i = 0; i < N; i++) Z[i] = vm_log(X[i]); break;
            case 2: case 3:
                for (int i = 0; i < N; i++) {
                    vm_sincos(X[i], &s, &c);
                    Y[i] = Z[i] = f == 2 ? s : c;
                }
                break;
            case 4: vec_sigmoid(X, Y, N); for (int i = 0; i < N; i++) Z[i] = vm_sigmoid(X[i]); break;
            case 5: vec_tanh(X, Y, N); for (int i = 0; i < N; i++) Z[i] = vm_tanh(X[i]); break;
            default: for (int i = 0; i < N; i++) Y[i] = Z[i] = vm_pow(X[i], 0.37); break;
        }
        if (dump) {
            char path[4096];
            snprintf(path, sizeof path, "%s/%s.f64", dump, name[f]);
            FILE *fp = fopen(path, "wb");
            if (!fp || fwrite(X, sizeof X[0], DUMP, fp) != DUMP || fwrite(Z, sizeof Z[0], DUMP, fp) != DUMP) {
                fprintf(stderr, "vm_check: cannot write %s\n", path);
                return 1;
            }
            fclose(fp);
            continue;
        }
        double worst = 0.0;
#ifdef VM_CHECK_LIBM
        for (int i = 0; i < N; i++) {
            if (f == 4 && X[i] < -700.0) continue; /* not compared: below -700 the sigmoid is under 1e-304 */
            if ((f == 2 || f == 3) && !(fabs(X[i]) < 1647099.0)) continue; /* outside the domain: NaN */
            if (f == 6 && !(X[i] >= 1e-9 && X[i] <= 1e9)) continue; /* compared where |0.37 ln x| < 8 */
            const double e = ulps(Z[i], libm(f, X[i]));
            worst = e > worst ? e : worst;
        }
#endif
        printf("%s %016llx %016llx %.3f\n", name[f], (unsigned long long)fnv(Y, N), (unsigned long long)fnv(Z, N),
               worst);
    }
    return 0;
}
