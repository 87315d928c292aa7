"""Peer methods that the encoder-augmented e-HDR filter is compared against.

All run on the same Log and the same kit profile, and all start the same way the kit
does: the mean of the first ``profile.filter.calib_samples`` raw gyro samples is the
start-up offset eps0, yaw is held at 0 while it is measured, and integration starts at
the first sample after it (docs/firmware_contract.md: "start-up calibration running; yaw
held at 0"). The encoder-only peer needs no calibration and integrates from sample 0.

Conventions shared by every peer (and by the reference filter):
- yaw [deg], CCW positive like the gyro z axis and ``yaw_true``, 0 at the first sample,
  wrapped to (-180, 180]; the unwrapped yaw is in ``extra["yaw_unwrapped_deg"]``;
- rectangular integration of the current sample, psi_i = psi_{i-1} + T * omega_i;
- ``bias_dps`` is the offset the method learned since the start-up calibration [deg/s],
  with the sign of the drift: the calibrated gyro reads true rate + bias_dps, and the
  method integrates rate - bias_dps (Fusion: input - output). The reference filter's
  I-controller state is a correction of the opposite sign (omega = rate + I), so a perfect
  reference and a perfect peer have I = -bias_dps. ``extra["bias_total_dps"]`` adds eps0/S:
  the whole zero-rate offset;
- the log is taken as it is, like host/spec/reference.py does: gyro_z CCW positive, encoder
  counts forward positive once the profile's ``gyro.sign`` / ``*_sign`` are applied (here, as in the filters).

See docs/peers.md for where each peer comes from and why its parameters are what they are.
"""
from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from yawkit.host.estimate import Estimate, wrap_deg
from yawkit.host.logio import Log
from yawkit.host.spec.profile import Profile

# MPU-6050 rate noise density, datasheet PS-MPU-6000A-00 rev 3.4 table 6.1 [deg/s/sqrt(Hz)].
GYRO_NOISE_DENSITY_DPS_RTHZ = 0.005


# ----------------------------------------------------------------------------- compiled loops
# The sample-by-sample loops of the methods (the float reference, ZARU, the fixed model, the
# ROS EMA and Kalman peers) run compiled when yawkit.codegen.native can build them: the same
# operations in the same order, bit-identical to the Python here and in host/spec (the
# specification; tests/test_compiled_reference.py). YAWKIT_PURE_PYTHON=1 runs the Python.
PURE_PYTHON_ENV = "YAWKIT_PURE_PYTHON"
_build_warned = False


def native_backend() -> Any:
    """yawkit.codegen.native, or None: YAWKIT_PURE_PYTHON set, or no code generator."""
    if os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0"):
        return None
    try:
        from yawkit.codegen import native
    except ImportError:       # the host tools without the code generator (or cffi)
        return None
    return native


# Within `shared(log)`, what every method derives from the log alike (the encoder
# increments, the compiled filters' inputs) is derived once: evaluate runs ten or more
# methods on one log.
_shared: dict[int, tuple[Log, dict[str, Any]]] = {}


@contextmanager
def shared(log: Log) -> Iterator[None]:
    """Derive the log's common inputs once for the methods run in the block."""
    key = id(log)
    outer = key in _shared
    if not outer:
        _shared[key] = (log, {})
    try:
        yield
    finally:
        if not outer:
            del _shared[key]


def derived(log: Log, name: str, make: Callable[[], Any]) -> Any:
    """make() for this log, once within shared(log) (every time outside it)."""
    entry = _shared.get(id(log))
    if entry is None or entry[0] is not log:
        return make()
    cache = entry[1]
    if name not in cache:
        cache[name] = make()
    return cache[name]


def increments(log: Log) -> tuple[np.ndarray, np.ndarray]:
    """log.increments(), once within shared(log)."""
    return derived(log, "increments", log.increments)


def _wrap(yaw_deg: np.ndarray) -> np.ndarray:
    """wrap_deg of a yaw array (compiled when it can be: the same values)."""
    wrapped = compiled(lambda native: native.wrap_deg(yaw_deg))
    return np.asarray(wrap_deg(yaw_deg), dtype=float) if wrapped is None else wrapped


