/*
 * mpc_core.h - the LPV-MPC and linear MPC of controllers_fmu/mpc (controller.py, fastpath.py, the kernel of
 * controllers_fmu/lpv/kernel.py) in C99: the same SQP with the true Newton step, the same merit test,
 * second-order correction, KKT success rule, second starts, bias estimate and fallbacks, and the same
 * solver_status codes (controllers_fmu/mpc/config.py STATUS_DOC). The QPs are solved by the vendored daqp
 * (controllers_fmu/mpc/native/vendor/daqp, the version the Python core runs), through mpc_qp.c.
 *
 * No allocation: every array is sized for the largest horizon (MPC_MAX_HORIZON) inside the Mpc struct,
 * which the caller owns (the FMU layer copies it as the FMU state, and before each doStep), or, for what is
 * derived and scratch (the slice's weights, the QP solver's arena), in per-thread static storage. Bounded
 * work per step: at most 1 + 2 SQP runs, each of at most max_iterations + 1 QPs and 4 merit rejections.
 */
#ifndef IMPC_MPC_CORE_H
#define IMPC_MPC_CORE_H

#include "mpc_qp.h"

#define MPC_MAX_HORIZON 100 /* MpcConfig: horizon in [1, 100] */
#define MPC_MAX_CENTERS 256

/* Status codes, as controllers_fmu/mpc/config.py */
enum { MPC_OK = 0, MPC_MAX_ITER = 1, MPC_PARTIAL = 2, MPC_HOLD = 3, MPC_MODEL_FAIL = 4, MPC_FIXED_POINT = 5 };
/* scheduling methods; MPC_LINEAR for a model with constant matrices */
enum { MPC_LINEAR = 0, MPC_FROZEN = 1, MPC_GAUSS_NEWTON = 2, MPC_NEWTON = 3 };

/* The SVM-LPV kernel form (controllers_fmu/lpv/kernel.py) scheduled on u[p_index[0]], u[p_index[1]], and,
 * for a speed-scheduled model, on speed through per-centre factors f_j (SvmLpvModel.exogenous_factors). */
typedef struct {
    const char *name;
    int m;               /* centres */
    int p_index[2];      /* inputs that move p */
    double sigma;
    double p_offset[2], p_scale[2];
    const double *e;     /* (m, 4): the exponent -||ps - c_j||^2 / (2 sigma) = e_j . [ps0, ps1, ps0^2 + ps1^2, 1] */
    const double *w;     /* (21, m): W' (unscaled by speed factors) */
    const double *c;     /* (m, 2): the centres' u-coordinates */
    double gscale[2];    /* 1 / p_scale / sigma */
    double hscale[4];    /* outer(1 / p_scale, 1 / p_scale) */
    int exo;             /* 1: speed-scheduled */
    const double *c_exo; /* (m): the centres' speed coordinate */
    double exo_offset, exo_scale, exo_lo, exo_hi;
    /* the Chebyshev basis (controllers_fmu/lpv/chebyshev.py): basis 1, b_j = T_deg[2j](ps0) T_deg[2j+1](ps1),
     * times T_deg_exo[j](ps_speed) for a speed-scheduled model; basis 0: the RBF form above */
    int basis;
    const int *deg;      /* (m, 2) */
    int dmax;            /* largest degree (at most MPC_MAX_DEGREE) */
    const int *deg_exo;  /* (m): the speed degree of each basis function */
    double inv_scale[2]; /* 1 / p_scale */
} MpcKernel;

#define MPC_MAX_DEGREE 15

typedef struct {
    int horizon;
    double w_torque, w_nox, w_fuel, w_du[3], w_slack_quadratic, w_slack_linear;
    double nox_min_ppm, nox_max_ppm;
    double u_min[3], u_max[3];
    int max_iterations;
    int bias_on;
    int method; /* MPC_FROZEN / MPC_GAUSS_NEWTON / MPC_NEWTON (ignored for a linear model) */
} MpcSettings;

typedef struct {
    double solve_time_ms, slack_ppm, cost;
    int status, iterations;
} MpcDiag;

typedef struct {
    /* configuration (from MpcSettings, as MpcConfig / ScalarQp / LpvMpc.__init__ derive it) */
    int n, method, cap, sched2, bias_on, globalise;
    double wt2, wn2, wdu[3], h00, h11, h22, hss, ws1, nox_min, nox_max;
    double lo[3], hi[3], span[3], lo_act[3], hi_act[3], lo_tol[3], hi_tol[3], tol_sched[3];
    double bias_lim[3];
    int bias_row[3];
    int kern_index;        /* the model's kernel form (mpc_kernel), -1: linear model (an index, not a pointer,
                              so that a serialised state is valid in another process) */
    double v_lin[21];      /* the linear model's constant matrices */
    /* speed scheduling: the factors of the current slice, and how its weights were formed */
    double speed, f[MPC_MAX_CENTERS];
    int slice_scaled; /* 0: the slice at construction (weights (W f) c), 1: re-sliced ((W c) f) */
    /* controller state between cycles (LpvMpc._STATE) */
    double u_prev[3], d[3], x_last[3], dh_lag[9];
    int has_x_last, has_dh_lag;
    /* scratch of the QP solver (not state, kept here so that nothing is allocated) */
    MpcQp qp;
} Mpc;

/* the kernel forms of the model data (the FMU model's, from its generated mpc_data.h), registered by the model
 * before mpc_configure (once per process; the same table for every instance): the core names nothing of the
 * model, which only includes the core's header */
void mpc_use_kernels(const MpcKernel *forms, int n);

/* 0 ok; else a message in why (as MpcConfig's validation); kern_index -1: the linear model v_lin */
int mpc_configure(Mpc *m, const MpcSettings *s, int kern_index, const double *v_lin, char *why, size_t nwhy);
/* back to the initial state (LpvMpc.reset) */
void mpc_reset(Mpc *m);
/* one engine cycle: in = torque_ref_Nm, torque_Nm, p_man_kPa, nox_ppm, speed_rpm (finite) */
void mpc_step(Mpc *m, const double in[5], double out[3], MpcDiag *dg);
/* is a restored state plausible? 0 yes */
int mpc_check(const Mpc *m);

#endif
