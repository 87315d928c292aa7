"""The fixed-point model: integer only, bit for bit what the generated C computes.

Same steps, same order as host/spec/reference.py; the formats are in host/spec/fixed_format.py.
The ZARU method has its own model, host/spec/zaru_fixed.py, which FixedFilter dispatches to.
C semantics made explicit: `shift()` is C's multiply-by-2^n / arithmetic right shift, the
yaw is a 48-bit angle taken modulo 2^48, and nothing here divides.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yawkit.host.estimate import Estimate
from yawkit.host.logio import Log
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec.fixed_format import (
    ATTEN_ONE_Q15,
    BAM_BITS,
    BIAS_STEP_MAX_Q,
    TEMP_DIFF_MAX,
    TEMP_SLOPE_FRAC_BITS,
    YAW_FRAC_BITS,
    FixedParams,
    fixed_params,
)
from yawkit.host.spec.profile import Profile

MASK48 = (1 << (BAM_BITS + YAW_FRAC_BITS)) - 1
FIELDS = ("yaw_bam", "bias_q", "rate_q", "atten_q15", "manoeuvre", "flags")


@dataclass(frozen=True)
class FixedStep:
    """One step's output; the fields of yf_output_t in the C."""
    yaw_bam: int      # uint32, 2^32 per turn
    bias_q: int       # int32 [LSB / 2^F]
    rate_q: int       # int32 [LSB / 2^F]
    atten_q15: int    # uint16, 32768 = 1.0
    manoeuvre: int
    flags: int


def shift(value: int, bits: int) -> int:
    """value * 2^bits for bits >= 0, else the arithmetic right shift (floor), as in the C."""
    return value * (1 << bits) if bits >= 0 else value >> -bits


def c_div(a: int, b: int) -> int:
    """C's integer division: truncates toward zero (Python's // floors)."""
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


def _sign(x: int) -> int:
    return (x > 0) - (x < 0)


@dataclass
class FixedTrace:
    """A whole log through the fixed-point filter; one int64 array per output field."""
    params: FixedParams
    yaw_bam: np.ndarray
    bias_q: np.ndarray
    rate_q: np.ndarray
    atten_q15: np.ndarray
    manoeuvre: np.ndarray
    flags: np.ndarray

    @property
    def yaw_deg(self) -> np.ndarray:
        """Yaw in (-180, 180], like the reference (the BAM's -2^31 is +180)."""
        yaw = self.yaw_bam.astype(np.uint32).view(np.int32) * self.params.deg_per_bam
        return np.where(yaw == -180.0, 180.0, yaw)

    @property
    def bias_dps(self) -> np.ndarray:
        return self.bias_q / self.params.q_per_dps

    def estimate(self, name: str | None = None) -> Estimate:
        return Estimate(name or f"{self.params.method}-fixed", self.yaw_deg, self.bias_dps,
                        extra={"manoeuvre": self.manoeuvre, "flags": self.flags})

    def fields(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in FIELDS}


