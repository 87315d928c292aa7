"""gyro-odometry, the integer model: bit for bit what the generated C (odo_filter.c)
computes.

The steps, their numbers and names are the float reference's (host/spec/gyro_odometry.py).
The per-sample part is integers: e = g - int(eps0) [LSB] (the fraction of eps0 is taken
back exactly where a sum needs it), the block sums, the encoder split ring, the counters,
the escrow and the yaw in the 48-bit binary angle of the other methods (rate_q * yaw_k a
sample). The block's Kalman filter runs in xfloat (host/spec/xfloat.py) in the float's own
units (deg, deg/s, deg/m, ...), with the float's constants rounded to 31-bit mantissas
(fixed_format.OdoFormat).

The block's end is spread over ODO_STAGES = 9 ticks, one stage a tick, the first on the
block's last sample, so that no step of the AVR does much of it: fixed_format.ODO_MOVED
and ODO_REST list each stage's tasks for a block with ticks and one without (the _t_*
methods below; the C calls of_t_* in the same order). What the bias in use and the heading
correction depend on comes first (stages 1..ODO_SOFT_STAGE = 5), the rest of P's update
after. The tasks:
- decide (stage 1, on the sample the float decides at): the block's gyro turn; what the
  block is (moved, settled rest, rotation) and its integer consequences (halting, escrow
  integrated, FLAG_ROTATING), the held block's fusion and this block's hold decided; the
  rest test from the parts of its spread that the previous block's "prep" left;
- terms, v, var: the block's encoder turns, F's rows of D and c, the gyro's variance about
  a line;
- xd, xc: the state predicted (D, c);
- drow:X, crow:X: P's rows of D and c predicted, one row of P a task (P := A P A^T with
  A = I + e_t a^T: "t" first, P_tt += a . P_t (P_tt is then P's new column t, entry t),
  each other row i: P_it += a . P_i, then "t" again: P_tt += a . P_t of the new column);
  c's row takes the released escrow as well (below); a block without ticks skips D's row
  (the re-basing of D below zeroes it); c's row m comes after D's row of c (which reads
  P_cm), before the update's row m (the heading correction reads P_cm and P_mm); c's rows
  s_a, s_s come after the bias (before the update's entries that they read);
- qd, qw: the process noise of D (from the rounded rest variance of the last "prep" and the
  squared tick counts of the parts), of the random walks and of c;
- gate (a block with ticks): the innovation gate (FLAG_REJECTED, D re-based), the guard;
  P's column D kept for the update; rebase, fuse (a block without ticks): D re-based, the
  held rest block's P h, innovation and gain denominator (FLAG_FUSED), this block held;
- rank1:X, rank1c:X, rank1r:X: a row of the update (x_X, P's row X, K_X = (P h)_X / s),
  all of it, or of the rows of b and k first the state and the entries with b and k,
  later those with s_a, s_s, m and c; under the guard (a consider update) the rows of b, k and
  c keep their state and take only the terms of the rows the update corrects;
- recentre, recrest, recd: the regressor re-centred (b holds the bias now): x_b and P_bb,
  P_bk first, P's other rows of b after the update's rows they read;
- soft (stage 5): the bias in use beyond its own sd, the heading correction beyond
  sqrt(h^2 P_cc + h_m^2 min(P_cm^2 / P_mm, P_cc)) (gyro_odometry.SOFT_MISMATCH_SIGMAS); the
  new bias back-dated; the sd's base;
- learn: the gyro noise estimate takes in the block (not a rest block found rotating); prep (the last stage): the parts of
  the next block's rest test (also made by a recalibration).

Where it is not the float's arithmetic (docs/fixed_point.md, "gyro-odometry"):
- the stage delay: FLAG_FUSED and FLAG_REJECTED come at stage ODO_FLAG_STAGE = 4 (3
  samples late) and FLAG_GUARDED changes there; the bias in use, the heading correction and
  the P_cc share of the sd take effect at stage ODO_SOFT_STAGE = 5 (4 samples late). The
  new bias is back-dated: the yaw, the escrow and the block's sum of b_used are corrected
  as if it had been applied from the block's end (only the rate and bias outputs of those
  samples show the old one);
- c's prediction takes the bias the integrator actually subtracted (the sum of b_used_q
  over the integrated samples and b_used_q for each released one), not n_int b_used;
- the released escrow goes into c's prediction (F's row of c with the released samples,
  the walks' noise as the release carries it, its own process noise), where the float
  releases after the update: the same result (the update does not look at c, and the
  release's transform leaves h alone);
- the consider update sets only the terms that do not cancel; the rest test's spread is
  summed in another order from parts made at the previous block's end; D's process noise
  from the squared tick counts; the sd's base max(P_cc, 0) + floor^2 is summed at stage 5;
- reset_yaw during the stages also drops what they would still add to c (it empties both
  escrows as the float's does: the done block's was released or moved at "decide");
- the previous block's escrow's sum of u - u_ref is re-based at "recentre" (the float
  re-bases it at its block's end; it is read only at the next block's "decide");
- the integrator subtracts b_used rounded to a Q unit (clamped to +-2^28 Q), the output
  heading correction is c_out in 2^48 per turn, the heading's sd is in deg / 2^16.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec import xfloat as xf
from yawkit.host.spec.fixed import MASK48, shift
from yawkit.host.spec.fixed_format import (
    ODO_B_MAX,
    ODO_C48_MAX,
    ODO_MOVED,
    ODO_REST,
    ODO_ROWS,
    ODO_SD_FRAC_BITS,
    ODO_SD_MAX,
    ODO_STAGES,
    ODO_U_FRAC_BITS,
    RATE_FRAC_BITS,
    YAW_FRAC_BITS,
    OdoFormat,
    odo_format,
)
from yawkit.host.spec.gyro_odometry import (
    ARC_RATIO,
    FLAG_FUSED,
    FLAG_GUARDED,
    FLAG_HALTED,
    FLAG_REJECTED,
    FLAG_ROTATING,
    ROCK_BLOCKS,
    SA,
    SPIN_RATIO,
    SPLIT_WINDOW,
    SS,
    B,
    C,
    D,
    K,
    M,
)
from yawkit.host.spec.profile import Profile
from yawkit.host.spec.xfloat import XF

N_STATES = 7
ODO_FIELDS = ("yaw_bam", "bias_q", "rate_q", "yaw_sd_q16", "manoeuvre", "flags")
QUIET_MAX = 0xFFFF
GUARD_HELD = (B, K, C)          # the states a consider update leaves alone
V_D_STATES = (B, K, SA, SS, M)  # the states of F's row of D (OdoWork.vd)
V_C_STATES = (B, K)             # ... of c (OdoWork.vc)
RANK1_CORE = (B, K)             # the update's entries _t_rank1c takes (rows b, k)
RANK1_REST = (SA, SS, M, C)     # ... and _t_rank1r


def pidx(i: int, j: int) -> int:
    """The packed index of P[i, j] (upper triangle, row by row; of_pidx)."""
    if i > j:
        i, j = j, i
    return i * N_STATES - i * (i - 1) // 2 + (j - i)


@dataclass(frozen=True)
class OdoStep:
    """One step's output; the fields of of_output_t in the C."""
    yaw_bam: int      # uint32, 2^32 per turn: yaw - c_out
    bias_q: int       # int32 [LSB / 2^12]: -b_used, the correction in use
    rate_q: int       # int32 [LSB / 2^12]
    yaw_sd_q16: int   # uint32 [deg / 2^16]: the heading's 1-sigma
    manoeuvre: int
    flags: int


