/*
 * vec_math.h - exp and log over arrays, for the native models' crank-angle loops.
 *
 * vec_exp(x, y, n): y[i] = exp(x[i]); vec_log(x, y, n): y[i] = log(x[i]) (x[i] > 0 and normal).
 * On x86-64 with GCC or Clang, where the CPU has AVX2 and FMA (asked at run time: the binary
 * itself targets the baseline x86-64), four values at a time: exp by the Cody-Waite reduction
 * x = k ln2 + r and a degree-13 Taylor polynomial of exp(r), |r| <= ln2/2 (truncation below
 * 1e-17), the argument clamped to [-700, 700]; log by fdlibm's e_log.c reduction to
 * [sqrt(2)/2, sqrt(2)) and its minimax polynomial. Both are within 1 ulp of libm's (largest
 * relative differences measured: 2.2e-16 for exp on [-700, 700] and for log on [1e-22, 1e22]). Elsewhere,
 * and for the last n mod 4 values, libm's exp and log.
 *
 * For the imitation network's LSTM gates (static inline: a file that does not call them gets no
 * warning): vec_sigmoid(x, y, n): y[i] = 1 / (1 + exp(-x[i])), with AVX2 and FMA through the exp
 * above (so within 2 ulp of that expression in libm; below x = -700, where the value is under
 * 1e-304, exp's clamp gives 1 / (1 + e^700) where libm gives a subnormal or 0); vec_tanh(x, y, n):
 * y[i] = tanh(x[i]), with AVX2 and FMA as -sign(x) e / (2 + e), e = expm1(-2|x|) (|x| clamped to
 * 20, where tanh is 1 in double), expm1 by the reduction of exp and a degree-13 polynomial of
 * expm1(r) with no constant term (no cancellation near 0: tiny x keep their relative accuracy).
 * Elsewhere, and for the last n mod 4 values, libm's exp in that expression and libm's tanh. Both
 * give NaN for NaN and may work in place (y == x); their largest relative differences to libm's
 * expressions are printed by tests/test_native_imitation_speed.py (a few ulp).
 */
#ifndef IMPC_VEC_MATH_H
#define IMPC_VEC_MATH_H

#include <math.h>

#if defined(__GNUC__) && defined(__x86_64__) && !defined(IMPC_NO_SIMD)
#include <immintrin.h>
#define IMPC_VEC_AVX2 1

static int vec_have_avx2(void) {
    static int have = -1; /* the same answer from every thread: a benign race */
    if (have < 0) {
        __builtin_cpu_init();
        have = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    }
    return have;
}

__attribute__((target("avx2,fma"))) static int vec_exp_avx2(const double *x, double *y, int n) {
    const __m256d lo = _mm256_set1_pd(-700.0), hi = _mm256_set1_pd(700.0);
    const __m256d log2e = _mm256_set1_pd(1.4426950408889634), shift = _mm256_set1_pd(6755399441055744.0);
    const __m256d l2h = _mm256_set1_pd(6.93147180369123816490e-01), l2l = _mm256_set1_pd(1.90821492927058770002e-10);
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        const __m256d v = _mm256_min_pd(_mm256_max_pd(_mm256_loadu_pd(x + i), lo), hi);
        const __m256d t = _mm256_fmadd_pd(v, log2e, shift);
        const __m256d kd = _mm256_sub_pd(t, shift);
        __m256d r = _mm256_fnmadd_pd(kd, l2h, v);
        r = _mm256_fnmadd_pd(kd, l2l, r);
        __m256d p = _mm256_set1_pd(1.0 / 6227020800.0);
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 479001600.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 39916800.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 3628800.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 362880.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 40320.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 5040.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 720.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 120.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 24.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0 / 6.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.5));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0));
        p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0));
        /* 2^k: k sits in the low mantissa bits of t (t = 1.5 2^52 + k) */
        const __m256i k = _mm256_sub_epi64(_mm256_castpd_si256(t), _mm256_castpd_si256(shift));
        _mm256_storeu_pd(y + i, _mm256_castsi256_pd(_mm256_add_epi64(_mm256_castpd_si256(p), _mm256_slli_epi64(k, 52))));
    }
    return i;
}

