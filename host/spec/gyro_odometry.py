"""gyro-odometry: the bias learned at rest and in motion, through a model of the odometry's
errors learned online; rest confirmed by the gyro as well as by the wheels.

A project method (docs/algorithm.md, "gyro-odometry"), float reference (the
specification). It keeps ZARU's rest handling (blocks at rest observe the bias, the
integrator halts once rest is certain) and adds what ZARU lacks:

- in motion the gyro is compared with the encoders' heading through the errors the
  encoders make (wheel mismatch per metre driven, the yaw scale of arcs and of spins),
  each learned online as a state, so "the encoders say straight" is never taken for
  "the true rate is zero" (a robot whose wheel loop holds its encoders equal truly
  curves by its mismatch; one steered by its gyro drives straight while its encoders
  see a curve: the model is right on both);
- rest is confirmed by the gyro: a block without ticks whose gyro disagrees with the
  bias (a robot lifted and turned, pushed, or spinning with blocked wheels) is not
  halted, its halted samples are integrated after all, and no rest block is fused
  until the gyro has been quiet for a while;
- a state c holds the heading error the output integrator has made so far: a rest that
  reveals the bias also corrects the heading driven with the old bias;
- do no harm: the integrator uses the bias only by what exceeds its own uncertainty
  (b_used = soft(b, n sd(b))), the heading correction likewise (with the part of sd(c)
  that the wheel mismatch explains held back more), and a guard turns the motion update
  into a consider (Schmidt) update when the motion model does not fit;
- the heading's 1-sigma is an output.

Block state x = [D, b, k, s_a, s_s, m, c]:
  D    the (unquantised) cumulative gyro-minus-encoder heading [deg]
  b    the bias at u_ref, after the start-up calibration [deg/s]
  k    its slope against the regressor u (low-passed die temperature [LSB], or time [s])
  s_a  the encoders' yaw scale error in arcs and straights [1]
  s_s  the encoders' yaw scale error in spins (wheelbase error, scrub) [1]
  m    the wheel mismatch: apparent yaw per metre driven [deg/m]
  c    the heading error of the output integrator [deg]

Steps, per sample:
  0. inputs oriented by the profile's signs (manoeuvre.Front)
  1. start-up calibration of the fixed bias eps0 (as every method)
  2. drift regressor u (low-passed die temperature, or time)
  3. rest from the samples since the last tick (settle guard, longer after a spin);
     the integrator halts once rest is certain, unless the gyro said "rotating"
  4. block sums: the gyro (sum, index-weighted sum, squares), the encoders' heading
     split into arc, spin and edge parts, the distance driven
  5. integration of the rate with the bias in use; halted samples kept in escrow
  6. at the end of a block (every odo_block_samples):
     a. re-centre the regressor; predict the state and its covariance
     b. a block with ticks: the gyro-minus-encoder heading observes D (innovation
        gate, a rejected block re-bases D; the guard chooses a full or a consider update)
     c. a block without ticks: D follows the gyro (no motion information); if the block
        was settled, the gyro confirms rest or reports a rotation (escrow integrated);
        a confirmed block held back one block is fused as a direct bias observation
     d. the gyro noise estimate takes in the block (after the block was used; not a block
        found rotating)
     e. the bias in use and the heading correction, each soft-thresholded by its sd (the
        heading's part of its sd that the wheel mismatch explains held back by
        SOFT_MISMATCH_SIGMAS more)
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from yawkit.host.logio import Log
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec.mpu6050 import TEMP_LSB_PER_C
from yawkit.host.spec.profile import Profile
from yawkit.host.spec.reference import wrap_step

FLAG_FUSED = 0x08       # a rest block was fused at this sample
FLAG_REJECTED = 0x10    # a motion block was rejected by the innovation gate
FLAG_HALTED = 0x20      # the integrator is halted (rest is certain)
FLAG_ROTATING = 0x40    # a block without ticks was found rotating (carried, pushed)
FLAG_GUARDED = 0x80     # the motion model does not fit: consider updates only

D, B, K, SA, SS, M, C = range(7)
N_STATES = 7
# The split of the encoders' heading by the wheels' motion over a short window: spin
# when |dR - dL| > SPIN_RATIO |dR + dL|, arc (or straight) when ARC_RATIO |dR - dL| <
# |dR + dL|, else a spin edge (skewed, rocking, slipping: the least trusted part).
SPIN_RATIO = 2
ARC_RATIO = 2
SPLIT_WINDOW = 4        # samples
GUARD_ON, GUARD_OFF = 3.0, 1.5   # the innovation guard's hysteresis (NIS EMA)
NIS_CLIP = 16.0
ROCK_BLOCKS = 2         # blocks after a spin whose D takes the rocking noise
SMOOTH_RATE_DPS = 10.0  # motion blocks below this encoder rate teach the noise estimate
# Do no harm, the heading correction: the part of sd(c) that the wheel mismatch explains
# (P_cm^2 / P_mm: at steady speed the bias and m add up to one slope, so that part of c
# is the least separable) is held back by this many sigmas more than the rest.
SOFT_MISMATCH_SIGMAS = 1.0


RUN_CHUNK = 1 << 16     # samples converted to Python values at a time (run_arrays)


def wrap(angle_deg: float) -> float:
    """Wrap any angle to (-180, 180]."""
    a = math.fmod(angle_deg, 360.0)
    if a > 180.0:
        return a - 360.0
    if a <= -180.0:
        return a + 360.0
    return a


def soft(x: float, threshold: float) -> float:
    """Soft threshold: x moved towards 0 by threshold, 0 within it."""
    if x > threshold:
        return x - threshold
    if x < -threshold:
        return x + threshold
    return 0.0


@dataclass(frozen=True)
class GyroOdometryState:
    rate_dps: float
    bias_dps: float        # the correction in use, -b_used: omega = (g - eps0)/S + bias
    yaw_sd_deg: float      # 1-sigma of the output heading
    manoeuvre: int
    yaw_deg: float
    flags: int


class GyroOdometryFilter:
    """Float gyro-odometry filter for one profile; step() takes one sample, run() a log.

    has_temp: the input carries the die temperature; with odo_regressor = "auto" the
    drift regressor is then the low-passed temperature, else time."""

    def __init__(self, profile: Profile, has_temp: bool = True):
        self.profile = profile
        f = profile.filter
        self.period_s = profile.tick_period_s
        self.sens = profile.sensitivity_lsb_per_dps
        regressor = f.odo_regressor
        self.use_temp = regressor == "temp" or (regressor == "auto" and has_temp)
        self.temp_alpha = 1.0 / (1 << f.odo_temp_lag_log2)
        self.block = f.odo_block_samples
        self.noise_alpha = 1.0 / (1 << f.odo_noise_alpha_log2)
        self.guard_alpha = 1.0 / (1 << f.odo_guard_alpha_log2)
        e = profile.encoders
        # One tick of difference between the wheels, as heading [deg]; one tick of the
        # sum, as distance [m] (half of it: the centre moves by the mean of the wheels).
        self.tick_deg = math.degrees(profile.tick_length_m / e.wheelbase_m)
        self.half_tick_m = 0.5 * profile.tick_length_m
        self.r_quant = self.tick_deg ** 2 / 6.0      # two wheels' rounding, [deg^2]
        self.slope_sd0 = (f.odo_slope_sd_dps_per_c / TEMP_LSB_PER_C if self.use_temp
                          else f.odo_drift_sd_dps_per_min / 60.0)
        n, t = self.block, self.period_s
        # Process noise per block of the states that random-walk.
        self.q = np.zeros(N_STATES)
        self.q[B] = f.odo_bias_walk_dps_rts ** 2 * n * t
        self.q[K] = (f.odo_slope_walk_per_rt_h * self.slope_sd0) ** 2 * n * t / 3600.0
        self.q[SA] = self.q[SS] = f.odo_scale_walk_per_rt_h ** 2 * n * t / 3600.0
        self.q[M] = f.odo_mismatch_walk_deg_per_m_rt_h ** 2 * n * t / 3600.0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        f = self.profile.filter
        self.calib = mv.CalibrationSum(f.calib_samples)
        self.front = mv.Front(self.profile)
        self.eps0_lsb = 0.0
        self.yaw_deg = 0.0          # the integrator
        self.turn_deg = 0.0         # its unwrapped net turn (for the sigma's scale term)
        self.split_ring = [(0, 0)] * SPLIT_WINDOW   # the last samples' (dL, dR)
        self.split_i = 0
        self.split_left = self.split_right = 0      # their sums
        self._learning_reset()

    def _learning_reset(self) -> None:
        f = self.profile.filter
        self.x = np.zeros(N_STATES)
        self.p = np.diag([self.r_quant, f.odo_bias_init_sd_dps ** 2, self.slope_sd0 ** 2,
                          f.odo_scale_sd ** 2, f.odo_scale_sd ** 2,
                          f.odo_mismatch_sd_deg_per_m ** 2, 0.0])
        self.innov_deg = 0.0        # y - D: the measured minus the predicted D
        self.u = 0.0
        self.u_ref = 0.0
        self.u_started = False
        self.noise_var = (f.odo_noise_init_dps) ** 2    # gyro noise per sample [(deg/s)^2]
        self.quiet = 0              # samples since the last tick
        self.settle_needed = f.odo_settle_samples
        self.quiet_blocks = f.odo_quiet_blocks          # gyro-quiet blocks in a row
        self.rotating = False       # a rotation without wheels seen, not yet quiet again
        self.guarded = False
        self.nis_ema = 1.0
        self.rock_left = 0          # blocks left that take the post-spin rocking noise
        self.b_used = 0.0           # the bias the integrator subtracts [deg/s]
        self.c_out = 0.0            # the heading correction the output applies [deg]
        self.pending = False        # a confirmed rest block held back one block
        self.pend_g_deg = 0.0
        self.pend_u = 0.0
        self.pend_var = 0.0
        self.escrow_prev_deg = 0.0  # halted increments of the previous block
        self.escrow_prev_n = 0
        self.escrow_prev_u = 0.0    # their sum of (u - u_ref), re-based at each re-centring
        self._block_clear()

    def _block_clear(self) -> None:
        self.n = 0
        self.g_sum = 0.0            # sum of (g - eps0) [LSB]
        self.g_isum = 0.0           # sum of i (g - eps0), i the index in the block
        self.g_sq = 0.0             # sum of (g - eps0)^2 [LSB^2]
        self.u_sum = 0.0            # sum of (u - u_ref) over the block
        self.u_int_sum = 0.0        # the same over the integrated samples
        self.n_int = 0              # integrated samples
        self.ticks = 0              # samples with a tick
        self.all_settled = True
        self.e_arc = 0              # dR - dL [ticks] of arc, spin and edge samples
        self.e_spin = 0
        self.e_edge = 0
        self.x_ticks = 0            # dR + dL [ticks]
        self.last_diff = 0          # dR - dL of the block's last sample
        self.escrow_deg = 0.0       # halted increments of this block
        self.escrow_n = 0
        self.escrow_u = 0.0

    def reset_yaw(self) -> None:
        self.yaw_deg = 0.0
        self.turn_deg = 0.0
        self.x[C] = 0.0
        self.p[C, :] = 0.0
        self.p[:, C] = 0.0
        self.c_out = 0.0
        # the halted increments before the reset belong to the old heading
        self.escrow_deg, self.escrow_n, self.escrow_u = 0.0, 0, 0.0
        self.escrow_prev_deg, self.escrow_prev_n, self.escrow_prev_u = 0.0, 0, 0.0

    def recalibrate(self) -> None:
        self.calib.restart()
        self.yaw_deg = 0.0
        self.turn_deg = 0.0
        self._learning_reset()

    # ------------------------------------------------------------------ step
    def step(self, gyro_lsb: int, d_left_ticks: int, d_right_ticks: int,
             temp_lsb: int = 0) -> GyroOdometryState:
        return GyroOdometryState(*self._step(int(gyro_lsb), int(d_left_ticks),
                                             int(d_right_ticks), int(temp_lsb)))

    def _step(self, g: int, d_left: int, d_right: int, temp: int = 0) -> tuple:
        f = self.profile.filter
        # 0. Inputs, oriented; the encoder window (the manoeuvre class is an output only).
        g, d_left, d_right, flags, manoeuvre = self.front.feed(g, d_left, d_right)
        self._split_feed(d_left, d_right)

        # 1. Start-up calibration.
        if not self.calib.done:
            if self.calib.add(g):
                self.eps0_lsb = self.calib.total_lsb / self.calib.n_samples
            return (0.0, 0.0, 0.0, manoeuvre, 0.0, flags | mv.FLAG_CALIBRATING)

        # 2. The drift regressor.
        if self.use_temp:
            if not self.u_started:
                self.u = self.u_ref = float(temp)
            else:
                self.u += (temp - self.u) * self.temp_alpha
        else:
            self.u = self.u + self.period_s if self.u_started else 0.0
        self.u_started = True
        du = self.u - self.u_ref
        e_lsb = g - self.eps0_lsb

        # 3. Rest from the samples since the last tick; halted only once rest is certain
        # and the gyro has not reported a rotation.
        diff, total = d_right - d_left, d_right + d_left
        if d_left or d_right:
            self.quiet = 0
            spin = abs(diff) > abs(total)
            self.settle_needed = f.odo_settle_spin_samples if spin else f.odo_settle_samples
            self.ticks += 1
        elif self.quiet < 0xFFFF:
            self.quiet += 1
        if self.quiet < self.settle_needed:
            self.all_settled = False
        halted = self.quiet >= f.odo_halt_samples and not self.rotating

        # 4. Block sums.
        self.g_sum += e_lsb
        self.g_isum += self.n * e_lsb
        self.g_sq += e_lsb * e_lsb
        self.u_sum += du
        part = self._split_part()
        if part == SS:
            self.e_spin += diff
        elif part == SA:
            self.e_arc += diff
        else:
            self.e_edge += diff
        self.x_ticks += total
        self.last_diff = diff
        self.n += 1

        # 5. Integration with the bias in use (b_used + k (u - u_ref) as of the block's
        # start: the slope term is inside b_used's prediction, see _block_end).
        rate_dps = e_lsb / self.sens - self.b_used
        step_deg = self.period_s * rate_dps
        if halted:
            flags |= FLAG_HALTED
            self.escrow_deg += step_deg
            self.escrow_n += 1
            self.escrow_u += du
        else:
            self._integrate(step_deg)
            self.n_int += 1
            self.u_int_sum += du

        # 6. The block's end.
        if self.n == self.block:
            flags |= self._block_end()
        yaw_out = wrap(self.yaw_deg - self.c_out)
        return (rate_dps, -self.b_used, self._yaw_sd(), manoeuvre, yaw_out,
                flags | (FLAG_GUARDED if self.guarded else 0))

    def _integrate(self, step_deg: float) -> None:
        self.yaw_deg = wrap_step(self.yaw_deg + step_deg)
        self.turn_deg += step_deg

    def _yaw_sd(self) -> float:
        f = self.profile.filter
        return math.sqrt(max(self.p[C, C], 0.0) + (f.odo_sigma_scale * self.turn_deg) ** 2
                         + f.odo_sigma_floor_deg ** 2)

    # ------------------------------------------------------------------ encoder split
    def _split_feed(self, d_left: int, d_right: int) -> None:
        old_left, old_right = self.split_ring[self.split_i]
        self.split_ring[self.split_i] = (d_left, d_right)
        self.split_i = (self.split_i + 1) % SPLIT_WINDOW
        self.split_left += d_left - old_left
        self.split_right += d_right - old_right

    def _split_part(self) -> int:
        """SS (spin), SA (arc or straight) or D (edge) by the wheels over the window."""
        diff = abs(self.split_right - self.split_left)
        total = abs(self.split_right + self.split_left)
        if diff > SPIN_RATIO * total:
            return SS
        if ARC_RATIO * diff < total:
            return SA
        return D

    # ------------------------------------------------------------------ block
    def _block_end(self) -> int:
        f = self.profile.filter
        n, t = self.block, self.period_s
        flags = 0
        g_deg = self.g_sum / self.sens * t              # the block's gyro turn [deg]
        e_arc = self.e_arc * self.tick_deg
        e_spin = self.e_spin * self.tick_deg
        e_edge = self.e_edge * self.tick_deg
        x_m = self.x_ticks * self.half_tick_m
        var_block = self._block_variance()

        # a. Predict: F is the identity but for the rows of D and c; the regressor
        # re-centred at the block's start (b then holds the bias there).
        fm = np.eye(N_STATES)
        fm[D, B], fm[D, K], fm[D, SA], fm[D, SS], fm[D, M] = n * t, self.u_sum * t, \
            e_arc, e_spin, x_m
        fm[C, B], fm[C, K] = self.n_int * t, self.u_int_sum * t
        d_incr_deg = fm[D] @ self.x - self.x[D]        # the predicted change of D
        self.x = fm @ self.x
        self.x[C] -= self.n_int * t * self.b_used
        q = self.q.copy()
        q[C] = self.n_int * t * t * self.noise_var
        moved = self.ticks > 0
        if moved:
            q[D] = (n * t * t * self.noise_var + (f.odo_slip_frac * e_arc) ** 2
                    + (f.odo_scrub_frac * e_spin) ** 2 + (f.odo_edge_frac * e_edge) ** 2
                    + (f.odo_rock_deg ** 2 if self.rock_left else 0.0))
        self.p = fm @ self.p @ fm.T + np.diag(q)
        if self.rock_left:
            self.rock_left -= 1
        if self.e_spin:
            self.rock_left = ROCK_BLOCKS

        if moved:
            # b. The gyro-minus-encoder heading observes D.
            self.innov_deg += g_deg - (e_arc + e_spin + e_edge) - d_incr_deg
            flags |= self._motion_update(t)
            # The halted samples just before the wheels moved are integrated after all.
            self._release(self.escrow_deg, self.escrow_n, self.escrow_u)
            self._release(self.escrow_prev_deg, self.escrow_prev_n, self.escrow_prev_u)
            self.escrow_prev_deg, self.escrow_prev_n = 0.0, 0
            self.pending = False
            self.quiet_blocks = 0 if self.rotating else self.quiet_blocks
            if var_block is not None and self._smooth(e_arc + e_spin + e_edge):
                self._learn_noise(var_block)
        else:
            # c. No tick: D follows the gyro; its covariance is re-based.
            self._rebase_d()
            if self.all_settled:
                flags |= self._rest_block(g_deg, var_block)
            else:
                self._release(self.escrow_deg, self.escrow_n, self.escrow_u)
                self.escrow_prev_deg, self.escrow_prev_n = 0.0, 0
                self.pending = False

        # e. The regressor re-centred to now (b then holds the bias here); the bias in
        # use and the heading correction, each beyond its own sd.
        shift = self._recentre()
        if self.pending:
            self.pend_u -= n * shift
        self.escrow_prev_u -= self.escrow_prev_n * shift
        self.b_used = soft(self.x[B], f.odo_soft_bias_sigmas * math.sqrt(max(self.p[B, B], 0.0)))
        # the heading correction beyond h sd(c), and beyond h_m more sigmas of its part that
        # the mismatch explains: sqrt(h^2 P_cc + h_m^2 P_cm^2 / P_mm)
        h, h_m = f.odo_soft_heading_sigmas, SOFT_MISMATCH_SIGMAS
        p_cc, p_mm, p_cm = max(self.p[C, C], 0.0), self.p[M, M], self.p[C, M]
        explained = p_cm * p_cm / p_mm if p_mm > 0.0 else 0.0
        self.c_out = soft(self.x[C], math.sqrt(h * h * p_cc + h_m * h_m * min(explained, p_cc)))
        self._block_clear()
        return flags

    def _recentre(self) -> float:
        """Move u_ref to u: b += k (u - u_ref), P accordingly; returns the shift."""
        shift = self.u - self.u_ref
        if shift:
            a = np.eye(N_STATES)
            a[B, K] = shift
            self.x = a @ self.x
            self.p = a @ self.p @ a.T
        self.u_ref = self.u
        return shift

    def _block_variance(self) -> float | None:
        """The gyro's per-sample variance in the block about a fitted line [(deg/s)^2],
        clipped at 9 x the noise estimate."""
        n = self.n
        if n < 3:
            return None
        i_mean = (n - 1) / 2.0
        sxx = n * (n * n - 1) / 12.0                      # sum of (i - i_mean)^2
        sxy = self.g_isum - i_mean * self.g_sum
        rss = self.g_sq - self.g_sum ** 2 / n - sxy * sxy / sxx
        var = max(rss, 0.0) / (n - 2) / self.sens ** 2
        return min(var, 9.0 * self.noise_var)

    def _learn_noise(self, var: float) -> None:
        self.noise_var += (var - self.noise_var) * self.noise_alpha

    def _smooth(self, e_deg: float) -> bool:
        return self.e_spin == 0 and abs(e_deg) < SMOOTH_RATE_DPS * self.block * self.period_s

    def _release(self, step_deg: float, n_samples: int, u_sum: float) -> None:
        """Integrate escrowed samples after all (they were not at rest)."""
        if n_samples:
            self._integrate(step_deg)
            t = self.period_s
            # c takes them as integrated samples: the bias error they carry.
            self.x[C] += n_samples * t * (self.x[B] - self.b_used) + u_sum * t * self.x[K]
            a = np.eye(N_STATES)
            a[C, B], a[C, K] = n_samples * t, u_sum * t
            self.p = a @ self.p @ a.T
            self.p[C, C] += n_samples * t * t * self.noise_var

    def _rebase_d(self) -> None:
        """D := the measurement; no correlation with the rest of the state."""
        self.x[D] += self.innov_deg
        self.innov_deg = 0.0
        self.p[D, :] = 0.0
        self.p[:, D] = 0.0
        self.p[D, D] = self.r_quant

    def _motion_update(self, t: float) -> int:
        f = self.profile.filter
        r = self.r_quant + (f.odo_skew_samples * self.last_diff * self.tick_deg) ** 2
        s = self.p[D, D] + r
        nu = self.innov_deg
        nis = nu * nu / s
        if nis > f.odo_gate_sigma ** 2:
            # A slip burst or a bump: the block lands in D, not in the bias.
            self._rebase_d()
            return FLAG_REJECTED
        self.nis_ema += (min(nis, NIS_CLIP) - self.nis_ema) * self.guard_alpha
        if self.nis_ema > GUARD_ON:
            self.guarded = True
        elif self.nis_ema < GUARD_OFF:
            self.guarded = False
        ph = self.p[:, D].copy()
        gain = ph / s
        if self.guarded:
            # Consider update: b, k and c are not corrected by a model that does not fit.
            gain[B] = gain[K] = gain[C] = 0.0
            self.p = (self.p - np.outer(gain, ph) - np.outer(ph, gain)
                      + np.outer(gain, gain) * s)
        else:
            self.p = self.p - np.outer(gain, ph)
        self.x += gain * nu
        self.innov_deg = nu - gain[D] * nu
        return 0

    def _rest_block(self, g_deg: float, var_block: float | None) -> int:
        """A settled block without ticks: the gyro confirms rest, or reports a rotation."""
        f = self.profile.filter
        n, t = self.block, self.period_s
        h = np.zeros(N_STATES)
        h[B], h[K] = n * t, self.u_sum * t
        r_var = n * t * t * self.noise_var
        resid = g_deg - h @ self.x
        s = r_var + h @ self.p @ h
        flags = 0
        rotating = resid * resid > f.odo_rest_sigma ** 2 * s \
            and abs(resid) > f.odo_rotation_min_dps * n * t
        if rotating:
            # A rotation without wheels: integrate what was halted, fuse nothing for a while.
            self.rotating = True
            self.quiet_blocks = 0
            self._release(self.escrow_deg, self.escrow_n, self.escrow_u)
            self._release(self.escrow_prev_deg, self.escrow_prev_n, self.escrow_prev_u)
            self.escrow_prev_deg, self.escrow_prev_n = 0.0, 0
            self.pending = False
            flags |= FLAG_ROTATING
        else:
            self.quiet_blocks = min(self.quiet_blocks + 1, 255)
            if self.rotating and self.quiet_blocks >= f.odo_quiet_blocks:
                self.rotating = False
            # The previous block's halted samples were at rest after all.
            self.escrow_prev_deg, self.escrow_prev_n = self.escrow_deg, self.escrow_n
            self.escrow_prev_u = self.escrow_u
            if self.pending and not self.rotating:
                flags |= self._fuse_rest()
            self.pending = not self.rotating
            self.pend_g_deg, self.pend_u, self.pend_var = g_deg, self.u_sum, self.noise_var
        if var_block is not None and not rotating:
            self._learn_noise(var_block)    # a rotating block's variance is not the noise's
        return flags

    def _fuse_rest(self) -> int:
        """The held block's gyro turn observes the bias directly (h = [0, NT, T U, 0...])."""
        n, t = self.block, self.period_s
        h = np.zeros(N_STATES)
        # pend_u was re-based to this block's u_ref when the held block's end re-centred.
        h[B], h[K] = n * t, self.pend_u * t
        r_var = n * t * t * self.pend_var
        ph = self.p @ h
        s = h @ ph + r_var
        nu = self.pend_g_deg - h @ self.x
        gain = ph / s
        self.x += gain * nu
        self.p = self.p - np.outer(gain, ph)
        self.pending = False
        return FLAG_FUSED

    # ------------------------------------------------------------------ logs
    def run_arrays(self, gyro_lsb: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
                   temp_lsb: np.ndarray | None = None) -> GyroOdometryTrace:
        gyro, left, right = np.asarray(gyro_lsb), np.asarray(d_left), np.asarray(d_right)
        temps = None if temp_lsb is None else np.asarray(temp_lsb)

        def chunk(start: int, stop: int) -> tuple[np.ndarray, ...]:
            return gyro[start:stop], left[start:stop], right[start:stop], \
                _zeros(stop - start) if temps is None else temps[start:stop]
        return self._run_chunks(len(gyro), chunk)

    def run(self, log: Log) -> GyroOdometryTrace:
        self.reset()
        enc_left, enc_right = np.asarray(log.enc_left), np.asarray(log.enc_right)
        temps = None if log.temp is None else np.asarray(log.temp)

        def chunk(start: int, stop: int) -> tuple[np.ndarray, ...]:
            # log.increments() of these samples (the first sample's is 0): a day's
            # increments are not held whole beside the log
            return (log.gyro_z[start:stop], _increments(enc_left, start, stop),
                    _increments(enc_right, start, stop),
                    _zeros(stop - start) if temps is None else temps[start:stop])
        return self._run_chunks(len(log), chunk)

    def _run_chunks(self, n: int, chunk: Callable[[int, int], tuple[np.ndarray, ...]]
                    ) -> GyroOdometryTrace:
        """step() over the n samples that chunk(start, stop) gives a run at a time, the
        outputs written into arrays made for the whole log (one per output, none held
        twice). In chunks: Python lists of a day's samples would hold ~36 B per value."""
        rate, bias, yaw_sd, yaw = (np.empty(n) for _ in range(4))
        manoeuvre, flags = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.uint8)
        eps0 = np.empty(n)
        out = np.empty((min(n, RUN_CHUNK), 6))
        step = self._step
        for start in range(0, n, RUN_CHUNK):
            stop = min(n, start + RUN_CHUNK)
            gyro, left, right, temps = chunk(start, stop)
            for i, (g, dl, dr, tc) in enumerate(zip(gyro.tolist(), left.tolist(),
                                                    right.tolist(), temps.tolist())):
                out[i] = step(g, dl, dr, tc)
                eps0[start + i] = self.eps0_lsb
            m = stop - start
            targets: tuple[np.ndarray, ...] = (rate, bias, yaw_sd, manoeuvre, yaw, flags)
            for column, values in enumerate(targets):
                values[start:stop] = out[:m, column]     # as .astype(int8 / uint8) did
        return GyroOdometryTrace(rate, bias, yaw_sd, manoeuvre, yaw, flags,
                                 np.divide(eps0, self.sens, out=eps0))


