/*
 * mpc_core.c - the MPC cores of controllers_fmu/mpc in C (see mpc_core.h). Each function names the Python
 * it reproduces; the operations are the Python's, in its order, so that both sides round alike (the kernel
 * sums run in a fixed sequential order where numpy's BLAS may block them: a difference of a few ulp).
 */
#include "mpc_core.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmu_model.h"
#include "vec_math.h"

#define INF 1e30 /* daqp's infinity (problem.INF) */
#define KKT_TOL 3e-5
#define SECOND_START_INWARD 0.1
#define TOL_U_FRAC 1e-3
#define QP_PRIMAL_TOL 1e-7
#define FROZEN_RELAXATION 0.5
#define BIAS_GAIN 0.5
#define NMAX MPC_MAX_HORIZON
static const MpcKernel *KERNEL_FORMS; /* set by mpc_use_kernels: the model's data, the same for every instance */
static int N_KERNEL_FORMS;

void mpc_use_kernels(const MpcKernel *forms, int n) {
    KERNEL_FORMS = forms;
    N_KERNEL_FORMS = forms ? n : 0;
}

static const MpcKernel *mpc_kernel(int index) {
    return index >= 0 && index < N_KERNEL_FORMS ? &KERNEL_FORMS[index] : NULL;
}

#define KERN(m) ((m)->kern_index < 0 ? NULL : mpc_kernel((m)->kern_index))

/* ------------------------------------------------------------------ model evaluation (kernel.py) */
#if defined(__GNUC__)
#define MPC_TLS __thread
#else
#define MPC_TLS /* one thread at a time with another compiler */
#endif

/* The slice's weights, formed once per slice (the same products the Python forms): per centre j the
 * 63 rows [W f; (W f) c_0; (W f) c_1] (or (W c_a) f re-sliced), and W f per row (q-major). Derived from
 * (model, speed, how sliced), so kept out of the FMU state: a per-thread cache, re-formed when an
 * instance with another slice steps in the same thread. */
typedef struct {
    int valid, kern_index, slice_scaled;
    double speed;
    double wj[MPC_MAX_CENTERS][63], wq[21][MPC_MAX_CENTERS];
    double wq_j[MPC_MAX_CENTERS][21]; /* W f, j-major (the Chebyshev basis) */
} Weights;
static MPC_TLS Weights weights_cache;

static void form_weights(const Mpc *m, Weights *W);

static const Weights *weights(const Mpc *m) {
    Weights *W = &weights_cache;
    if (!(W->valid && W->kern_index == m->kern_index && W->slice_scaled == m->slice_scaled
          && (W->speed == m->speed || (isnan(W->speed) && isnan(m->speed))))) {
        form_weights(m, W);
        W->valid = 1;
        W->kern_index = m->kern_index;
        W->slice_scaled = m->slice_scaled;
        W->speed = m->speed;
    }
    return W;
}
typedef struct {
    double v[21], g[63]; /* v and dv/du (g[3 q + k] = dv_q/du_k) */
    double k[MPC_MAX_CENTERS], ps[2];
    double T[2][MPC_MAX_DEGREE + 1], D[2][MPC_MAX_DEGREE + 1], D2[2][MPC_MAX_DEGREE + 1]; /* Chebyshev tables */
    int has_g;
} Eval;

/* v = the first 21 sums; dv/du_{p_index[a]} = (row a of the derivative sums [- ps_a v, the RBF form's
 * centring term]) * scale_a (RbfKernel / ChebKernel.eval_lists) */
static void finish_eval(const MpcKernel *K, const double acc[63], int grad, const double scale[2],
                        const double *ps, Eval *ev) {
    for (int q = 0; q < 21; q++) ev->v[q] = acc[q];
    ev->has_g = grad;
    if (!grad) return;
    memset(ev->g, 0, sizeof ev->g);
    for (int a = 0; a < 2; a++) {
        const int i = K->p_index[a];
        const double *r = acc + 21 * (1 + a);
        if (ps)
            for (int q = 0; q < 21; q++) ev->g[3 * q + i] = (r[q] - ps[a] * ev->v[q]) * scale[a];
        else
            for (int q = 0; q < 21; q++) ev->g[3 * q + i] = r[q] * scale[a];
    }
}

/* chebyshev.cheb_tables: T_n, T'_n, T''_n (n = 0..dmax) at x by the three-term recurrences, in the
 * Python's order of operations */
static void cheb_tables(double x, int dmax, double *T, double *D, double *D2) {
    const double x2 = 2.0 * x;
    T[0] = 1.0, D[0] = 0.0, D2[0] = 0.0;
    if (dmax >= 1) T[1] = x, D[1] = 1.0, D2[1] = 0.0;
    for (int n = 1; n < dmax; n++) {
        T[n + 1] = x2 * T[n] - T[n - 1];
        D[n + 1] = 2.0 * T[n] + x2 * D[n] - D[n - 1];
        D2[n + 1] = 4.0 * D[n] + x2 * D2[n] - D2[n - 1];
    }
}

/* ChebKernel.eval_lists: b_j and db_j/dps_a, then every output summed over j = 0..M-1 in order */
static void cheb_eval(const Mpc *m, const double u[3], int grad, Eval *ev) {
    const MpcKernel *K = KERN(m);
    const int M = K->m;
    for (int a = 0; a < 2; a++) {
        ev->ps[a] = (u[K->p_index[a]] - K->p_offset[a]) / K->p_scale[a];
        cheb_tables(ev->ps[a], K->dmax, ev->T[a], ev->D[a], ev->D2[a]);
    }
    const Weights *Wt = weights(m);
    double acc[63];
    for (int q = 0; q < 63; q++) acc[q] = 0.0;
    for (int j = 0; j < M; j++) {
        const int d0 = K->deg[2 * j], d1 = K->deg[2 * j + 1];
        const double b = ev->T[0][d0] * ev->T[1][d1];
        const double *w = Wt->wq_j[j];
        for (int q = 0; q < 21; q++) acc[q] += b * w[q];
        if (grad) {
            const double g0 = ev->D[0][d0] * ev->T[1][d1], g1 = ev->T[0][d0] * ev->D[1][d1];
            for (int q = 0; q < 21; q++) acc[21 + q] += g0 * w[q];
            for (int q = 0; q < 21; q++) acc[42 + q] += g1 * w[q];
        }
    }
    finish_eval(K, acc, grad, K->inv_scale, NULL, ev);
}

