"""Mean-value air path: intake and exhaust manifold filling, turbocharger with VGT.

Structure of the Linkoping model, Wahlstrom & Eriksson (2011) [WE11], EGR held
closed, scaled to 4.5 L (see params.AirPathParams):

* intake manifold filling (isothermal)  ``dp_im/dt = R_a T_im / V_im (W_c - W_ei)``
* exhaust manifold filling              ``dp_em/dt = R_e T_em / V_em (W_eo - W_t)``
* turbo shaft                            ``domega/dt = (P_t eta_m - P_c - k_f omega^2) / (J omega)``
* engine air flow ``W_ei = eta_vol p_im n V_d / (120 R_a T_im)``,
  ``eta_vol = c1 sqrt(p_im) + c2 sqrt(n) + c3`` [WE11 eq. 6-7]
* compressor: dimensionless head ``Psi = 2 c_p T_amb (Pi_c^((g-1)/g) - 1) / U_c^2`` and flow
  ``Phi = W_c R_a T_amb / (4/3 pi R_c^3 p_amb omega)`` on an ellipse
  ``(Psi/Psi_max)^2 + (Phi/Phi_max)^2 = 1`` (the WE11 compressor flow model with its
  centre at the origin); efficiency quadratic in Phi around Phi_opt [WE11 form];
  power ``P_c = W_c c_p T_amb (Pi_c^((g-1)/g) - 1) / eta_c``.
* intercooler: fixed effectiveness, ``T_im = T_c - eps (T_c - T_amb)``.
* turbine flow: Stodola's ellipse law through the VGT effective area,
  ``W_t = A_vgt(u) sqrt(p_em^2 - p_amb^2) / sqrt(R_e T_em)`` (Dixon & Hall,
  Fluid Mechanics and Thermodynamics of Turbomachinery, sec. 4; it replaces the
  WE11 ``sqrt(1 - Pi^K_t)`` form by one with K_t = 2, close to their K_t = 2.89
  fit, and gives a smooth closed form). A_vgt(u) = A_max (a_min + (1-a_min) u).
* turbine efficiency quadratic in the blade speed ratio [WE11 eq. 35-36];
  ``P_t eta_m = W_t c_pe T_em eta_tm (1 - Pi_t^((g_e-1)/g_e))``.
* VGT actuator: first-order lag plus delay [WE11].
* exhaust over-pressure relief (assumed protection, not in WE11): above
  ``p_relief`` a bypass flow ``k_relief (p_em - p_relief)`` skips the turbine;
  it only acts with the VGT nearly closed at high load and speed and keeps
  p_em physical there.

Integration: fixed substeps h <= h_max within each call; the two manifold
pressures use a linearised backward-Euler update
``p+ = p + h f(p) / (1 + h max(0, -df/dp))`` (stable for the stiff, nearly
choked exhaust manifold), the turbo speed explicit Euler, the VGT exact
exponential. Everything is Python floats and ``math``.
"""

from __future__ import annotations

import math

from fmu_common.vec_math import exp_s, power_s

from .params import AirPathParams

R_A = 287.0  # J/(kg K) air [HEY]
CP_A = 1005.0  # J/(kg K) air [HEY]
K_A = 0.2857  # (gamma-1)/gamma of air, gamma = 1.4
R_E = 290.0  # J/(kg K) exhaust gas [WE11 order]
CP_E = 1150.0  # J/(kg K) exhaust gas
K_E = R_E / CP_E  # (gamma_e - 1)/gamma_e