def compiled(run: Callable[[Any], Any]) -> Any:
    """run(native) through the compiled backend; None when there is none or its build
    failed (said once: the Python runs instead, slower)."""
    global _build_warned
    backend = native_backend()
    if backend is None:
        return None
    try:
        return run(backend)
    except backend.NativeBuildError as exc:
        if not _build_warned:
            _build_warned = True
            warnings.warn(f"the compiled filters are not available ({exc}); running the "
                          "Python specification instead (slower)", RuntimeWarning, stacklevel=2)
        return None


# ----------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class Inputs:
    """A log turned into physical units, shared by all peers."""
    n_calib: int            # samples of the start-up calibration actually available
    eps0_lsb: float         # start-up offset: mean raw gyro over the calibration [LSB]
    eps0_dps: float         # the same in deg/s
    rate_dps: np.ndarray    # calibrated gyro rate (g - eps0) / S [deg/s]
    d_left: np.ndarray      # left encoder increments, forward positive [ticks]
    d_right: np.ndarray     # right encoder increments, forward positive [ticks]
    enc_rate_dps: np.ndarray  # encoder yaw rate (dR - dL) * tick / wheelbase / T [deg/s]
    period_s: float
    deg_per_tick_diff: float  # yaw [deg] of one tick of dR - dL

    def calibrating(self) -> np.ndarray:
        mask = np.zeros(len(self.rate_dps), dtype=bool)
        mask[:self.n_calib] = True
        return mask


def inputs(log: Log, profile: Profile) -> Inputs:
    """Calibrate the gyro and convert the encoders, as every method on the kit does.

    eps0 is the float mean of the first calib_samples raw samples (all of them if the
    log is shorter)."""
    n = len(log)
    n_calib = min(profile.filter.calib_samples, n)
    # In place where it can be (a day is 35 MB a column): the same values as
    # sign * gyro, (gyro - eps0) / S and sign * d.
    gyro = np.array(log.gyro_z, dtype=float)
    if profile.gyro.sign != 1:
        np.multiply(gyro, profile.gyro.sign, out=gyro)
    eps0 = float(np.mean(gyro[:n_calib])) if n_calib else 0.0
    sens = profile.sensitivity_lsb_per_dps
    rate = gyro
    np.subtract(rate, eps0, out=rate)
    np.divide(rate, sens, out=rate)
    d_left, d_right = (np.asarray(d, dtype=np.int64) if sign == 1
                       else sign * np.asarray(d, dtype=np.int64) for d, sign in
                       zip(increments(log), (profile.encoders.left_sign,
                                             profile.encoders.right_sign)))
    deg_per_tick = math.degrees(profile.tick_length_m / profile.encoders.wheelbase_m)
    enc_rate = (d_right - d_left) * (deg_per_tick / profile.sample_period_s)
    return Inputs(n_calib=n_calib, eps0_lsb=eps0,
                  eps0_dps=eps0 / sens, rate_dps=rate,
                  d_left=d_left, d_right=d_right, enc_rate_dps=enc_rate,
                  period_s=profile.sample_period_s, deg_per_tick_diff=deg_per_tick)


def _integrate(rate_dps: np.ndarray, start: int, period_s: float) -> np.ndarray:
    """Yaw [deg, unwrapped]: 0 before ``start``, then the running sum of T * rate (summed
    and scaled in the yaw's own array: np.cumsum(rate) * T, the same values)."""
    yaw = np.zeros(len(rate_dps))
    if start < len(rate_dps):
        part = yaw[start:]
        np.cumsum(rate_dps[start:], out=part)
        np.multiply(part, period_s, out=part)
    return yaw


def _estimate(name: str, yaw_unwrapped: np.ndarray, bias_dps: np.ndarray | None,
              inp: Inputs, **extra: np.ndarray) -> Estimate:
    extra = {"yaw_unwrapped_deg": yaw_unwrapped, **extra}
    if bias_dps is not None:
        extra["bias_total_dps"] = inp.eps0_dps + bias_dps
    extra["calibrating"] = inp.calibrating()
    return Estimate(name=name, yaw_deg=_wrap(np.asarray(yaw_unwrapped, dtype=float)),
                    bias_dps=bias_dps, extra=extra)


