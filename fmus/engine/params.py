"""Parameters of the engine plant, in frozen dataclasses with unit and source per field.

Every field carries ``metadata={"unit": ..., "source": ..., "lo": ..., "hi": ...}``;
``__post_init__`` checks each value against its ``lo``/``hi`` bounds, so an
invalid parameter set fails at construction, never in the middle of a run.

Sources named in the fields:

* [QSB] Cummins QSB4.5 160 data sheet: 4 cyl, bore 102 mm, stroke 138 mm,
  compression ratio 17.3, 119 kW, 624 N*m peak (via docs/plant-notes.md).
* [WE11] Wahlstrom & Eriksson (2011), Proc. IMechE D 225(7), Linkoping mean-value
  diesel model, published Scania 13 L values; "scaled" means similarity scaling to
  4.5 L (flows with V_d, wheel radius with sqrt(V_d ratio), inertia with radius^5).
* [HH79] Hardenberg & Hase (1979), SAE 790493, ignition delay (Heywood 1988, eq. 10.37).
* [WPM80] Watson, Pilley & Marzouk (1980), SAE 800029, premixed fraction and Wiebe.
* [HEY] Heywood, Internal Combustion Engine Fundamentals (1988): eq. 11.8 (NO rate),
  ch. 13 (Chen-Flynn friction form), thermodynamic property values.
* [CF65] Chen & Flynn (1965), SAE 650733, FMEP = A + B p_max + C S_p + D S_p^2.
* [CSV] cosim/data/engine_nox_production.csv (production ECU, ~1500 rpm).
* [FIT] fitted in cosim/studies/plant_calibration.py against [CSV] and the targets of
  docs/plant-notes.md (see that script's table for how close the fit comes).
* [PHASE] combustion phasing: the brake optimum (maximum brake torque, MBT) of a DI diesel
  lies at CA50 about 6-9 CAD aTDC (docs/plant-notes.md "~8"). It lies after TDC because
  wall heat transfer and friction both delay the optimum of the combustion phase from TDC
  (Beccari, Beccari & Pipitone 2010, "An analytical approach for the evaluation of the optimal
  combustion phase in spark ignition engines", ASME J. Eng. Gas Turbines Power 132(3) 032802;
  the same authors' survey of phase indicators, Pipitone 2008, "A comparison between combustion
  phase indicators for optimal spark timing", J. Eng. Gas Turbines Power 130(5) 052808, puts the
  MBT MFB50 near 8-10 CAD aTDC for SI engines); Heywood 1988, ch. 9-10 [HEY], gives the same
  picture (best torque with half the charge burned shortly after TDC, about 10 CAD for SI, and an
  optimum injection timing of DI diesels that places the burn centre a few CAD after TDC).
  No diesel-specific measured value was found in the searched literature; the 6-9 CAD band is
  this project's target, checked by tests/test_engine_combustion.py.
* [VAR-*] the ranges of :class:`PlantVariation`, with their sources in docs/plant-variation.md.
* [ASSUMED] a typical value for an engine of this class, not measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields


def _p(default: float, unit: str, source: str, lo: float = -math.inf, hi: float = math.inf, doc: str = ""):
    """A dataclass field with unit, source and validity bounds (and, where given, a one-line
    physical description ``doc``) in its metadata."""
    return field(default=default, metadata={"unit": unit, "source": source, "lo": lo, "hi": hi, "doc": doc})


def _validate(obj: object) -> None:
    """Check every float field of a parameter dataclass against its bounds."""
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if "lo" not in f.metadata:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"{type(obj).__name__}.{f.name} must be a number, got {v!r}")
        if not math.isfinite(v):
            raise ValueError(f"{type(obj).__name__}.{f.name} must be finite, got {v!r}")
        if not (f.metadata["lo"] <= v <= f.metadata["hi"]):
            raise ValueError(
                f"{type(obj).__name__}.{f.name} = {v} [{f.metadata['unit']}] outside "
                f"[{f.metadata['lo']}, {f.metadata['hi']}]"
            )


@dataclass(frozen=True)
class GeometryParams:
    """Engine geometry [QSB]."""

    n_cyl: int = field(default=4, metadata={"unit": "-", "source": "QSB"})
    bore_m: float = _p(0.102, "m", "QSB", 0.05, 0.3)
    stroke_m: float = _p(0.138, "m", "QSB", 0.05, 0.3)
    compression_ratio: float = _p(17.3, "-", "QSB", 8.0, 25.0)
    conrod_ratio: float = _p(3.2, "- (conrod length / crank radius)", "ASSUMED", 2.5, 5.0)
    ivc_deg_atdc: float = _p(-160.0, "CAD aTDC (intake valve closing)", "ASSUMED", -200.0, -120.0)
    evo_deg_atdc: float = _p(130.0, "CAD aTDC (exhaust valve opening)", "ASSUMED", 90.0, 170.0)

    def __post_init__(self) -> None:
        _validate(self)
        if self.n_cyl < 1 or self.n_cyl > 16:
            raise ValueError(f"GeometryParams.n_cyl = {self.n_cyl} must be 1..16")

    @property
    def v_d_cyl_m3(self) -> float:
        """Displacement of one cylinder [m^3]."""
        return math.pi / 4.0 * (self.bore_m * self.bore_m) * self.stroke_m

    @property
    def v_d_m3(self) -> float:
        """Total displacement [m^3] (4.51 L for the QSB4.5)."""
        return self.n_cyl * self.v_d_cyl_m3


@dataclass(frozen=True)
class AirPathParams:
    """Mean-value air path: manifolds, compressor, turbine, VGT, intercooler [WE11 scaled]."""

    v_im_m3: float = _p(0.0078, "m^3", "WE11 scaled (0.022 m^3 * 4.51/12.74)", 1e-4, 0.1)
    v_em_m3: float = _p(0.0071, "m^3", "WE11 scaled (0.020 m^3 * 4.51/12.74)", 1e-4, 0.1)
    r_c_m: float = _p(
        0.0238, "m (compressor wheel radius)", "WE11 scaled (0.04 m * sqrt(0.354))", 0.005, 0.1
    )
    r_t_m: float = _p(
        0.0238, "m (turbine wheel radius)", "WE11 scaled (0.04 m * sqrt(0.354))", 0.005, 0.1
    )
    j_t_kgm2: float = _p(
        1.5e-5,
        "kg*m^2",
        "WE11 scaled (2e-4 * 0.594^5 = 1.5e-5)",
        1e-7,
        1e-3,
    )
    # volumetric efficiency eta_vol = c1 sqrt(p_im[Pa]) + c2 sqrt(n[rpm]) + c3  [WE11 form]
    c_vol1: float = _p(1.2e-4, "1/sqrt(Pa)", "WE11 form, ASSUMED value", -1e-2, 1e-2)
    c_vol2: float = _p(1.0e-3, "1/sqrt(rpm)", "WE11 form, ASSUMED value", -1e-1, 1e-1)
    c_vol3: float = _p(0.80, "-", "WE11 form, ASSUMED value", 0.0, 1.2)
    # compressor: ellipse in head coefficient Psi and flow coefficient Phi [WE11 form, simplified]
    psi_max: float = _p(1.35, "- (head coefficient at zero flow)", "WE11 form, ASSUMED", 0.3, 3.0)
    phi_max: float = _p(
        0.16,
        "- (flow coefficient at zero head)",
        "ASSUMED (set by hand for the full-load flow)",
        0.01,
        1.0,
    )
    phi_opt: float = _p(0.11, "- (flow coefficient of peak efficiency)", "ASSUMED", 0.01, 1.0)
    eta_c_max: float = _p(0.736, "-", "WE11 (eta_c,max)", 0.3, 0.9)
    eta_c_curv: float = _p(8.0, "- (efficiency drop per Phi^2)", "ASSUMED", 0.0, 100.0)
    eta_c_min: float = _p(0.45, "-", "ASSUMED floor", 0.1, 0.9)
    a_leak_m2: float = _p(1.5e-3, "m^2 (inlet bypass when p_im < p_amb)", "ASSUMED", 0.0, 0.1)
    # intercooler
    eps_ic: float = _p(
        0.85, "- (intercooler effectiveness)", "ASSUMED (fixed efficiency, plant.md)", 0.0, 1.0
    )
    dt_ivc_K: float = _p(
        15.0, "K (charge heating from walls and residuals at IVC)", "ASSUMED", 0.0, 100.0
    )
    # turbine: Stodola ellipse law through the VGT effective area
    a_vgt_max_m2: float = _p(
        0.0006138,
        "m^2 (effective turbine area, VGT fully open)",
        "FIT (WE11 scaled gives 3.0e-4; the fit wants ~2x, a larger stand-in turbine)",
        1e-6,
        1e-2,
    )
    a_vgt_min_frac: float = _p(
        0.4, "- (effective area fraction with vanes closed)", "ASSUMED", 0.01, 1.0
    )
    eta_t_max: float = _p(
        0.8325,
        "- (turbine x mechanical efficiency peak)",
        "FIT (WE11 eta_tm,max 0.818; the fit puts it 2 % above)",
        0.2,
        0.9,
    )
    bsr_opt: float = _p(0.62, "- (blade speed ratio of peak efficiency)", "ASSUMED", 0.2, 1.2)
    eta_t_curv: float = _p(1.6, "- (efficiency drop per BSR^2)", "ASSUMED", 0.0, 20.0)
    eta_t_vgt_closed: float = _p(
        0.85, "- (efficiency factor with vanes closed)", "ASSUMED", 0.3, 1.0
    )
    p_relief_kPa: float = _p(
        400.0,
        "kPa (exhaust over-pressure relief opens above this)",
        "ASSUMED (protection; acts only with the VGT nearly closed at high load and speed)",
        150.0,
        1000.0,
    )
    k_relief_kg_s_Pa: float = _p(
        1.5e-6, "kg/(s*Pa) (relief flow per Pa above p_relief)", "ASSUMED", 0.0, 1e-3
    )
    k_fric_t: float = _p(2.0e-6, "W/(rad/s)^2 (turbo bearing friction)", "ASSUMED", 0.0, 1e-3)
    omega_min_rad_s: float = _p(500.0, "rad/s (floor of turbo speed)", "ASSUMED", 1.0, 1e4)
    omega_max_rad_s: float = _p(26000.0, "rad/s (overspeed clamp, 248 krpm)", "ASSUMED", 1e3, 1e5)
    # VGT actuator
    tau_vgt_s: float = _p(0.025, "s", "WE11 (VGT actuator time constant)", 1e-4, 5.0)
    delay_vgt_s: float = _p(0.040, "s", "WE11 (VGT actuator delay)", 0.0, 1.0)
    # integration
    h_max_s: float = _p(0.02, "s (largest air-path substep)", "numerics", 1e-4, 0.1)
    min_substeps: int = field(default=3, metadata={"unit": "-", "source": "numerics"})

    def __post_init__(self) -> None:
        _validate(self)
        if self.min_substeps < 1:
            raise ValueError("AirPathParams.min_substeps must be >= 1")


@dataclass(frozen=True)
class CombustionParams:
    """Per-cycle combustion: ignition delay, double Wiebe, efficiency, friction."""

    q_hv_J_kg: float = _p(42.9e6, "J/kg", "WE11 (q_HV)", 3e7, 5e7)
    afr_st: float = _p(14.57, "-", "WE11 (stoichiometric AFR)", 10.0, 20.0)
    cetane: float = _p(45.0, "-", "ASSUMED (No. 2 diesel)", 20.0, 80.0)
    n_poly: float = _p(1.36, "- (polytropic exponent of compression)", "HEY", 1.1, 1.45)
    inj_rate_mg_ms: float = _p(
        22.0,
        "mg/ms (injection rate per cylinder at ~1000 bar)",
        "ASSUMED (6 x 0.13 mm holes)",
        1.0,
        200.0,
    )
    dtheta_p_deg: float = _p(9.0, "CAD (premixed Wiebe duration)", "ASSUMED", 1.0, 40.0)
    m_p: float = _p(2.0, "- (premixed Wiebe shape)", "WPM80", 0.1, 6.0)
    dtheta_d0_deg: float = _p(25.0, "CAD (diffusion Wiebe base duration)", "ASSUMED", 5.0, 100.0)
    k_d_inj: float = _p(1.0, "- (diffusion duration per CAD of injection)", "ASSUMED", 0.0, 5.0)
    m_d: float = _p(0.9, "- (diffusion Wiebe shape)", "WPM80", 0.1, 6.0)
    beta_min: float = _p(0.02, "- (premixed fraction floor)", "ASSUMED", 0.0, 0.5)
    beta_max: float = _p(0.85, "- (premixed fraction ceiling)", "ASSUMED", 0.1, 1.0)
    # gross indicated efficiency eta_ig = eta_comb(lambda) x_b(EVO) kappa (1 - r_c^(1-gamma(lambda))) f_phase(CA50)
    kappa_ig: float = _p(0.8019, "- (real/ideal ratio: heat loss, finite burn)", "FIT", 0.3, 1.0)
    gamma0: float = _p(
        1.35, "- (gamma at lambda -> inf)", "HEY (fuel-air cycle), ASSUMED", 1.2, 1.4
    )
    gamma_lam: float = _p(
        0.06, "- (gamma drop coefficient, gamma = gamma0 - gamma_lam/lambda)", "ASSUMED", 0.0, 0.2
    )
    ca50_opt_deg: float = _p(
        5.0,
        "CAD aTDC (CA50 of best gross indicated efficiency; the brake MBT lies 1.5-3 CAD later)",
        "PHASE (set so the brake MBT CA50 is 6.6-7.8 CAD aTDC over 1200-2000 rpm, 25-70 mg)",
        -10.0,
        30.0,
    )
    k_phase: float = _p(
        0.0003854,
        "1/CAD^2 (efficiency loss per squared CAD from optimum)",
        "FIT (dT/dSOI)",
        0.0,
        0.01,
    )
    ca50_quad_halfwidth_deg: float = _p(
        13.0,
        "CAD (phasing loss quadratic within this distance of the optimum, linear beyond)",
        "PHASE (with k_phase: the curvature at the MBT and the dT/dSOI of late phasing)",
        0.5,
        100.0,
    )
    f_phase_min: float = _p(0.2, "- (floor of the phasing factor)", "ASSUMED", 0.0, 1.0)
    lam_comb: float = _p(
        0.85,
        "- (combustion efficiency scale, eta_comb = 0.99(1-exp(-(lambda/l)^3)))",
        "ASSUMED",
        0.3,
        2.0,
    )
    f_wall: float = _p(
        0.20, "- (fuel energy share to the walls)", "HEY (energy balance ch. 12), ASSUMED", 0.0, 0.5
    )
    f_ht_ptrace: float = _p(
        0.20, "- (heat-release share lost in the pressure-trace model)", "ASSUMED", 0.0, 0.6
    )
    gamma_ptrace: float = _p(1.33, "- (gamma of the single-zone pressure trace)", "HEY", 1.2, 1.4)
    # Chen-Flynn friction [CF65]
    fmep_a_bar: float = _p(0.7943, "bar", "CF65 form, FIT", 0.0, 5.0)
    fmep_b: float = _p(0.005, "- (bar per bar of p_cyl_max)", "CF65 form, HEY typical", 0.0, 0.05)
    fmep_c_bar_s_m: float = _p(0.09, "bar*s/m", "CF65 form, HEY typical", 0.0, 1.0)
    fmep_d_bar_s2_m2: float = _p(
        0.011, "bar*s^2/m^2", "CF65 form, FIT (torque at 1750-2500 rpm in CSV)", 0.0, 0.1
    )

    def __post_init__(self) -> None:
        _validate(self)


@dataclass(frozen=True)
class NoxParams:
    """Thermal NO: extended Zeldovich initial rate [HEY eq. 11.8] in a burned zone."""

    t_b_ref_K: float = _p(
        2500.0,
        "K (burned-zone temperature at T_u = t_u_ref)",
        "ASSUMED (stoichiometric flame with dissociation, HEY ch. 3; level absorbed by k_nox)",
        1500.0,
        3200.0,
    )
    t_u_ref_K: float = _p(900.0, "K", "reference unburned temperature", 500.0, 1500.0)
    k_tu: float = _p(
        0.3481, "- (dT_b/dT_u, < 1 by dissociation)", "HEY (adiabatic flame), FIT", 0.0, 1.5
    )
    k_dp: float = _p(
        0.0,
        "K/bar (burned-zone temperature rise per bar of combustion pressure rise)",
        "ASSUMED",
        -10.0,
        10.0,
    )
    x_o2_b: float = _p(
        0.02,
        "- (O2 mole fraction in the burned zone)",
        "ASSUMED (near-stoichiometric zone)",
        1e-4,
        0.21,
    )
    phi_b: float = _p(1.0, "- (burned-zone equivalence ratio)", "ASSUMED", 0.3, 1.5)
    c_mix_1_s: float = _p(
        100.0,
        "1/s (burned-gas mixing cooling rate at 1500 rpm, lambda 1)",
        "ASSUMED (NO freeze-out within ~1 ms)",
        1.0,
        1e5,
    )
    a_mix_lam: float = _p(0.0, "- (mixing rate exponent on lambda)", "ASSUMED", 0.0, 3.0)
    x_no_eq: float = _p(
        0.00301,
        "- (cap on the NO mole fraction a parcel reaches, x/(1+x/x_cap))",
        "FIT, at its lower bound 0.003 (equilibrium NO is of order 0.3-1 %, HEY ch. 11)",
        1e-4,
        0.05,
    )
    k_nox: float = _p(0.9211, "- (calibration multiplier)", "FIT", 1e-6, 1e6)
    tau_sensor_s: float = _p(
        0.45, "s (NOx sensor first-order lag)", "plant.md (0.3-0.6 s)", 0.01, 5.0
    )
    delay_sensor_cycles: int = field(
        default=1, metadata={"unit": "steps", "source": "plant.md (1-2 cycles)"}
    )

    def __post_init__(self) -> None:
        _validate(self)
        if not 0 <= self.delay_sensor_cycles <= 10:
            raise ValueError("NoxParams.delay_sensor_cycles must be 0..10")


@dataclass(frozen=True)
class InitialConditions:
    """Initial air-path state and the inputs assumed before the first step."""

    p_man_kPa: float = _p(
        120.0, "kPa", "ASSUMED (near the 30 mg, 1500 rpm steady state)", 20.0, 500.0
    )
    p_exh_kPa: float = _p(125.0, "kPa", "ASSUMED", 20.0, 800.0)
    turbo_speed_krpm: float = _p(80.0, "krpm", "ASSUMED", 1.0, 250.0)
    vgt_pos_pct_open: float = _p(85.0, "%", "signals.py start", 0.0, 100.0)
    nox_sensor_ppm: float = _p(0.0, "ppm", "ASSUMED", 0.0, 5000.0)
    fuel_mg: float = _p(30.0, "mg/cyl/cycle", "signals.py start", 0.0, 120.0)
    soi_deg_atdc: float = _p(2.0, "CAD aTDC", "signals.py start", -30.0, 20.0)
    speed_rpm: float = _p(1500.0, "rpm", "signals.py start", 500.0, 3000.0)

    def __post_init__(self) -> None:
        _validate(self)


@dataclass(frozen=True)
class NoiseParams:
    """Cycle-to-cycle variation and sensor noise (default off) [plant.md]."""

    enabled: bool = field(default=False, metadata={"unit": "-", "source": "switch"})
    imep_rel_sigma: float = _p(0.012, "- (relative IMEP sigma)", "plant.md (1-1.5 %)", 0.0, 0.5)
    torque_sigma_Nm: float = _p(1.0, "N*m", "plant.md", 0.0, 100.0)
    p_man_sigma_kPa: float = _p(0.3, "kPa", "plant.md", 0.0, 50.0)
    nox_sigma_min_ppm: float = _p(5.0, "ppm", "plant.md (max(5 ppm, 3 %))", 0.0, 500.0)
    nox_sigma_rel: float = _p(0.03, "-", "plant.md (max(5 ppm, 3 %))", 0.0, 1.0)

    def __post_init__(self) -> None:
        _validate(self)
        if not isinstance(self.enabled, bool):
            raise ValueError("NoiseParams.enabled must be a bool")


@dataclass(frozen=True)
class PlantVariation:
    """How one engine differs from the nominal one: production spread, ageing, fuel and sensors
    (docs/plant-variation.md gives each range's source). Every default is the nominal engine, on
    which each factor is an exact 1 and each offset an exact 0, so the nominal outputs are the
    same bits with or without this class. The ranges are what the plant accepts; the population's
    distributions (cosim population) lie inside them."""

    injector_delivery_factor: float = _p(
        1.0, "-", "VAR-INJ", 0.85, 1.15,
        "injector delivery: the fuel burnt is the commanded fuel_mg times this factor",
    )
    soi_offset_deg: float = _p(
        0.0, "CAD", "VAR-SOI", -3.0, 3.0,
        "injection timing error: the actual start of injection is the commanded soi_deg_atdc plus this offset",
    )
    turbo_efficiency_factor: float = _p(
        1.0, "-", "VAR-TC", 0.80, 1.05,
        "turbocharger condition (wear, fouling): multiplies the compressor and the turbine efficiency",
    )
    friction_factor: float = _p(1.0, "-", "VAR-FR", 0.80, 1.30, "engine friction: multiplies the FMEP")
    ignition_delay_factor: float = _p(
        1.0, "-", "VAR-ID", 0.70, 1.50,
        "fuel ignition quality (cetane number): multiplies the Hardenberg-Hase ignition delay",
    )
    torque_sensor_gain: float = _p(
        1.0, "-", "VAR-SENS", 0.90, 1.10, "torque reading: torque_Nm = torque_true_Nm x gain + offset"
    )
    torque_sensor_offset_Nm: float = _p(0.0, "N*m", "VAR-SENS", -30.0, 30.0, "torque reading: offset")
    p_man_sensor_gain: float = _p(
        1.0, "-", "VAR-SENS", 0.95, 1.05, "MAP sensor: p_man_kPa = p_man_true_kPa x gain + offset"
    )
    p_man_sensor_offset_kPa: float = _p(0.0, "kPa", "VAR-SENS", -5.0, 5.0, "MAP sensor: offset")
    nox_sensor_gain: float = _p(
        1.0, "-", "VAR-SENS", 0.80, 1.20, "NOx sensor: nox_ppm = nox_true_ppm x gain + offset (not below 0)"
    )
    nox_sensor_offset_ppm: float = _p(0.0, "ppm", "VAR-SENS", -25.0, 25.0, "NOx sensor: offset")

    def __post_init__(self) -> None:
        _validate(self)


@dataclass(frozen=True)
class EngineParams:
    """All plant parameters: geometry, air path, combustion, NOx, ambient, initial state, and how this
    engine differs from the nominal one (``variation``)."""

    geometry: GeometryParams = field(default_factory=GeometryParams)
    air: AirPathParams = field(default_factory=AirPathParams)
    combustion: CombustionParams = field(default_factory=CombustionParams)
    nox: NoxParams = field(default_factory=NoxParams)
    init: InitialConditions = field(default_factory=InitialConditions)
    variation: PlantVariation = field(default_factory=PlantVariation)
    p_amb_kPa: float = _p(101.3, "kPa", "ISO standard ambient", 50.0, 120.0)
    T_amb_K: float = _p(298.0, "K", "ISO standard ambient", 230.0, 330.0)

    def __post_init__(self) -> None:
        _validate(self)
        for name, cls in (
            ("geometry", GeometryParams),
            ("air", AirPathParams),
            ("combustion", CombustionParams),
            ("nox", NoxParams),
            ("init", InitialConditions),
            ("variation", PlantVariation),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"EngineParams.{name} must be a {cls.__name__}")
