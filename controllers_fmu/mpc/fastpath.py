"""Scalar (plain Python float) implementation of the per-cycle small-matrix work.

Same mathematics as :func:`.problem.forward_sensitivity`, :meth:`.problem.QpBuilder.build`,
:func:`.problem.ocp_cost` and :func:`.problem.newton_correction` (which are the readable
numpy references and are tested against these), specialised to n_x = n_u = 3. Why: on this
project's 2-core machine one numpy call on a 3x3 array costs 0.5-2 us, a 3x3 product in
plain Python about 0.7 us, and the condensed LPV-MPC problem is a few hundred such
operations. :meth:`ScalarQp.linearise` does the prediction, its sensitivities, the
condensed QP and the true cost in one pass over the horizon (measured on the shipped
model: 13 us, against 17 us for the separate passes it replaced); a CasADi function
was measured at 13 us per call for the call alone (DM arguments, 43 us with numpy ones),
so it cannot help at this size. All of it is written by hand (no generator): the
recursions are unrolled into one named scalar per matrix entry, each line the equation
of its docstring for one entry.

Layout conventions: ``vl`` is [vec_rowmajor(A), vec_rowmajor(B), c] (21 floats), ``gl`` is
dv/du flattened row-major (21 x 3 -> 63 floats, gl[3 q + k] = dv_q/du_k).
"""

from __future__ import annotations

import numpy as np

from .problem import INF, QpData


def add_hessian_term(h: list[float], f3: list[float], const: float, corr: list[float], u0: list[float]
                     ) -> tuple[list[float], list[float], float, bool]:
    """The QP expanded about u0 with ``corr`` (3 x 3 row-major, symmetric) added to its Hessian:
    H + corr, f - corr u0, const + u0' corr u0 / 2, when H + corr is positive definite (Sylvester's
    criterion; False if not, or not finite: then (h, f3, const) come back unchanged)."""
    p = [h[i] + corr[i] for i in range(9)]
    a, b, c, e, f, i = p[0], p[1], p[2], p[4], p[5], p[8]
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    if not (a > 0.0 and a * e - b * b > 0.0 and det > 0.0):
        return h, f3, const, False
    u0_0, u0_1, u0_2 = u0
    cu = [corr[3 * k] * u0_0 + corr[3 * k + 1] * u0_1 + corr[3 * k + 2] * u0_2 for k in range(3)]
    return (p, [f3[0] - cu[0], f3[1] - cu[1], f3[2] - cu[2]],
            const + 0.5 * (u0_0 * cu[0] + u0_1 * cu[1] + u0_2 * cu[2]), True)


def _unpack_g(gl: list[float] | None) -> list[float]:
    """dv/du (63 floats, gl[3 q + k] = dv_q/du_k) or 63 zeros (frozen scheduling: no derivative terms)."""
    return [0.0] * 63 if gl is None else gl


