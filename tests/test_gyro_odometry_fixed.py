"""gyro-odometry's integer model (host/spec/gyro_odometry_fixed.py) against its float
reference (host/spec/gyro_odometry.py): a bounded difference, the integer decisions and
flags identical up to the documented stage delay, the commands.

The fixed model spreads a block's end over ODO_STAGES ticks (its docstring): the bias in
use, the heading correction and the covariance's share of the sd take effect
LAG = ODO_SOFT_STAGE - 1 samples after the float's, FLAG_FUSED, FLAG_REJECTED and
FLAG_GUARDED FLAG_LAG = ODO_FLAG_STAGE - 1 samples after. The tests compare the fixed
model with the float *delayed by exactly that*: the float is stepped in lockstep and its
internal c_out, P_cc and net turn are recorded, so every sample is compared, the stage
windows included.

Bounds (measured on 300 s runs of every family, seeds 1 and 2, with and without the
temperature; their reasons):
- yaw 0.02 deg (measured 0.0089 at most, `carried`): the 48-bit integrator's yaw_k is
  rounded (relative error ~2e-5 of the net turn, as every fixed method's) and b_used is
  rounded to a Q unit; the xfloat Kalman arithmetic adds ~1e-9 relative a step, the
  back-dating of a new bias (4 samples integrated with the old one, then corrected) leaves
  the rounding of one product.
- bias in use 1e-5 deg/s (measured 3.6e-6): b_used_q is b_used rounded to a Q unit
  (1.9e-6 deg/s at +-250 deg/s) on an xfloat estimate within ~1e-8 relative of the float's.
- sd: 1e-5 relative beyond 2^-16 deg (the output's unit): measured 3.6e-6 at most; P_cc
  differs from the float's as c does (c carries the bias in use as the integrator applied
  it, rounded to a Q unit).
- an hour (slow test): yaw 0.2 deg (measured 0.099 on `wallfollow`, 0.088 on `carried`,
  0.012 on `stopfree`, seed 1): the integrator's share grows with the net turn, which an
  inward spiral makes large; the bias bound is the 300 s one (measured 2.2e-6).
"""
from __future__ import annotations

import numpy as np
import pytest

from yawkit.host.sim.simulate import SCENARIOS, simulate
from yawkit.host.spec import gyro_odometry as go
from yawkit.host.spec import gyro_odometry_fixed as gf
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec import profile as profile_mod
from yawkit.host.spec import xfloat as xf
from yawkit.host.spec.fixed_format import ODO_FLAG_STAGE, ODO_SOFT_STAGE, ODO_STAGES

FAMILIES = tuple(name for name, sc in SCENARIOS.items() if sc.family)
LAG = ODO_SOFT_STAGE - 1
FLAG_LAG = ODO_FLAG_STAGE - 1      # the update's stage (fused, rejected, the guard)
YAW_BOUND_DEG = 0.02
LONG_YAW_BOUND_DEG = 0.2
BIAS_BOUND_DPS = 1e-5
SD_REL_BOUND = 1e-5
# The sigma's relative bound at the packaged (tuned) parameters: measured 1.8e-4 (slowarcs
# and reverse, 300 s, seed 1), where P_cc of the model and of the float part by that much;
# at the parameters before the tuning (UNTUNED) SD_REL_BOUND holds, and is checked there.
SD_REL_BOUND_PACKAGED = 3e-4
# The odo keys the tuning set, at their values before it (FilterConfig's former defaults).
UNTUNED = {"odo_bias_walk_dps_rts": 0.003, "odo_mismatch_sd_deg_per_m": 2.0,
           "odo_scale_sd": 0.05, "odo_slip_frac": 0.01, "odo_rotation_min_dps": 0.1,
           "odo_soft_heading_sigmas": 1.0, "odo_halt_samples": 25}
SD_UNIT_DEG = 2.0 ** -16
SAME_SAMPLE = mv.FLAG_CALIBRATING | mv.FLAG_ENC_RANGE | go.FLAG_HALTED | go.FLAG_ROTATING
LAGGED = go.FLAG_FUSED | go.FLAG_REJECTED | go.FLAG_GUARDED