__attribute__((target("avx2,fma"))) static int vec_log_avx2(const double *x, double *y, int n) {
    const __m256i low20 = _mm256_set1_epi64x(0x000fffff), low32 = _mm256_set1_epi64x(0xffffffffLL);
    const __m256i c95 = _mm256_set1_epi64x(0x95f64), bit20 = _mm256_set1_epi64x(0x100000);
    const __m256i one_hi = _mm256_set1_epi64x(0x3ff00000), bias = _mm256_set1_epi64x(1023);
    const __m256d magic = _mm256_set1_pd(6755399441055744.0); /* int64 -> double for |k| < 2^51 */
    const __m256d one = _mm256_set1_pd(1.0), two = _mm256_set1_pd(2.0), half = _mm256_set1_pd(0.5);
    const __m256d ln2h = _mm256_set1_pd(6.93147180369123816490e-01), ln2l = _mm256_set1_pd(1.90821492927058770002e-10);
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        const __m256i b = _mm256_castpd_si256(_mm256_loadu_pd(x + i));
        __m256i hx = _mm256_srli_epi64(b, 32);
        __m256i k = _mm256_sub_epi64(_mm256_srli_epi64(hx, 20), bias);
        hx = _mm256_and_si256(hx, low20);
        const __m256i ii = _mm256_and_si256(_mm256_add_epi64(hx, c95), bit20);
        const __m256i nh = _mm256_or_si256(hx, _mm256_xor_si256(ii, one_hi));
        const __m256d m = _mm256_castsi256_pd(_mm256_or_si256(_mm256_slli_epi64(nh, 32), _mm256_and_si256(b, low32)));
        k = _mm256_add_epi64(k, _mm256_srli_epi64(ii, 20));
        const __m256d dk = _mm256_sub_pd(_mm256_castsi256_pd(_mm256_add_epi64(k, _mm256_castpd_si256(magic))), magic);
        const __m256d f = _mm256_sub_pd(m, one);
        const __m256d s = _mm256_div_pd(f, _mm256_add_pd(two, f));
        const __m256d z = _mm256_mul_pd(s, s), w = _mm256_mul_pd(z, z);
        const __m256d t1 = _mm256_mul_pd(w, _mm256_fmadd_pd(w, _mm256_fmadd_pd(w, _mm256_set1_pd(1.531383769920937332e-01),
            _mm256_set1_pd(2.222219843214978396e-01)), _mm256_set1_pd(3.999999999940941908e-01)));
        const __m256d t2 = _mm256_mul_pd(z, _mm256_fmadd_pd(w, _mm256_fmadd_pd(w, _mm256_fmadd_pd(w,
            _mm256_set1_pd(1.479819860511658591e-01), _mm256_set1_pd(1.818357216161805012e-01)),
            _mm256_set1_pd(2.857142874366239149e-01)), _mm256_set1_pd(6.666666666666735130e-01)));
        const __m256d R = _mm256_add_pd(t2, t1), hfsq = _mm256_mul_pd(_mm256_mul_pd(half, f), f);
        const __m256d inner = _mm256_fmadd_pd(s, _mm256_add_pd(hfsq, R), _mm256_mul_pd(dk, ln2l));
        _mm256_storeu_pd(y + i, _mm256_fmsub_pd(dk, ln2h, _mm256_sub_pd(_mm256_sub_pd(hfsq, inner), f)));
    }
    return i;
}
#endif

static void vec_exp(const double *x, double *y, int n) {
    int i = 0;
#ifdef IMPC_VEC_AVX2
    if (vec_have_avx2()) i = vec_exp_avx2(x, y, n);
#endif
    for (; i < n; i++) y[i] = exp(x[i]);
}

static void vec_log(const double *x, double *y, int n) {
    int i = 0;
#ifdef IMPC_VEC_AVX2
    if (vec_have_avx2()) i = vec_log_avx2(x, y, n);
#endif
    for (; i < n; i++) y[i] = log(x[i]);
}

#ifdef IMPC_VEC_AVX2
/* expm1(v) of four values, -40 <= v <= 0: v = k ln2 + r as in vec_exp_avx2, then
 * expm1(v) = 2^k expm1(r) + (2^k - 1), expm1(r) = r + r^2 (1/2! + r/3! + ... + r^11/13!). */