# ----------------------------------------------------------------------------- Fusion
def _fusion_updater(sample_hz: float, stationary_threshold_dps: float | None,
                    stationary_period_s: float | None):
    """The real Fusion run-time offset algorithm, whichever name the binding uses.

    Recent imufusion (1.3.3 is installed) calls it ``Bias`` (FusionBias.c), with settings
    sample_rate, stationary_threshold, stationary_period; older releases call it ``Offset``
    (FusionOffset.c) with the sample rate only and fixed THRESHOLD 3 deg/s, TIMEOUT 5 s.
    Returns (update function, threshold used, period used)."""
    import imufusion

    if hasattr(imufusion, "Bias"):
        settings = imufusion.BiasSettings()
        settings.sample_rate = float(sample_hz)
        if stationary_threshold_dps is not None:
            settings.stationary_threshold = float(stationary_threshold_dps)
        if stationary_period_s is not None:
            settings.stationary_period = float(stationary_period_s)
        bias = imufusion.Bias()
        bias.set_settings(settings)
        return bias.update, settings.stationary_threshold, settings.stationary_period
    if hasattr(imufusion, "Offset"):
        if (stationary_threshold_dps not in (None, 3.0)
                or stationary_period_s not in (None, 5.0)):
            raise ValueError("this imufusion release (Offset) has a fixed threshold of 3 deg/s "
                             "and timeout of 5 s; upgrade imufusion to set them")
        offset = imufusion.Offset(int(round(sample_hz)))
        return (lambda v: offset.update(np.asarray(v, dtype=float))), 3.0, 5.0
    raise ImportError("imufusion has neither Bias nor Offset: unsupported release")


FUSION_BLOCK = 65536     # samples per block of fusion_offset's calls


def fusion_offset(log: Log, profile: Profile, stationary_threshold_dps: float | None = None,
                  stationary_period_s: float | None = None) -> Estimate:
    """Fusion's gyroscope offset correction (x-io Technologies), through imufusion.

    The calibrated z rate is fed as the vector (0, 0, rate) [deg/s], one call per sample
    after the start-up calibration; the corrected z rate is integrated. None keeps
    Fusion's own defaults (threshold 3 deg/s, stationary period 3 s in FusionBias; the
    0.02 Hz cutoff is fixed in the library). bias_dps = input - output, the offset Fusion
    subtracted from that sample."""
    inp = inputs(log, profile)
    update, threshold, period = _fusion_updater(profile.kit.sample_hz,
                                                stationary_threshold_dps, stationary_period_s)
    n, start = len(inp.rate_dps), inp.n_calib
    corrected = np.zeros(n)
    # One library call per sample, in blocks: no per-sample Python objects for the whole
    # log at once (a day is 4.3 M samples).
    for a in range(start, n, FUSION_BLOCK):
        block = inp.rate_dps[a:a + FUSION_BLOCK].tolist()
        corrected[a:a + len(block)] = [update((0.0, 0.0, x))[2] for x in block]
    # Fusion works in float32: compare its output with the float32 input it actually saw,
    # so that "no offset" is exactly 0.
    offset = np.zeros(n)
    offset[start:] = inp.rate_dps[start:].astype(np.float32).astype(float) - corrected[start:]
    yaw = _integrate(corrected, start, inp.period_s)
    return _estimate("fusion", yaw, offset, inp,
                     rate_dps=corrected,
                     stationary_threshold_dps=np.asarray(threshold),
                     stationary_period_s=np.asarray(period))


# ----------------------------------------------------------------------------- ROS EMA
# imu_processors/imu_bias_remover (ros-perception/imu_pipeline): parameter
# accumulator_alpha, default 0.01, weight of the new sample.
ROS_EMA_ALPHA = 0.01
# One second at 50 Hz without a single tick on either wheel; the kit's own STOP class uses
# the same one-second window (filter.window_samples).
ROS_EMA_STILL_SAMPLES = 50