@dataclass
class OdoBlock:
    """A block's sums (of_block_t): filled sample by sample, then handed to the stages."""
    n: int = 0
    g_sum: int = 0            # sum of e = g - int(eps0) [LSB]
    g_isum: int = 0           # sum of i e
    g_sq: int = 0             # sum of e^2 [LSB^2] (uint64)
    u_sum: int = 0            # sum of u - u_ref [u units] (int64)
    u_int_sum: int = 0        # the same over the integrated samples
    n_int: int = 0
    bused_sum: int = 0        # sum of b_used_q over the integrated samples [Q] (int64)
    ticks: int = 0            # samples with a tick
    all_settled: bool = True
    e_arc: int = 0            # dR - dL [ticks] of arc, spin and edge samples
    e_spin: int = 0
    e_edge: int = 0
    x_ticks: int = 0          # dR + dL [ticks]
    last_diff: int = 0
    escrow_q: int = 0         # sum of the halted samples' rate_q [Q] (int64)
    escrow_n: int = 0
    escrow_u: int = 0         # sum of their u - u_ref (int64)


@dataclass
class OdoWork:
    """What the stages carry between ticks (of_work_t): the block's quantities in xfloat."""
    g_deg: XF = xf.ZERO       # the block's gyro turn [deg]
    e_deg: XF = xf.ZERO       # the encoders' turn [deg]
    var_block: XF = xf.ZERO   # the gyro's variance about a line [(deg/s)^2]
    d_incr: XF = xf.ZERO      # the predicted change of D [deg]
    # F's row of D without its 1, on b, k, s_a, s_s, m: n T [s], T sum(u - u_ref)
    # [s u], E_arc, E_spin [deg], X [m]
    vd: list[XF] = field(default_factory=lambda: [xf.ZERO] * 5)
    # F's row of c without its 1, on b, k, the released samples with the integrated ones:
    # (n_int + n_rel) T [s], T sum(u - u_ref) over them [s u]
    vc: list[XF] = field(default_factory=lambda: [xf.ZERO] * 2)
    sh: XF = xf.ZERO          # the re-centring's shift in xfloat [the regressor's unit]
    hold_var: XF = xf.ZERO    # the noise estimate a held block keeps [(deg/s)^2]
    ph: list[XF] = field(default_factory=lambda: [xf.ZERO] * N_STATES)   # the update's P h
    inv_s: XF = xf.ZERO       # 1 / (h P h + r)
    nu: XF = xf.ZERO          # the innovation [deg]
    shift: int = 0            # the regressor's re-centring [u units]
    release_u: int = 0        # the released escrows' sum of u - u_ref (both blocks')
    release_n: int = 0        # released samples of this block's escrow
    release_prev_n: int = 0   # ... of the previous block's
    learn: bool = False       # the noise estimate takes in var_block
    fuse: bool = False        # the held rest block is fused
    hold: bool = False        # this block is held (pending) after it
    update: bool = False      # the rank1 rows run (an update not rejected)