class ScalarQp:
    """The condensed QP of eq. (19)-(21) in plain Python (see :class:`.problem.QpBuilder`), with the
    prediction it is built from (:meth:`linearise`) and the daqp data it is packed into (:meth:`qp`)."""

    def __init__(self, w_torque: float, w_nox: float, w_fuel: float, w_du: tuple[float, float, float],
                 w_s2: float, w_s1: float, nox_min: float, nox_max: float,
                 u_min: tuple[float, float, float], u_max: tuple[float, float, float], n: int,
                 scheduled: tuple[bool, bool, bool] = (True, True, True)) -> None:
        self.wt2 = 2.0 * w_torque
        self.wn2 = 2.0 * w_nox
        self.wdu = [float(w) for w in w_du]
        self.h00 = 2.0 * self.wdu[0] + 2.0 * n * w_fuel
        self.h11 = 2.0 * self.wdu[1]
        self.h22 = 2.0 * self.wdu[2]
        self.hss = 2.0 * w_s2
        self.ws1 = w_s1
        self.nox_min = nox_min
        self.nox_max = nox_max
        self.n = n
        #: whether input 2 (VGT) moves the scheduling p; if not, its sensitivities need no dA/du terms
        self.sched2 = bool(scheduled[2])
        self.lo = [float(t) for t in u_min]
        self.hi = [float(t) for t in u_max]
        # daqp data in one preallocated buffer (H 4x4, f 4, A 2n x 4, bupper, blower 4 + 2n), written
        # by one slice assignment per QP; the constant entries (slack column, slack bounds) stay put
        m = 4 + 2 * n
        self._buf = np.zeros(20 + 8 * n + 2 * m)
        o = 20 + 8 * n
        self._data = QpData(self._buf[:16].reshape(4, 4), self._buf[16:20], 0.0, self._buf[20:o].reshape(2 * n, 4),
                            self._buf[o : o + m], self._buf[o + m : o + 2 * m])

    def linearise(
        self, vl: list[float], gl: list[float] | None, x0: list[float], u0: list[float], d: list[float],
        tref: float, up: list[float], corr: list[float] | None = None, want_ds: bool = True,
    ) -> tuple[list[list[float]], list[list[float]] | None, list[float], list[float], float,
               tuple[list[float], list[float]], list[float], float, float, bool]:
        """One pass over the horizon about the held move u0: prediction, condensed QP and true cost.

        Prediction (eq. 20 and its derivative in u): x_i = A x_{i-1} + B u0 + c + d,
        D_i = A D_{i-1} + [dA/du_k x_{i-1}]_k + F,  F = B + [dB/du_k u0 + dc/du_k]_k, D_0 = 0
        (``gl`` None: frozen scheduling, the derivative terms vanish and F = B).
        QP in u (the slack is added by :meth:`qp`), with x(k+i) ~= x_i + D_i (u - u0) on the torque
        and NOx rows: H = 2 diag(w_du) + 2 Np w_fuel e1 e1' + sum_i 2 w m_i m_i',
        f = sum_i 2 w e_i m_i - 2 w_du u_prev, const = sum_i w e_i^2 + sum_j w_du u_prev_j^2,
        e_i = x_i - m_i u0 (- T_ref on the torque rows). ``corr`` (3 x 3 row-major), the
        second-order term of the Newton Hessian, is added to H (f and const shifted so that the QP
        stays the expansion about u0) when H + corr is positive definite.
        Merit: the true cost of eq. (19) at u0 (exact rollout) with its best slack.

        Written out by hand, one scalar per matrix entry, so that each step is straight-line float
        arithmetic (see the module doc); checked against the numpy references
        :func:`.problem.forward_sensitivity` and :meth:`.problem.QpBuilder.build` by the tests.
        Returns (xs x_0..x_n, ds D_0..D_n (row-major 9 lists), H (9, row-major), f (3), const,
        the NOx rows of the QP in daqp's layout ([m_i, 1] flat, [m_i, -1] flat; m_i = D_i[2]),
        NOx offsets e_i (n), merit, its slack, corr applied); ds is None unless ``want_ds``.
        """
        n = self.n
        wt2, wn2 = self.wt2, self.wn2
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = vl[0:9]
        b00, b01, b02, b10, b11, b12, b20, b21, b22 = vl[9:18]
        c0, c1, c2 = vl[18:21]
        u0_0, u0_1, u0_2 = u0
        w0 = b00 * u0_0 + b01 * u0_1 + b02 * u0_2 + c0 + d[0]
        w1 = b10 * u0_0 + b11 * u0_1 + b12 * u0_2 + c1 + d[1]
        w2 = b20 * u0_0 + b21 * u0_1 + b22 * u0_2 + c2 + d[2]
        # gl[3 q + k] = dv_q/du_k: gA{r}{c}{k} = dA[r][c]/du_k, gB{r}{c}{k} = dB[r][c]/du_k, gc{r}{k} = dc[r]/du_k
        g = _unpack_g(gl)
        (gA000, gA001, gA002, gA010, gA011, gA012, gA020, gA021, gA022,
         gA100, gA101, gA102, gA110, gA111, gA112, gA120, gA121, gA122,
         gA200, gA201, gA202, gA210, gA211, gA212, gA220, gA221, gA222) = g[0:27]
        (gB000, gB001, gB002, gB010, gB011, gB012, gB020, gB021, gB022,
         gB100, gB101, gB102, gB110, gB111, gB112, gB120, gB121, gB122,
         gB200, gB201, gB202, gB210, gB211, gB212, gB220, gB221, gB222) = g[27:54]
        gc00, gc01, gc02, gc10, gc11, gc12, gc20, gc21, gc22 = g[54:63]
        # F[r][k] = B[r][k] + sum_c dB[r][c]/du_k u0_c + dc[r]/du_k
        f00 = b00 + gB000 * u0_0 + gB010 * u0_1 + gB020 * u0_2 + gc00
        f01 = b01 + gB001 * u0_0 + gB011 * u0_1 + gB021 * u0_2 + gc01
        f02 = b02 + gB002 * u0_0 + gB012 * u0_1 + gB022 * u0_2 + gc02
        f10 = b10 + gB100 * u0_0 + gB110 * u0_1 + gB120 * u0_2 + gc10
        f11 = b11 + gB101 * u0_0 + gB111 * u0_1 + gB121 * u0_2 + gc11
        f12 = b12 + gB102 * u0_0 + gB112 * u0_1 + gB122 * u0_2 + gc12
        f20 = b20 + gB200 * u0_0 + gB210 * u0_1 + gB220 * u0_2 + gc20
        f21 = b21 + gB201 * u0_0 + gB211 * u0_1 + gB221 * u0_2 + gc21
        f22 = b22 + gB202 * u0_0 + gB212 * u0_1 + gB222 * u0_2 + gc22
        d00 = d01 = d02 = d10 = d11 = d12 = d20 = d21 = d22 = 0.0
        # H (upper triangle), f, const of the QP; merit J and the largest NOx violation
        h00, h01, h02, h11, h12, h22 = self.h00, 0.0, 0.0, self.h11, 0.0, self.h22
        wd0, wd1, wd2 = self.wdu
        q0 = -2.0 * wd0 * up[0]
        q1 = -2.0 * wd1 * up[1]
        q2 = -2.0 * wd2 * up[2]
        const = wd0 * up[0] * up[0] + wd1 * up[1] * up[1] + wd2 * up[2] * up[2]
        jm = 0.0
        viol = 0.0
        nox_min, nox_max = self.nox_min, self.nox_max
        sched2 = self.sched2 and gl is not None
        x0_, x1_, x2_ = x0
        xs = [list(x0)]
        ds = [[0.0] * 9] if want_ds else None
        alo: list[float] = []  # daqp rows of the lower NOx limits, [m_i, 1] (NOx_i + s >= nox_min)
        ahi: list[float] = []  # of the upper ones, [m_i, -1] (NOx_i - s <= nox_max)
        an: list[float] = []
        for _ in range(n):
            # D_i[r][k] = sum_c A[r][c] D_{i-1}[c][k] + sum_c dA[r][c]/du_k x_{i-1}[c] + F[r][k]
            # (column k of D_i needs column k of D_{i-1} only)
            d00, d01, d10, d11, d20, d21 = (
                a00 * d00 + a01 * d10 + a02 * d20 + gA000 * x0_ + gA010 * x1_ + gA020 * x2_ + f00,
                a00 * d01 + a01 * d11 + a02 * d21 + gA001 * x0_ + gA011 * x1_ + gA021 * x2_ + f01,
                a10 * d00 + a11 * d10 + a12 * d20 + gA100 * x0_ + gA110 * x1_ + gA120 * x2_ + f10,
                a10 * d01 + a11 * d11 + a12 * d21 + gA101 * x0_ + gA111 * x1_ + gA121 * x2_ + f11,
                a20 * d00 + a21 * d10 + a22 * d20 + gA200 * x0_ + gA210 * x1_ + gA220 * x2_ + f20,
                a20 * d01 + a21 * d11 + a22 * d21 + gA201 * x0_ + gA211 * x1_ + gA221 * x2_ + f21,
            )
            if sched2:
                d02, d12, d22 = (
                    a00 * d02 + a01 * d12 + a02 * d22 + gA002 * x0_ + gA012 * x1_ + gA022 * x2_ + f02,
                    a10 * d02 + a11 * d12 + a12 * d22 + gA102 * x0_ + gA112 * x1_ + gA122 * x2_ + f12,
                    a20 * d02 + a21 * d12 + a22 * d22 + gA202 * x0_ + gA212 * x1_ + gA222 * x2_ + f22,
                )
            else:  # input 2 (VGT) does not move the scheduling: dA/du_2 = 0, the frozen recursion
                d02, d12, d22 = (
                    a00 * d02 + a01 * d12 + a02 * d22 + f02,
                    a10 * d02 + a11 * d12 + a12 * d22 + f12,
                    a20 * d02 + a21 * d12 + a22 * d22 + f22,
                )
            x0_, x1_, x2_ = (
                a00 * x0_ + a01 * x1_ + a02 * x2_ + w0,
                a10 * x0_ + a11 * x1_ + a12 * x2_ + w1,
                a20 * x0_ + a21 * x1_ + a22 * x2_ + w2,
            )
            xs.append([x0_, x1_, x2_])
            if ds is not None:
                ds.append([d00, d01, d02, d10, d11, d12, d20, d21, d22])
            # torque row m = D_i[0], NOx row D_i[2]; e = x_i - m u0 (- T_ref)
            et = x0_ - tref
            e = et - (d00 * u0_0 + d01 * u0_1 + d02 * u0_2)
            en = x2_ - (d20 * u0_0 + d21 * u0_1 + d22 * u0_2)
            alo += (d20, d21, d22, 1.0)
            ahi += (d20, d21, d22, -1.0)
            an.append(en)
            m0, m1, m2 = wt2 * d00, wt2 * d01, wt2 * d02
            k0, k1, k2 = wn2 * d20, wn2 * d21, wn2 * d22
            h00 += m0 * d00 + k0 * d20
            h01 += m0 * d01 + k0 * d21
            h02 += m0 * d02 + k0 * d22
            h11 += m1 * d01 + k1 * d21
            h12 += m1 * d02 + k1 * d22
            h22 += m2 * d02 + k2 * d22
            q0 += e * m0 + en * k0
            q1 += e * m1 + en * k1
            q2 += e * m2 + en * k2
            const += 0.5 * (wt2 * e * e + wn2 * en * en)
            jm += 0.5 * (wt2 * et * et + wn2 * x2_ * x2_)
            v = x2_ - nox_max if x2_ - nox_max > nox_min - x2_ else nox_min - x2_
            if v > viol:
                viol = v
        du0, du1, du2 = u0_0 - up[0], u0_1 - up[1], u0_2 - up[2]
        jm += 0.5 * (self.h00 - 2.0 * wd0) * u0_0 * u0_0  # n w_fuel FQ^2
        jm += wd0 * du0 * du0 + wd1 * du1 * du1 + wd2 * du2 * du2
        jm += 0.5 * self.hss * viol * viol + self.ws1 * viol
        h = [h00, h01, h02, h01, h11, h12, h02, h12, h22]
        f3 = [q0, q1, q2]
        used = False
        if corr is not None:
            h, f3, const, used = add_hessian_term(h, f3, const, corr, u0)
        return xs, ds, h, f3, const, (alo, ahi), an, jm, viol, used

    def rollout_cost(self, vl: list[float], x0: list[float], u: list[float], d: list[float], up: list[float],
                     tref: float) -> float:
        """True cost of eq. (19) of the move u (exact rollout for the matrices ``vl`` at u, best slack)."""
        return self.linearise(vl, None, x0, u, d, tref, up, want_ds=False)[7]

    def qp(self, h: list[float], f3: list[float], const: float, rows: tuple[list[float], list[float]],
           an: list[float], lo: list[float] | None = None, hi: list[float] | None = None) -> QpData:
        """Pack into the daqp layout: z = [u, s], NOx rows nox_min <= NOx_i + s, NOx_i - s <= nox_max
        with NOx_i = an_i + m_i u, input box [lo, hi] (default the configured box), s >= 0.

        The data live in one preallocated buffer (returned as the same :class:`.problem.QpData`
        each call: use it before the next call)."""
        n = self.n
        flat = [h[0], h[1], h[2], 0.0, h[3], h[4], h[5], 0.0, h[6], h[7], h[8], 0.0, 0.0, 0.0, 0.0, self.hss,
                f3[0], f3[1], f3[2], self.ws1]
        flat += rows[0]
        flat += rows[1]
        flat += self.hi if hi is None else hi
        flat.append(INF)
        flat += [INF] * n
        nmax, nmin = self.nox_max, self.nox_min
        flat += [nmax - a for a in an]
        flat += self.lo if lo is None else lo
        flat.append(0.0)
        flat += [nmin - a for a in an]
        flat += [-INF] * n
        self._buf[:] = flat
        data = self._data
        data.const = const
        return data