def still_mask(d_left: np.ndarray, d_right: np.ndarray, still_samples: int) -> np.ndarray:
    """True at sample i when both increments were 0 for the last still_samples samples
    (i included)."""
    moving = (np.asarray(d_left) != 0) | (np.asarray(d_right) != 0)
    idx = np.arange(len(moving))
    last_move = np.maximum.accumulate(np.where(moving, idx, -1)) if len(moving) else idx
    return (idx - last_move) >= still_samples


def wheel_stationary_ema(log: Log, profile: Profile, alpha: float = ROS_EMA_ALPHA,
                         still_samples: int = ROS_EMA_STILL_SAMPLES,
                         zero_rate_when_still: bool = False) -> Estimate:
    """The ROS practice: while the wheels have not moved for still_samples samples, the
    gyro bias is an exponential moving average of the gyro, b = (1 - alpha) b + alpha g;
    the yaw integrates g - b always.

    The EMA starts at the start-up calibration (drift 0). zero_rate_when_still=True
    reproduces imu_bias_remover exactly, which publishes a zero rate while still."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha = {alpha!r}: must be in (0, 1]")
    if still_samples < 1:
        raise ValueError(f"still_samples = {still_samples!r}: must be >= 1")
    inp = inputs(log, profile)
    start = inp.n_calib
    still = still_mask(inp.d_left, inp.d_right, still_samples)
    still[:start] = False
    # The recurrence runs over the still samples only; the bias is held in between.
    drift = compiled(lambda nat: nat.ros_ema_drift(inp.rate_dps, still, start, alpha))
    if drift is None:
        drift = _ema_loop(inp.rate_dps, still, start, alpha)
    corrected = inp.rate_dps - drift
    if zero_rate_when_still:
        corrected = np.where(still, 0.0, corrected)
    corrected[:start] = 0.0
    yaw = _integrate(corrected, start, inp.period_s)
    return _estimate("ros_ema", yaw, drift, inp, still=still,
                     rate_dps=corrected)


def _ema_loop(rate_dps: np.ndarray, still: np.ndarray, start: int, alpha: float) -> np.ndarray:
    """wheel_stationary_ema's recurrence (the specification of its compiled form)."""
    b = 0.0
    keep = 1.0 - alpha
    rate = rate_dps.tolist()
    flags = still.tolist()
    n = len(rate)
    out = [0.0] * n
    for i in range(start, n):
        if flags[i]:
            b = keep * b + alpha * rate[i]
        out[i] = b
    return np.asarray(out)


# ----------------------------------------------------------------------------- Kalman
@dataclass(frozen=True)
class KalmanNoise:
    """Noise model of kalman_gyro_encoder; defaults and reasons in docs/peers.md."""
    gyro_noise_density: float = GYRO_NOISE_DENSITY_DPS_RTHZ  # [deg/s/sqrt(Hz)] = [deg/sqrt(s)]
    bias_random_walk: float = 0.005     # [deg/s/sqrt(s)]: ~0.3 deg/s sd after an hour
    initial_bias_sd: float = 0.5        # [deg/s] offset change after the start-up calibration
    quantisation_ticks: float = 1.0     # sd of dR - dL per sample [ticks]
    slip_fraction: float = 0.02         # sd of each wheel's increment, relative [-]
    rate_scale_sd: float = 0.0          # sd of the encoder yaw rate, relative to the rate [-]:
    # the nominal wheelbase and wheel diameters are off by a few percent, so on a spin the
    # encoder rate is wrong by that fraction of the rate, far more than a tick
    observe_max_rate_dps: float = 20.0  # [deg/s] the encoder rate is an observation only
    # while both the gyro and the encoder rate stayed at or below this (inf: always) ...
    observe_hold_s: float = 0.5         # [s] ... over this long before the sample: the
    # encoders are latched up to a few samples off the gyro and the body rocks after a spin
    # without the wheels, so around every start and stop the two rates differ by tens of
    # deg/s for a moment; a variance from that sample's own counts calls it exact

    def __post_init__(self) -> None:
        if not self.observe_max_rate_dps > 0.0:
            raise ValueError(f"observe_max_rate_dps = {self.observe_max_rate_dps!r}: must be > 0")
        if not 0.0 <= self.observe_hold_s < math.inf:
            raise ValueError(f"observe_hold_s = {self.observe_hold_s!r}: must be >= 0 and finite")