def _increments(counts: np.ndarray, start: int, stop: int) -> np.ndarray:
    """np.diff(counts, prepend=counts[:1])[start:stop] (Log.increments) without the
    rest."""
    if not start:
        return np.diff(counts[:stop], prepend=counts[:1])
    return np.diff(counts[start - 1:stop])


def _zeros(n: int) -> np.ndarray:
    """The temperature of a log without one (as the filter takes it: 0)."""
    return np.zeros(n, dtype=np.int64)


@dataclass
class GyroOdometryTrace:
    rate_dps: np.ndarray
    bias_dps: np.ndarray       # the correction in use (opposite to the drift)
    yaw_sd_deg: np.ndarray
    manoeuvre: np.ndarray
    yaw_deg: np.ndarray
    flags: np.ndarray
    eps0_dps: np.ndarray

    def estimate(self, name: str = "gyro-odometry"):
        from yawkit.host.estimate import Estimate

        calibrating = (self.flags & mv.FLAG_CALIBRATING) != 0
        total = np.subtract(self.eps0_dps, self.bias_dps)  # np.where(calibrating, nan, ...)
        total[calibrating] = np.nan
        return Estimate(name, self.yaw_deg, self.bias_dps,
                        extra={"rate_dps": self.rate_dps, "manoeuvre": self.manoeuvre,
                               "flags": self.flags, "bias_total_dps": total,
                               "yaw_sd_deg": self.yaw_sd_deg, "calibrating": calibrating,
                               "fused": (self.flags & FLAG_FUSED) != 0,
                               "rejected": (self.flags & FLAG_REJECTED) != 0,
                               "rotating": (self.flags & FLAG_ROTATING) != 0})


def run(log: Log, profile: Profile) -> GyroOdometryTrace:
    return GyroOdometryFilter(profile, has_temp=log.temp is not None).run(log)
