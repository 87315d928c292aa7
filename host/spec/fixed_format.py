"""Number formats of the fixed-point filter, computed from the kit profile.

One place computes every constant that the fixed-point model (host/spec/fixed.py) and the
generated C (codegen) use, so both take the same numbers. Formats:

- rate, bias, eps0: int32 in raw gyro LSB with F = 12 fraction bits ("Q units"): one Q
  unit is 1/(131 * 4096) deg/s ~ 1.9e-6 deg/s at +-250 deg/s, and |g * 2^F| <= 2^27
  leaves room for eps0 and I in int32 for any int16 reading.
- yaw: a 48-bit binary angle, 2^48 per turn, kept as uint32 yaw_bam (2^32 per turn, the
  output; wrap-around at +-180 deg is free) plus a uint16 fraction. Each step adds
  rate_q * yaw_k exactly; yaw_k = 2^48 T / (360 S 2^F), rounded, must lie in [2^12, 2^16)
  so that its rounding error stays below 1.2e-4 relative and the product splits into two
  16 x 16 -> 32-bit multiplies on the AVR. yaw_k grows with the full-scale range and
  falls with the rate: +-250 and +-500 deg/s work at 50 Hz, +-1000 needs >= 89 Hz,
  +-2000 >= 178 Hz (a clear error says so).
- attenuator: a Q15 table (32768 = 1.0) of the exact gain at |rate_q| = i * 2^lut_shift,
  at most 65 entries, linearly interpolated between them (the gain falls steeply at the
  tuned c2, so a step table would be off by several percent). It spans [0, cutoff): cutoff is Theta,
  or lower where the gain has fallen so far that A * i_c rounds to a zero step (the
  integer update is 0 above it either way), which spends the entries where A changes.
- i_c: Q units, at least 16 (quantisation <= 3 %) and below 2^16 (A * i_c fits uint32).
- calibration and stop means: power-of-two sample counts, so the mean is a shift.
- temperature slope (5b): int16, Q units per temperature LSB with 6 fraction bits,
  |slope| < 2^14; the temperature change it multiplies is limited to int16, so the
  product fits int32; one int32 division per stop that reset I (C truncation).
- ZARU (method "zaru", host/spec/zaru_fixed.py): ZaruFormat below, docs/fixed_point.md
  "ZARU": block sums of g - int(eps0) in int32/uint32, the bias b and its drift beta (the
  bias change over D = 2^reg_log2 regressor units) in Q units, the covariance in P units
  of about 2^-28 (deg/s)^2 (a power of two of Q^2 per full-scale range), one restoring
  division (1/S, 16 quotient bits) per fused block.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from yawkit.host.spec.errors import ProfileError
from yawkit.host.spec.mpu6050 import TEMP_LSB_PER_C

if TYPE_CHECKING:          # types only: profile imports this module to check formats on load
    from yawkit.host.spec.profile import Profile

ATTEN_ONE_Q15 = 1 << 15
ATTEN_LUT_MAX = 64
YAW_K_MIN, YAW_K_MAX = 1 << 12, (1 << 16) - 1
I_C_Q_MIN, I_C_Q_MAX = 16, (1 << 16) - 1
YAW_FRAC_BITS = 16
RATE_FRAC_BITS = 12
TEMP_SLOPE_FRAC_BITS = 6          # the bias-temperature slope: Q units per temp LSB x 64
TEMP_SLOPE_Q6_MAX = 1 << 14       # slope x (temp change clamped to int16) fits int32
TEMP_DIFF_MAX = 32767             # temperature change clamp [LSB] (+-96 degC: never real)
BIAS_STEP_MAX_Q = 1 << 24         # I change between anchors clamp [Q] (31 deg/s)
BAM_BITS = 32

# ZARU (docs/fixed_point.md, "ZARU"): the clamps that bound every quantity.
ZARU_E_MAX = 8191                 # |g - int(eps0)| of a rest sample [LSB]: 64 e^2 < 2^32
ZARU_P_MAX = (1 << 30) - 1        # covariance and R clamp [P units]: S = P00 + R < 2^31
ZARU_P_UNIT_LOG2_DPS2 = -28       # a P unit is 2^PS Q^2, PS chosen nearest 2^-28 (deg/s)^2
ZARU_B_MAX = 1 << 28              # |b| clamp [Q units] (the largest rate sample's bias)
ZARU_BETA_MAX = 1 << 25           # |beta| clamp [Q units], lowered so that |beta d / D| < 2^29
ZARU_DRIFT_MAX = 1 << 29          # |beta d / D| bound [Q units]
ZARU_K1_FRAC_BITS = 20            # K1 = P01 / S with 20 fraction bits: |K1| < 2^11
ZARU_GAIN_MAX = (1 << 31) - 1     # |K1| clamp [2^-20]
ZARU_PROD_MAX = 1 << 30           # |K1 x|: the sums it enters then fit int32
ZARU_U_FRAC_BITS = 15             # low-passed temperature [LSB / 2^15]: int32 for any int16
ZARU_GATE_FRAC_BITS = 2           # gate_sigma^2 x 4: exact for sigma in quarter steps
ZARU_Q_COUNT_MAX = 255            # process noise applied at least every this many samples
ZARU_Q_BITS = 24                  # process noise per sample x 2^frac < 2^24: x 255 < 2^32
ZARU_TIME_SPAN_LOG2 = 7           # time regressor: u - u_ref saturates at 2^7 D samples
ZARU_TIME_REG_MIN = 10            # time regressor: D >= 2^10 samples


class FixedFormatError(ProfileError):
    """A profile value the fixed-point formats cannot represent."""


@dataclass(frozen=True)
class ZaruFormat:
    """The constants of the ZARU fixed-point core (host/spec/zaru_fixed.py), from the profile.

    Units: Q = LSB / 2^12; a P unit = 2^p_shift Q^2 (about 2^-28 (deg/s)^2 at every full
    scale) for all of P; the regressor u is the low-passed temperature [LSB / 2^15] or time
    [samples]; D = 2^reg_log2 temperature LSB or samples = 2^d_shift units of u, chosen so
    that k's prior times D is 0.5 ... 1 deg/s; beta = k D [Q units]; the drift term is
    beta d / 2^d_shift with d = u - u_ref."""
    use_temp: bool              # the regressor: low-passed temperature, else time
    block_log2: int             # rest and straight blocks of 2^block_log2 samples
    lookahead: int              # [samples] a finished rest block is held
    settle: int                 # [samples] without a tick before a block may start
    settle_spin: int            # ... after a spin
    halt: int                   # [samples] without a tick before the integrator halts
    quiet_max: int              # the tick-less sample count saturates here (decides nothing above)
    max_rejects: int            # gate rejections in a row before the gate opens
    temp_lag_log2: int          # temperature EMA weight 2^-temp_lag_log2
    noise_alpha_log2: int       # noise EMA weight 2^-noise_alpha_log2 [per block]
    p_shift: int                # PS: one P unit = 2^PS Q^2
    reg_log2: int               # D = 2^reg_log2 temperature LSB or samples
    d_shift: int                # D in u's units is 2^d_shift: the drift term beta d / 2^d_shift
    d_max: int                  # |d| clamp (time: samples since u_ref; temperature: none needed)
    beta_max: int               # |beta| clamp [Q units]: |beta d_max| / 2^d_shift <= 2^29
    p00_init: int               # [P units]
    p11_init: int               # [P units]
    q00: int                    # bias random walk per sample [P units x 2^q00_frac]
    q00_frac: int
    q11: int                    # beta random walk per sample [P units x 2^q11_frac]
    q11_frac: int
    noise_frac_bits: int        # NF: the noise EMA holds sum (e - mean)^2 [LSB^2 x 2^NF]
    noise_init: int             # [LSB^2 x 2^NF], per block: (n - 1) sigma0^2
    noise_v_max: int            # clamp of a block's sum of squared deviations [LSB^2]
    r_mul: int                  # R = noise x r_mul >> (15 + block_log2)  [P units]
    straight_r: int             # R of a straight block [P units]; 0: off
    gate2: int                  # gate_sigma^2 x 2^ZARU_GATE_FRAC_BITS
    sens_lsb_per_dps: float
    period_s: float

    @property
    def block_samples(self) -> int:
        return 1 << self.block_log2

    @property
    def q_per_dps(self) -> float:
        return self.sens_lsb_per_dps * (1 << RATE_FRAC_BITS)

    @property
    def p_unit_dps2(self) -> float:
        """One P unit in (deg/s)^2."""
        return (1 << self.p_shift) / self.q_per_dps ** 2

    @property
    def gate_shift(self) -> int:
        """The gate compares |y|^2 with gate2 x S x 2^gate_shift."""
        return self.p_shift - ZARU_GATE_FRAC_BITS


def _frac_for(value: float, bits: int = ZARU_Q_BITS) -> tuple[int, int]:
    """(round(value x 2^frac), frac) with frac <= 16 as large as keeps it below 2^bits."""
    for frac in range(16, -1, -1):
        scaled = int(round(value * (1 << frac)))
        if scaled < (1 << bits):
            return scaled, frac
    return int(round(value)), 0


def zaru_format(profile: Profile, has_temp: bool = True) -> ZaruFormat:
    """The ZARU formats for a profile; FixedFormatError names a key it cannot represent.

    has_temp: the input carries the die temperature (the kit always does); with
    zaru_regressor = "auto" the regressor is then the temperature, else time."""
    f = profile.filter
    sens = profile.sensitivity_lsb_per_dps
    q_per_dps = sens * (1 << RATE_FRAC_BITS)
    period = profile.tick_period_s
    use_temp = f.zaru_regressor == "temp" or (f.zaru_regressor == "auto" and has_temp)
    p_shift = int(round(2 * math.log2(q_per_dps) + ZARU_P_UNIT_LOG2_DPS2))
    p_unit = (1 << p_shift) / q_per_dps ** 2                 # (deg/s)^2
    m = f.zaru_block_samples.bit_length() - 1
    # The regressor unit [LSB or samples] and its prior [deg/s per unit]; D chosen so that
    # the prior of beta = k D is 0.5 ... 1 deg/s (P11 well inside the P range).
    if use_temp:
        sd0 = f.zaru_slope_sd_dps_per_c / TEMP_LSB_PER_C
        reg_min, reg_max, default_reg = 0, 16, 12
    else:
        sd0 = f.zaru_drift_sd_dps_per_min / 60.0 * period
        reg_min, reg_max, default_reg = ZARU_TIME_REG_MIN, 24, 16
    reg_log2 = max(reg_min, int(math.floor(math.log2(1.0 / sd0)))) if sd0 > 0 else default_reg
    reg_log2 = min(reg_log2, reg_max)
    if use_temp:
        # u - u_ref of two int16 temperatures x 2^15 always fits int32: no clamp
        d_shift, d_max = reg_log2 + ZARU_U_FRAC_BITS, (1 << 31) - 1
    else:
        d_shift, d_max = reg_log2, 1 << (reg_log2 + ZARU_TIME_SPAN_LOG2)
    beta_max = min(ZARU_BETA_MAX, (ZARU_DRIFT_MAX << d_shift) // (d_max + 1))
    beta_sd = sd0 * (1 << reg_log2)                           # deg/s
    p11_prior = beta_sd ** 2 / p_unit
    q00_units = f.zaru_bias_walk_dps_rts ** 2 * period / p_unit
    q11_units = (f.zaru_slope_walk_per_rt_h * beta_sd) ** 2 * period / 3600.0 / p_unit
    q00, q00_frac = _frac_for(q00_units)
    q11, q11_frac = _frac_for(q11_units)
    q_max = (1 << ZARU_Q_BITS) - 1                          # P units per sample
    if q00 >= 1 << ZARU_Q_BITS:
        _fail(profile, "filter", "zaru_bias_walk_dps_rts", f.zaru_bias_walk_dps_rts, 0,
              math.sqrt(q_max * p_unit / period), "deg/s/sqrt(s)",
              "the process noise per sample exceeds 2^24 covariance units")
    if q11 >= 1 << ZARU_Q_BITS:
        _fail(profile, "filter", "zaru_slope_walk_per_rt_h", f.zaru_slope_walk_per_rt_h, 0,
              math.sqrt(q_max * p_unit * 3600.0 / period) / beta_sd, "prior sd per sqrt(h)",
              "the process noise per sample exceeds 2^24 covariance units")
    noise_frac = 24 - p_shift - m
    noise_v_max = (1 << (31 - noise_frac)) - 1
    sigma0_lsb = f.zaru_rest_noise_init_dps * sens
    noise_init = min(noise_v_max, int(round(sigma0_lsb ** 2 * ((1 << m) - 1)))) << noise_frac
    straight_r = 0
    if f.zaru_straight_sd_dps > 0:
        straight_r = max(1, int(round(f.zaru_straight_sd_dps ** 2 / p_unit)))
        if straight_r > ZARU_P_MAX:
            _fail(profile, "filter", "zaru_straight_sd_dps", f.zaru_straight_sd_dps, 0,
                  math.sqrt(ZARU_P_MAX * p_unit), "deg/s",
                  "its variance exceeds the covariance range")
    quiet_max = max(f.zaru_settle_samples, f.zaru_settle_spin_samples, f.zaru_halt_samples)
    return ZaruFormat(
        use_temp=use_temp, block_log2=m, lookahead=f.zaru_lookahead_samples,
        settle=f.zaru_settle_samples, settle_spin=f.zaru_settle_spin_samples,
        halt=f.zaru_halt_samples, quiet_max=quiet_max,
        max_rejects=f.zaru_gate_max_rejects, temp_lag_log2=f.zaru_temp_lag_log2,
        noise_alpha_log2=f.zaru_noise_alpha_log2, p_shift=p_shift, reg_log2=reg_log2,
        d_shift=d_shift, d_max=d_max, beta_max=beta_max,
        p00_init=max(1, min(ZARU_P_MAX, int(round(f.zaru_bias_init_sd_dps ** 2 / p_unit)))),
        p11_init=min(ZARU_P_MAX, int(round(p11_prior))),
        q00=q00, q00_frac=q00_frac, q11=q11, q11_frac=q11_frac,
        noise_frac_bits=noise_frac, noise_init=noise_init, noise_v_max=noise_v_max,
        r_mul=min(0xFFFF, int(round((1 << (15 + m)) / ((1 << m) - 1)))),
        straight_r=straight_r,
        gate2=int(round(f.zaru_gate_sigma ** 2 * (1 << ZARU_GATE_FRAC_BITS))),
        sens_lsb_per_dps=sens, period_s=period)


@dataclass(frozen=True)
class FixedParams:
    method: str
    rate_frac_bits: int         # F
    calib_samples: int
    eps0_shift: int             # eps0_q = calib_sum * 2^eps0_shift (right shift if < 0)
    theta_q: int                # HDR threshold [Q units]
    i_c_q: int                  # I-controller increment [Q units per sample]
    atten_lut_shift: int
    atten_lut_q15: tuple[int, ...]
    atten_cutoff_q: int         # the table spans [0, atten_cutoff_q) [Q units]
    atten_frac_bits: int        # interpolation fraction: bits of |rate| below the index,
    atten_frac_shift: int       # ... taken after dropping this many (product fits int32)
    yaw_k: int                  # 48-bit angle per Q unit per sample
    n_stop: int                 # [ticks]
    n_straight: int             # [ticks]
    straight_mismatch_q16: int  # extra straight tolerance per tick driven, Q16
    window_block_samples: int
    window_blocks: int
    max_ticks: int
    reset_samples: int
    stop_max_samples: int
    sens_lsb_per_dps: float
    gyro_sign: int = 1
    left_sign: int = 1
    right_sign: int = 1
    temp_comp: bool = False       # 5b: temperature-driven bias (augmented only)
    temp_min_lsb: int = 68        # least temperature change between anchors [LSB]
    temp_slope_max_q6: int = 0    # |slope| limit [Q units per temp LSB, x 64]
    zaru: ZaruFormat | None = None  # method "zaru": its own formats

    @property
    def uses_thermal(self) -> bool:
        return self.temp_comp and self.uses_encoders

    @property
    def q_per_dps(self) -> float:
        return self.sens_lsb_per_dps * (1 << self.rate_frac_bits)

    @property
    def deg_per_bam(self) -> float:
        return 360.0 / (1 << BAM_BITS)

    @property
    def uses_hdr(self) -> bool:
        return self.method in ("hdr", "ehdr", "augmented")

    @property
    def uses_attenuator(self) -> bool:
        return self.method in ("ehdr", "augmented")

    @property
    def uses_encoders(self) -> bool:
        return self.method == "augmented"


def _fail(profile: Profile, section: str, key: str, value: object, lo: float, hi: float,
          unit: str, why: str) -> None:
    raise FixedFormatError(f"{profile.source}: [{section}] {key} = {value!r} cannot be "
                           f"represented in fixed point ({why}); representable: "
                           f"[{lo:.6g}, {hi:.6g}] {unit}")


OWN_CORE_METHODS = ("zaru", "gyro-odometry")   # methods with a core of their own


def fixed_params(profile: Profile, method: str | None = None,
                 has_temp: bool = True, check_own_core: bool = True) -> FixedParams:
    """All fixed-point constants for a profile; FixedFormatError if one does not fit.
    has_temp: for zaru, whether the input carries the temperature (zaru_format).
    check_own_core: for gyro-odometry, check its own formats too (odo_format, which asks
    for the shared constants without it)."""
    method = method or profile.filter.method
    zaru = zaru_format(profile, has_temp) if method == "zaru" else None
    # ZARU and gyro-odometry have no I-controller and no temperature slope of their own
    own_core = method in OWN_CORE_METHODS
    if method == "gyro-odometry" and check_own_core:
        odo_format(profile, has_temp)           # its constants must fit too
    f = profile.filter
    sens = profile.sensitivity_lsb_per_dps
    frac_bits = RATE_FRAC_BITS
    q_per_dps = sens * (1 << frac_bits)

    turn48 = 1 << (BAM_BITS + YAW_FRAC_BITS)
    # yaw_k = k_per_hz x the true tick: [gyro] scale_correction (in q_per_dps) and [kit]
    # clock_ppm (in tick_period_s) both live in this constant and cost no cycle
    k_per_hz = turn48 / (360.0 * q_per_dps)       # yaw_k = k_per_hz / sample_hz at 0 ppm
    yaw_k = int(round(k_per_hz * profile.tick_period_s))
    if not YAW_K_MIN <= yaw_k <= YAW_K_MAX:
        _fail(profile, "kit", "sample_hz", profile.kit.sample_hz,
              math.ceil(k_per_hz / (YAW_K_MAX + 0.5)), math.floor(k_per_hz / (YAW_K_MIN - 0.5)),
              "Hz", f"with [gyro] full_scale_dps = {profile.gyro.full_scale_dps}"
              + (f" and scale_correction = {profile.gyro.scale_correction}"
                 if profile.gyro.scale_correction != 1.0 else "")
              + (f" and clock_ppm = {profile.kit.clock_ppm}" if profile.kit.clock_ppm else "")
              + f" the yaw step constant is {yaw_k}, outside [{YAW_K_MIN}, {YAW_K_MAX}]")

    i_c_q = int(round(f.i_c_dps * q_per_dps))
    if not own_core and not I_C_Q_MIN <= i_c_q <= I_C_Q_MAX:
        _fail(profile, "filter", "i_c_dps", f.i_c_dps, I_C_Q_MIN / q_per_dps,
              I_C_Q_MAX / q_per_dps, "deg/s per sample", f"{i_c_q} Q units")

    theta_q = int(round(f.theta_dps * q_per_dps))
    cutoff_q = theta_q
    a_zero = 0.5 / max(1, i_c_q)  # a gain below this gives a step of 0 after rounding
    if f.c2 > 0 and a_zero < 1.0:
        rate_dps = math.log(((1.0 + f.c1) / a_zero - 1.0) / f.c1) / f.c2
        cutoff_q = max(1, min(theta_q, int(math.ceil(rate_dps * q_per_dps))))
    lut_shift = 0
    while ((cutoff_q - 1) >> lut_shift) + 1 > ATTEN_LUT_MAX:
        lut_shift += 1
    n_lut = ((cutoff_q - 1) >> lut_shift) + 2    # bin edges, the last one past cutoff
    lut = []
    for i in range(n_lut):
        edge_dps = i * (1 << lut_shift) / q_per_dps
        gain = (1.0 + f.c1) / (1.0 + f.c1 * math.exp(f.c2 * edge_dps))
        lut.append(min(ATTEN_ONE_Q15, int(round(gain * ATTEN_ONE_Q15))))

    slope_max_q6 = int(round(f.temp_slope_max_dps_per_c / TEMP_LSB_PER_C * q_per_dps
                             * (1 << TEMP_SLOPE_FRAC_BITS)))
    if not own_core and slope_max_q6 > TEMP_SLOPE_Q6_MAX:
        _fail(profile, "filter", "temp_slope_max_dps_per_c", f.temp_slope_max_dps_per_c, 0,
              TEMP_SLOPE_Q6_MAX / (1 << TEMP_SLOPE_FRAC_BITS) / q_per_dps * TEMP_LSB_PER_C,
              "deg/s per degC", f"{slope_max_q6} exceeds the int16 slope's 2^14")
    calib_log2 = f.calib_samples.bit_length() - 1
    return FixedParams(
        method=method, rate_frac_bits=frac_bits, calib_samples=f.calib_samples,
        eps0_shift=frac_bits - calib_log2, theta_q=theta_q, i_c_q=i_c_q,
        atten_lut_shift=lut_shift, atten_lut_q15=tuple(lut), atten_cutoff_q=cutoff_q,
        atten_frac_bits=min(lut_shift, 15), atten_frac_shift=lut_shift - min(lut_shift, 15),
        yaw_k=yaw_k,
        n_stop=f.n_stop_ticks, n_straight=profile.n_straight_ticks,
        straight_mismatch_q16=profile.straight_mismatch_q16,
        window_block_samples=f.window_samples // f.window_blocks,
        window_blocks=f.window_blocks, max_ticks=profile.encoders.max_ticks_per_sample,
        reset_samples=f.reset_samples, stop_max_samples=f.stop_mean_max_samples,
        sens_lsb_per_dps=sens, gyro_sign=profile.gyro.sign,
        left_sign=profile.encoders.left_sign, right_sign=profile.encoders.right_sign,
        temp_comp=f.temp_comp,
        temp_min_lsb=max(1, int(round(f.temp_min_delta_c * TEMP_LSB_PER_C))),
        temp_slope_max_q6=slope_max_q6, zaru=zaru)


# gyro-odometry (host/spec/gyro_odometry_fixed.py, docs/fixed_point.md "gyro-odometry"):
# per-sample integers as ZARU's, the block's Kalman filter in xfloat (host/spec/xfloat.py)
# in the float reference's own units (deg, deg/s, ...).
ODO_B_MAX = 1 << 28               # |b_used| clamp [Q units] (as ZARU_B_MAX)
ODO_C48_MAX = 1 << 62             # |c_out| clamp [2^48 per turn]
ODO_SD_MAX = (1 << 32) - 1        # yaw_sd clamp [deg / 2^16] (65536 deg)
ODO_SD_FRAC_BITS = 16
ODO_U_FRAC_BITS = ZARU_U_FRAC_BITS    # the low-passed temperature [LSB / 2^15]
# A block's end, one stage a tick from the block's last sample on (the fixed model runs
# these tasks, host/spec/gyro_odometry_fixed.py, whose docstring says what each does; the C
# template places the same calls): per stage the tasks of a block with ticks (ODO_MOVED)
# and of one without (ODO_REST); "task:X" works on row X of P (a state's letter). Both
# lists have ODO_STAGES stages: the update's flags (FUSED, REJECTED) and the guard change
# at ODO_FLAG_STAGE, the bias in use and the heading correction at ODO_SOFT_STAGE (what
# they depend on first: x_b, P_bb, x_c, P_cc and, for the heading's threshold, P_cm and
# P_mm; the rest of P's update after). A block of fewer samples than
# stages runs the stages left over at the next block's end.
ODO_MOVED = (
    ("decide", "terms", "v", "xd"),
    ("xc", "drow:D", "drow:B", "drow:K", "drow:SA"),
    ("drow:SS", "drow:M", "drow:C", "drow:D", "crow:C", "crow:D", "crow:M", "qd"),
    ("crow:B", "crow:K", "crow:C", "qw", "gate", "rank1:M"),
    ("rank1c:B", "rank1c:K", "rank1:C", "recentre", "soft"),
    ("crow:SA", "crow:SS", "rank1r:B", "rank1r:K"),
    ("rank1:SA", "rank1:SS"),
    ("rank1:D", "recrest", "recd"),
    ("var", "learn", "prep"),
)
ODO_REST = (
    ("decide", "terms", "v", "xd"),
    ("xc", "crow:C", "crow:B", "crow:K", "crow:C", "qw"),
    ("rebase", "crow:M"),
    ("fuse", "rank1:M"),
    ("rank1c:B", "rank1c:K", "rank1:C", "recentre", "soft"),
    ("crow:SA", "crow:SS", "rank1r:B", "rank1r:K"),
    ("rank1:SA", "rank1:SS"),
    ("rank1:D", "recrest", "recd"),
    ("var", "learn", "prep"),
)
ODO_STAGES = len(ODO_MOVED)       # 9
ODO_FLAG_STAGE = 4                # the stage of "gate" and "fuse"
ODO_SOFT_STAGE = 5                # the stage of "soft"
ODO_ROWS = "D B K SA SS M C".split()   # the state letters, in the state's order


@dataclass(frozen=True)
class OdoFormat:
    """The constants of the gyro-odometry integer core, from the profile. Integers are
    counts [samples, blocks] and shifts; the XF fields are xfloat constants in the float
    reference's units (host/spec/gyro_odometry.py's names)."""
    use_temp: bool
    block_log2: int
    temp_lag_log2: int
    settle: int
    settle_spin: int
    halt: int
    quiet_blocks: int             # odo_quiet_blocks
    yaw_k: int
    eps0_shift: int
    calib_samples: int
    xf: dict[str, tuple[int, int]]   # name -> (m, e)
    sens_lsb_per_dps: float
    period_s: float

    @property
    def block_samples(self) -> int:
        return 1 << self.block_log2

    @property
    def q_per_dps(self) -> float:
        return self.sens_lsb_per_dps * (1 << RATE_FRAC_BITS)


def odo_format(profile: Profile, has_temp: bool = True) -> OdoFormat:
    """The gyro-odometry formats for a profile (the float reference's constants as xfloat)."""
    from yawkit.host.spec import xfloat
    from yawkit.host.spec.gyro_odometry import (
        GUARD_OFF,
        GUARD_ON,
        NIS_CLIP,
        SA,
        SMOOTH_RATE_DPS,
        SOFT_MISMATCH_SIGMAS,
        B,
        GyroOdometryFilter,
        K,
        M,
    )

    ref = GyroOdometryFilter(profile, has_temp)
    f = profile.filter
    n, t = ref.block, ref.period_s
    sens = ref.sens
    q_per_dps = sens * (1 << RATE_FRAC_BITS)
    u_unit = 1.0 / (1 << ODO_U_FRAC_BITS) if ref.use_temp else t
    p0 = [float(v) for v in np.diag(ref.p)]
    consts = {
        "t": t, "t2": t * t, "nt": n * t, "nt2": n * t * t,
        "t_per_q": t / q_per_dps,                 # a sum of rate [Q x samples] -> deg
        "u_t": u_unit * t,                        # a sum of u [units x samples] -> T sum(u)
        "u_unit": u_unit,
        "tick_deg": ref.tick_deg, "half_tick_m": ref.half_tick_m, "r_quant": ref.r_quant,
        "q_b": ref.q[B], "q_k": ref.q[K], "q_s": ref.q[SA], "q_m": ref.q[M],
        # the process noise of D's arc, spin and edge parts per tick^2 of each
        "slip2": (f.odo_slip_frac * ref.tick_deg) ** 2,
        "scrub2": (f.odo_scrub_frac * ref.tick_deg) ** 2,
        "edge2": (f.odo_edge_frac * ref.tick_deg) ** 2, "rock2": f.odo_rock_deg ** 2,
        "nt_sq": (n * t) ** 2, "two_nt": 2.0 * n * t,
        "skew2": (f.odo_skew_samples * ref.tick_deg) ** 2,
        "gate2": f.odo_gate_sigma ** 2, "rest2": f.odo_rest_sigma ** 2,
        "rot_min": f.odo_rotation_min_dps * n * t, "smooth": SMOOTH_RATE_DPS * n * t,
        "noise_alpha": ref.noise_alpha, "guard_alpha": ref.guard_alpha,
        "nis_clip": NIS_CLIP, "guard_on": GUARD_ON, "guard_off": GUARD_OFF, "nine": 9.0,
        "one": 1.0,
        # the block's residual sum of squares about a line, from exact integer sums
        "var_c": 1.0 / (n * (n * n - 1) * (n - 2) * sens * sens),
        "soft_bias": f.odo_soft_bias_sigmas,
        # the heading's threshold sqrt(h^2 P_cc + h_m^2 min(P_cm^2 / P_mm, P_cc))
        "soft_heading2": f.odo_soft_heading_sigmas ** 2,
        "soft_mismatch2": SOFT_MISMATCH_SIGMAS ** 2,
        "q_per_dps": q_per_dps, "deg_to_48": float(1 << 48) / 360.0,
        "sd_turn": f.odo_sigma_scale * t / q_per_dps, "floor2": f.odo_sigma_floor_deg ** 2,
        "p_d0": p0[0], "p_b0": p0[1], "p_k0": p0[2], "p_s0": p0[3], "p_m0": p0[5],
        "noise0": ref.noise_var, "nis0": ref.nis_ema,
    }
    params = fixed_params(profile, "gyro-odometry", has_temp, check_own_core=False)
    return OdoFormat(
        use_temp=ref.use_temp, block_log2=n.bit_length() - 1,
        temp_lag_log2=f.odo_temp_lag_log2, settle=f.odo_settle_samples,
        settle_spin=f.odo_settle_spin_samples, halt=f.odo_halt_samples,
        quiet_blocks=f.odo_quiet_blocks, yaw_k=params.yaw_k, eps0_shift=params.eps0_shift,
        calib_samples=params.calib_samples,
        xf={k: tuple(xfloat.from_float(float(v))) for k, v in consts.items()},  # type: ignore[misc]
        sens_lsb_per_dps=sens, period_s=t)