ENVELOPE_CHUNK = 1 << 16      # samples of motion_envelope's work at a time


def motion_envelope(rate_a_dps: np.ndarray, rate_b_dps: np.ndarray, hold_samples: int
                    ) -> np.ndarray:
    """max(|a|, |b|) over samples i - hold_samples .. i, at every sample i [deg/s].
    A chunk of samples at a time (with the hold_samples before it): a maximum is exact, so
    the values are those of the whole arrays at once, without two more of them."""
    a, b = np.asarray(rate_a_dps), np.asarray(rate_b_dps)
    n = len(a)
    lags = max(0, min(hold_samples, n - 1))
    out = np.empty(n, dtype=np.result_type(np.abs(a[:0]), np.abs(b[:0])))
    for start in range(0, n, ENVELOPE_CHUNK):
        stop = min(n, start + ENVELOPE_CHUNK)
        first = max(0, start - lags)
        env = np.maximum(np.abs(a[first:stop]), np.abs(b[first:stop]))   # env[i - first]
        out[start:stop] = env[start - first:]
        for lag in range(1, lags + 1):
            lo = max(start, lag)                 # the samples with one `lag` before them
            if lo < stop:
                np.maximum(out[lo:stop], env[lo - lag - first:stop - lag - first],
                           out=out[lo:stop])
    return out


def kalman_gyro_encoder(log: Log, profile: Profile,
                        noise: KalmanNoise | None = None) -> Estimate:
    """Linear Kalman filter, state x = [yaw (deg), gyro bias b (deg/s)].

    Prediction with the calibrated gyro rate u: yaw += T (u - b), b random walk.
    Measurement: the encoder yaw rate z = (dR - dL) tick / wheelbase / T = u - b + v,
    i.e. H = [0, -1] with the known input u. Per sample (after the start-up calibration):
      Q = diag(N^2 T, q_b^2 T)
      R = k^2 (q^2 + s^2 (dL^2 + dR^2)) + (c w)^2 + N^2 f_s / 2   while w <= w_max,
      R = inf (no update)                                           otherwise,
    w = max(|u|, |z|) over the last observe_hold_s and this sample (motion_envelope);
    k = yaw rate of one tick [deg/s] (N: gyro noise density, q_b: bias random walk,
    q: quantisation ticks, s: slip fraction, c: the encoder rate's relative scale error,
    w_max: observe_max_rate_dps; the last term is the gyro's own white noise, which enters
    the innovation u - z). The rate scale error and the gate use both sensors' rates, not
    the sample's own counts: a variance that shrinks when the counts read low (an encoder
    that stopped a few samples before the gyro) weights exactly the wrong samples most
    (docs/peers.md). Written out as scalars: the covariance is 2x2 symmetric."""
    noise = noise or KalmanNoise()
    inp = inputs(log, profile)
    start, T = inp.n_calib, inp.period_s
    k_dps = inp.deg_per_tick_diff / T
    q_yaw = noise.gyro_noise_density ** 2 * T
    q_bias = noise.bias_random_walk ** 2 * T
    r_gyro = noise.gyro_noise_density ** 2 * (0.5 / T)
    r_base = k_dps ** 2 * noise.quantisation_ticks ** 2 + r_gyro
    r_slip = (k_dps * noise.slip_fraction) ** 2
    # r_base + r_slip (dL^2 + dR^2) + (c w)^2, in place (the same values, in that order)
    meas_var = inp.d_left.astype(float)
    np.square(meas_var, out=meas_var)
    part = inp.d_right.astype(float)
    np.square(part, out=part)
    np.add(meas_var, part, out=meas_var)
    np.multiply(meas_var, r_slip, out=meas_var)
    np.add(meas_var, r_base, out=meas_var)
    hold = int(round(noise.observe_hold_s / T))
    envelope = motion_envelope(inp.rate_dps, inp.enc_rate_dps, hold)
    np.multiply(envelope, noise.rate_scale_sd, out=part)
    np.square(part, out=part)
    np.add(meas_var, part, out=meas_var)
    del part
    # Moving (or just moved): no update. An infinite variance is a skipped update in the
    # loop's arithmetic (gains 0, covariance only predicted).
    meas_var[envelope > noise.observe_max_rate_dps] = math.inf
    del envelope

    p11_0 = noise.initial_bias_sd ** 2
    yaw, drift, var = _kalman_run(inp.rate_dps, inp.enc_rate_dps, meas_var, start, T, q_yaw,
                                  q_bias, p11_0)
    del meas_var            # let go before the estimate's own arrays are made
    bias_sd = np.sqrt(var, out=var)
    return _estimate("kalman", yaw, drift, inp, bias_sd_dps=bias_sd)