class AirPath:
    """Air-path equations; holds parameters as plain floats for fast scalar code."""

    def __init__(
        self, ap: AirPathParams, v_d_m3: float, p_amb_Pa: float, t_amb_K: float, eta_factor: float = 1.0
    ) -> None:
        self.ap = ap
        #: multiplies the compressor and turbine efficiencies (PlantVariation.turbo_efficiency_factor)
        self.eta_factor = eta_factor
        self.v_d = v_d_m3
        self.p_amb = p_amb_Pa
        self.t_amb = t_amb_K
        self.rho_amb = p_amb_Pa / (R_A * t_amb_K)
        # W_c = Phi * k_phi * omega
        self.k_phi = 4.0 / 3.0 * math.pi * (ap.r_c_m * ap.r_c_m * ap.r_c_m) * p_amb_Pa / (R_A * t_amb_K)
        self.k_psi = 2.0 * CP_A * t_amb_K / (ap.r_c_m * ap.r_c_m)  # Psi = k_psi (Pi^K - 1)/omega^2

    def eta_vol(self, p_im: float, n_rpm: float) -> float:
        """Volumetric efficiency [WE11 eq. 7]."""
        ap = self.ap
        return ap.c_vol1 * math.sqrt(p_im) + ap.c_vol2 * math.sqrt(n_rpm) + ap.c_vol3

    def compressor(self, p_im: float, omega: float) -> tuple[float, float, float, float]:
        """Compressor flow [kg/s] incl. inlet bypass, dW/dp_im, power [W], outlet T [K]."""
        ap = self.ap
        p_amb = self.p_amb
        pi_c = p_im / p_amb
        om2 = omega * omega
        if pi_c > 1.0:
            pik = power_s(pi_c, K_A)
            psi = self.k_psi * (pik - 1.0) / om2
            dpsi_dp = self.k_psi * K_A * pik / (pi_c * p_amb * om2)
        else:
            pik = 1.0
            psi = 0.0
            dpsi_dp = 0.0
        s = psi / ap.psi_max
        if s < 1.0:
            root = math.sqrt(1.0 - s * s)
            phi = ap.phi_max * root
            dphi_dp = -ap.phi_max * s / max(root, 0.05) * dpsi_dp / ap.psi_max
        else:
            phi = 0.0
            dphi_dp = 0.0
        w_c = phi * self.k_phi * omega
        dw = dphi_dp * self.k_phi * omega
        eta_c = ap.eta_c_max - ap.eta_c_curv * (phi - ap.phi_opt) * (phi - ap.phi_opt)
        if eta_c < ap.eta_c_min:
            eta_c = ap.eta_c_min
        eta_c = eta_c * self.eta_factor
        dh = pik - 1.0
        p_c = w_c * CP_A * self.t_amb * dh / eta_c
        t_c = self.t_amb * (1.0 + dh / eta_c)
        # inlet bypass / leakage when the manifold is below ambient (throttle-free engine)
        dp = p_amb - p_im
        if dp > 0.0 and ap.a_leak_m2 > 0.0:
            k = ap.a_leak_m2 * math.sqrt(2.0 * self.rho_amb)
            w_c += k * dp / math.sqrt(dp + 1000.0)
            dw -= k * (0.5 * dp + 1000.0) / ((dp + 1000.0) * math.sqrt(dp + 1000.0))
        return w_c, dw, p_c, t_c

    def turbine(
        self, p_em: float, t_em: float, omega: float, u: float
    ) -> tuple[float, float, float]:
        """Turbine flow [kg/s] (Stodola), dW/dp_em, power x mechanical efficiency [W]."""
        ap = self.ap
        p_amb = self.p_amb
        a_eff = ap.a_vgt_max_m2 * (ap.a_vgt_min_frac + (1.0 - ap.a_vgt_min_frac) * u)
        c = a_eff / math.sqrt(R_E * t_em)
        d = p_em * p_em - p_amb * p_amb
        delta = 1e8  # Pa^2, smooths the law of cones through p_em = p_amb
        ad = abs(d) + delta
        sq = math.sqrt(ad)
        w_t = c * d / sq
        dw = c * 2.0 * p_em * (0.5 * abs(d) + delta) / (ad * sq)
        if p_em > p_amb and w_t > 0.0:
            e = 1.0 - power_s(p_amb / p_em, K_E)
            c_s = math.sqrt(2.0 * CP_E * t_em * e)
            bsr = ap.r_t_m * omega / c_s if c_s > 1e-6 else 10.0
            eta = ap.eta_t_max * (ap.eta_t_vgt_closed + (1.0 - ap.eta_t_vgt_closed) * u)
            eta -= ap.eta_t_curv * (bsr - ap.bsr_opt) * (bsr - ap.bsr_opt)
            if eta < 0.02:
                eta = 0.02
            eta = eta * self.eta_factor
            p_t = w_t * CP_E * t_em * e * eta
        else:
            p_t = 0.0
        return w_t, dw, p_t

    def integrate(
        self,
        state: tuple[float, float, float, float, float],
        u_cmd: float,
        n_rpm: float,
        w_f: float,
        dt_exh_K: float,
        dt_s: float,
    ) -> tuple[
        tuple[float, float, float, float, float], tuple[float, float, float, float, float, float]
    ]:
        """Advance the air path over dt_s.

        ``state = (p_im_Pa, p_em_Pa, omega_rad_s, u_vgt (0..1 open), u_cmd_prev)``.
        ``dt_exh_K`` is the exhaust temperature rise of this cycle's charge over T_ivc.
        Returns the new state and cycle means ``(p_im, p_em, W_ei, W_c, W_t, T_em)``
        plus, as the last value of the first tuple, nothing else: T_im is recomputed.
        """
        ap = self.ap
        p_im, p_em, om, u, u_prev = state
        n = max(ap.min_substeps, math.ceil(dt_s / ap.h_max_s - 1e-9))
        h = dt_s / n
        a_u = 1.0 - exp_s(-h / ap.tau_vgt_s)
        k_vol = n_rpm * self.v_d / (120.0 * R_A)
        s_pim = s_pem = s_wei = s_wc = s_wt = s_tem = 0.0
        t = 0.0
        j = ap.j_t_kgm2
        p_rel = ap.p_relief_kPa * 1e3
        k_rel = ap.k_relief_kg_s_Pa
        for _ in range(n):
            # VGT actuator: delay then first-order lag
            target = u_prev if t + 0.5 * h < ap.delay_vgt_s else u_cmd
            u += (target - u) * a_u
            w_c, dwc, p_c, t_c = self.compressor(p_im, om)
            t_im = t_c - ap.eps_ic * (t_c - self.t_amb)
            ev = self.eta_vol(p_im, n_rpm)
            w_ei = ev * p_im * k_vol / t_im
            dwei = w_ei / p_im + ap.c_vol1 * 0.5 / math.sqrt(p_im) * p_im * k_vol / t_im
            t_em = t_im + ap.dt_ivc_K + dt_exh_K
            w_eo = w_ei + w_f
            w_t, dwt, p_t = self.turbine(p_em, t_em, om, u)
            if p_em > p_rel:  # over-pressure relief, bypasses the turbine
                w_t += k_rel * (p_em - p_rel)
                dwt += k_rel
            # intake manifold (linearised backward Euler)
            k_im = R_A * t_im / ap.v_im_m3
            f_im = k_im * (w_c - w_ei)
            j_im = -k_im * (dwc - dwei)
            p_im_new = p_im + h * f_im / (1.0 + h * max(j_im, 0.0))
            # exhaust manifold
            k_em = R_E * t_em / ap.v_em_m3
            f_em = k_em * (w_eo - w_t)
            j_em = k_em * dwt
            p_em_new = p_em + h * f_em / (1.0 + h * max(j_em, 0.0))
            # turbo shaft
            om_new = om + h * (p_t - p_c - ap.k_fric_t * om * om) / (j * om)
            if om_new < ap.omega_min_rad_s:
                om_new = ap.omega_min_rad_s
            elif om_new > ap.omega_max_rad_s:
                om_new = ap.omega_max_rad_s
            s_pim += p_im
            s_pem += p_em
            s_wei += w_ei
            s_wc += w_c
            s_wt += w_t
            s_tem += t_em
            p_im = min(max(p_im_new, 0.2 * self.p_amb), 6.0 * self.p_amb)
            p_em = min(max(p_em_new, 0.5 * self.p_amb), 8.0 * self.p_amb)
            om = om_new
            t += h
        inv = 1.0 / n
        return (p_im, p_em, om, u, u_cmd), (
            s_pim * inv,
            s_pem * inv,
            s_wei * inv,
            s_wc * inv,
            s_wt * inv,
            s_tem * inv,
        )

    def intake_temperature(self, p_im: float, omega: float) -> float:
        """Intake manifold temperature after the intercooler [K]."""
        _, _, _, t_c = self.compressor(p_im, omega)
        return t_c - self.ap.eps_ic * (t_c - self.t_amb)