def mu_weights(xs: list[list[float]], tref: float, wt2: float, wn2: float, lam_rows: list[float] | None,
               n: int) -> list[tuple[float, float]]:
    """(mu_T, mu_NOx) per predicted step (see :meth:`.problem.QpBuilder.adjoint_weights`)."""
    out = []
    for i in range(n):
        x = xs[i + 1]
        mn = wn2 * x[2]
        if lam_rows is not None:
            mn += lam_rows[i] + lam_rows[n + i]
        out.append((wt2 * (x[0] - tref), mn))
    return out


def newton_terms(
    vl: list[float], gl: list[float], xs: list[list[float]], ds: list[list[float]], u0: list[float],
    mu: list[tuple[float, float]],
) -> tuple[list[float], list[float]]:
    """Second-order adjoint of :func:`.problem.newton_correction` without the d2v/du2 term.

    eta_{n-1} = mu_{n-1}, eta_j = mu_j + A' eta_{j+1} (mu_j = (mu_T, 0, mu_NOx) of step j + 1);
    omega = [vec(sum_j eta_j x_j'), vec(esum u0'), esum] with esum = sum_j eta_j (the weights of
    d2 vec(A), d2 vec(B), d2 c); Y[(r, c), l] = sum_j eta_j[r] D_j[c][l];
    t[k][l] = sum_(r,c) dA[r][c]/du_k Y[(r, c), l] + sum_r esum_r dB[r][l]/du_k.
    Returns (omega (21), t (3x3 row-major)) such that the Lagrangian correction is
    ``hess_contract(omega) + t + t'``.
    """
    n = len(mu)
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = vl[0:9]
    e0, e2 = mu[n - 1]
    e1 = 0.0
    om = [0.0] * 21
    y = [0.0] * 27
    s0 = s1 = s2 = 0.0
    for j in range(n - 1, -1, -1):
        if j < n - 1:
            m0, m2 = mu[j]
            e0, e1, e2 = m0 + a0 * e0 + a3 * e1 + a6 * e2, a1 * e0 + a4 * e1 + a7 * e2, m2 + a2 * e0 + a5 * e1 + a8 * e2
        s0 += e0
        s1 += e1
        s2 += e2
        x0, x1, x2 = xs[j]
        om[0] += e0 * x0
        om[1] += e0 * x1
        om[2] += e0 * x2
        om[3] += e1 * x0
        om[4] += e1 * x1
        om[5] += e1 * x2
        om[6] += e2 * x0
        om[7] += e2 * x1
        om[8] += e2 * x2
        if j:  # D_0 = 0
            dj = ds[j]
            for k in range(9):
                v = dj[k]
                y[k] += e0 * v
                y[9 + k] += e1 * v
                y[18 + k] += e2 * v
    es = (s0, s1, s2)
    for r in range(3):
        om[9 + 3 * r] = es[r] * u0[0]
        om[10 + 3 * r] = es[r] * u0[1]
        om[11 + 3 * r] = es[r] * u0[2]
        om[18 + r] = es[r]
    t = [0.0] * 9
    for k in range(3):
        gk = gl[k::3]  # dv_q/du_k, q = 0..20
        if not any(gk):
            continue  # input k does not move p: its derivative terms vanish
        for l_ in range(3):
            acc = s0 * gk[9 + l_] + s1 * gk[12 + l_] + s2 * gk[15 + l_]  # esum_r dB[r][l]/du_k
            for rc in range(9):
                acc += gk[rc] * y[3 * rc + l_]  # dA[(r,c)]/du_k * Y[(r,c), l]
            t[3 * k + l_] = acc
    return om, t