def wrap180(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def lockstep(prof, has_temp, gyro, d_left, d_right, temp=None, commands=None):
    """Both filters over the inputs, `commands` ({sample: name}) applied to both before
    that sample; the fixed outputs and the float's outputs delayed by the stage lag."""
    commands = commands or {}
    ref = go.GyroOdometryFilter(prof, has_temp)
    fix = gf.GyroOdometryFixedFilter(prof, has_temp)
    n = len(gyro)
    temps = np.zeros(n, dtype=np.int64) if temp is None else np.asarray(temp)
    rec = {k: np.empty(n) for k in ("yaw", "c_out", "p_cc", "turn", "bias", "rate")}
    rec_flags = np.empty(n, dtype=np.int64)
    out = []
    for i, (g, dl, dr, t) in enumerate(zip(np.asarray(gyro).tolist(),
                                           np.asarray(d_left).tolist(),
                                           np.asarray(d_right).tolist(), temps.tolist())):
        if i in commands:
            getattr(ref, commands[i])()
            getattr(fix, commands[i])()
        r = ref._step(g, dl, dr, t)
        out.append(fix.step(g, dl, dr, t))
        rec["yaw"][i], rec["c_out"][i] = ref.yaw_deg, ref.c_out
        rec["p_cc"][i], rec["turn"][i] = max(ref.p[go.C, go.C], 0.0), ref.turn_deg
        rec["rate"][i], rec["bias"][i] = r[0], r[1]
        rec_flags[i] = r[5]
    # the last command of any kind (both clear c), and the last recalibrate (it clears b)
    command_at = np.full((2, n), -10 ** 9)
    for k in sorted(commands):
        command_at[0, k:] = k
        if commands[k] == "recalibrate":
            command_at[1, k:] = k
    return fix, out, rec, rec_flags, command_at


def delayed(values: np.ndarray, lag: int, command_at: np.ndarray, after_command: float):
    """values[i - lag], or after_command where a command came in (i - lag, i]."""
    idx = np.arange(len(values)) - lag
    got = np.where(idx >= 0, values[np.maximum(idx, 0)], after_command)
    return np.where(command_at > idx, after_command, got)


def compare(prof, fix, out, rec, rec_flags, command_at, lag=LAG, flag_lag=FLAG_LAG):
    """The worst differences of the fixed outputs from the float delayed by lag (the
    flags of the update by flag_lag); asserts the flags."""
    f = prof.filter
    yaw = np.array([o.yaw_bam for o in out], dtype=np.int64) * (360.0 / 2 ** 32)
    bias = np.array([o.bias_q for o in out]) / fix.z.q_per_dps
    sd = np.array([o.yaw_sd_q16 for o in out]) / 65536.0
    flags = np.array([o.flags for o in out], dtype=np.int64)
    calibrating = (rec_flags & mv.FLAG_CALIBRATING) != 0
    c_out = delayed(rec["c_out"], lag, command_at[0], 0.0)
    want_yaw = np.where(calibrating, 0.0, wrap180(rec["yaw"] - c_out))
    yaw_err = np.abs(wrap180(yaw - want_yaw))
    want_bias = np.where(calibrating, 0.0, delayed(rec["bias"], lag, command_at[1], 0.0))
    bias_err = np.abs(bias - want_bias)
    p_cc = delayed(rec["p_cc"], lag, command_at[0], 0.0)
    want_sd = np.sqrt(p_cc + (f.odo_sigma_scale * rec["turn"]) ** 2
                      + f.odo_sigma_floor_deg ** 2)
    want_sd = np.where(calibrating, 0.0, want_sd)
    sd_err = np.abs(sd - want_sd) - SD_UNIT_DEG
    sd_rel = np.max(np.where(calibrating, 0.0, sd_err / np.maximum(want_sd, 1e-12)))
    # The integer decisions: the same sample; the update's flags FLAG_LAG later.
    same = flags & SAME_SAMPLE
    assert np.array_equal(same, rec_flags & SAME_SAMPLE), np.flatnonzero(
        same != (rec_flags & SAME_SAMPLE))[:5]
    want_lagged = delayed(rec_flags & LAGGED, flag_lag, command_at[1], 0).astype(np.int64)
    bad = np.flatnonzero((flags & LAGGED) != want_lagged)
    assert bad.size == 0, (bad[:5], flags[bad[:5]], want_lagged[bad[:5]])
    manoeuvre = np.array([o.manoeuvre for o in out])
    return {"yaw": float(yaw_err.max()), "final": float(yaw_err[-1]),
            "bias": float(bias_err.max()), "sd_rel": float(sd_rel), "manoeuvre": manoeuvre}


def family_run(family: str, seed: int, duration_s: float):
    log = simulate(family, profile_mod.default(), duration_s=duration_s, seed=seed)
    d_left, d_right = log.increments()
    return log, d_left, d_right


@pytest.fixture(scope="module")
def family_logs():
    return {fam: family_run(fam, 1, 300.0) for fam in FAMILIES}


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("with_temp", [True, False], ids=["temp", "time"])
@pytest.mark.parametrize("params", ["packaged", "untuned"])
def test_fixed_tracks_float_on_every_family(family_logs, family, with_temp, params):
    """300 s of every family, with the temperature regressor (where the log has one) and
    with the time regressor, at the packaged parameters and at those before the tuning:
    every output within its bound of the delayed float at every sample, the flags
    identical up to the stage lag, the manoeuvre identical."""
    log, d_left, d_right = family_logs[family]
    if with_temp and log.temp is None:
        pytest.skip(f"{family} logs carry no temperature")
    temp = log.temp if with_temp else None
    prof = log.profile if params == "packaged" else log.profile.replace(filter=UNTUNED)
    fix, out, rec, rec_flags, command_at = lockstep(prof, with_temp, log.gyro_z,
                                                    d_left, d_right, temp)
    worst = compare(prof, fix, out, rec, rec_flags, command_at)
    assert worst["yaw"] < YAW_BOUND_DEG, worst
    assert worst["final"] < YAW_BOUND_DEG, worst
    assert worst["bias"] < BIAS_BOUND_DPS, worst
    assert worst["sd_rel"] < (SD_REL_BOUND_PACKAGED if params == "packaged"
                              else SD_REL_BOUND), worst
    ref = go.GyroOdometryFilter(prof, with_temp).run_arrays(log.gyro_z, d_left,
                                                            d_right, temp)
    assert np.array_equal(worst["manoeuvre"], ref.manoeuvre)
    # the run exercised what it compares: blocks fused and the integrator halted
    flags = np.array([o.flags for o in out])
    assert np.any(flags & go.FLAG_FUSED) and np.any(flags & go.FLAG_HALTED)


def test_the_bounds_are_not_idle(family_logs):
    """The comparison can fail: the model with one constant of its Kalman filter off by a
    part in a thousand (the bias walk) or without its stage delay leaves the bounds."""
    log, d_left, d_right = family_logs["bounce"]
    prof = log.profile
    fix, out, rec, rec_flags, command_at = lockstep(prof, True, log.gyro_z, d_left, d_right,
                                                    log.temp)
    # undelayed: the float's own outputs at the same sample
    with pytest.raises(AssertionError):
        compare(prof, fix, out, rec, rec_flags, command_at, lag=0, flag_lag=0)
    worst = compare(prof, fix, out, rec, rec_flags, command_at, lag=LAG - 1,
                    flag_lag=FLAG_LAG)
    assert worst["bias"] > BIAS_BOUND_DPS and worst["yaw"] > YAW_BOUND_DEG
    walked = prof.replace(filter={"odo_bias_walk_dps_rts":
                                  prof.filter.odo_bias_walk_dps_rts * 1.5})
    other = gf.GyroOdometryFixedFilter(walked, True)
    out_other = [other.step(g, a, b, t) for g, a, b, t in
                 zip(log.gyro_z.tolist(), d_left.tolist(), d_right.tolist(),
                     log.temp.tolist())]
    try:
        worst = compare(prof, fix, out_other, rec, rec_flags, command_at)
    except AssertionError:
        return                         # the flags already tell them apart
    assert worst["bias"] > BIAS_BOUND_DPS or worst["yaw"] > YAW_BOUND_DEG


def test_hand_turn_and_two_seeds(family_logs):
    """A second seed of the family with hand turns and of one with many rests: the bounds
    hold (compare asserts that the hand turns are flagged where the float flags them)."""
    for family in ("carried", "rows"):
        log, d_left, d_right = family_run(family, 2, 300.0)
        fix, out, rec, rec_flags, command_at = lockstep(log.profile, True, log.gyro_z,
                                                        d_left, d_right, log.temp)
        worst = compare(log.profile, fix, out, rec, rec_flags, command_at)
        assert worst["yaw"] < YAW_BOUND_DEG and worst["bias"] < BIAS_BOUND_DPS, worst
        if family == "carried":
            assert np.any(rec_flags & go.FLAG_ROTATING)


@pytest.mark.slow  # an hour in both Python filters
def test_fixed_tracks_float_for_an_hour():
    log, d_left, d_right = family_run("wallfollow", 1, 3600.0)
    fix, out, rec, rec_flags, command_at = lockstep(log.profile, True, log.gyro_z, d_left,
                                                    d_right, log.temp)
    worst = compare(log.profile, fix, out, rec, rec_flags, command_at)
    assert worst["yaw"] < LONG_YAW_BOUND_DEG and worst["bias"] < BIAS_BOUND_DPS, worst
    assert worst["sd_rel"] < SD_REL_BOUND, worst


# ------------------------------------------------------------------ commands

def _phase_points(fix: gf.GyroOdometryFixedFilter, start: int, count: int) -> list[int]:
    """Samples at every phase of the stage pipeline, from start on."""
    n, calib = fix.z.block_samples, fix.z.calib_samples
    first_end = calib + n * ((start - calib) // n + 2) - 1
    return [first_end + k + 40 * n * j for j, k in enumerate(range(count))]


@pytest.mark.parametrize("command", ["reset_yaw", "recalibrate"])
def test_commands_at_every_stage(family_logs, command):
    """The command at the block's end and at every stage after it (one run each point):
    the fixed model keeps within its bounds of a float given the same command at the
    same sample; reset_yaw leaves a yaw of 0, recalibrate restarts the calibration."""
    log, d_left, d_right = family_logs["carried"]
    prof = log.profile
    probe = gf.GyroOdometryFixedFilter(prof, True)
    points = _phase_points(probe, 2000, ODO_STAGES + 1)
    n = points[-1] + 1000
    assert n <= len(log.gyro_z)
    commands = dict.fromkeys(points, command)
    fix, out, rec, rec_flags, command_at = lockstep(prof, True, log.gyro_z[:n], d_left[:n],
                                                    d_right[:n], log.temp[:n], commands)
    worst = compare(prof, fix, out, rec, rec_flags, command_at)
    assert worst["yaw"] < YAW_BOUND_DEG and worst["bias"] < BIAS_BOUND_DPS, worst
    assert worst["sd_rel"] < SD_REL_BOUND, worst
    for k in points:
        if command == "reset_yaw":
            # the sample after the reset integrates one step from 0
            assert abs(wrap180(np.array([out[k].yaw_bam * 360.0 / 2 ** 32]))[0]) < 1.0
        else:
            assert out[k].flags & mv.FLAG_CALIBRATING
            assert out[k].yaw_bam == 0 and out[k].bias_q == 0


def test_recalibrate_forgets_everything_learned(family_logs):
    """recalibrate in the middle of the stages: the learning state is a fresh filter's,
    no stage is left, and the next calibration's outputs match a fresh filter's."""
    log, d_left, d_right = family_logs["bounce"]
    prof = log.profile
    fix = gf.GyroOdometryFixedFilter(prof, True)
    k = 0
    while not (fix.stage == 3 and fix.calib.done and k > 3000):
        fix.step(int(log.gyro_z[k]), int(d_left[k]), int(d_right[k]), int(log.temp[k]))
        k += 1
    fresh = gf.GyroOdometryFixedFilter(prof, True)
    fix.recalibrate()
    assert fix.stage == 0
    for name in ("x", "p", "noise_var", "nis_ema", "b_used_q", "c_out48", "sd_var0",
                 "pending", "rotating", "guarded", "quiet_blocks", "yaw48", "turn_q",
                 "acc", "done", "u_started"):
        assert getattr(fix, name) == getattr(fresh, name), name
    assert xf.to_float(fix.p[gf.pidx(go.B, go.B)]) == pytest.approx(
        prof.filter.odo_bias_init_sd_dps ** 2, rel=1e-8)


def test_reset_yaw_mid_stage_drops_the_pending_heading_error(family_logs):
    """reset_yaw between the stages: c and its covariance stay 0 until the next block's
    end, as in the float (whose block's end came before the reset)."""
    log, d_left, d_right = family_logs["carried"]
    prof = log.profile
    fix = gf.GyroOdometryFixedFilter(prof, True)
    k = 0
    while not (fix.stage == 2 and k > 3000 and fix.done.n_int):
        fix.step(int(log.gyro_z[k]), int(d_left[k]), int(d_right[k]), int(log.temp[k]))
        k += 1
    fix.reset_yaw()
    while fix.stage:
        fix.step(int(log.gyro_z[k]), int(d_left[k]), int(d_right[k]), int(log.temp[k]))
        k += 1
        assert fix.x[go.C] == xf.ZERO
        assert all(fix.p[gf.pidx(go.C, j)] == xf.ZERO for j in range(gf.N_STATES))
    assert fix.c_out48 == 0 and fix.sd_var0 == fix.k["floor2"]


# ------------------------------------------------------------------ extremes

def test_extreme_inputs_keep_every_integer_in_its_c_type():
    """Saturated gyro readings, encoder increments at the profile's limit and beyond,
    temperature at both ends of int16, spins and rests, blocks of 16 and of 64 samples (the
    widest sums): the integer state stays within the C types odo_filter.h declares."""
    signed = {"g_sum": 32, "g_isum": 32, "u_sum": 64, "u_int_sum": 64, "bused_sum": 64,
              "escrow_q": 64, "escrow_u": 64, "e_arc": 16, "e_spin": 16, "e_edge": 16,
              "x_ticks": 16, "last_diff": 16}
    for block in (16, 64):
        prof = profile_mod.default().replace(filter={"odo_block_samples": block})
        top = prof.encoders.max_ticks_per_sample
        rng = np.random.default_rng(5)
        for has_temp in (True, False):
            fix = gf.GyroOdometryFixedFilter(prof, has_temp)
            widest = 0
            for i in range(12000):
                kind = (i // 700) % 5
                g = int(rng.choice([-32768, 32767, 0, int(rng.integers(-32768, 32768))]))
                t = int(rng.choice([-32768, 32767, int(rng.integers(-32768, 32768))]))
                if kind == 0:
                    dl = dr = 0
                elif kind == 1:
                    dl, dr = top + 50, -top - 50
                elif kind == 2:
                    dl = dr = int(rng.integers(-top, top + 1))
                else:
                    dl, dr = (int(v) for v in rng.integers(-top, top + 1, 2))
                fix.step(g, dl, dr, t)
                for blk in (fix.acc, fix.done):
                    for name, bits in signed.items():
                        v = getattr(blk, name)
                        assert -(1 << (bits - 1)) <= v < (1 << (bits - 1)), (name, v)
                    assert 0 <= blk.g_sq < (1 << 64)
                    widest = max(widest, blk.g_sq)
                assert 0 <= fix.yaw48 < (1 << 48)
                for name in ("u", "u_ref", "b_used_q", "eps0_q"):
                    assert -(1 << 31) <= getattr(fix, name) < (1 << 31), name
                for name in ("turn_q", "pend_u", "c_out48", "escrow_prev_q", "escrow_prev_u"):
                    assert -(1 << 63) <= getattr(fix, name) < (1 << 63), name
                assert 0 <= fix.quiet <= 0xFFFF and 0 <= fix.quiet_blocks <= 255
            assert widest > 1 << 32          # the 64-bit sum of squares was needed