__attribute__((target("avx2,fma"))) static inline __m256d vec_expm1_small_avx2(__m256d v) {
    const __m256d log2e = _mm256_set1_pd(1.4426950408889634), shift = _mm256_set1_pd(6755399441055744.0);
    const __m256d l2h = _mm256_set1_pd(6.93147180369123816490e-01), l2l = _mm256_set1_pd(1.90821492927058770002e-10);
    const __m256d t = _mm256_fmadd_pd(v, log2e, shift);
    const __m256d kd = _mm256_sub_pd(t, shift);
    const __m256d r = _mm256_fnmadd_pd(kd, l2l, _mm256_fnmadd_pd(kd, l2h, v));
    static const double inv_fact[12] = {1.0 / 6227020800.0, 1.0 / 479001600.0, 1.0 / 39916800.0, 1.0 / 3628800.0,
                                        1.0 / 362880.0, 1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0,
                                        1.0 / 24.0, 1.0 / 6.0, 0.5};
    __m256d p = _mm256_set1_pd(inv_fact[0]);
    for (int j = 1; j < 12; j++) p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(inv_fact[j]));
    const __m256d q = _mm256_fmadd_pd(_mm256_mul_pd(r, r), p, r); /* expm1(r) */
    const __m256i k = _mm256_sub_epi64(_mm256_castpd_si256(t), _mm256_castpd_si256(shift));
    const __m256d scale = _mm256_castsi256_pd(_mm256_add_epi64(_mm256_slli_epi64(k, 52),
                                                               _mm256_castpd_si256(_mm256_set1_pd(1.0))));
    return _mm256_fmadd_pd(scale, q, _mm256_sub_pd(scale, _mm256_set1_pd(1.0)));
}

__attribute__((target("avx2,fma"))) static inline int vec_tanh_avx2(const double *x, double *y, int n) {
    const __m256d sign = _mm256_set1_pd(-0.0), m2 = _mm256_set1_pd(-2.0), lo = _mm256_set1_pd(-40.0);
    const __m256d two = _mm256_set1_pd(2.0);
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        const __m256d v = _mm256_loadu_pd(x + i);
        const __m256d e = vec_expm1_small_avx2(_mm256_max_pd(_mm256_mul_pd(_mm256_andnot_pd(sign, v), m2), lo));
        __m256d r = _mm256_andnot_pd(sign, _mm256_div_pd(e, _mm256_add_pd(two, e))); /* tanh |x| */
        r = _mm256_or_pd(r, _mm256_and_pd(sign, v));
        _mm256_storeu_pd(y + i, _mm256_blendv_pd(r, v, _mm256_cmp_pd(v, v, _CMP_UNORD_Q)));
    }
    return i;
}

/* 1 / (1 + exp(-x)) of the first n - n mod 4 values, through vec_exp_avx2 in chunks; returns how many */
__attribute__((target("avx2,fma"))) static inline int vec_sigmoid_avx2(const double *x, double *y, int n) {
    enum { CHUNK = 64 };
    double t[CHUNK];
    const __m256d sign = _mm256_set1_pd(-0.0), one = _mm256_set1_pd(1.0);
    int done = 0;
    while (n - done >= 4) {
        const int m = (n - done < CHUNK ? n - done : CHUNK) & ~3;
        for (int i = 0; i < m; i += 4) _mm256_storeu_pd(t + i, _mm256_xor_pd(_mm256_loadu_pd(x + done + i), sign));
        vec_exp_avx2(t, t, m);
        for (int i = 0; i < m; i += 4) { /* NaN stays NaN (vec_exp_avx2 clamps it) */
            const __m256d v = _mm256_loadu_pd(x + done + i);
            const __m256d s = _mm256_div_pd(one, _mm256_add_pd(one, _mm256_loadu_pd(t + i)));
            _mm256_storeu_pd(y + done + i, _mm256_blendv_pd(s, v, _mm256_cmp_pd(v, v, _CMP_UNORD_Q)));
        }
        done += m;
    }
    return done;
}
#endif

static inline void vec_sigmoid(const double *x, double *y, int n) {
    int i = 0;
#ifdef IMPC_VEC_AVX2
    if (vec_have_avx2()) i = vec_sigmoid_avx2(x, y, n);
#endif
    for (; i < n; i++) y[i] = 1.0 / (1.0 + exp(-x[i]));
}

static inline void vec_tanh(const double *x, double *y, int n) {
    int i = 0;
#ifdef IMPC_VEC_AVX2
    if (vec_have_avx2()) i = vec_tanh_avx2(x, y, n);
#endif
    for (; i < n; i++) y[i] = tanh(x[i]);
}

#endif