/* ChebKernel.hess_contract_lists */
static void cheb_hess_contract(const Mpc *m, const Eval *ev, const double om[21], double h[9]) {
    const MpcKernel *K = KERN(m);
    const int M = K->m;
    const Weights *Wt = weights(m);
    double wk[MPC_MAX_CENTERS];
    for (int j = 0; j < M; j++) {
        double s = 0.0;
        for (int q = 0; q < 21; q++) s += om[q] * Wt->wq[q][j];
        wk[j] = s;
    }
    for (int i = 0; i < 9; i++) h[i] = 0.0;
    for (int a = 0; a < 2; a++)
        for (int b = a; b < 2; b++) {
            double s = 0.0;
            for (int j = 0; j < M; j++) {
                const int d0 = K->deg[2 * j], d1 = K->deg[2 * j + 1];
                const double t0 = a == 0 && b == 0 ? ev->D2[0][d0] : (a == 0 ? ev->D[0][d0] : ev->T[0][d0]);
                const double t1 = a == 1 && b == 1 ? ev->D2[1][d1] : (b == 1 ? ev->D[1][d1] : ev->T[1][d1]);
                s += wk[j] * (t0 * t1);
            }
            const double val = s * (K->inv_scale[a] * K->inv_scale[b]);
            h[3 * K->p_index[a] + K->p_index[b]] = h[3 * K->p_index[b] + K->p_index[a]] = val;
        }
}

/* RbfKernel.eval_lists (the slice's weights W_j f_j, RbfKernel.scaled / SvmLpvModel.at_exogenous) */
static void kernel_eval(const Mpc *m, const double u[3], int grad, Eval *ev) {
    const MpcKernel *K = KERN(m);
    const int M = K->m;
    double ps[2], s = 0.0;
    for (int a = 0; a < 2; a++) {
        const double t = (u[K->p_index[a]] - K->p_offset[a]) / K->p_scale[a];
        ps[a] = t;
        s += t * t;
    }
    ev->ps[0] = ps[0];
    ev->ps[1] = ps[1];
    for (int j = 0; j < M; j++) {
        const double *e = K->e + 4 * j;
        ev->k[j] = vm_exp(e[0] * ps[0] + e[1] * ps[1] + e[2] * s + e[3]);
    }
    /* each output summed over j = 0..M-1 in order (as before: the loops interchanged so that the 63 sums
     * run side by side, which the compiler vectorises; every sum's order is unchanged) */
    const Weights *Wt = weights(m);
    double acc[63];
    const int nq = grad ? 63 : 21;
    for (int q0 = 0; q0 < nq; q0 += 7) { /* 7 sums at a time, held in registers */
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0, s5 = 0.0, s6 = 0.0;
        for (int j = 0; j < M; j++) {
            const double kj = ev->k[j], *w = Wt->wj[j] + q0;
            s0 += w[0] * kj;
            s1 += w[1] * kj;
            s2 += w[2] * kj;
            s3 += w[3] * kj;
            s4 += w[4] * kj;
            s5 += w[5] * kj;
            s6 += w[6] * kj;
        }
        acc[q0] = s0, acc[q0 + 1] = s1, acc[q0 + 2] = s2, acc[q0 + 3] = s3, acc[q0 + 4] = s4, acc[q0 + 5] = s5,
        acc[q0 + 6] = s6;
    }
    finish_eval(K, acc, grad, K->gscale, ps, ev);
}

/* the slice's weights (see Weights) from the speed factors f */
static void form_weights(const Mpc *m, Weights *W) {
    const MpcKernel *K = KERN(m);
    const int M = K->m;
    for (int q = 0; q < 21; q++) {
        const double *w = K->w + (size_t)q * M;
        for (int j = 0; j < M; j++) {
            const double wf = w[j] * m->f[j];
            W->wq[q][j] = wf;
            W->wj[j][q] = wf;
            W->wq_j[j][q] = wf;
            if (K->basis == 1) continue; /* no centre rows in the Chebyshev basis */
            for (int a = 0; a < 2; a++)
                W->wj[j][21 * (1 + a) + q] = m->slice_scaled ? (w[j] * K->c[2 * j + a]) * m->f[j] : wf * K->c[2 * j + a];
        }
    }
}

/* RbfKernel.hess_contract_lists: sum_q omega_q d2v_q/du2 (9, row-major) */
static void hess_contract(const Mpc *m, const Eval *ev, const double om[21], double h[9]) {
    const MpcKernel *K = KERN(m);
    if (K->basis == 1) {
        cheb_hess_contract(m, ev, om, h);
        return;
    }
    const int M = K->m;
    double ml[6] = {0, 0, 0, 0, 0, 0};
    double wk[MPC_MAX_CENTERS];
    const Weights *Wt = weights(m);
    int j0 = 0;
    for (; j0 + 4 <= M; j0 += 4) { /* each wk_j summed over q in order, 4 j side by side in registers */
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
        for (int q = 0; q < 21; q++) {
            const double o = om[q], *w = Wt->wq[q] + j0;
            s0 += o * w[0];
            s1 += o * w[1];
            s2 += o * w[2];
            s3 += o * w[3];
        }
        wk[j0] = s0, wk[j0 + 1] = s1, wk[j0 + 2] = s2, wk[j0 + 3] = s3;
    }
    for (; j0 < M; j0++) {
        double s0 = 0.0;
        for (int q = 0; q < 21; q++) s0 += om[q] * Wt->wq[q][j0];
        wk[j0] = s0;
    }
    for (int j = 0; j < M; j++) {
        const double t = wk[j] * ev->k[j];
        const double c0 = K->c[2 * j], c1 = K->c[2 * j + 1];
        ml[0] += t;
        ml[1] += c0 * t;
        ml[2] += c1 * t;
        ml[3] += (c0 * c0) * t;
        ml[4] += (c0 * c1) * t;
        ml[5] += (c1 * c1) * t;
    }
    const double m0 = ml[0], m1[2] = {ml[1], ml[2]}, m2[2][2] = {{ml[3], ml[4]}, {ml[4], ml[5]}};
    const double s2 = K->sigma * K->sigma;
    for (int i = 0; i < 9; i++) h[i] = 0.0;
    for (int a = 0; a < 2; a++)
        for (int b = 0; b < 2; b++) {
            const double t = m2[a][b] - ev->ps[a] * m1[b] - ev->ps[b] * m1[a] + m0 * ev->ps[a] * ev->ps[b];
            const double val = t / s2 - (a == b ? m0 / K->sigma : 0.0);
            h[3 * K->p_index[a] + K->p_index[b]] = val * K->hscale[2 * a + b];
        }
}

/* SvmLpvModel.exogenous_factors at the speed n */
static void speed_factors(Mpc *m, double n) {
    const MpcKernel *K = KERN(m);
    const double ps = (n - K->exo_offset) / K->exo_scale;
    if (K->basis == 1) { /* f_j = T_deg_exo[j](ps): chebyshev.cheb_vander's recurrence */
        double T[MPC_MAX_DEGREE + 1], D[MPC_MAX_DEGREE + 1], D2[MPC_MAX_DEGREE + 1];
        cheb_tables(ps, K->dmax, T, D, D2);
        for (int j = 0; j < K->m; j++) m->f[j] = T[K->deg_exo[j]];
        return;
    }
    for (int j = 0; j < K->m; j++) {
        const double d = K->c_exo[j] - ps;
        m->f[j] = vm_exp(-(d * d) / (2.0 * K->sigma));
    }
}