class GyroOdometryFixedFilter:
    """The gyro-odometry integer filter for one profile; step() takes one sample."""

    def __init__(self, profile: Profile, has_temp: bool = True):
        self.profile = profile
        self.z: OdoFormat = odo_format(profile, has_temp)
        self.k = {name: XF(*v) for name, v in self.z.xf.items()}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Power-on state (of_init)."""
        self.calib = mv.CalibrationSum(self.z.calib_samples)
        self.front = mv.Front(self.profile)
        self.eps0_q = 0
        self.yaw48 = 0
        self.turn_q = 0               # unwrapped net turn [Q x samples] (int64)
        self.split_ring = [(0, 0)] * SPLIT_WINDOW
        self.split_i = 0
        self.split_left = self.split_right = 0
        self._learning_reset()

    def _learning_reset(self) -> None:
        k = self.k
        self.x = [xf.ZERO] * N_STATES
        self.p = [xf.ZERO] * (N_STATES * (N_STATES + 1) // 2)
        for i, name in ((D, "p_d0"), (B, "p_b0"), (K, "p_k0"), (SA, "p_s0"), (SS, "p_s0"),
                        (M, "p_m0")):
            self.p[pidx(i, i)] = k[name]
        self.innov = xf.ZERO          # y - D [deg]
        self.u = 0                    # temperature: [LSB / 2^15]; time: samples since u_ref
        self.u_ref = 0
        self.u_started = False
        self.noise_var = k["noise0"]  # [(deg/s)^2] per sample
        self.quiet = 0
        self.settle_needed = self.z.settle
        self.quiet_blocks = self.z.quiet_blocks
        self.rotating = False
        self.guarded = False
        self.nis_ema = k["nis0"]
        self.rock_left = 0
        self.b_used = xf.ZERO         # [deg/s]
        self.b_used_q = 0             # the same in Q units, what the integrator subtracts
        self.c_out = xf.ZERO          # [deg]
        self.c_out48 = 0              # the same in 2^48 per turn (int64)
        self.sd_var0 = k["floor2"]    # the sd's base: max(P_cc, 0) + floor^2 [deg^2]
        self.pending = False
        self.pend_g = xf.ZERO
        self.pend_u = 0               # [u units] (int64)
        self.pend_var = xf.ZERO
        self.escrow_prev_q = 0
        self.escrow_prev_n = 0
        self.escrow_prev_u = 0        # their sum of u - u_ref, re-based at each re-centring
        self.acc = OdoBlock()         # the block being filled
        self.done = OdoBlock()        # the block the stages work on
        self.work = OdoWork()
        self.stage = 0                # the next stage to run (0: none)
        # the parts of the next rest test's spread (prep): n T x_b, r_var = n T^2 noise,
        # r_var + (n T)^2 (P_bb + q_b), P_kk + q_k, 2 n T P_bk
        self.rest_xb = self.rest_rvar = self.rest_s0 = self.rest_kk = self.rest_bk = xf.ZERO
        self._t_prep()

    def reset_yaw(self) -> None:
        """of_reset_yaw."""
        self.yaw48 = 0
        self.turn_q = 0
        self.x[C] = xf.ZERO
        for j in range(N_STATES):
            self.p[pidx(C, j)] = xf.ZERO
        self.c_out = xf.ZERO
        self.c_out48 = 0
        self.sd_var0 = self.k["floor2"]
        # the halted samples before the reset belong to the old heading: both escrows
        # emptied (the done block's was released or moved to the previous one already)
        a = self.acc
        a.escrow_q = a.escrow_n = a.escrow_u = 0
        self.escrow_prev_q = self.escrow_prev_n = self.escrow_prev_u = 0
        # the stages still to run add nothing to c: the float's reset comes after its
        # block's end, which the stages carry out later
        d, w = self.done, self.work
        d.n_int = d.u_int_sum = d.bused_sum = 0
        w.release_n = w.release_prev_n = 0
        w.vc[0] = w.vc[1] = w.ph[C] = xf.ZERO

    def recalibrate(self) -> None:
        """of_recalibrate."""
        self.calib.restart()
        self.yaw48 = 0
        self.turn_q = 0
        self._learning_reset()

    # ------------------------------------------------------------------ step
    def step(self, gyro_lsb: int, d_left_ticks: int, d_right_ticks: int,
             temp_lsb: int = 0) -> OdoStep:
        return OdoStep(*self._step(int(gyro_lsb), int(d_left_ticks), int(d_right_ticks),
                                   int(temp_lsb)))

    def _step(self, g: int, d_left: int, d_right: int, temp: int = 0) -> tuple[int, ...]:
        z = self.z
        # 0. Inputs, oriented; the encoder window (the manoeuvre class is an output only).
        g, d_left, d_right, flags, manoeuvre = self.front.feed(g, d_left, d_right)
        self._split_feed(d_left, d_right)

        # 1. Start-up calibration.
        if not self.calib.done:
            if self.calib.add(g):
                self.eps0_q = shift(self.calib.total_lsb, z.eps0_shift)
            return (0, 0, 0, 0, manoeuvre, flags | mv.FLAG_CALIBRATING)

        # 2. The drift regressor.
        if z.use_temp:
            target = shift(temp, ODO_U_FRAC_BITS)
            if not self.u_started:
                self.u = self.u_ref = target
            else:
                self.u += shift(target - self.u, -z.temp_lag_log2)
        elif self.u_started:
            self.u += 1
        self.u_started = True
        du = self.u - self.u_ref
        e_lsb = g - (self.eps0_q >> RATE_FRAC_BITS)
        a = self.acc

        # 3. Rest from the samples since the last tick.
        diff, total = d_right - d_left, d_right + d_left
        if d_left or d_right:
            self.quiet = 0
            spin = abs(diff) > abs(total)
            self.settle_needed = z.settle_spin if spin else z.settle
            a.ticks += 1
        elif self.quiet < QUIET_MAX:
            self.quiet += 1
        if self.quiet < self.settle_needed:
            a.all_settled = False
        halted = self.quiet >= z.halt and not self.rotating

        # 4. Block sums.
        a.g_sum += e_lsb
        a.g_isum += a.n * e_lsb
        a.g_sq += e_lsb * e_lsb
        a.u_sum += du
        part = self._split_part()
        if part == SS:
            a.e_spin += diff
        elif part == SA:
            a.e_arc += diff
        else:
            a.e_edge += diff
        a.x_ticks += total
        a.last_diff = diff
        a.n += 1

        # 5. Integration with the bias in use.
        rate_q = g * (1 << RATE_FRAC_BITS) - self.eps0_q - self.b_used_q
        if halted:
            flags |= FLAG_HALTED
            a.escrow_q += rate_q
            a.escrow_n += 1
            a.escrow_u += du
        else:
            self._integrate(rate_q)
            a.n_int += 1
            a.u_int_sum += du
            a.bused_sum += self.b_used_q

        # 6. The block's end: handed to the stages, one a tick from this sample on.
        if a.n == z.block_samples:
            while self.stage:
                flags |= self._run_stage()
            self._block_handover()
        if self.stage:
            flags |= self._run_stage()
        yaw_out = ((self.yaw48 - self.c_out48) & MASK48) >> YAW_FRAC_BITS
        return (yaw_out, -self.b_used_q, rate_q, self._yaw_sd(), manoeuvre,
                flags | (FLAG_GUARDED if self.guarded else 0))

    def _integrate(self, rate_sum_q: int) -> None:
        self.yaw48 = (self.yaw48 + rate_sum_q * self.z.yaw_k) & MASK48
        self.turn_q += rate_sum_q

    def _yaw_sd(self) -> int:
        """sqrt(max(P_cc, 0) + floor^2 + (sigma_scale turn)^2) [deg / 2^16]."""
        scaled = xf.mul(xf.from_int(self.turn_q), self.k["sd_turn"])
        var = xf.add(self.sd_var0, xf.mul(scaled, scaled))
        return xf.to_fixed(xf.sqrt(var), ODO_SD_FRAC_BITS, ODO_SD_MAX)

    # ------------------------------------------------------------------ encoder split
    def _split_feed(self, d_left: int, d_right: int) -> None:
        old_left, old_right = self.split_ring[self.split_i]
        self.split_ring[self.split_i] = (d_left, d_right)
        self.split_i = (self.split_i + 1) % SPLIT_WINDOW
        self.split_left += d_left - old_left
        self.split_right += d_right - old_right

    def _split_part(self) -> int:
        diff = abs(self.split_right - self.split_left)
        total = abs(self.split_right + self.split_left)
        if diff > SPIN_RATIO * total:
            return SS
        if ARC_RATIO * diff < total:
            return SA
        return D

    # ------------------------------------------------------------------ block
    def _block_handover(self) -> None:
        """The filled block goes to the stages; the regressor is re-centred to now (its
        integer part: the next block's u - u_ref starts here, as the float's)."""
        self.done, self.acc = self.acc, OdoBlock()
        if self.z.use_temp:
            self.work = OdoWork(shift=self.u - self.u_ref)
            self.u_ref = self.u
        else:
            self.work = OdoWork(shift=self.u)
            self.u = 0
        self.stage = 1

    def _run_stage(self) -> int:
        """The next stage's tasks (fixed_format.ODO_MOVED or ODO_REST); their flags."""
        stage = self.stage
        self.stage = 0 if stage == ODO_STAGES else stage + 1
        flags = 0
        for task in (ODO_MOVED if self.done.ticks else ODO_REST)[stage - 1]:
            name, _, row = task.partition(":")
            fn = getattr(self, "_t_" + name)
            flags |= fn(ODO_ROWS.index(row)) if row else fn()
        return flags

    def _i64k(self, v: int, name: str) -> XF:
        """An integer times the constant name (of_i64_k)."""
        return xf.mul(xf.from_int(v), self.k[name])

    def _v_d(self) -> list[tuple[int, XF]]:
        """F's row of D without its 1, (state, value)."""
        return list(zip(V_D_STATES, self.work.vd))

    def _v_c(self) -> list[tuple[int, XF]]:
        """F's row of c without its 1, (state, value)."""
        return list(zip(V_C_STATES, self.work.vc))

    def _row(self, t: int, r: int, a: list[tuple[int, XF]]) -> None:
        """One row of P := A P A^T, A = I + e_t a^T (a sparse, a_t = 0; of_row): P_rt +=
        a . P_r. Row t first (P_tt then holds P's new column t at t), then every other row
        (P_it, the new column), then row t again (P_tt += a . the new column)."""
        p = self.p
        acc = p[pidx(r, t)]
        for j, v in a:
            acc = xf.add(acc, xf.mul(v, p[pidx(r, j)]))
        p[pidx(r, t)] = acc

    def _t_decide(self) -> int:
        """Stage 1 (the block's last sample): the block's gyro turn; what the block is
        (moved, settled rest, rotation) and the integer consequences now (halting, escrow
        integrated, the rest flags), as the float decides them at this sample."""
        blk, w = self.done, self.work
        g_q = blk.g_sum * (1 << RATE_FRAC_BITS) - blk.n * (self.eps0_q & ((1 << RATE_FRAC_BITS) - 1))
        w.g_deg = self._i64k(g_q, "t_per_q")
        if blk.ticks:
            self._release(blk.escrow_n, blk.escrow_q, blk.escrow_u, current=True)
            self._release(self.escrow_prev_n, self.escrow_prev_q, self.escrow_prev_u,
                          current=False)
            self.pending = False
            if self.rotating:
                self.quiet_blocks = 0
            return 0
        if blk.all_settled:
            return self._rest_block()
        self._release(blk.escrow_n, blk.escrow_q, blk.escrow_u, current=True)
        self.escrow_prev_q, self.escrow_prev_n, self.escrow_prev_u = 0, 0, 0
        self.pending = False
        return 0

    def _rest_block(self) -> int:
        """A settled block without ticks: the gyro confirms rest, or reports a rotation.
        Its residual from b and k; the spread r_var + h P h (h = [0, nT, T U, 0...], P
        with the process noise, which the prediction and the re-basing of D leave alone but
        for it) as rest_s0 + h_k (h_k (P_kk + q_k) + 2 nT P_bk), only when the residual
        exceeds the rotation's minimum; the fusion of the held block follows later."""
        k, x, blk, w = self.k, self.x, self.done, self.work
        h_k = self._i64k(blk.u_sum, "u_t")
        resid = xf.sub(w.g_deg, xf.add(self.rest_xb, xf.mul(h_k, x[K])))
        rotating = xf.gt(xf.absolute(resid), k["rot_min"])
        if rotating:
            spread = xf.add(self.rest_s0,
                            xf.mul(h_k, xf.add(xf.mul(h_k, self.rest_kk), self.rest_bk)))
            rotating = xf.gt(xf.mul(resid, resid), xf.mul(k["rest2"], spread))
        flags = 0
        if rotating:
            # A rotation without wheels: integrate what was halted, fuse nothing for a while.
            self.rotating = True
            self.quiet_blocks = 0
            self._release(blk.escrow_n, blk.escrow_q, blk.escrow_u, current=True)
            self._release(self.escrow_prev_n, self.escrow_prev_q, self.escrow_prev_u,
                          current=False)
            self.pending = False
            flags |= FLAG_ROTATING
        else:
            self.quiet_blocks = min(self.quiet_blocks + 1, 255)
            if self.rotating and self.quiet_blocks >= self.z.quiet_blocks:
                self.rotating = False
            # The previous block's halted samples were at rest after all.
            self.escrow_prev_q, self.escrow_prev_n = blk.escrow_q, blk.escrow_n
            self.escrow_prev_u = blk.escrow_u     # re-based by "recentre"
            w.fuse = self.pending and not self.rotating
            w.hold, w.hold_var = not self.rotating, self.noise_var
            self.pending = False      # until "fuse" has fused the held one
        w.learn = not rotating        # a rotating block's variance is not the noise's
        return flags

    def _t_terms(self) -> int:
        """The encoders' turn and its arc and spin parts [deg]; whether the noise estimate
        takes a motion block in (a smooth one)."""
        k, blk, w = self.k, self.done, self.work
        w.vd[2] = self._i64k(blk.e_arc, "tick_deg")
        w.vd[3] = self._i64k(blk.e_spin, "tick_deg")
        w.e_deg = self._i64k(blk.e_arc + blk.e_spin + blk.e_edge, "tick_deg")
        if blk.ticks:
            w.learn = blk.e_spin == 0 and xf.lt(xf.absolute(w.e_deg), k["smooth"])
        return 0

    def _t_var(self) -> int:
        """The gyro's variance in the block about a line (6d's measurement)."""
        self.work.var_block = self._block_variance()
        return 0

    def _t_v(self) -> int:
        """F's rows of D (n T, T sum(u - u_ref), X) and of c with the released samples; the
        re-centring's shift in xfloat."""
        blk, w = self.done, self.work
        w.vd[0] = self.k["nt"]
        w.vd[1] = self._i64k(blk.u_sum, "u_t")
        w.vd[4] = self._i64k(blk.x_ticks, "half_tick_m")
        w.vc[0] = self._i64k(blk.n_int + w.release_n + w.release_prev_n, "t")
        w.vc[1] = self._i64k(blk.u_int_sum + w.release_u, "u_t")
        w.sh = self._i64k(w.shift, "u_unit")
        return 0

    def _t_xd(self) -> int:
        """6a: D predicted."""
        x = self.x
        d_incr = xf.ZERO
        for j, v in self._v_d():
            d_incr = xf.add(d_incr, xf.mul(v, x[j]))
        self.work.d_incr = d_incr
        x[D] = xf.add(x[D], d_incr)
        return 0

    def _t_xc(self) -> int:
        """6a: c predicted, with the bias the integrator subtracted (b_used_q for each
        released sample)."""
        x, blk, w = self.x, self.done, self.work
        c_incr = xf.ZERO
        for j, v in self._v_c():
            c_incr = xf.add(c_incr, xf.mul(v, x[j]))
        bias_q = blk.bused_sum + (w.release_n + w.release_prev_n) * self.b_used_q
        x[C] = xf.sub(xf.add(x[C], c_incr), self._i64k(bias_q, "t_per_q"))
        return 0

    def _t_drow(self, r: int) -> int:
        """6a: row r of P's prediction by F's row of D."""
        self._row(D, r, self._v_d())
        return 0

    def _t_crow(self, r: int) -> int:
        """6a: row r of P's prediction by F's row of c (the released samples in it)."""
        self._row(C, r, self._v_c())
        return 0

    def _t_qd(self) -> int:
        """6a: D's process noise (a block with ticks): the gyro's over the block, the arc,
        spin and edge parts' (from their squared tick counts), the rocking after a spin."""
        k, p, blk = self.k, self.p, self.done
        q_d = xf.add(self.rest_rvar, self._i64k(blk.e_arc * blk.e_arc, "slip2"))
        q_d = xf.add(q_d, self._i64k(blk.e_spin * blk.e_spin, "scrub2"))
        q_d = xf.add(q_d, self._i64k(blk.e_edge * blk.e_edge, "edge2"))
        if self.rock_left:
            q_d = xf.add(q_d, k["rock2"])
        p[pidx(D, D)] = xf.add(p[pidx(D, D)], q_d)
        return 0

    def _t_qw(self) -> int:
        """6a: the random walks' process noise and c's (the integrated and released
        samples); the walks as the release's transform R carries them (the float releases
        after the block's prediction: R (F P F^T + Q) R^T, R = I + e_c r^T, r = [n_rel T,
        T U_rel] on b, k: Q's c entries gain r_b q_b, r_k q_k and r_b^2 q_b + r_k^2 q_k);
        the rocking noise's blocks counted."""
        k, p, blk, w = self.k, self.p, self.done, self.work
        for i, name in ((B, "q_b"), (K, "q_k"), (SA, "q_s"), (SS, "q_s"), (M, "q_m")):
            p[pidx(i, i)] = xf.add(p[pidx(i, i)], k[name])
        n_rel = w.release_n + w.release_prev_n
        cc = xf.add(p[pidx(C, C)], xf.mul(self._i64k(blk.n_int + n_rel, "t2"), self.noise_var))
        if n_rel:
            for j, r, name in ((B, self._i64k(n_rel, "t"), "q_b"),
                               (K, self._i64k(w.release_u, "u_t"), "q_k")):
                rq = xf.mul(r, k[name])
                p[pidx(C, j)] = xf.add(p[pidx(C, j)], rq)
                cc = xf.add(cc, xf.mul(r, rq))
        p[pidx(C, C)] = cc
        if self.rock_left:
            self.rock_left -= 1
        if blk.e_spin:
            self.rock_left = ROCK_BLOCKS
        return 0

    def _t_gate(self) -> int:
        """6b: the gyro-minus-encoder heading observes D: the gate (a rejected block
        re-bases D), the guard; the update's P h (P's column D), 1 / s and innovation."""
        k, p, blk, w = self.k, self.p, self.done, self.work
        self.innov = xf.sub(xf.sub(xf.add(self.innov, w.g_deg), w.e_deg), w.d_incr)
        r = xf.add(k["r_quant"], self._i64k(blk.last_diff * blk.last_diff, "skew2"))
        s = xf.add(p[pidx(D, D)], r)
        nu = self.innov
        w.inv_s = inv_s = xf.div(k["one"], s)
        nis = xf.mul(xf.mul(nu, nu), inv_s)
        if xf.gt(nis, k["gate2"]):
            # A slip burst or a bump: the block lands in D, not in the bias.
            self._rebase_d()
            return FLAG_REJECTED
        self.nis_ema = xf.add(self.nis_ema, xf.mul(
            xf.sub(xf.minimum(nis, k["nis_clip"]), self.nis_ema), k["guard_alpha"]))
        if xf.gt(self.nis_ema, k["guard_on"]):
            self.guarded = True
        elif xf.lt(self.nis_ema, k["guard_off"]):
            self.guarded = False
        w.ph = [p[pidx(i, D)] for i in range(N_STATES)]
        w.nu, w.update = nu, True
        return 0

    def _t_rebase(self) -> int:
        """6c: no tick: D follows the gyro (re-based); the held rest block's P h (h = [0,
        nT, T U, 0...], U its sum of u - u_ref) when it is fused."""
        self._rebase_d()
        if self.work.fuse:
            p, h_b, h_k = self.p, self.k["nt"], self._i64k(self.pend_u, "u_t")
            self.work.ph = [xf.add(xf.mul(p[pidx(i, B)], h_b), xf.mul(p[pidx(i, K)], h_k))
                            for i in range(N_STATES)]
        return 0

    def _t_fuse(self) -> int:
        """6c: the held rest block's gyro turn observes the bias: its innovation and 1 / s
        (FLAG_FUSED); then this block is held in its place."""
        k, x, w = self.k, self.x, self.work
        flags = 0
        if w.fuse:
            h_b, h_k = k["nt"], self._i64k(self.pend_u, "u_t")
            r_var = xf.mul(k["nt2"], self.pend_var)
            s = xf.add(xf.add(xf.mul(h_b, w.ph[B]), xf.mul(h_k, w.ph[K])), r_var)
            w.nu = xf.sub(self.pend_g, xf.add(xf.mul(h_b, x[B]), xf.mul(h_k, x[K])))
            w.inv_s, w.update = xf.div(k["one"], s), True
            flags = FLAG_FUSED
        if w.hold:
            self.pending = True
            self.pend_g, self.pend_u, self.pend_var = w.g_deg, self.done.u_sum, w.hold_var
        return flags

    def _rank1(self, i: int, cols: tuple[int, ...], with_x: bool) -> None:
        """Row i of the update with gain K = P h / s, its entries j >= i in cols: P_ij -=
        K_i (P h)_j; with_x: x_i += K_i nu (D's row also leaves the innovation not yet in
        D). A consider update (the guard, a block with ticks) keeps b, k and c: their rows
        take only -K_j (P h)_i for the states j it corrects (the terms of P - K h P -
        P h K^T + K s K^T that do not cancel)."""
        p, x, w = self.p, self.x, self.work
        if not w.update:
            return
        held = GUARD_HELD if self.done.ticks and self.guarded else ()
        cols = tuple(j for j in cols if j >= i)
        if i not in held:
            gain = xf.mul(w.ph[i], w.inv_s)
            if with_x:
                x[i] = xf.add(x[i], xf.mul(gain, w.nu))
                if i == D and self.done.ticks:
                    self.innov = xf.sub(w.nu, xf.mul(gain, w.nu))
            for j in cols:
                p[pidx(i, j)] = xf.sub(p[pidx(i, j)], xf.mul(gain, w.ph[j]))
        else:
            for j in cols:
                if j not in held:
                    p[pidx(i, j)] = xf.sub(p[pidx(i, j)],
                                           xf.mul(xf.mul(w.ph[j], w.inv_s), w.ph[i]))

    def _t_rank1(self, i: int) -> int:
        """6b / 6c: row i of the update, all of it (_rank1)."""
        self._rank1(i, tuple(range(N_STATES)), True)
        return 0

    def _t_rank1c(self, i: int) -> int:
        """6b / 6c: row i (b or k) of the update, what the bias in use and the rest test
        need first: x_i and the entries with b and k."""
        self._rank1(i, RANK1_CORE, True)
        return 0

    def _t_rank1r(self, i: int) -> int:
        """6b / 6c: the rest of row i (b or k): the entries with s_a, s_s, m and c."""
        self._rank1(i, RANK1_REST, False)
        return 0

    def _t_learn(self) -> int:
        """6d: the gyro noise estimate takes in the block (after the block was used)."""
        w = self.work
        if w.learn:
            self.noise_var = xf.add(self.noise_var, xf.mul(
                xf.sub(w.var_block, self.noise_var), self.k["noise_alpha"]))
        return 0

    def _recentre_rows(self, rows: tuple[int, ...]) -> None:
        """Rows of P's re-centring (P := A P A^T, A = I + s e_b e_k^T), s the shift."""
        w = self.work
        if w.shift:
            for r in rows:
                self._row(B, r, [(K, w.sh)])

    def _t_recentre(self) -> int:
        """6e: the regressor re-centred (b holds the bias now): x_b += s k, P_bb and P_bk
        by A = I + s e_b e_k^T (its rows b, k, b); the regressor's sums of the held block
        and of the previous block's escrow."""
        w = self.work
        if w.shift:
            self.x[B] = xf.add(self.x[B], xf.mul(w.sh, self.x[K]))
        self._recentre_rows((B, K, B))
        if self.pending:
            self.pend_u -= self.z.block_samples * w.shift
        self.escrow_prev_u -= self.escrow_prev_n * w.shift
        return 0

    def _t_recrest(self) -> int:
        """6e: the re-centring's rows s_a, s_s, m and c of P (after the update's rows b and
        k: they read P_ib and P_ik)."""
        self._recentre_rows((SA, SS, M, C))
        return 0

    def _t_recd(self) -> int:
        """6e: the re-centring's row D of P (after the update's row D)."""
        self._recentre_rows((D,))
        return 0

    def _t_soft(self) -> int:
        """6e: the bias in use beyond its own sd, the heading correction beyond sqrt(h^2
        P_cc + h_m^2 min(P_cm^2 / P_mm, P_cc)) (the part of its sd that the mismatch
        explains held back by h_m more; 0 for P_mm <= 0); the new bias back-dated; the
        sd's base."""
        k, p = self.k, self.p
        self.b_used = xf.soft(self.x[B], xf.mul(k["soft_bias"], xf.sqrt(p[pidx(B, B)])))
        p_cc, p_mm, p_cm = xf.maximum(p[pidx(C, C)], xf.ZERO), p[pidx(M, M)], p[pidx(C, M)]
        explained = xf.div(xf.mul(p_cm, p_cm), p_mm) if xf.gt(p_mm, xf.ZERO) else xf.ZERO
        thr2 = xf.add(xf.mul(k["soft_heading2"], p_cc),
                      xf.mul(k["soft_mismatch2"], xf.minimum(explained, p_cc)))
        self.c_out = xf.soft(self.x[C], xf.sqrt(thr2))
        b_old_q = self.b_used_q
        self.b_used_q = xf.to_fixed(xf.mul(self.b_used, k["q_per_dps"]), 0, ODO_B_MAX)
        self._backdate(self.b_used_q - b_old_q)
        self.c_out48 = xf.to_fixed(xf.mul(self.c_out, k["deg_to_48"]), 0, ODO_C48_MAX)
        self.sd_var0 = xf.add(p_cc, k["floor2"])
        return 0

    def _t_prep(self) -> int:
        """The parts of the next block's rest test that do not depend on it (x_b, P_bb,
        P_bk, P_kk and the noise estimate as the block's end leaves them)."""
        k, p = self.k, self.p
        self.rest_xb = xf.mul(k["nt"], self.x[B])
        self.rest_rvar = xf.mul(k["nt2"], self.noise_var)
        self.rest_s0 = xf.add(self.rest_rvar, xf.mul(k["nt_sq"], xf.add(p[pidx(B, B)], k["q_b"])))
        self.rest_kk = xf.add(p[pidx(K, K)], k["q_k"])
        self.rest_bk = xf.mul(k["two_nt"], p[pidx(B, K)])
        return 0

    def _backdate(self, delta_q: int) -> None:
        """The new bias in use as if it had been applied from the block's end, as the
        float applies it: the samples of the block being filled took the old one, so the
        yaw, the net turn, their sum of b_used and the escrow are corrected by delta_q
        [Q units] per sample (the rate output of those samples stays what it was)."""
        if delta_q:
            a = self.acc
            self._integrate(-delta_q * a.n_int)
            a.bused_sum += delta_q * a.n_int
            a.escrow_q -= delta_q * a.escrow_n

    def _block_variance(self) -> XF:
        """The gyro's per-sample variance about a fitted line [(deg/s)^2], clipped at
        9 x the noise estimate: the residual sum of squares from exact integer sums
        (A (n^2 - 1) - 3 T2^2 with A = n sum e^2 - (sum e)^2, T2 = 2 sum i e - (n - 1)
        sum e; an offset of e, the fraction of eps0, leaves it unchanged)."""
        blk, n = self.done, self.done.n
        a = n * blk.g_sq - blk.g_sum * blk.g_sum
        t2 = 2 * blk.g_isum - (n - 1) * blk.g_sum
        rss = a * (n * n - 1) - 3 * t2 * t2            # >= 0, exact in int64
        var = xf.mul(xf.from_int(rss), self.k["var_c"])
        return xf.minimum(var, xf.mul(self.k["nine"], self.noise_var))

    def _release(self, n_samples: int, rate_sum_q: int, u_sum: int, current: bool) -> None:
        """Escrowed samples integrated after all (they were not at rest): their yaw now,
        their share of c and P in c's prediction (release_u: the sum of u - u_ref of both
        escrows); current: this block's escrow (released first), else the previous
        block's, which is then emptied."""
        if n_samples:
            self._integrate(rate_sum_q)
        if current:
            self.work.release_n, self.work.release_u = n_samples, u_sum
        else:
            self.work.release_prev_n = n_samples
            self.work.release_u += u_sum
            self.escrow_prev_q, self.escrow_prev_n, self.escrow_prev_u = 0, 0, 0

    def _rebase_d(self) -> None:
        """D := the measurement; no correlation with the rest of the state."""
        self.x[D] = xf.add(self.x[D], self.innov)
        self.innov = xf.ZERO
        for j in range(N_STATES):
            self.p[pidx(D, j)] = xf.ZERO
        self.p[pidx(D, D)] = self.k["r_quant"]

    # ------------------------------------------------------------------ logs
    def run_arrays(self, gyro_lsb: Sequence[int] | np.ndarray, d_left: Sequence[int] | np.ndarray,
                   d_right: Sequence[int] | np.ndarray,
                   temp_lsb: Sequence[int] | np.ndarray | None = None) -> dict[str, list[int]]:
        """Every output field per sample, from the current state."""
        n = len(gyro_lsb)
        temps = np.zeros(n, dtype=np.int64) if temp_lsb is None else np.asarray(temp_lsb)
        rows = [self._step(g, dl, dr, tc) for g, dl, dr, tc in
                zip(np.asarray(gyro_lsb).tolist(), np.asarray(d_left).tolist(),
                    np.asarray(d_right).tolist(), temps.tolist())]
        cols = list(zip(*rows)) if rows else [() for _ in ODO_FIELDS]
        return {name: list(col) for name, col in zip(ODO_FIELDS, cols)}

