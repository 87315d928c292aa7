"""gyro-odometry (host/spec/gyro_odometry.py): rest confirmed by the gyro, the heading's
sigma, the profile keys, and that it does what the bare gyro cannot without doing harm."""
from __future__ import annotations

import math

import numpy as np
import pytest

from yawkit.host.compare import methods
from yawkit.host.compare.evaluate import score
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec import gyro_odometry as go
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec import profile as profile_mod


def _hand_turn(log, prof, turn_deg: float, start_s: float = 30.0, length_s: float = 1.5):
    """The log's robot lifted at start_s and turned by turn_deg by hand (its wheels
    still): the turn added to the gyro (raw LSB) and to the truth."""
    t = np.asarray(log.t)
    phase = np.clip((t - start_s) / length_s, 0.0, 1.0)
    turned = turn_deg * (phase - np.sin(2 * np.pi * phase) / (2 * np.pi))
    rate_dps = np.gradient(turned) * prof.kit.sample_hz
    gyro = np.asarray(log.gyro_z, dtype=float) + prof.gyro.sign * rate_dps \
        * prof.datasheet_sensitivity_lsb_per_dps
    log.gyro_z = np.round(gyro).astype(log.gyro_z.dtype)
    log.yaw_true = np.asarray(log.require_truth()) + turned
    return log


@pytest.fixture(scope="module")
def carried_log():
    prof = profile_mod.default()
    return _hand_turn(simulate("still", prof, duration_s=90.0, seed=3), prof, 90.0)


def test_a_hand_turn_with_the_wheels_still_is_integrated(carried_log):
    log = carried_log
    ours = score(methods.run("gyro-odometry", log, log.profile), log).final_abs_err_deg
    assert ours < 2.0
    # the methods that take "no tick" for "at rest" lose the turn: the test can fail
    lost = score(methods.run("zaru", log, log.profile), log).final_abs_err_deg
    assert lost > 80.0


def test_the_hand_turn_is_flagged_and_not_fused(carried_log):
    log = carried_log
    trace = go.run(log, log.profile)
    t = np.asarray(log.t)
    during = (t >= 30.0) & (t <= 32.0)
    assert np.any(trace.flags[during] & go.FLAG_ROTATING)
    # from the end of the lift's first blocks (its samples are then integrated after all:
    # the test above checks the turn) nothing is halted and nothing fused
    block_s = log.profile.filter.odo_block_samples / log.profile.kit.sample_hz
    later = (t >= 30.0 + 1.5 * block_s) & (t <= 32.0)
    assert not np.any(trace.flags[later] & go.FLAG_HALTED)
    assert not np.any(trace.flags[later] & go.FLAG_FUSED)
    # before the lift, the robot at rest is halted and its rest blocks fused
    before = (t > 10.0) & (t < 29.0)
    assert np.any(trace.flags[before] & go.FLAG_FUSED)
    assert np.all(trace.flags[before][20:] & go.FLAG_HALTED)


def test_still_with_brushes_holds_the_heading():
    prof = profile_mod.default()
    log = simulate("brush", prof, duration_s=300.0, seed=1)
    ours = score(methods.run("gyro-odometry", log, log.profile), log)
    raw = score(methods.run("raw", log, log.profile), log)
    # brush knocks that pass for slow turns are integrated (a rest is not halted when the
    # gyro disagrees): far from raw's drift, not zaru's exact hold
    assert ours.final_abs_err_deg < 1.0
    assert ours.rms_err_deg < 0.1 * raw.rms_err_deg


# arcs seed 1 was one of the 7 evaluation runs the tuned method harmed (raw 0.15 deg RMS,
# ours 0.37: its heading correction integrated a bias estimate confounded with the wheel
# mismatch; docs/tuning.md "Where gyro-odometry loses"); the heading correction now holds
# back the part of sd(c) that the mismatch explains (ours 0.19).
@pytest.mark.parametrize("family", ["bounce", "wallfollow", "arcs", "rows"])
def test_no_harm_and_better_than_raw_on_a_family_run(family):
    log = simulate(family, profile_mod.default(), duration_s=300.0, seed=1)
    ours = score(methods.run("gyro-odometry", log, log.profile), log).rms_err_deg
    raw = score(methods.run("raw", log, log.profile), log).rms_err_deg
    assert ours <= 1.1 * raw + 0.2