/* LpvMpc._evaluate: 0 ok, -1 not finite */
static int evaluate(const Mpc *m, const double u[3], int grad, Eval *ev) {
    if (KERN(m) == NULL) {
        memcpy(ev->v, m->v_lin, sizeof ev->v);
        ev->has_g = 0;
    } else if (KERN(m)->basis == 1) {
        cheb_eval(m, u, grad, ev);
    } else {
        kernel_eval(m, u, grad, ev);
    }
    double s = 0.0;
    for (int q = 0; q < 21; q++) s += ev->v[q];
    if (!isfinite(s)) return -1;
    if (ev->has_g) {
        s = 0.0;
        for (int q = 0; q < 63; q++) s += ev->g[q];
        if (!isfinite(s)) return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ the condensed QP (fastpath.py) */
typedef struct {
    double xs[NMAX + 1][3], ds[NMAX + 1][9];
    double h[9], f3[3];
    double alo[4 * NMAX], ahi[4 * NMAX], an[NMAX];
    double merit, slack;
    int corr_used; /* the second-order term corr is in h (linearise's "corr applied") */
} Lin;

/* add_hessian_term: 1 when added */
static int add_hessian_term(double h[9], double f3[3], const double corr[9], const double u0[3]) {
    double p[9];
    for (int i = 0; i < 9; i++) p[i] = h[i] + corr[i];
    const double a = p[0], b = p[1], c = p[2], e = p[4], f = p[5], i = p[8];
    const double det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c);
    if (!(a > 0.0 && a * e - b * b > 0.0 && det > 0.0)) return 0;
    double cu[3];
    for (int k = 0; k < 3; k++) cu[k] = corr[3 * k] * u0[0] + corr[3 * k + 1] * u0[1] + corr[3 * k + 2] * u0[2];
    memcpy(h, p, sizeof p);
    for (int k = 0; k < 3; k++) f3[k] = f3[k] - cu[k];
    return 1;
}

/* ScalarQp.linearise (const of the QP is not needed: daqp's objective is only checked for finiteness) */
static void linearise(const Mpc *m, const Eval *ev, const double x0[3], const double u0[3], const double d[3],
                      double tref, const double up[3], const double *corr, int want_ds, Lin *L) {
    static const double zero[63] = {0};
    const int n = m->n;
    const double wt2 = m->wt2, wn2 = m->wn2;
    const double *v = ev->v;
    const double *g = ev->has_g ? ev->g : zero;
    const double a00 = v[0], a01 = v[1], a02 = v[2], a10 = v[3], a11 = v[4], a12 = v[5], a20 = v[6], a21 = v[7],
                 a22 = v[8];
    const double b00 = v[9], b01 = v[10], b02 = v[11], b10 = v[12], b11 = v[13], b12 = v[14], b20 = v[15],
                 b21 = v[16], b22 = v[17];
    const double u0_0 = u0[0], u0_1 = u0[1], u0_2 = u0[2];
    const double w0 = b00 * u0_0 + b01 * u0_1 + b02 * u0_2 + v[18] + d[0];
    const double w1 = b10 * u0_0 + b11 * u0_1 + b12 * u0_2 + v[19] + d[1];
    const double w2 = b20 * u0_0 + b21 * u0_1 + b22 * u0_2 + v[20] + d[2];
    /* gA[r][c][k] = g[3 (3 r + c) + k], gB[r][c][k] = g[27 + 3 (3 r + c) + k], gc[r][k] = g[54 + 3 r + k] */
#define GA(r, c, k) g[3 * (3 * (r) + (c)) + (k)]
#define GB(r, c, k) g[27 + 3 * (3 * (r) + (c)) + (k)]
#define GC(r, k) g[54 + 3 * (r) + (k)]
    double F[3][3];
    const double B[3][3] = {{b00, b01, b02}, {b10, b11, b12}, {b20, b21, b22}};
    for (int r = 0; r < 3; r++)
        for (int k = 0; k < 3; k++)
            F[r][k] = B[r][k] + GB(r, 0, k) * u0_0 + GB(r, 1, k) * u0_1 + GB(r, 2, k) * u0_2 + GC(r, k);
    double d00 = 0, d01 = 0, d02 = 0, d10 = 0, d11 = 0, d12 = 0, d20 = 0, d21 = 0, d22 = 0;
    double h00 = m->h00, h01 = 0.0, h02 = 0.0, h11 = m->h11, h12 = 0.0, h22 = m->h22;
    const double wd0 = m->wdu[0], wd1 = m->wdu[1], wd2 = m->wdu[2];
    double q0 = -2.0 * wd0 * up[0], q1 = -2.0 * wd1 * up[1], q2 = -2.0 * wd2 * up[2];
    double jm = 0.0, viol = 0.0;
    const double nox_min = m->nox_min, nox_max = m->nox_max;
    const int sched2 = m->sched2 && ev->has_g;
    double x0_ = x0[0], x1_ = x0[1], x2_ = x0[2];
    L->xs[0][0] = x0_, L->xs[0][1] = x1_, L->xs[0][2] = x2_;
    if (want_ds) memset(L->ds[0], 0, sizeof L->ds[0]);
    for (int i = 0; i < n; i++) {
        const double n00 = a00 * d00 + a01 * d10 + a02 * d20 + GA(0, 0, 0) * x0_ + GA(0, 1, 0) * x1_ + GA(0, 2, 0) * x2_ + F[0][0];
        const double n01 = a00 * d01 + a01 * d11 + a02 * d21 + GA(0, 0, 1) * x0_ + GA(0, 1, 1) * x1_ + GA(0, 2, 1) * x2_ + F[0][1];
        const double n10 = a10 * d00 + a11 * d10 + a12 * d20 + GA(1, 0, 0) * x0_ + GA(1, 1, 0) * x1_ + GA(1, 2, 0) * x2_ + F[1][0];
        const double n11 = a10 * d01 + a11 * d11 + a12 * d21 + GA(1, 0, 1) * x0_ + GA(1, 1, 1) * x1_ + GA(1, 2, 1) * x2_ + F[1][1];
        const double n20 = a20 * d00 + a21 * d10 + a22 * d20 + GA(2, 0, 0) * x0_ + GA(2, 1, 0) * x1_ + GA(2, 2, 0) * x2_ + F[2][0];
        const double n21 = a20 * d01 + a21 * d11 + a22 * d21 + GA(2, 0, 1) * x0_ + GA(2, 1, 1) * x1_ + GA(2, 2, 1) * x2_ + F[2][1];
        double n02, n12, n22;
        if (sched2) {
            n02 = a00 * d02 + a01 * d12 + a02 * d22 + GA(0, 0, 2) * x0_ + GA(0, 1, 2) * x1_ + GA(0, 2, 2) * x2_ + F[0][2];
            n12 = a10 * d02 + a11 * d12 + a12 * d22 + GA(1, 0, 2) * x0_ + GA(1, 1, 2) * x1_ + GA(1, 2, 2) * x2_ + F[1][2];
            n22 = a20 * d02 + a21 * d12 + a22 * d22 + GA(2, 0, 2) * x0_ + GA(2, 1, 2) * x1_ + GA(2, 2, 2) * x2_ + F[2][2];
        } else {
            n02 = a00 * d02 + a01 * d12 + a02 * d22 + F[0][2];
            n12 = a10 * d02 + a11 * d12 + a12 * d22 + F[1][2];
            n22 = a20 * d02 + a21 * d12 + a22 * d22 + F[2][2];
        }
        d00 = n00, d01 = n01, d02 = n02, d10 = n10, d11 = n11, d12 = n12, d20 = n20, d21 = n21, d22 = n22;
        const double y0 = a00 * x0_ + a01 * x1_ + a02 * x2_ + w0;
        const double y1 = a10 * x0_ + a11 * x1_ + a12 * x2_ + w1;
        const double y2 = a20 * x0_ + a21 * x1_ + a22 * x2_ + w2;
        x0_ = y0, x1_ = y1, x2_ = y2;
        L->xs[i + 1][0] = x0_, L->xs[i + 1][1] = x1_, L->xs[i + 1][2] = x2_;
        if (want_ds) {
            double *D = L->ds[i + 1];
            D[0] = d00, D[1] = d01, D[2] = d02, D[3] = d10, D[4] = d11, D[5] = d12, D[6] = d20, D[7] = d21, D[8] = d22;
        }
        const double et = x0_ - tref;
        const double e = et - (d00 * u0_0 + d01 * u0_1 + d02 * u0_2);
        const double en = x2_ - (d20 * u0_0 + d21 * u0_1 + d22 * u0_2);
        double *lo = L->alo + 4 * i, *hi = L->ahi + 4 * i;
        lo[0] = d20, lo[1] = d21, lo[2] = d22, lo[3] = 1.0;
        hi[0] = d20, hi[1] = d21, hi[2] = d22, hi[3] = -1.0;
        L->an[i] = en;
        const double m0 = wt2 * d00, m1 = wt2 * d01, m2 = wt2 * d02;
        const double k0 = wn2 * d20, k1 = wn2 * d21, k2 = wn2 * d22;
        h00 += m0 * d00 + k0 * d20;
        h01 += m0 * d01 + k0 * d21;
        h02 += m0 * d02 + k0 * d22;
        h11 += m1 * d01 + k1 * d21;
        h12 += m1 * d02 + k1 * d22;
        h22 += m2 * d02 + k2 * d22;
        q0 += e * m0 + en * k0;
        q1 += e * m1 + en * k1;
        q2 += e * m2 + en * k2;
        jm += 0.5 * (wt2 * et * et + wn2 * x2_ * x2_);
        const double vv = x2_ - nox_max > nox_min - x2_ ? x2_ - nox_max : nox_min - x2_;
        if (vv > viol) viol = vv;
    }
#undef GA
#undef GB
#undef GC
    const double du0 = u0_0 - up[0], du1 = u0_1 - up[1], du2 = u0_2 - up[2];
    jm += 0.5 * (m->h00 - 2.0 * wd0) * u0_0 * u0_0;
    jm += wd0 * du0 * du0 + wd1 * du1 * du1 + wd2 * du2 * du2;
    jm += 0.5 * m->hss * viol * viol + m->ws1 * viol;
    const double hh[9] = {h00, h01, h02, h01, h11, h12, h02, h12, h22};
    memcpy(L->h, hh, sizeof hh);
    L->f3[0] = q0, L->f3[1] = q1, L->f3[2] = q2;
    L->corr_used = corr ? add_hessian_term(L->h, L->f3, corr, u0) : 0;
    L->merit = jm;
    L->slack = viol;
}

/* ScalarQp.qp: pack into daqp's layout (an: the NOx offsets) */
static void pack_qp(Mpc *m, const double h[9], const double f3[3], const double *alo, const double *ahi,
                    const double *an) {
    MpcQp *q = &m->qp;
    const int n = m->n;
    const double H[16] = {h[0], h[1], h[2], 0.0, h[3], h[4], h[5], 0.0, h[6], h[7], h[8], 0.0, 0.0, 0.0, 0.0, m->hss};
    memcpy(q->H, H, sizeof H);
    q->f[0] = f3[0], q->f[1] = f3[1], q->f[2] = f3[2], q->f[3] = m->ws1;
    memcpy(q->A, alo, sizeof(double) * 4 * n);
    memcpy(q->A + 4 * n, ahi, sizeof(double) * 4 * n);
    for (int k = 0; k < 3; k++) q->bupper[k] = m->hi[k], q->blower[k] = m->lo[k];
    q->bupper[3] = INF, q->blower[3] = 0.0;
    for (int i = 0; i < n; i++) {
        q->bupper[4 + i] = INF;
        q->bupper[4 + n + i] = m->nox_max - an[i];
        q->blower[4 + i] = m->nox_min - an[i];
        q->blower[4 + n + i] = -INF;
    }
}

/* LpvMpc._solve_qp: 0 ok (z clipped, lam copied, has_lam), -1 failed */
static int solve_qp(Mpc *m, double z[4], double *lam_rows, int *has_lam) {
    MpcQp *q = &m->qp;
    const int mm = 4 + 2 * m->n;
    const int flag = mpc_qp_solve(q, mm, QP_PRIMAL_TOL);
    if (!(flag == 1 || flag == 2) || !isfinite(q->fval)) return -1;
    const double z0 = q->x[0], z1 = q->x[1], z2 = q->x[2], z3 = q->x[3];
    const double *lo = m->lo_tol, *hi = m->hi_tol;
    if (!(lo[0] <= z0 && z0 <= hi[0] && lo[1] <= z1 && z1 <= hi[1] && lo[2] <= z2 && z2 <= hi[2])) return -1;
    if (!(-1e-6 <= z3 && z3 < INFINITY)) return -1;
    const double zz[3] = {z0, z1, z2};
    for (int k = 0; k < 3; k++) z[k] = zz[k] < m->lo[k] ? m->lo[k] : (zz[k] > m->hi[k] ? m->hi[k] : zz[k]);
    z[3] = z3 > 0.0 ? z3 : 0.0;
    double s = 0.0;
    for (int i = 0; i < mm; i++) s += q->lam[i];
    *has_lam = isfinite(s);
    if (*has_lam && lam_rows) memcpy(lam_rows, q->lam + 4, sizeof(double) * 2 * m->n);
    return 0;
}

/* ------------------------------------------------------------------ the SQP run (controller.py) */
typedef struct {
    int status, has_z, iters, has_dh, nox_active, box_active[3];
    double z[4], cost, dh[9];
    /* _Run.lin: the QP expansion (H, f, the second-order term H holds) at the applied move */
    int has_lin, lin_has_c;
    double lin_h[9], lin_f3[3], lin_c[9];
} Run;

typedef struct {
    int has_best, n_back, soc_done, has_base, has_lam, fixed;
    int at_best; /* the current iterate is the best point (see _Loop.at_best) */
    double best_pt[3], best_merit, best_s;
    /* _Loop.best_lin: the best point's QP expansion */
    int has_best_lin, best_has_c;
    double best_h[9], best_f3[3], best_c[9];
    /* the last solved QP (for the second-order correction) */
    double bh[9], bf3[3], balo[4 * NMAX], bahi[4 * NMAX], ban[NMAX];
    double lam_rows[2 * NMAX];
} Loop;

/* LpvMpc._kkt_residual */
static double kkt_residual(const Mpc *m, const double u[3], double s, const Lin *L, const Loop *lp) {
    const double *h = L->h, *f3 = L->f3;
    double g0 = h[0] * u[0] + h[1] * u[1] + h[2] * u[2] + f3[0];
    double g1 = h[3] * u[0] + h[4] * u[1] + h[5] * u[2] + f3[1];
    double g2 = h[6] * u[0] + h[7] * u[1] + h[8] * u[2] + f3[2];
    double gs = m->hss * s + m->ws1;
    double comp = 0.0;
    if (lp->has_lam) {
        const int n = m->n;
        for (int i = 0; i < n; i++) {
            const double ll = lp->lam_rows[i], lu = lp->lam_rows[n + i];
            if (ll != 0.0 || lu != 0.0) {
                const double *r = L->alo + 4 * i;
                const double lt = ll + lu;
                g0 += lt * r[0];
                g1 += lt * r[1];
                g2 += lt * r[2];
                gs += ll - lu;
                const double nox = L->xs[i + 1][2];
                comp += fabs(ll) * (nox + s - m->nox_min) + fabs(lu) * (m->nox_max + s - nox);
            }
        }
    }
    const double g[3] = {g0, g1, g2};
    double r = 0.0;
    for (int k = 0; k < 3; k++) {
        double v = u[k] - g[k];
        v = v < m->lo[k] ? m->lo[k] : (v > m->hi[k] ? m->hi[k] : v);
        const double e = fabs(u[k] - v) * m->span[k];
        if (e > r) r = e;
    }
    const double e = fabs(s - (s - gs > 0.0 ? s - gs : 0.0)) * (m->nox_max - m->nox_min);
    if (e > r) r = e;
    return r > comp ? r : comp;
}

/* LpvMpc._second_order_correction: 0 ok (u_soc set) */
static int second_order_correction(Mpc *m, const Loop *lp, const Lin *Lt, const double ut[3], double u_soc[3]) {
    double an2[NMAX];
    for (int i = 0; i < m->n; i++) {
        const double *r = lp->balo + 4 * i;
        an2[i] = Lt->xs[i + 1][2] - (r[0] * ut[0] + r[1] * ut[1] + r[2] * ut[2]);
    }
    pack_qp(m, lp->bh, lp->bf3, lp->balo, lp->bahi, an2);
    double z[4];
    int has_lam;
    if (solve_qp(m, z, NULL, &has_lam) != 0) return -1;
    memcpy(u_soc, z, sizeof(double) * 3);
    return 0;
}

/* LpvMpc._reject_step: 1 when the step is rejected (u_next set), 0 when u_j is accepted (it becomes the best
 * point unless it is costlier: a step taken once the rejections are spent) */
static int reject_step(Mpc *m, Loop *lp, Run *run, const double uj[3], const Lin *L, double u_next[3]) {
    const int worse = lp->has_best && L->merit > lp->best_merit + 1e-10 * (1.0 + fabs(lp->best_merit));
    if (worse && lp->n_back < 4) {
        lp->n_back++;
        int ok = -1;
        if (!lp->soc_done && lp->has_base) {
            lp->soc_done = 1;
            ok = second_order_correction(m, lp, L, uj, u_next);
            run->iters++;
        }
        if (ok != 0)
            for (int k = 0; k < 3; k++) u_next[k] = lp->best_pt[k] + 0.5 * (uj[k] - lp->best_pt[k]);
        return 1;
    }
    lp->soc_done = 0;
    lp->at_best = !worse;
    if (!worse) {
        memcpy(lp->best_pt, uj, sizeof lp->best_pt);
        lp->best_merit = L->merit;
        lp->best_s = L->slack;
    }
    return 0;
}

/* fastpath.mu_weights + fastpath.newton_terms + LpvMpc._newton_qp: the fresh second-order term added to the
 * QP (h, f3) when finite and H + term is positive definite; the term kept in run->dh */
static void newton_qp(const Mpc *m, Run *run, const Loop *lp, const Eval *ev, const Lin *L, const double uj[3],
                      double tref, double h[9], double f3[3]) {
    const int n = m->n;
    const double *a = ev->v;
    double mu[NMAX][2];
    for (int i = 0; i < n; i++) {
        const double *x = L->xs[i + 1];
        double mn = m->wn2 * x[2];
        if (lp->has_lam) mn += lp->lam_rows[i] + lp->lam_rows[n + i];
        mu[i][0] = m->wt2 * (x[0] - tref);
        mu[i][1] = mn;
    }
    double e0 = mu[n - 1][0], e2 = mu[n - 1][1], e1 = 0.0;
    double om[21] = {0}, y[27] = {0};
    double s0 = 0.0, s1 = 0.0, s2 = 0.0;
    for (int j = n - 1; j >= 0; j--) {
        if (j < n - 1) {
            const double m0 = mu[j][0], m2 = mu[j][1];
            const double t0 = m0 + a[0] * e0 + a[3] * e1 + a[6] * e2, t1 = a[1] * e0 + a[4] * e1 + a[7] * e2,
                         t2 = m2 + a[2] * e0 + a[5] * e1 + a[8] * e2;
            e0 = t0, e1 = t1, e2 = t2;
        }
        s0 += e0;
        s1 += e1;
        s2 += e2;
        const double *x = L->xs[j];
        om[0] += e0 * x[0];
        om[1] += e0 * x[1];
        om[2] += e0 * x[2];
        om[3] += e1 * x[0];
        om[4] += e1 * x[1];
        om[5] += e1 * x[2];
        om[6] += e2 * x[0];
        om[7] += e2 * x[1];
        om[8] += e2 * x[2];
        if (j) {
            const double *dj = L->ds[j];
            for (int k = 0; k < 9; k++) {
                const double v = dj[k];
                y[k] += e0 * v;
                y[9 + k] += e1 * v;
                y[18 + k] += e2 * v;
            }
        }
    }
    const double es[3] = {s0, s1, s2};
    for (int r = 0; r < 3; r++) {
        om[9 + 3 * r] = es[r] * uj[0];
        om[10 + 3 * r] = es[r] * uj[1];
        om[11 + 3 * r] = es[r] * uj[2];
        om[18 + r] = es[r];
    }
    double t[9] = {0};
    const double *gl = ev->g;
    for (int k = 0; k < 3; k++) {
        double gk[21];
        int any = 0;
        for (int q = 0; q < 21; q++) {
            gk[q] = gl[3 * q + k];
            any |= gk[q] != 0.0;
        }
        if (!any) continue;
        for (int l = 0; l < 3; l++) {
            double acc = s0 * gk[9 + l] + s1 * gk[12 + l] + s2 * gk[15 + l];
            for (int rc = 0; rc < 9; rc++) acc += gk[rc] * y[3 * rc + l];
            t[3 * k + l] = acc;
        }
    }
    double hk[9], dh[9], sum = 0.0;
    hess_contract(m, ev, om, hk);
    for (int k = 0; k < 3; k++)
        for (int q = 0; q < 3; q++) dh[3 * k + q] = hk[3 * k + q] + t[3 * k + q] + t[3 * q + k];
    for (int i = 0; i < 9; i++) sum += dh[i];
    if (!isfinite(sum)) return;
    memcpy(run->dh, dh, sizeof dh);
    run->has_dh = 1;
    add_hessian_term(h, f3, dh, uj);
}

/* LpvMpc._update_bias */
static void update_bias(Mpc *m, const double x0[3], const double *v, const double ul[3]) {
    if (!m->has_x_last || !m->bias_on) return;
    double dn[3] = {0.0, 0.0, 0.0};
    const double *xl = m->x_last;
    for (int r = 0; r < 3; r++) {
        if (!m->bias_row[r]) continue;
        const double pred = v[3 * r] * xl[0] + v[3 * r + 1] * xl[1] + v[3 * r + 2] * xl[2] + v[9 + 3 * r] * ul[0]
                            + v[10 + 3 * r] * ul[1] + v[11 + 3 * r] * ul[2] + v[18 + r];
        const double e = x0[r] - pred;
        if (!isfinite(e)) return;
        const double val = m->d[r] + BIAS_GAIN * (e - m->d[r]);
        const double lim = m->bias_lim[r];
        dn[r] = val < -lim ? -lim : (val > lim ? lim : val);
    }
    memcpy(m->d, dn, sizeof dn);
}

/* the scratch of one run (large: kept off the stack of small targets by living in a static per thread
 * would break re-entrancy, so it is the caller's) */
typedef struct {
    Eval ev;
    Lin L;
    Loop lp;
} Work;

/* LpvMpc._run: one SQP (or frozen-scheduling, or linear) run from start */
static void run_sqp(Mpc *m, Work *w, const double x0[3], double tref, const double up[3], const double start[3],
                    int first, const int *screen, Run *run) {
    const int method = m->method, newton = method == MPC_NEWTON;
    const int sqp_like = newton || method == MPC_GAUSS_NEWTON;
    Eval *ev = &w->ev;
    Lin *L = &w->L;
    Loop *lp = &w->lp;
    memset(run, 0, sizeof *run);
    run->status = MPC_OK;
    run->cost = NAN;
    lp->has_best = lp->n_back = lp->soc_done = lp->has_base = lp->has_lam = lp->fixed = 0;
    lp->at_best = 1;
    lp->has_best_lin = lp->best_has_c = 0;
    lp->best_merit = INFINITY;
    lp->best_s = 0.0;
    int status = MPC_MAX_ITER;
    double uj[3] = {start[0], start[1], start[2]};
    double d[3] = {m->d[0], m->d[1], m->d[2]};
    int it = 0;
    for (;;) {
        const int fresh = newton && (it > 0 || !first || !m->has_dh_lag) && screen == NULL;
        it++;
        if (evaluate(m, uj, sqp_like, ev) != 0) {
            status = lp->has_best ? MPC_PARTIAL : MPC_MODEL_FAIL;
            break;
        }
        if (first && it == 1) {
            update_bias(m, x0, ev->v, uj);
            memcpy(d, m->d, sizeof d);
        }
        const double *corr = newton && !fresh && ev->has_g && m->has_dh_lag ? m->dh_lag : NULL;
        const int hs = fresh && KERN(m) != NULL; /* the Hessian contraction is there for a kernel form */
        const int want_ds = fresh && hs && ev->has_g;
        linearise(m, ev, x0, uj, d, tref, up, corr, want_ds, L);
        if (sqp_like) {
            double u_next[3];
            if (reject_step(m, lp, run, uj, L, u_next)) {
                if (run->iters >= m->cap) break;
                memcpy(uj, u_next, sizeof uj);
                continue;
            }
        } else {
            memcpy(lp->best_pt, uj, sizeof uj);
            lp->best_merit = L->merit;
            lp->best_s = L->slack;
            lp->has_best = 1;
        }
        lp->has_best = 1;
        if (lp->at_best) {
            memcpy(lp->best_h, L->h, sizeof lp->best_h);
            memcpy(lp->best_f3, L->f3, sizeof lp->best_f3);
            lp->best_has_c = L->corr_used;
            if (L->corr_used) memcpy(lp->best_c, corr, sizeof lp->best_c);
            lp->has_best_lin = 1;
        }
        if (method == MPC_FROZEN) {
            if (lp->fixed) {
                status = MPC_FIXED_POINT;
                break;
            }
        } else if (kkt_residual(m, uj, L->slack, L, lp) <= KKT_TOL * (1.0 + fabs(L->merit))) {
            status = lp->at_best ? MPC_OK : MPC_MAX_ITER; /* a cheaper earlier iterate is applied, unverified */
            break;
        }
        if (run->iters >= m->cap) break;
        double h[9], f3[3];
        memcpy(h, L->h, sizeof h);
        memcpy(f3, L->f3, sizeof f3);
        if (want_ds) newton_qp(m, run, lp, ev, L, uj, tref, h, f3);
        pack_qp(m, h, f3, L->alo, L->ahi, L->an);
        memcpy(lp->bh, h, sizeof h);
        memcpy(lp->bf3, f3, sizeof f3);
        memcpy(lp->balo, L->alo, sizeof(double) * 4 * m->n);
        memcpy(lp->bahi, L->ahi, sizeof(double) * 4 * m->n);
        memcpy(lp->ban, L->an, sizeof(double) * m->n);
        lp->has_base = 1;
        double z[4];
        int has_lam = 0;
        const int bad = solve_qp(m, z, lp->lam_rows, &has_lam);
        run->iters++;
        if (bad) {
            status = run->iters == 1 ? MPC_HOLD : MPC_PARTIAL;
            break;
        }
        lp->has_lam = has_lam;
        if (screen != NULL) {
            int all = 1;
            for (int k = 0; k < 3; k++) {
                const int a = screen[k];
                if (a && !(a > 0 ? z[k] >= m->hi_act[k] : z[k] <= m->lo_act[k])) all = 0;
            }
            if (all) { /* its start was evaluated: a candidate like any iterate (unverified) */
                status = MPC_MAX_ITER;
                break;
            }
            screen = NULL;
        }
        if (method == MPC_FROZEN) {
            const double *tl = m->tol_sched;
            lp->fixed = fabs(z[0] - uj[0]) <= tl[0] && fabs(z[1] - uj[1]) <= tl[1] && fabs(z[2] - uj[2]) <= tl[2];
            for (int k = 0; k < 3; k++) uj[k] = uj[k] + FROZEN_RELAXATION * (z[k] - uj[k]);
        } else {
            memcpy(uj, z, sizeof uj);
        }
    }
    run->status = status;
    if (status == MPC_HOLD || !lp->has_best) return;
    const double *u = lp->best_pt;
    memcpy(run->z, u, sizeof(double) * 3);
    run->z[3] = lp->best_s;
    run->cost = lp->best_merit;
    run->has_z = 1;
    run->has_lin = lp->has_best_lin;
    run->lin_has_c = lp->best_has_c;
    memcpy(run->lin_h, lp->best_h, sizeof run->lin_h);
    memcpy(run->lin_f3, lp->best_f3, sizeof run->lin_f3);
    memcpy(run->lin_c, lp->best_c, sizeof run->lin_c);
    for (int k = 0; k < 3; k++) run->box_active[k] = u[k] <= m->lo_act[k] ? -1 : (u[k] >= m->hi_act[k] ? 1 : 0);
    int any = 0;
    if (lp->has_lam)
        for (int i = 0; i < 2 * m->n; i++) any |= lp->lam_rows[i] != 0.0;
    run->nox_active = lp->best_s > 1e-9 || any;
}

/* LpvMpc._second_starts: the number of starts (1 or 2) */
static int second_starts(const Mpc *m, const Run *run, double starts[2][3]) {
    const double *z = run->z;
    const int *act = run->box_active;
    if (!run->nox_active) {
        for (int k = 0; k < 3; k++) starts[0][k] = z[k] - act[k] * SECOND_START_INWARD * m->span[k];
        return 1;
    }
    double corner[3] = {z[0], 0.0, 0.0}, flipped[3];
    for (int k = 1; k < 3; k++) corner[k] = z[k] > 0.5 * (m->lo[k] + m->hi[k]) ? m->lo[k] : m->hi[k];
    for (int k = 0; k < 3; k++) flipped[k] = act[k] > 0 ? m->lo[k] : (act[k] < 0 ? m->hi[k] : corner[k]);
    memcpy(starts[0], corner, sizeof corner);
    if (flipped[0] == corner[0] && flipped[1] == corner[1] && flipped[2] == corner[2]) return 1;
    memcpy(starts[1], flipped, sizeof flipped);
    return 2;
}

/* LpvMpc._inward_may_gain: 0 where the first run's Newton model rises all the way to the inward start */
static int inward_may_gain(const Mpc *m, const Run *run, const double start[3]) {
    const double *dh = run->has_dh ? run->dh : (m->has_dh_lag ? m->dh_lag : NULL);
    if (dh == NULL || !run->has_lin || !run->has_z) return 1;
    const double *f3 = run->lin_f3, *c = run->lin_c, *u = run->z;
    const double u0 = u[0], u1 = u[1], u2 = u[2];
    const double v0 = start[0] - u0, v1 = start[1] - u1, v2 = start[2] - u2;
    double h[9];
    memcpy(h, run->lin_h, sizeof h);
    /* the true gradient at u (H u + f holds whether or not H holds the term c) */
    const double a = (h[0] * u0 + h[1] * u1 + h[2] * u2 + f3[0]) * v0
                     + (h[3] * u0 + h[4] * u1 + h[5] * u2 + f3[1]) * v1
                     + (h[6] * u0 + h[7] * u1 + h[8] * u2 + f3[2]) * v2;
    if (run->lin_has_c) /* the Gauss-Newton part */
        for (int i = 0; i < 9; i++) h[i] = h[i] - c[i];
    double b = ((h[0] + dh[0]) * v0 + (h[1] + dh[1]) * v1 + (h[2] + dh[2]) * v2) * v0
               + ((h[3] + dh[3]) * v0 + (h[4] + dh[4]) * v1 + (h[5] + dh[5]) * v2) * v1
               + ((h[6] + dh[6]) * v0 + (h[7] + dh[7]) * v1 + (h[8] + dh[8]) * v2) * v2;
    b *= 0.5;
    return !(a > 0.0 && a + b > 0.0);
}

/* LpvMpc._globalise: the run kept in *run; returns the QP iterations of all runs */
static int globalise(Mpc *m, Work *w, Run *run, const double x0[3], double tref, const double up[3]) {
    int iters = run->iters;
    int any_box = run->box_active[0] || run->box_active[1] || run->box_active[2];
    if (!(m->globalise && run->has_z && run->status <= MPC_MAX_ITER && (run->nox_active || any_box))) return iters;
    int screen[3];
    memcpy(screen, run->box_active, sizeof screen);
    const int *scr = run->nox_active ? NULL : screen;
    double starts[2][3];
    const int ns = second_starts(m, run, starts);
    for (int s = 0; s < ns; s++) {
        if (scr != NULL && !inward_may_gain(m, run, starts[s])) continue;
        Run run2;
        run_sqp(m, w, x0, tref, up, starts[s], 0, scr, &run2);
        iters += run2.iters;
        if (run2.has_z && run2.status <= MPC_PARTIAL && run2.cost < run->cost - 1e-9 * (1.0 + fabs(run->cost)))
            *run = run2;
    }
    return iters;
}

void mpc_step(Mpc *m, const double in[5], double out[3], MpcDiag *dg) {
    const double t0 = fmu_now_ms();
    const double tref = in[0], x0[3] = {in[1], in[2], in[3]};
    double up[3];
    memcpy(up, m->u_prev, sizeof up);
    if (KERN(m) && KERN(m)->exo) { /* LpvMpc._reschedule */
        const double lo = KERN(m)->exo_lo, hi = KERN(m)->exo_hi, s = in[4];
        const double n = s < lo ? lo : (s > hi ? hi : s);
        if (n != m->speed) {
            m->speed = n;
            speed_factors(m, n);
            m->slice_scaled = 1;
        }
    }
    Work w;
    Run run;
    run_sqp(m, &w, x0, tref, up, up, 1, NULL, &run);
    const int iters = globalise(m, &w, &run, x0, tref, up);
    /* LpvMpc._command */
    if (m->method == MPC_NEWTON && run.has_dh) {
        memcpy(m->dh_lag, run.dh, sizeof run.dh);
        m->has_dh_lag = 1;
    }
    int status = run.status;
    double ul[3], slack = 0.0;
    if (!run.has_z) {
        for (int k = 0; k < 3; k++) ul[k] = m->u_prev[k] < m->lo[k] ? m->lo[k] : (m->u_prev[k] > m->hi[k] ? m->hi[k] : m->u_prev[k]);
    } else {
        memcpy(ul, run.z, sizeof ul);
        slack = run.z[3];
    }
    if (!(isfinite(ul[0]) && isfinite(ul[1]) && isfinite(ul[2]))) {
        for (int k = 0; k < 3; k++) ul[k] = 0.5 * (m->lo[k] + m->hi[k]);
        if (status < MPC_HOLD) status = MPC_HOLD;
    }
    memcpy(m->x_last, x0, sizeof m->x_last);
    m->has_x_last = 1;
    memcpy(m->u_prev, ul, sizeof ul);
    memcpy(out, ul, sizeof ul);
    dg->status = status;
    dg->iterations = iters;
    dg->slack_ppm = slack;
    dg->cost = isfinite(run.cost) ? run.cost : 0.0;
    dg->solve_time_ms = fmu_now_ms() - t0;
}

void mpc_reset(Mpc *m) {
    for (int k = 0; k < 3; k++) {
        const double mid = 0.5 * (m->lo[k] + m->hi[k]);
        m->u_prev[k] = mid < m->lo[k] ? m->lo[k] : (mid > m->hi[k] ? m->hi[k] : mid);
        m->d[k] = 0.0;
        m->x_last[k] = 0.0;
    }
    memset(m->dh_lag, 0, sizeof m->dh_lag);
    m->has_x_last = m->has_dh_lag = 0;
}

static int finite_nonneg(double v) { return isfinite(v) && v >= 0.0; }

int mpc_configure(Mpc *m, const MpcSettings *s, int kern_index, const double *v_lin, char *why, size_t nwhy) {
    const MpcKernel *kern = kern_index < 0 ? NULL : mpc_kernel(kern_index);
    if (kern_index >= 0 && kern == NULL) {
        snprintf(why, nwhy, "no model data %d", kern_index);
        return -1;
    }
    /* MpcConfig.__post_init__ */
#define REFUSE(...) do { snprintf(why, nwhy, __VA_ARGS__); return -1; } while (0)
    if (!(s->horizon >= 1 && s->horizon <= MPC_MAX_HORIZON)) REFUSE("horizon must be an int in [1, 100]");
    if (!(finite_nonneg(s->w_torque) && finite_nonneg(s->w_nox) && finite_nonneg(s->w_fuel)
          && finite_nonneg(s->w_slack_quadratic) && finite_nonneg(s->w_slack_linear)))
        REFUSE("w_torque, w_nox, w_fuel, w_slack_quadratic, w_slack_linear must be finite and >= 0");
    for (int k = 0; k < 3; k++)
        if (!(isfinite(s->w_du[k]) && s->w_du[k] > 0))
            REFUSE("w_du must be 3 finite weights > 0 (they make the QP strictly convex)");
    if (!(s->w_slack_quadratic > 0)) REFUSE("w_slack_quadratic must be > 0 (strict convexity in the slack)");
    for (int k = 0; k < 3; k++)
        if (!(s->u_min[k] < s->u_max[k])) REFUSE("u_min < u_max required for every input");
    if (!(s->nox_min_ppm < s->nox_max_ppm)) REFUSE("nox_min_ppm < nox_max_ppm required");
    if (s->max_iterations < 1) REFUSE("max_iterations >= 1");
    if (kern && kern->basis == 1 && (kern->dmax < 0 || kern->dmax > MPC_MAX_DEGREE))
        REFUSE("Chebyshev model of degree %d (at most %d)", kern->dmax, MPC_MAX_DEGREE);
    if (kern && (kern->m > MPC_MAX_CENTERS || kern->m < 1)) REFUSE("model with %d centres (at most %d)", kern->m, MPC_MAX_CENTERS);
#undef REFUSE
    const int n = s->horizon;
    m->n = n;
    m->kern_index = kern_index;
    if (!kern) memcpy(m->v_lin, v_lin, sizeof m->v_lin);
    m->method = kern ? s->method : MPC_LINEAR;
    m->cap = s->max_iterations;
    m->globalise = m->method == MPC_NEWTON || m->method == MPC_GAUSS_NEWTON;
    /* ScalarQp.__init__ */
    m->wt2 = 2.0 * s->w_torque;
    m->wn2 = 2.0 * s->w_nox;
    for (int k = 0; k < 3; k++) m->wdu[k] = s->w_du[k];
    m->h00 = 2.0 * m->wdu[0] + 2.0 * n * s->w_fuel;
    m->h11 = 2.0 * m->wdu[1];
    m->h22 = 2.0 * m->wdu[2];
    m->hss = 2.0 * s->w_slack_quadratic;
    m->ws1 = s->w_slack_linear;
    m->nox_min = s->nox_min_ppm;
    m->nox_max = s->nox_max_ppm;
    /* sched_mask: the inputs that move p */
    int mask[3] = {0, 0, 0};
    if (kern) mask[kern->p_index[0]] = mask[kern->p_index[1]] = 1;
    m->sched2 = mask[2];
    /* LpvMpc.__init__ */
    for (int k = 0; k < 3; k++) {
        m->lo[k] = s->u_min[k];
        m->hi[k] = s->u_max[k];
        const double span = m->hi[k] - m->lo[k];
        m->span[k] = span;
        m->tol_sched[k] = mask[k] ? TOL_U_FRAC * span : INFINITY;
        m->lo_act[k] = m->lo[k] + TOL_U_FRAC * span;
        m->hi_act[k] = m->hi[k] - TOL_U_FRAC * span;
        const double tb = 1e-6 * (1.0 + span);
        m->lo_tol[k] = m->lo[k] - tb;
        m->hi_tol[k] = m->hi[k] + tb;
    }
    /* bias_states (True, False, True) when on; bias_limit (100, 50, 300) */
    const int rows[3] = {1, 0, 1};
    const double lims[3] = {100.0, 50.0, 300.0};
    m->bias_on = 0;
    for (int r = 0; r < 3; r++) {
        m->bias_row[r] = s->bias_on && rows[r];
        m->bias_lim[r] = lims[r];
        m->bias_on |= m->bias_row[r];
    }
    /* the slice at construction: the speed-scheduled model at 1500 rpm clamped to its range */
    if (kern) {
        for (int j = 0; j < kern->m; j++) m->f[j] = 1.0;
        m->speed = NAN;
        m->slice_scaled = 0;
        if (kern->exo) {
            const double v = 1500.0 < kern->exo_lo ? kern->exo_lo : 1500.0;
            m->speed = v > kern->exo_hi ? kern->exo_hi : v;
            speed_factors(m, m->speed);
        }
    }
    m->qp.arena_peak = 0;
    m->qp.spilled = 0;
    mpc_reset(m);
    return 0;
}

int mpc_check(const Mpc *m) {
    for (int k = 0; k < 3; k++)
        if (!isfinite(m->u_prev[k]) || !isfinite(m->d[k]) || !isfinite(m->x_last[k])) return -1;
    for (int i = 0; i < 9; i++)
        if (!isfinite(m->dh_lag[i])) return -1;
    if (m->n < 0 || m->n > MPC_MAX_HORIZON) return -1; /* 0: not initialised yet */
    if (m->kern_index >= 0 && mpc_kernel(m->kern_index) == NULL) return -1;
    return 0;
}
