/*
 * mpc_qp.c - daqp (vendored, controllers_fmu/mpc/native/vendor/daqp) compiled as one translation unit with its allocations
 * served from the caller's arena (see mpc_qp.h), and the one call the MPC makes.
 *
 * The Python package daqp 0.11.0 compiles the same sources with -O3 -fassociative-math -fno-signed-zeros
 * -fno-trapping-math (its setup.py); the pragma below asks GCC (and MinGW) for the same here, so that
 * both sides round alike wherever the compiler reorders sums.
 */
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpc_qp.h"

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3", "associative-math", "no-signed-zeros", "no-trapping-math")
#define MPC_TLS __thread
#else
#define MPC_TLS
#endif

/* the arena of the solve in progress (per thread: instances may step in parallel threads) */
static MPC_TLS double arena_mem[MPC_QP_ARENA_DOUBLES]; /* scratch of one solve: not part of any state */
static MPC_TLS unsigned char *arena_base;
static MPC_TLS size_t arena_cap, arena_used, arena_want;
/* a request beyond the arena (not expected: the tests check the peak at the largest horizon) is served by
 * the system allocator rather than failing inside daqp, which does not check; counted, freed after the solve */
#define MPC_QP_SPILL 32
static MPC_TLS void *spill[MPC_QP_SPILL];
static MPC_TLS int n_spill;

static void *arena_malloc(size_t n) {
    const size_t a = (n + 15u) & ~(size_t)15u;
    arena_want += a;
    if (arena_base == NULL || a > arena_cap - arena_used) {
        void *p = malloc(n ? n : 1);
        if (p && n_spill < MPC_QP_SPILL) spill[n_spill++] = p;
        return p;
    }
    void *p = arena_base + arena_used;
    arena_used += a;
    return p;
}

static void *arena_calloc(size_t k, size_t n) {
    if (n != 0 && k > ((size_t)-1) / n) return NULL;
    void *p = arena_malloc(k * n);
    if (p) memset(p, 0, k * n);
    return p;
}

static void arena_free(void *p) { (void)p; } /* the arena is reset before each solve */

#define malloc arena_malloc
#define calloc arena_calloc
#define free arena_free
#include "daqp/api.c"
#include "daqp/auxiliary.c"
#include "daqp/avi.c"
#include "daqp/bnb.c"
#include "daqp/daqp.c"
#include "daqp/daqp_prox.c"
#include "daqp/eq_elim.c"
#include "daqp/factorization.c"
#include "daqp/hierarchical.c"
#include "daqp/presolve.c"
#include "daqp/utils.c"
#undef malloc
#undef calloc
#undef free

int mpc_qp_solve(MpcQp *q, int m, double primal_tol) {
    /* the settings of daqp.solve(H, f, A, bupper, blower, sense, primal_tol=...) in daqp 0.11.0's daqp.pyx */
    DAQPSettings st = {primal_tol, DAQP_DEFAULT_DUAL_TOL, DAQP_DEFAULT_ZERO_TOL, DAQP_DEFAULT_PIVOT_TOL,
                       DAQP_DEFAULT_PROG_TOL, DAQP_DEFAULT_CYCLE_TOL, DAQP_DEFAULT_ITER_LIMIT, DAQP_INF,
                       DAQP_DEFAULT_EPS_PROX, DAQP_DEFAULT_ETA, DAQP_DEFAULT_RHO_SOFT, DAQP_DEFAULT_REL_SUBOPT,
                       DAQP_DEFAULT_ABS_SUBOPT, DAQP_DEFAULT_SING_TOL, DAQP_DEFAULT_REFACTOR_TOL, 0.0,
                       DAQP_DEFAULT_W_SOFT, DAQP_EQ_REDUCTION_AUTO, 1};
    DAQPProblem p = {MPC_QP_N, m, MPC_QP_N, q->H, q->f, q->A, q->bupper, q->blower, q->sense, NULL, 0, 0};
    DAQPResult res;
    memset(&res, 0, sizeof res);
    res.x = q->x;
    res.lam = q->lam;
    for (int i = 0; i < m; i++) q->sense[i] = 0;
    arena_base = (unsigned char *)arena_mem;
    arena_cap = sizeof arena_mem;
    arena_used = arena_want = 0;
    n_spill = 0;
    daqp_quadprog(&res, &p, &st);
    if (arena_want > q->arena_peak) q->arena_peak = arena_want;
    if (n_spill) q->spilled += n_spill;
    while (n_spill > 0) free(spill[--n_spill]);
    arena_base = NULL;
    q->fval = res.fval;
    return res.exitflag;
}