def test_sigma_is_an_output_that_grows_with_the_turn():
    log = simulate("bounce", profile_mod.default(), duration_s=120.0, seed=2)
    trace = go.run(log, log.profile)
    calibrating = (trace.flags & mv.FLAG_CALIBRATING) != 0
    sd = trace.yaw_sd_deg[~calibrating]
    assert np.all(np.isfinite(sd)) and np.all(sd > 0.0)
    f = log.profile.filter
    assert sd[0] == pytest.approx(f.odo_sigma_floor_deg, rel=1e-6)
    assert sd[-1] > 2.0 * sd[0]


def test_step_and_run_agree_and_calibration_is_flagged():
    log = simulate("bounce", profile_mod.default(), duration_s=20.0, seed=4)
    trace = go.run(log, log.profile)
    flt = go.GyroOdometryFilter(log.profile, has_temp=log.temp is not None)
    d_left, d_right = log.increments()
    temps = log.temp if log.temp is not None else np.zeros(len(log), dtype=np.int64)
    states = [flt.step(g, dl, dr, tc) for g, dl, dr, tc in
              zip(log.gyro_z, d_left, d_right, temps)]
    assert [s.yaw_deg for s in states] == trace.yaw_deg.tolist()
    assert [s.yaw_sd_deg for s in states] == trace.yaw_sd_deg.tolist()
    n0 = log.profile.filter.calib_samples
    assert all(s.flags & mv.FLAG_CALIBRATING for s in states[:n0])
    assert not any(s.flags & mv.FLAG_CALIBRATING for s in states[n0:])
    flt.recalibrate()
    assert flt.step(0, 0, 0).flags & mv.FLAG_CALIBRATING


def test_soft_threshold_and_wrap():
    assert go.soft(0.3, 0.5) == 0.0 and go.soft(-0.3, 0.5) == 0.0
    assert go.soft(0.8, 0.5) == pytest.approx(0.3)
    assert go.soft(-0.8, 0.5) == pytest.approx(-0.3)
    assert go.wrap(180.0) == 180.0 and go.wrap(-180.0) == 180.0
    assert go.wrap(725.0) == pytest.approx(5.0) and go.wrap(-545.0) == pytest.approx(175.0)


def test_the_soft_threshold_keeps_the_start_up_bias_until_the_estimate_is_sure():
    """The bias in use moves off the start-up calibration's only by what exceeds its
    own uncertainty: at 10 sigma it never moves on a short run; at 0 it does."""
    log = simulate("bounce", profile_mod.default(), duration_s=60.0, seed=2)
    sure = methods.run("gyro-odometry", log, log.profile, {"odo_soft_bias_sigmas": 10.0})
    eager = methods.run("gyro-odometry", log, log.profile, {"odo_soft_bias_sigmas": 0.0})
    assert np.all(sure.bias_dps == 0.0)
    assert np.count_nonzero(eager.bias_dps) > len(log) // 2


@pytest.mark.parametrize("key, value, words", [
    ("odo_block_samples", 12, "power of two"),
    ("odo_rest_sigma", 0.5, "must be in [1.0, 100.0]"),
    ("odo_regressor", "humidity", "must be one of"),
    ("odo_mismatch_sd_deg_per_m", "2", "expected a number"),
])
def test_profile_keys_are_checked(key, value, words):
    with pytest.raises(profile_mod.ProfileError) as err:
        profile_mod.default().replace(filter={key: value})
    assert key in str(err.value) and words in str(err.value)


def test_the_method_is_listed_by_evaluate():
    assert "gyro-odometry" in methods.DEFAULT_METHODS
    assert math.isfinite(score(methods.run("gyro-odometry", *_short()), _short()[0]).rms_err_deg)


def _short():
    log = simulate("rows", profile_mod.default(), duration_s=30.0, seed=5)
    return log, log.profile
