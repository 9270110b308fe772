/*
 * mpc_qp.h - the MPC's QP solved by the vendored daqp (controllers_fmu/mpc/native/vendor/daqp, DAQP_VERSION), called as the
 * Python package daqp calls it (daqp.solve -> daqp_quadprog with the package's default settings and the
 * given primal_tol), so both sides run the same dual active-set iterations on the same data.
 *
 * No heap: daqp's own malloc/calloc/free calls are served from a fixed per-thread static arena (a bump
 * allocator reset before each solve; daqp frees everything it allocated before returning), sized for the
 * largest horizon (the tests check the peak there).
 */
#ifndef IMPC_MPC_QP_H
#define IMPC_MPC_QP_H

#include <stddef.h>

#define MPC_QP_N 4                         /* z = [u (3), slack] */
#define MPC_QP_MAX_M (4 + 2 * 100)         /* 4 bounds + 2 NOx rows per predicted step, horizon <= 100 */
#define MPC_QP_ARENA_DOUBLES 8192          /* 64 KiB; the peak at horizon 100 is measured by the tests */

typedef struct {
    double H[MPC_QP_N * MPC_QP_N], f[MPC_QP_N];
    double A[(MPC_QP_MAX_M - MPC_QP_N) * MPC_QP_N];
    double bupper[MPC_QP_MAX_M], blower[MPC_QP_MAX_M];
    double x[MPC_QP_N], lam[MPC_QP_MAX_M], fval;
    int sense[MPC_QP_MAX_M];
    size_t arena_peak; /* bytes asked of the arena by the largest solve so far */
    int spilled;       /* requests that did not fit the arena (served by malloc; 0 expected) */
} MpcQp;

/* Solve min 0.5 z'Hz + f'z s.t. blower <= [I; A] z <= bupper (m rows in all, the first 4 simple bounds);
 * returns daqp's exit flag (1 optimal, 2 soft optimal, < 0 failure); x, lam, fval in q. */
int mpc_qp_solve(MpcQp *q, int m, double primal_tol);

#endif
