"""Profile -> template context: every number the filter templates place, computed here
from yawkit.host.spec.fixed_format so that the fixed-point model and the C share the constants."""
from __future__ import annotations

from typing import Any

from yawkit.host.spec import zaru
from yawkit.host.spec.fixed_format import (
    BIAS_STEP_MAX_Q,
    TEMP_DIFF_MAX,
    TEMP_SLOPE_FRAC_BITS,
    ZARU_B_MAX,
    ZARU_E_MAX,
    ZARU_GAIN_MAX,
    ZARU_K1_FRAC_BITS,
    ZARU_P_MAX,
    ZARU_PROD_MAX,
    ZARU_Q_COUNT_MAX,
    ZARU_U_FRAC_BITS,
    ZaruFormat,
    fixed_params,
)
from yawkit.host.spec.mpu6050 import TEMP_LSB_PER_C
from yawkit.host.spec.profile import Profile


def _zaru_float(profile: Profile, z: ZaruFormat) -> dict[str, str]:
    """The float ZARU's constants, as host/spec/zaru.py computes them (its regressor as the
    fixed core's: the kit always reads the temperature)."""
    f = zaru.ZaruFilter(profile, has_temp=z.use_temp)
    return {"temp_alpha": repr(f.temp_alpha), "noise_alpha": repr(f.noise_alpha),
            "q_bias": repr(f.q_bias), "q_slope": repr(f.q_slope), "gate2": repr(f.gate2),
            "straight_var": repr(f.straight_var),
            "p00_init": repr(profile.filter.zaru_bias_init_sd_dps ** 2),
            "p11_init": repr(f.slope_sd0 ** 2),
            "noise_init": repr((profile.filter.zaru_rest_noise_init_dps
                                * profile.sensitivity_lsb_per_dps) ** 2)}


def filter_context(profile: Profile, method: str | None = None) -> dict[str, Any]:
    """Constants for yaw_filter.h/.c (fixed point) and yaw_filter_float.h/.c."""
    p = fixed_params(profile, method)
    f = profile.filter
    return {
        "source": profile.source,
        "method": p.method,
        "sample_hz": profile.kit.sample_hz,
        "rate_frac_bits": p.rate_frac_bits,
        "q_per_dps": f"{p.q_per_dps:.1f}",
        "one_q": 1 << p.rate_frac_bits,
        "calib_samples": p.calib_samples,
        "eps0_mul": 1 << max(p.eps0_shift, 0),
        "eps0_shr": max(-p.eps0_shift, 0),
        "theta_q": p.theta_q,
        "i_c_q": p.i_c_q,
        "yaw_k": p.yaw_k,
        "max_ticks": p.max_ticks,
        "n_stop": p.n_stop,
        "n_straight": p.n_straight,
        "straight_mismatch_q16": p.straight_mismatch_q16,
        "block_samples": p.window_block_samples,
        "window_ring": p.window_blocks - 1,
        "reset_samples": p.reset_samples,
        "stop_max_samples": p.stop_max_samples,
        "atten_lut_shift": p.atten_lut_shift,
        "atten_cutoff_q": p.atten_cutoff_q,
        "atten_frac_bits": p.atten_frac_bits,
        "atten_frac_shift": p.atten_frac_shift,
        "atten_lut": list(p.atten_lut_q15),
        "gyro_sign": p.gyro_sign,
        "left_sign": p.left_sign,
        "right_sign": p.right_sign,
        "uses_thermal": p.uses_thermal,
        "temp_min_lsb": p.temp_min_lsb,
        "temp_slope_max_q6": p.temp_slope_max_q6,
        "temp_slope_frac_bits": TEMP_SLOPE_FRAC_BITS,
        "temp_diff_max": TEMP_DIFF_MAX,
        "bias_step_max_q": BIAS_STEP_MAX_Q,
        "temp_min_lsb_float": repr(profile.filter.temp_min_delta_c * TEMP_LSB_PER_C),
        "temp_slope_max_float": repr(profile.filter.temp_slope_max_dps_per_c / TEMP_LSB_PER_C),
        "uses_hdr": p.uses_hdr,
        "uses_attenuator": p.uses_attenuator,
        "uses_encoders": p.uses_encoders,
        # Float variant: the reference's own parameters.
        "sens_lsb_per_dps": repr(profile.sensitivity_lsb_per_dps),
        "period_s": repr(profile.tick_period_s),     # the kit's true tick ([kit] clock_ppm)
        "i_c_dps": repr(f.i_c_dps),
        "theta_dps": repr(f.theta_dps),
        "c1": repr(f.c1),
        "c2": repr(f.c2),
        # ZARU (None for the other methods): its ZaruFormat and the clamps it shares
        "zaru": p.zaru,
        "zaru_float": _zaru_float(profile, p.zaru) if p.zaru else None,
        "zaru_quiet_type": "uint8_t" if p.zaru and p.zaru.quiet_max <= 0xFF else "uint16_t",
        "zaru_e_max": ZARU_E_MAX,
        "zaru_p_max": ZARU_P_MAX,
        "zaru_b_max": ZARU_B_MAX,
        "zaru_gain_max": ZARU_GAIN_MAX,
        "zaru_k1_frac": ZARU_K1_FRAC_BITS,
        "zaru_prod_max": ZARU_PROD_MAX,
        "zaru_u_frac": ZARU_U_FRAC_BITS,
        "zaru_q_count_max": ZARU_Q_COUNT_MAX,
    }