def _kalman_run(u_dps: np.ndarray, z_dps: np.ndarray, meas_var: np.ndarray, start: int,
                T: float, q_yaw: float, q_bias: float, p11_0: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """_kalman_loop, compiled when it can be."""
    out = compiled(lambda nat: nat.kalman_loop(u_dps, z_dps, meas_var, start, T, q_yaw,
                                               q_bias, p11_0))
    if out is None:
        out = _kalman_loop(u_dps, z_dps, meas_var, start, T, q_yaw, q_bias, p11_0)
    return out


def _kalman_loop(u_dps: np.ndarray, z_dps: np.ndarray, meas_var: np.ndarray, start: int,
                 T: float, q_yaw: float, q_bias: float, p11_0: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """kalman_gyro_encoder's loop (the specification of its compiled form): yaw, bias and
    bias variance per sample."""
    u_list = u_dps.tolist()
    z_list = z_dps.tolist()
    r_list = meas_var.tolist()
    n = len(u_list)
    yaw_out = [0.0] * n
    bias_out = [0.0] * n
    var_out = [p11_0] * n
    psi, b = 0.0, 0.0
    p00, p01, p11 = 0.0, 0.0, p11_0
    for i in range(start, n):
        u = u_list[i]
        # predict: F = [[1, -T], [0, 1]]
        psi += T * (u - b)
        p00 = p00 - 2.0 * T * p01 + T * T * p11 + q_yaw
        p01 = p01 - T * p11
        p11 = p11 + q_bias
        # update with the encoder rate, H = [0, -1]
        s = p11 + r_list[i]
        innov = z_list[i] - (u - b)
        k0 = -p01 / s
        k1 = -p11 / s
        psi += k0 * innov
        b += k1 * innov
        p00 -= p01 * p01 / s
        p01 -= p01 * p11 / s
        p11 -= p11 * p11 / s
        yaw_out[i] = psi
        bias_out[i] = b
        var_out[i] = p11
    return np.asarray(yaw_out), np.asarray(bias_out), np.asarray(var_out)


# ----------------------------------------------------------------------------- encoders
def encoder_only(log: Log, profile: Profile) -> Estimate:
    """Differential-drive heading from the encoders alone:
    yaw_i = (sum dR - sum dL) * tick_length / wheelbase, from sample 0."""
    inp = inputs(log, profile)
    diff = np.cumsum(inp.d_right - inp.d_left)          # exact integer ticks
    yaw = diff * inp.deg_per_tick_diff
    return _estimate("encoder", yaw, None, inp, tick_diff=diff)


PEERS: dict[str, Callable[[Log, Profile], Estimate]] = {
    "fusion": fusion_offset,
    "ros_ema": wheel_stationary_ema,
    "kalman": kalman_gyro_encoder,
    "encoder": encoder_only,
}


def run_all(log: Log, profile: Profile) -> dict[str, Estimate]:
    """Every peer with its defaults on one log."""
    return {name: fn(log, profile) for name, fn in PEERS.items()}
