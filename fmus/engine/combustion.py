"""Per-cycle combustion, efficiency, friction and thermal NO of the plant.

One call of :func:`combustion_cycle` evaluates one engine cycle of one
(representative) cylinder from the trapped charge at intake valve closing:

1. Compression: polytropic from IVC, ``p V^n = const`` [HEY ch. 9].
2. Ignition delay, Hardenberg & Hase (1979) [HEY eq. 10.37]::

       tau_id[CAD] = (0.36 + 0.22 S_p) exp(E_A (1/(R T) - 1/17190) + (21.2/(p - 12.4))^0.63),
       E_A = 618840/(CN + 25)  [J/mol],  p [bar] and T [K] at SOI.

3. Heat release: double Wiebe (premixed + diffusion) [WPM80]::

       x_b = beta x_p + (1-beta) x_d,  x = 1 - exp(-6.9 ((theta - theta_soc)/dtheta)^(m+1)),
       beta = 1 - 0.926 phi^0.37 / tau_id[ms]^0.26   (Watson's premixed fraction),

   the diffusion duration growing with the injection duration (FQ / injection rate).
4. Gross indicated efficiency (control-oriented form asked for in docs/plant-notes.md)::

       eta_ig = kappa (1 - r_c^(1-gamma(lambda))) eta_comb(lambda) x_b(EVO) f_phase(CA50),
       gamma(lambda) = gamma0 - gamma_lam/lambda          (fuel-air cycle trend [HEY 5.5]),
       eta_comb = 0.99 (1 - exp(-(lambda/lam_comb)^3))     (oxygen-limited burn at low lambda),
       f_phase = max(f_min, 1 - k_phase q(|CA50 - CA50_opt|)),
       q(d) = d^2 for d <= w,  w (2 d - w) beyond   (w = ca50_quad_halfwidth_deg).

   Phasing: a direct-injection diesel gives its maximum brake torque (MBT) with
   CA50 about 6-9 CAD aTDC. The optimum lies after TDC because wall heat transfer (larger
   with the burn near TDC) and friction (rising with peak pressure) both delay it from TDC
   (Beccari, Beccari & Pipitone 2010, "An analytical approach for the evaluation of the
   optimal combustion phase in spark ignition engines", ASME J. Eng. Gas Turbines Power
   132(3) 032802; Pipitone 2008, "A comparison between combustion phase indicators for
   optimal spark timing", J. Eng. Gas Turbines Power 130(5) 052808; Heywood 1988 ch. 9-10).
   Here the heat-transfer part sits in f_phase, whose optimum CA50_opt (5 CAD aTDC) is that
   of the *gross* indicated work; the friction part is the Chen-Flynn p_max term below
   (FMEP falls as the phasing is retarded), which moves the brake optimum 1.5-3 CAD later,
   most at light load where the gross work is small. The result, from
   ``cosim.studies.plant_maps.soi_sweep`` (VGT 90 % open): MBT CA50 6.6-7.8 CAD aTDC over
   1200-2000 rpm and 25-70 mg. The linear continuation beyond w keeps a curvature at the
   optimum large enough for that (a pure parabola that fits dT/dSOI of late phasing, the
   paper ARX's -3.2 N*m/CAD, is so flat that the friction term pushed the MBT CA50 to
   10-11 CAD aTDC) while holding the slope of the late side.

5. Pressure trace (for p_cyl_max and the NO zone): single zone with constant
   gamma, closed form ``p V^g = p0 V0^g + (g-1) sum V^(g-1) dQ`` on a 1-CAD grid.
6. Thermal NO: extended Zeldovich initial rate [HEY eq. 11.8]::

       d[NO]/dt = 6e16 T^-1/2 exp(-69090/T) [O2]^1/2 [N2]   (mol/cm^3/s)

   in a near-stoichiometric burned zone of temperature
   ``T_b = T_b,ref + k_tu (T_u - T_u,ref)`` (T_u: unburned gas compressed
   isentropically by the pressure trace; k_tu < 1 for dissociation). Each
   parcel burned at crank angle theta_i forms NO until it freezes; the
   formation integral over its cooling is evaluated by Laplace's method,
   ``int exp(-E/T(t)) dt ~ exp(-E/T_b) T_b^2 / (E |dT/dt|)``, with
   ``|dT/dt|`` from the isentropic expansion of the cylinder plus mixing with
   the bulk gas at a rate ``c_mix (n/1500) lambda^a``. Parcels are summed with
   their mass and diluted by the whole exhaust (ppm falls with lambda); one
   multiplier ``k_nox`` is calibrated [FIT].
7. Friction: Chen & Flynn (1965) FMEP = A + B p_max + C S_p + D S_p^2.

   FMEP is about 2.2-2.4 bar at 1500 rpm, above the 1.2-1.6 bar of the literature, and it
   is not split further: the production data fix only the total loss
   IMEP_g - BMEP, and with this eta_ig that total is 2.2-2.4 bar at 1500 rpm, because the
   plant's gross indicated efficiency rises towards light load (45-48 % at 10-40 mg against
   39-40 % at 80-102 mg, through gamma(lambda)). With the total at 1.6 bar (FMEP 1.4 plus
   0.2 of pumping and auxiliaries) the data's BMEP would need eta_ig 41 % at 25 and 40 mg
   and 39 % at 80 mg, i.e. a flat eta_ig in load: a change of the lambda and light-load
   heat-loss terms of eta_ig and a refit, not a relabelling. The VGT cannot supply the
   difference either: with the fitted turbine the modelled PMEP (p_em - p_im) is 0 to
   -0.46 bar (p_im > p_em) along the production schedule, i.e. pumping work is gained, not
   lost.

Every exp, log and power is ``fmu_common.vec_math``'s (the native FMUs' own, bit for bit): numpy's and
libm's differ between CPUs and platforms in the last bit, and so did the plant. The crank-angle
passes run where they change something (the Wiebe terms from SOC until both are 1 in double; the NO
parcels until the last one that burns), as in the C twin (``native/engine_model.c``), which computes
the same operations in the same order; its results equal these bit for bit (``tests/test_native_twins.py``).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from fmu_common.vec_math import exp, exp_s, log, log_c, log_s, power, power_c, power_s, sincos_s

from .params import CombustionParams, GeometryParams, NoxParams

R_U = 8.3143  # J/(mol K), universal gas constant [HEY]
R_AIR = 287.0  # J/(kg K) [HEY]
CP_EXH = 1150.0  # J/(kg K), burned gas around 600-900 K [HEY table A.?; WE11 uses similar]
E_NO = 69090.0  # K, activation temperature of N + O2 / O + N2 [HEY eq. 11.8]
GRID_START_DEG = -45.0
GRID_STEP_DEG = 1.0
#: where -6.9 z^m is below -40, the Wiebe term 1 - exp(-6.9 z^m) is 1.0 exactly in double (exp(-40) is
#: below half an ulp of 1): from there on it is not evaluated
WIEBE_ARG_MAX = 40.0


class Grid:
    """Crank-angle grid and cylinder volumes of one cylinder (slider-crank [HEY eq. 2.6])."""

    def __init__(self, geo: GeometryParams, gamma: float) -> None:
        vd = geo.v_d_cyl_m3
        self.geo = geo
        self.v_d_cyl = vd
        self.v_c = vd / (geo.compression_ratio - 1.0)
        self.r_c = geo.compression_ratio
        self.theta = np.arange(
            GRID_START_DEG, geo.evo_deg_atdc + 0.5 * GRID_STEP_DEG, GRID_STEP_DEG
        )
        self.v = self.volume(self.theta)
        self.gamma = gamma
        self.v_g = power(self.v, gamma)
        self.v_g1 = power(self.v, gamma - 1.0)
        self.inv_v_g = 1.0 / self.v_g
        self.v0 = float(self.v[0])
        self.v_ivc = self.volume_scalar(geo.ivc_deg_atdc)
        self.theta0 = float(self.theta[0])
        self.theta_end = float(self.theta[-1])
        self.v0_g = float(self.v_g[0])  # V0^gamma

    def volume(self, theta_deg: np.ndarray) -> np.ndarray:
        """Cylinder volume [m^3] at crank angles theta [CAD aTDC]."""
        return np.array([self.volume_scalar(float(t)) for t in np.asarray(theta_deg, dtype=np.float64)])

    def volume_scalar(self, theta_deg: float) -> float:
        """Cylinder volume [m^3] at one crank angle."""
        s, c = sincos_s(math.radians(theta_deg))
        rr = self.geo.conrod_ratio
        return self.v_c + 0.5 * self.v_d_cyl * (rr + 1.0 - c - math.sqrt(rr * rr - s * s))


@lru_cache(maxsize=16)
def get_grid(geo: GeometryParams, gamma: float) -> Grid:
    """Cached grid for a geometry (parameter dataclasses are frozen, hence hashable)."""
    return Grid(geo, gamma)


def ignition_delay_deg(p_bar: float, t_K: float, s_p_m_s: float, cetane: float) -> float:
    """Hardenberg & Hase (1979) ignition delay in CAD [HEY eq. 10.37]."""
    e_a = 618840.0 / (cetane + 25.0)
    p = max(p_bar, 14.0)
    t = min(max(t_K, 500.0), 1500.0)
    return (0.36 + 0.22 * s_p_m_s) * exp_s(e_a * (1.0 / (R_U * t) - 1.0 / 17190.0) + power_s(21.2 / (p - 12.4), 0.63))


def eta_comb(lam: float, lam_comb: float) -> float:
    """Combustion efficiency vs lambda: 0.99 (1 - exp(-(lambda/l)^3)) (assumed form)."""
    x = lam / lam_comb
    return 0.99 * (1.0 - exp_s(-(x * x * x)))


def phasing_factor(cp: CombustionParams, ca50_deg: float) -> float:
    """Phasing factor of the gross indicated efficiency: quadratic in the CA50 distance from
    ``ca50_opt_deg`` within ``ca50_quad_halfwidth_deg``, continued linearly (same slope) beyond."""
    d = abs(ca50_deg - cp.ca50_opt_deg)
    w = cp.ca50_quad_halfwidth_deg
    q = d * d if d <= w else w * (2.0 * d - w)
    return max(cp.f_phase_min, 1.0 - cp.k_phase * q)


def fmep_bar(cp: CombustionParams, p_max_bar: float, s_p_m_s: float) -> float:
    """Chen & Flynn (1965) friction mean effective pressure [bar]."""
    return (
        cp.fmep_a_bar
        + cp.fmep_b * p_max_bar
        + cp.fmep_c_bar_s_m * s_p_m_s
        + cp.fmep_d_bar_s2_m2 * s_p_m_s * s_p_m_s
    )


def _wiebe_arg(z: np.ndarray, c: float, m1: float) -> np.ndarray:
    """-6.9 (z c)^m1 for z > 0 (the cube multiplied out; other powers as exp(m1 log))."""
    zc = z * c
    if m1 == 3.0:
        return -6.9 * (zc * zc * zc)
    return power(zc, m1) * -6.9


def _first(mask: np.ndarray) -> int:
    """The first index where mask holds, or its length."""
    k = int(np.argmax(mask)) if mask.size else 0
    return k if mask.size and mask[k] else mask.size


def combustion_cycle(
    grid: Grid,
    cp: CombustionParams,
    nx: NoxParams,
    fuel_mg: float,
    soi_deg: float,
    speed_rpm: float,
    p_ivc_Pa: float,
    t_ivc_K: float,
    m_air_kg: float,
    delay_factor: float = 1.0,
) -> tuple[float, float, float, float, float, float, float, float]:
    """One combustion cycle of one cylinder.

    Returns ``(imep_g_bar, ca50_deg, p_max_bar, lambda, nox_ppm, t_exh_rise_K,
    eta_ig, soc_deg)``; ``t_exh_rise_K`` is the sensible temperature rise of the
    charge from IVC to the exhaust (energy balance: fuel energy burned minus
    gross work minus wall heat, spread over air + fuel with cp of burned gas).
    ``delay_factor`` multiplies the ignition delay (the fuel's cetane number against the
    calibration fuel's: PlantVariation.ignition_delay_factor).
    """
    m_f = fuel_mg * 1e-6
    q_fuel = m_f * cp.q_hv_J_kg
    lam = m_air_kg / (m_f * cp.afr_st) if m_f > 1e-12 else 50.0
    lam = min(lam, 50.0)
    s_p = 2.0 * grid.geo.stroke_m * speed_rpm / 60.0
    deg_per_s = 6.0 * speed_rpm

    # --- ignition delay from polytropic compression to SOI [HH79] ---
    n_c = cp.n_poly
    v_soi = grid.volume_scalar(soi_deg)
    ln_ratio = log_s(grid.v_ivc / v_soi)  # ratio^n and ratio^(n-1) as exp(n ln ratio): power_s's bits
    p_soi_bar = p_ivc_Pa * exp_s(n_c * ln_ratio) * 1e-5
    t_soi = t_ivc_K * exp_s((n_c - 1.0) * ln_ratio)
    tau_deg = ignition_delay_deg(p_soi_bar, t_soi, s_p, cp.cetane) * delay_factor
    soc = soi_deg + tau_deg
    soc = min(max(soc, grid.theta0 + 1.0), grid.theta_end - 1.0)
    tau_ms = tau_deg / deg_per_s * 1e3

    # --- premixed fraction [WPM80] and Wiebe durations ---
    phi = 1.0 / lam
    beta = 1.0 - 0.926 * power_s(phi, 0.37) / power_s(max(tau_ms, 0.05), 0.26)
    beta = min(max(beta, cp.beta_min), cp.beta_max)
    inj_deg = fuel_mg / cp.inj_rate_mg_ms * deg_per_s * 1e-3
    dth_d = cp.dtheta_d0_deg + cp.k_d_inj * inj_deg
    dth_p = cp.dtheta_p_deg
    c_p, c_d, mp1, md1 = 1.0 / dth_p, 1.0 / dth_d, cp.m_p + 1.0, cp.m_d + 1.0
    cut_p, cut_d = power_c(WIEBE_ARG_MAX / 6.9, 1.0 / mp1), power_c(WIEBE_ARG_MAX / 6.9, 1.0 / md1)
    z_full = max(cut_p / c_p, cut_d / c_d)

    # xb is 0 before SOC (z > 0 from i_s on) and constant from i_full on, where both terms are 1
    th = grid.theta
    n_grid = th.size
    z_all = th - soc
    i_s = _first(z_all > 0.0)
    i_full = i_s + _first(z_all[i_s:] > z_full)
    z = z_all[i_s:i_full]
    n_p = int(np.count_nonzero(z * c_p <= cut_p))  # each term only up to its cut (z rises: a prefix)
    n_d = int(np.count_nonzero(z * c_d <= cut_d))
    e = exp(np.concatenate((_wiebe_arg(z[:n_p], c_p, mp1), _wiebe_arg(z[:n_d], c_d, md1))))
    a_p = np.zeros(z.size)
    a_d = np.zeros(z.size)
    a_p[:n_p] = e[:n_p]
    a_d[:n_d] = e[n_p:]
    xb = np.zeros(n_grid)
    xb[i_s:i_full] = beta * (1.0 - a_p) + (1.0 - beta) * (1.0 - a_d)
    if i_full < n_grid:
        xb[i_full:] = beta * 1.0 + (1.0 - beta) * 1.0
    xb_end = float(xb[-1])
    if xb_end >= 0.5:  # np.interp(0.5, xb, theta), written out (a numpy build may fuse its multiply-add)
        j = _first(xb[1:] > 0.5)
        if j == n_grid - 1 or xb[j] == 0.5:
            ca50 = float(th[j])
        else:
            slope = (float(th[j + 1]) - float(th[j])) / (float(xb[j + 1]) - float(xb[j]))
            ca50 = slope * (0.5 - float(xb[j])) + float(th[j])
    else:
        ca50 = grid.theta_end

    # --- efficiency ---
    gamma_l = cp.gamma0 - cp.gamma_lam / lam
    eta_otto = 1.0 - power_s(grid.r_c, 1.0 - gamma_l)
    e_c = eta_comb(lam, cp.lam_comb)
    f_phase = phasing_factor(cp, ca50)
    eta_ig = cp.kappa_ig * eta_otto * e_c * xb_end * f_phase
    w_ig = eta_ig * q_fuel
    imep_g_bar = w_ig / grid.v_d_cyl * 1e-5

    # --- pressure trace (single zone, closed form), summed term after term ---
    g = grid.gamma
    p0 = p_ivc_Pa * power_c(grid.v_ivc / grid.v0, n_c)
    q_eff = q_fuel * e_c * (1.0 - cp.f_ht_ptrace)
    base = p0 * grid.v0_g
    dxb = np.empty_like(xb)
    dxb[0] = xb[0]
    np.subtract(xb[1:], xb[:-1], out=dxb[1:])
    p = np.cumsum(grid.v_g1 * dxb)
    p *= (g - 1.0) * q_eff
    p += base
    p *= grid.inv_v_g
    p_max_bar = float(p.max()) * 1e-5

    # --- thermal NO (burned zone, Zeldovich + Laplace freeze-out), from SOC on; a parcel with dxb
    # exactly 0 (after i_full) adds exactly 0, so the sum stops there ---
    nox_ppm = 0.0
    if m_f > 1e-9:
        i0 = max(int(soc - grid.theta0) - 1, 0)
        i_last = min(i_full, n_grid - 1)
        i_lnp = min(i_last + 1, n_grid - 1)
        ps = p[i0 : i_last + 1]
        lnp = log(p[i0 : i_lnp + 1])  # ln p over the parcels and one beyond (the central differences)
        ln_k_ru = log_c(6e16 * math.sqrt(nx.x_o2_b) * (0.79 * (1.0 - nx.x_o2_b))) - 0.5 * log_c(R_U * 1e6)
        # (p / p_ivc)^((n-1)/n): T_u, isentropic from IVC
        t_u = t_ivc_K * exp(((n_c - 1.0) / n_c) * (lnp[: ps.size] - log_s(p_ivc_Pa)))
        t_b = nx.t_b_ref_K + nx.k_tu * (t_u - nx.t_u_ref_K)
        if nx.k_dp != 0.0:
            t_b = t_b + nx.k_dp * (ps - base * grid.inv_v_g[i0 : i_last + 1]) * 1e-5
        inv_t_b = 1.0 / np.minimum(np.maximum(t_b, 1200.0), 3300.0)
        # 6e16 exp(-E/T_b) sqrt(c/T_b) [O2]^1/2 [N2] T_b, c = p / (R_U 1e6 T_b): the square root and the
        # constants taken into the exponent (ln p is at hand)
        a_no = exp(-E_NO * inv_t_b + 0.5 * lnp[: ps.size] + ln_k_ru)
        t_bulk = ps * grid.v[i0 : i_last + 1] * (1.0 / ((m_air_kg + m_f) * R_AIR))
        # cooling by isentropic expansion, dT/dt = T (g-1)/g dlnp/dt (only where p falls): central
        # differences of ln p, one-sided at the ends of the range from i0
        dlnp = np.empty(ps.size)
        dlnp[0] = lnp[1] - lnp[0]
        if i_last < n_grid - 1:  # lnp reaches one point beyond the last parcel
            dlnp[1:] = (lnp[2:] - lnp[:-2]) * 0.5
        else:
            dlnp[1:-1] = (lnp[2:] - lnp[:-2]) * 0.5
            dlnp[-1] = lnp[-1] - lnp[-2]
        k_mix = nx.c_mix_1_s * (speed_rpm / 1500.0) * power_s(lam, nx.a_mix_lam)
        cool = np.maximum(-dlnp, 0.0) * ((g - 1.0) / g * deg_per_s / GRID_STEP_DEG)
        cool += k_mix * np.maximum(1.0 - t_bulk * inv_t_b, 100.0 * inv_t_b)
        # tau = T_b^2 / (E |dT/dt|), |dT/dt| = T_b cool; x = a / (E cool), capped at x_eq:
        # x / (1 + x / x_eq) = a / (E cool + a / x_eq)
        x_no = a_no / (E_NO * cool + a_no * (1.0 / nx.x_no_eq))
        x_sum = float(np.cumsum(dxb[i0 : i_last + 1] * x_no)[-1])
        dilution = (1.0 + cp.afr_st / nx.phi_b) / (lam * cp.afr_st + 1.0)
        nox_ppm = nx.k_nox * 1e6 * x_sum * dilution

    # --- exhaust energy balance ---
    burned = e_c * xb_end
    q_exh = q_fuel * (burned * (1.0 - cp.f_wall) - eta_ig + 0.5 * e_c * (1.0 - xb_end))
    q_exh = max(q_exh, 0.0)
    dt_exh = q_exh / (CP_EXH * (m_air_kg + m_f))
    return imep_g_bar, ca50, p_max_bar, lam, nox_ppm, dt_exh, eta_ig, soc