class FixedFilter:
    """Integer yaw filter for one profile; step() takes one sample, run() a whole log.

    FixedFilter(profile, "zaru") (or a profile whose method is zaru) gives the ZARU model,
    host/spec/zaru_fixed.ZaruFixedFilter, behind the same interface; gyro-odometry's is
    host/spec/gyro_odometry_fixed.GyroOdometryFixedFilter (a ValueError here). has_temp: for zaru
    only, whether the input carries the die temperature (zaru_regressor = "auto")."""

    def __new__(cls, profile: Profile | None = None, method: str | None = None,
                has_temp: bool = True) -> FixedFilter:
        if cls is FixedFilter and profile is not None \
                and (method or profile.filter.method) == "zaru":
            from yawkit.host.spec.zaru_fixed import ZaruFixedFilter

            return super().__new__(ZaruFixedFilter)
        return super().__new__(cls)

    def __init__(self, profile: Profile, method: str | None = None, has_temp: bool = True):
        if (method or profile.filter.method) == "gyro-odometry":
            raise ValueError("gyro-odometry has its own model and outputs (the heading's "
                             "sigma): host/spec/gyro_odometry_fixed.GyroOdometryFixedFilter "
                             "(host/kit/replay.fixed_model picks the model by method)")
        self.params = fixed_params(profile, method, has_temp)
        self.reset()

    def reset(self) -> None:
        """Power-on state (yf_init)."""
        p = self.params
        self.calib = mv.CalibrationSum(p.calib_samples)
        self.window = mv.BlockWindow(p.window_block_samples, p.window_blocks)
        self.stop = mv.StopAccumulator(p.reset_samples, p.stop_max_samples)
        self.eps0_q = 0
        self.bias_q = 0
        self.yaw48 = 0
        self._thermal_reset()

    def _thermal_reset(self) -> None:
        self.anchor_temp = 0          # temperature at the last reset [LSB]
        self.prev_bias_q = 0          # I at the previous anchor [Q]
        self.prev_temp = 0
        self.has_prev = False
        self.slope_q6 = 0             # dI/dtemp [Q per LSB x 64]

    def _learn_slope(self) -> None:
        """yf_learn_slope: at the end of a stop that reset I."""
        p = self.params
        if not self.has_prev:
            self.prev_bias_q, self.prev_temp, self.has_prev = self.bias_q, self.anchor_temp, True
            return
        d_temp = self.anchor_temp - self.prev_temp
        if abs(d_temp) < p.temp_min_lsb:
            return
        d_bias = max(-BIAS_STEP_MAX_Q, min(BIAS_STEP_MAX_Q, self.bias_q - self.prev_bias_q))
        slope = c_div(d_bias * (1 << TEMP_SLOPE_FRAC_BITS), d_temp)
        self.slope_q6 = max(-p.temp_slope_max_q6, min(p.temp_slope_max_q6, slope))
        self.prev_bias_q, self.prev_temp = self.bias_q, self.anchor_temp

    def reset_yaw(self) -> None:
        """yf_reset_yaw."""
        self.yaw48 = 0

    def recalibrate(self) -> None:
        """yf_recalibrate: restart the start-up calibration."""
        self.calib.restart()
        self.stop.clear()
        self.bias_q = 0
        self.yaw48 = 0
        self._thermal_reset()

    def step(self, gyro_lsb: int, d_left_ticks: int, d_right_ticks: int,
             temp_lsb: int = 0) -> FixedStep:
        return FixedStep(*self._step(int(gyro_lsb), int(d_left_ticks), int(d_right_ticks),
                                     int(temp_lsb)))

    def _step(self, g: int, d_left: int, d_right: int, temp: int = 0) -> tuple[int, ...]:
        p = self.params
        # 0. Inputs oriented by the profile's signs.
        g = p.gyro_sign * g
        d_left, lim_l = mv.limit_ticks(d_left, p.max_ticks)
        d_right, lim_r = mv.limit_ticks(d_right, p.max_ticks)
        d_left, d_right = p.left_sign * d_left, p.right_sign * d_right
        flags = mv.FLAG_ENC_RANGE if (lim_l or lim_r) else 0
        # 3a. Encoder window, fed on every sample.
        sum_left, sum_right = self.window.add(d_left, d_right)
        manoeuvre = mv.classify(sum_left, sum_right, p.n_stop, p.n_straight,
                                 p.straight_mismatch_q16)

        # 1. Start-up calibration.
        if not self.calib.done:
            if self.calib.add(g):
                self.eps0_q = shift(self.calib.total_lsb, p.eps0_shift)
            return (self.yaw48 >> YAW_FRAC_BITS, self.bias_q, 0, 0, manoeuvre,
                    flags | mv.FLAG_CALIBRATING)

        # 2. Rate correction, and (5b) the temperature term.
        thermal_q = 0
        if p.uses_thermal:
            d_temp = max(-TEMP_DIFF_MAX, min(TEMP_DIFF_MAX, temp - self.anchor_temp))
            thermal_q = (self.slope_q6 * d_temp) >> TEMP_SLOPE_FRAC_BITS
        rate_q = g * (1 << p.rate_frac_bits) - self.eps0_q + self.bias_q + thermal_q
        rate_abs = abs(rate_q)
        stop = p.uses_encoders and manoeuvre == mv.STOP

        # 4. Attenuator.
        atten = 0
        if p.uses_hdr and rate_abs < p.theta_q:
            if not p.uses_attenuator:
                atten = ATTEN_ONE_Q15
            elif (not p.uses_encoders or manoeuvre == mv.STRAIGHT) \
                    and rate_abs < p.atten_cutoff_q:
                i = rate_abs >> p.atten_lut_shift
                frac = (rate_abs >> p.atten_frac_shift) & ((1 << p.atten_frac_bits) - 1)
                lo, hi = p.atten_lut_q15[i], p.atten_lut_q15[i + 1]
                atten = lo + (((hi - lo) * frac) >> p.atten_frac_bits)

        # 5. I-controller.
        if stop:
            due = self.stop.add(g)
            if due is not None:
                total_lsb, log2_count = due
                self.bias_q = self.eps0_q - shift(total_lsb, p.rate_frac_bits - log2_count)
                self.anchor_temp = temp
                flags |= mv.FLAG_RESET
        else:
            # 5b. A stop that reset I ends: learn the bias's temperature slope.
            if p.uses_thermal and self.stop.count >= p.reset_samples:
                self._learn_slope()
            self.stop.clear()
            self.bias_q -= _sign(rate_q) * ((atten * p.i_c_q + (1 << 14)) >> 15)

        # 6. Switched integration.
        if not stop:
            self.yaw48 = (self.yaw48 + rate_q * p.yaw_k) & MASK48
        return (self.yaw48 >> YAW_FRAC_BITS, self.bias_q + thermal_q, rate_q, atten, manoeuvre,
                flags)

    def run_arrays(self, gyro_lsb: np.ndarray, d_left: np.ndarray,
                   d_right: np.ndarray, temp_lsb: np.ndarray | None = None) -> FixedTrace:
        """Batch API from the current state."""
        step = self._step
        n = len(gyro_lsb)
        temps = np.zeros(n, dtype=np.int64) if temp_lsb is None else np.asarray(temp_lsb)
        rows = [step(g, dl, dr, tc) for g, dl, dr, tc in zip(np.asarray(gyro_lsb).tolist(),
                                                              np.asarray(d_left).tolist(),
                                                              np.asarray(d_right).tolist(),
                                                              temps.tolist())]
        cols = np.array(rows, dtype=np.int64).reshape(-1, len(FIELDS)).T
        return FixedTrace(self.params, *cols)

    def run(self, log: Log) -> FixedTrace:
        """Batch API over a log from power-on."""
        self.reset()
        d_left, d_right = log.increments()
        return self.run_arrays(log.gyro_z, d_left, d_right, log.temp)


def run(log: Log, profile: Profile, method: str | None = None) -> FixedTrace:
    return FixedFilter(profile, method, has_temp=log.temp is not None).run(log)