def xfloat_context() -> dict[str, Any]:
    """Constants of xfloat.h/.c, from host/spec/xfloat.py."""
    from yawkit.host.spec import xfloat

    return {"emin": xfloat.EMIN, "emax": xfloat.EMAX, "add_drop": xfloat.ADD_DROP}


def odo_context(profile: Profile, has_temp: bool = True) -> dict[str, Any]:
    """Constants for odo_filter.h/.c (gyro-odometry's integer core), from OdoFormat and the
    constants host/spec/gyro_odometry_fixed.py uses, so that the model and the C share them."""
    from yawkit.host.spec import gyro_odometry as go
    from yawkit.host.spec import gyro_odometry_fixed as gf
    from yawkit.host.spec import manoeuvre as mv
    from yawkit.host.spec import xfloat
    from yawkit.host.spec.fixed_format import (
        ODO_B_MAX,
        ODO_C48_MAX,
        ODO_FLAG_STAGE,
        ODO_MOVED,
        ODO_REST,
        ODO_SD_FRAC_BITS,
        ODO_SD_MAX,
        ODO_STAGES,
        ODO_U_FRAC_BITS,
        RATE_FRAC_BITS,
        YAW_FRAC_BITS,
        odo_format,
    )

    def calls(tasks: tuple[str, ...]) -> list[str]:
        """A stage's tasks as C calls: "name" -> of_t_name(s), "name:X" -> of_t_name(s,
        OF_X)."""
        out = []
        for task in tasks:
            name, _, row = task.partition(":")
            out.append(f"of_t_{name}(s, OF_{row})" if row else f"of_t_{name}(s)")
        return out

    z = odo_format(profile, has_temp)
    p = fixed_params(profile, "gyro-odometry", has_temp, check_own_core=False)
    f = profile.filter
    return {
        "source": profile.source,
        "use_temp": z.use_temp,
        "sample_hz": profile.kit.sample_hz,
        "rate_frac_bits": RATE_FRAC_BITS,
        "q_per_dps": f"{z.q_per_dps:.1f}",
        "one_q": 1 << RATE_FRAC_BITS,
        "sd_frac_bits": ODO_SD_FRAC_BITS,
        "n_states": gf.N_STATES,
        "p_size": gf.N_STATES * (gf.N_STATES + 1) // 2,
        "stages": ODO_STAGES,
        "flag_stage": ODO_FLAG_STAGE,
        # per stage (1..), the calls of a block with ticks and of one without
        "moved_stages": [calls(t) for t in ODO_MOVED],
        "rest_stages": [calls(t) for t in ODO_REST],
        "split_window": go.SPLIT_WINDOW,
        "flag_calibrating": mv.FLAG_CALIBRATING, "flag_enc_range": mv.FLAG_ENC_RANGE,
        "flag_fused": go.FLAG_FUSED, "flag_rejected": go.FLAG_REJECTED,
        "flag_halted": go.FLAG_HALTED, "flag_rotating": go.FLAG_ROTATING,
        "flag_guarded": go.FLAG_GUARDED,
        "calib_samples": z.calib_samples,
        "eps0_mul": 1 << max(z.eps0_shift, 0),
        "eps0_shr": max(-z.eps0_shift, 0),
        "yaw_k": z.yaw_k,
        "gyro_sign": p.gyro_sign,
        "left_sign": p.left_sign,
        "right_sign": p.right_sign,
        "max_ticks": p.max_ticks,
        "n_stop": p.n_stop,
        "n_straight": p.n_straight,
        "straight_mismatch_q16": p.straight_mismatch_q16,
        "window_block_samples": f.window_samples // f.window_blocks,
        "window_ring": f.window_blocks - 1,
        "block_samples": z.block_samples,
        "block_log2": z.block_log2,
        "settle": z.settle,
        "settle_spin": z.settle_spin,
        "halt": z.halt,
        "quiet_blocks": z.quiet_blocks,
        "quiet_max": gf.QUIET_MAX,
        "rock_blocks": go.ROCK_BLOCKS,
        "spin_ratio": go.SPIN_RATIO,
        "arc_ratio": go.ARC_RATIO,
        "temp_lag_log2": z.temp_lag_log2,
        "u_frac_bits": ODO_U_FRAC_BITS,
        "yaw_frac_bits": YAW_FRAC_BITS,
        "b_max": ODO_B_MAX,
        "c48_max": ODO_C48_MAX,
        "sd_max": ODO_SD_MAX,
        # name, mantissa, exponent, the value they hold (a comment in the C)
        "xf_consts": [(name, m, e, f"{xfloat.to_float(xfloat.XF(m, e)):.9g}")
                      for name, (m, e) in z.xf.items()],
    }
