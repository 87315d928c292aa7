"""Kit profile: the one file (kit.toml) that feeds the float reference, the
fixed-point model, code generation and the host tools.

Every key has a type and an allowed range; a profile that breaks either is a
ProfileError naming the file, the section, the key, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from yawkit.host.spec.errors import (
    ProfileError as ProfileError,  # re-exported: callers catch profile.ProfileError
)
from yawkit.host.spec.fixed_format import fixed_params
from yawkit.host.spec.mpu6050 import DLPF_CFG_BY_HZ, SENSITIVITY_LSB_PER_DPS

METHODS = ("raw", "hdr", "ehdr", "augmented")        # the paper's methods (fixed.FixedFilter proper)
# Ours, each with a fixed core of its own: zaru (zaru_fixed), gyro-odometry (gyro_odometry_fixed)
SPEC_METHODS = METHODS + ("zaru", "gyro-odometry")
# Encoder channel A must sit on an external-interrupt pin: INT0 = PD2, INT1 = PD3 (ATmega328P).
INT_PINS = ("PD2", "PD3")
PORT_PINS = tuple(f"P{port}{bit}" for port in "BCD" for bit in range(8))
# Encoder decoding ([encoders] mode; docs/firmware.md, "Encoders"): x4 counts every valid
# transition of the quadrature pair, x2 only those of channel A (both on interrupts, one
# state table); single: one channel per wheel, its direction from a level on the B pin.
ENCODER_MODES = ("x4", "x2", "single")
NO_PIN = "none"


def _spec(lo: float | None = None, hi: float | None = None, *, choices: tuple | None = None,
          unit: str = "", doc: str = "") -> dict[str, Any]:
    return {"lo": lo, "hi": hi, "choices": choices, "unit": unit, "doc": doc}


@dataclass(frozen=True)
class KitConfig:
    sample_hz: int = field(default=50, metadata=_spec(10, 400, unit="Hz", doc="filter loop rate"))
    f_cpu_hz: int = field(default=16_000_000, metadata=_spec(1_000_000, 20_000_000, unit="Hz",
                                                              doc="MCU clock"))
    baud: int = field(default=38_400, metadata=_spec(1_200, 1_000_000, unit="baud",
                                                     doc="telemetry UART (Bluetooth module) rate"))
    # The kit's clock error as measured against the host's (`yawkit record` reports it,
    # `yawkit calibrate-clock` writes it): > 0 the crystal or resonator runs fast and a tick
    # is shorter than 1 / sample_hz. The filters take the true tick as their period
    # (Profile.tick_period_s): in the yaw step constant, so the AVR pays no cycle for it.
    # +-2 % covers a ceramic resonator (a few 0.1 %) and a calibrated RC oscillator.
    clock_ppm: float = field(default=0.0, metadata=_spec(
        -20_000.0, 20_000.0, unit="ppm", doc="measured kit clock error (calibrate-clock)"))


@dataclass(frozen=True)
class GyroConfig:
    full_scale_dps: int = field(default=250, metadata=_spec(
        choices=tuple(SENSITIVITY_LSB_PER_DPS), unit="deg/s", doc="MPU-6050 FS_SEL range"))
    dlpf_hz: int = field(default=20, metadata=_spec(
        choices=tuple(DLPF_CFG_BY_HZ), unit="Hz", doc="MPU-6050 DLPF bandwidth"))
    i2c_hz: int = field(default=400_000, metadata=_spec(10_000, 400_000, unit="Hz",
                                                        doc="TWI clock"))
    address: int = field(default=0x68, metadata=_spec(0x68, 0x69, doc="I2C address (AD0 low 0x68)"))
    sign: int = field(default=1, metadata=_spec(choices=(1, -1),
                                                doc="+1 if the chip's z axis points up"))
    # Measured gain of this chip against the datasheet (`yawkit calibrate-scale`): the
    # rate is scale_correction x raw / S. +-5 % covers the datasheet's +-3 % sensitivity
    # tolerance; within it the default temperature-slope limit stays representable
    # (it needs scale_correction >= 0.925, fixed_format.py).
    scale_correction: float = field(default=1.0, metadata=_spec(
        0.95, 1.05, doc="gyro gain correction from a scale calibration"))


@dataclass(frozen=True)
class EncoderConfig:
    # Defaults: iRobot Create 2 Open Interface spec (wheel 72 mm, wheelbase 235 mm,
    # 508.8 counts/rev), a widely documented cleaning-robot base (host/profiles/create2.toml).
    # ticks_per_rev counts in the unit of `mode`: x4 every edge of A and B, x2 the edges of
    # A, single the edges of the one channel.
    ticks_per_rev: float = field(default=508.8, metadata=_spec(8, 100_000, unit="ticks/rev",
                                                               doc="counts of `mode` per turn"))
    wheel_diameter_m: float = field(default=0.072, metadata=_spec(0.01, 1.0, unit="m"))
    wheelbase_m: float = field(default=0.235, metadata=_spec(0.02, 2.0, unit="m"))
    max_ticks_per_sample: int = field(default=100, metadata=_spec(
        1, 127, unit="ticks", doc="largest |increment| per sample the kit accepts"))
    mode: str = field(default="x4", metadata=_spec(choices=ENCODER_MODES, doc=(
        "x4 / x2: quadrature, A and B on interrupts; single: one channel, direction "
        "level on the B pin")))
    # The wheels' top speed: the gear motor's no-load speed at the supply voltage, after its
    # gearbox (its datasheet); a base that states a top speed v [m/s] instead turns its
    # wheels at v / (pi x wheel_diameter_m) x 60 rpm. With the geometry it bounds the spin
    # rate, which [gyro] full_scale_dps must cover (_cross_checks). 0: not given, nothing
    # checked (the simulator's robots: their motion limits bound their rates).
    max_wheel_rpm: float = field(default=0.0, metadata=_spec(0.0, 10_000.0, unit="rpm", doc=(
        "the wheels' top speed: the motor's no-load rpm at the supply voltage; 0: not given")))
    left_a: str = field(default="PD2", metadata=_spec(choices=INT_PINS))
    left_b: str = field(default="PD4", metadata=_spec(choices=PORT_PINS + (NO_PIN,)))
    right_a: str = field(default="PD3", metadata=_spec(choices=INT_PINS))
    right_b: str = field(default="PD5", metadata=_spec(choices=PORT_PINS + (NO_PIN,)))
    left_sign: int = field(default=1, metadata=_spec(choices=(1, -1),
                                                     doc="+1 if forward counts up"))
    right_sign: int = field(default=1, metadata=_spec(choices=(1, -1)))


@dataclass(frozen=True)
class FilterConfig:
    method: str = field(default="gyro-odometry", metadata=_spec(choices=SPEC_METHODS))
    # Start-up calibration: mean of the first calib_samples (a power of two: a shift on the AVR).
    calib_samples: int = field(default=128, metadata=_spec(16, 4096, unit="samples"))
    # HDR binary I-controller.
    i_c_dps: float = field(default=0.0001, metadata=_spec(1e-5, 0.1, unit="deg/s per sample"))
    theta_dps: float = field(default=1.0, metadata=_spec(0.05, 20.0, unit="deg/s"))
    # e-HDR attenuator A = (1 + c1) / (1 + c1 exp(c2 |w|)).
    c1: float = field(default=1.0, metadata=_spec(0.001, 1000.0))
    c2: float = field(default=100.0, metadata=_spec(0.0, 100.0, unit="1/(deg/s)"))
    # Manoeuvre classification from encoders, over a window of window_samples cut into
    # window_blocks equal blocks (window_blocks = window_samples is an exact sliding window).
    window_samples: int = field(default=50, metadata=_spec(1, 1024, unit="samples"))
    window_blocks: int = field(default=5, metadata=_spec(1, 64, unit="blocks"))
    n_stop_ticks: int = field(default=0, metadata=_spec(0, 1000, unit="ticks"))
    straight_rate_dps: float = field(default=0.2, metadata=_spec(0.0, 90.0, unit="deg/s"))
    # Extra |DR - DL| tolerance per tick driven, for unequal wheel diameters (0: Table 2
    # as reconstructed in ALGORITHM.md).
    straight_mismatch: float = field(default=0.01, metadata=_spec(0.0, 0.2))
    # Reset of the I-controller from the stop mean (powers of two: shifts on the AVR).
    reset_samples: int = field(default=64, metadata=_spec(4, 4096, unit="samples"))
    stop_mean_max_samples: int = field(default=1024, metadata=_spec(4, 4096, unit="samples"))
    # Temperature-driven bias between stops (augmented only; a project addition): the
    # slope of the stop-reset bias against the MPU-6050's die temperature, learned from
    # two resets at least temp_min_delta_c apart, carries the bias between stops.
    temp_comp: bool = field(default=True, metadata=_spec())
    temp_min_delta_c: float = field(default=0.2, metadata=_spec(0.01, 20.0, unit="degC"))
    temp_slope_max_dps_per_c: float = field(default=0.15, metadata=_spec(
        0.001, 0.3, unit="deg/s per degC"))
    # ZARU (a project method, host/spec/zaru.py): the bias learned from short blocks at
    # rest by a two-state Kalman filter, bias = b + k (u - u_ref). Defaults: the values
    # benchmarks/tune.py chose on the tuning seeds (host/compare/tuned.toml [zaru]).
    zaru_regressor: str = field(default="auto", metadata=_spec(
        choices=("auto", "temp", "time"), doc="u: low-passed die temperature, or time; "
        "auto: temperature when the input carries it"))
    zaru_temp_lag_log2: int = field(default=11, metadata=_spec(
        0, 16, unit="log2 samples", doc="the bias lags the die sensor: EMA of 2^n samples"))
    zaru_block_samples: int = field(default=16, metadata=_spec(2, 64, unit="samples"))
    zaru_lookahead_samples: int = field(default=3, metadata=_spec(0, 63, unit="samples"))
    zaru_settle_samples: int = field(default=3, metadata=_spec(1, 1000, unit="samples"))
    zaru_settle_spin_samples: int = field(default=50, metadata=_spec(1, 1000, unit="samples"))
    zaru_halt_samples: int = field(default=25, metadata=_spec(1, 1000, unit="samples"))
    zaru_noise_alpha_log2: int = field(default=4, metadata=_spec(0, 12, unit="log2 blocks"))
    zaru_rest_noise_init_dps: float = field(default=0.05, metadata=_spec(
        0.001, 10.0, unit="deg/s", doc="at-rest noise per sample before any block"))
    zaru_bias_init_sd_dps: float = field(default=0.5, metadata=_spec(0.001, 20.0, unit="deg/s"))
    zaru_bias_walk_dps_rts: float = field(default=0.003, metadata=_spec(
        0.0, 0.1, unit="deg/s/sqrt(s)"))
    zaru_slope_sd_dps_per_c: float = field(default=0.05, metadata=_spec(
        0.0, 1.0, unit="deg/s per degC", doc="prior of k, temperature regressor"))
    zaru_drift_sd_dps_per_min: float = field(default=0.05, metadata=_spec(
        0.0, 10.0, unit="deg/s per min", doc="prior of k, time regressor"))
    zaru_slope_walk_per_rt_h: float = field(default=1.0, metadata=_spec(
        0.0, 100.0, unit="prior sd per sqrt(h)"))
    zaru_gate_sigma: float = field(default=5.0, metadata=_spec(1.0, 100.0, unit="sigma"))
    zaru_gate_max_rejects: int = field(default=3, metadata=_spec(0, 255, unit="blocks"))
    zaru_straight_sd_dps: float = field(default=1.0, metadata=_spec(
        0.0, 10.0, unit="deg/s", doc="weak update while STRAIGHT; 0: off"))
    # gyro-odometry (a project method, host/spec/gyro_odometry.py): the bias learned at
    # rest and, in motion, from the gyro minus the encoders through the encoders' errors
    # (wheel mismatch, arc and spin scale) learned online; rest confirmed by the gyro. The
    # packaged default. Defaults of the tuned keys: what benchmarks/tune.py chose on the
    # tuning seeds (host/compare/tuned.toml [gyro-odometry]).
    odo_regressor: str = field(default="auto", metadata=_spec(
        choices=("auto", "temp", "time"), doc="u: low-passed die temperature, or time"))
    odo_temp_lag_log2: int = field(default=11, metadata=_spec(
        0, 16, unit="log2 samples", doc="the bias lags the die sensor: EMA of 2^n samples"))
    odo_block_samples: int = field(default=16, metadata=_spec(4, 64, unit="samples"))
    odo_settle_samples: int = field(default=3, metadata=_spec(1, 1000, unit="samples"))
    odo_settle_spin_samples: int = field(default=50, metadata=_spec(1, 1000, unit="samples"))
    odo_halt_samples: int = field(default=10, metadata=_spec(1, 1000, unit="samples"))
    odo_noise_init_dps: float = field(default=0.05, metadata=_spec(
        0.001, 10.0, unit="deg/s", doc="gyro noise per sample before any block"))
    odo_noise_alpha_log2: int = field(default=4, metadata=_spec(0, 12, unit="log2 blocks"))
    odo_bias_init_sd_dps: float = field(default=0.5, metadata=_spec(0.001, 20.0, unit="deg/s"))
    odo_bias_walk_dps_rts: float = field(default=0.0001, metadata=_spec(
        0.0, 0.1, unit="deg/s/sqrt(s)"))
    odo_slope_sd_dps_per_c: float = field(default=0.05, metadata=_spec(
        0.0, 1.0, unit="deg/s per degC", doc="prior of k, temperature regressor"))
    odo_drift_sd_dps_per_min: float = field(default=0.05, metadata=_spec(
        0.0, 10.0, unit="deg/s per min", doc="prior of k, time regressor"))
    odo_slope_walk_per_rt_h: float = field(default=1.0, metadata=_spec(
        0.0, 100.0, unit="prior sd per sqrt(h)"))
    odo_scale_sd: float = field(default=0.01, metadata=_spec(
        0.0, 0.5, doc="prior sd of the encoders' yaw scale errors (arc, spin)"))
    odo_scale_walk_per_rt_h: float = field(default=0.01, metadata=_spec(
        0.0, 1.0, unit="per sqrt(h)"))
    odo_mismatch_sd_deg_per_m: float = field(default=0.25, metadata=_spec(
        0.0, 50.0, unit="deg/m", doc="prior sd of the wheel mismatch's apparent yaw"))
    odo_mismatch_walk_deg_per_m_rt_h: float = field(default=0.1, metadata=_spec(
        0.0, 10.0, unit="deg/m per sqrt(h)"))
    odo_slip_frac: float = field(default=0.03, metadata=_spec(
        0.0, 1.0, doc="sd of the arcs' unmodelled turn, per deg of encoder turn"))
    odo_scrub_frac: float = field(default=0.02, metadata=_spec(
        0.0, 1.0, doc="sd of the spins' unmodelled turn, per deg of encoder turn"))
    odo_edge_frac: float = field(default=0.1, metadata=_spec(
        0.0, 2.0, doc="sd of the spin edges' unmodelled turn, per deg of encoder turn"))
    odo_rock_deg: float = field(default=0.3, metadata=_spec(
        0.0, 10.0, unit="deg", doc="sd of the body's rocking for two blocks after a spin"))
    odo_skew_samples: float = field(default=1.0, metadata=_spec(
        0.0, 10.0, unit="samples", doc="sd of the encoders' latch skew against the gyro"))
    odo_gate_sigma: float = field(default=4.0, metadata=_spec(1.0, 100.0, unit="sigma"))
    odo_rest_sigma: float = field(default=4.0, metadata=_spec(
        1.0, 100.0, unit="sigma", doc="a block without ticks beyond this is a rotation"))
    odo_rotation_min_dps: float = field(default=0.03, metadata=_spec(
        0.0, 100.0, unit="deg/s", doc="and beyond this mean rate (vibration is not turning)"))
    odo_quiet_blocks: int = field(default=3, metadata=_spec(
        1, 255, unit="blocks", doc="gyro-quiet blocks after a rotation before fusing"))
    odo_guard_alpha_log2: int = field(default=5, metadata=_spec(0, 12, unit="log2 blocks"))
    odo_soft_bias_sigmas: float = field(default=2.0, metadata=_spec(
        0.0, 10.0, unit="sigma", doc="the bias moves off the start-up value beyond this"))
    odo_soft_heading_sigmas: float = field(default=0.5, metadata=_spec(
        0.0, 10.0, unit="sigma", doc="the heading correction applies beyond this"))
    odo_sigma_scale: float = field(default=0.005, metadata=_spec(
        0.0, 0.1, doc="the output sigma's gyro scale term, per deg of net turn"))
    odo_sigma_floor_deg: float = field(default=0.05, metadata=_spec(0.0, 10.0, unit="deg"))


SECTIONS = {"kit": KitConfig, "gyro": GyroConfig, "encoders": EncoderConfig,
            "filter": FilterConfig}


@dataclass(frozen=True)
class Profile:
    kit: KitConfig = KitConfig()
    gyro: GyroConfig = GyroConfig()
    encoders: EncoderConfig = EncoderConfig()
    filter: FilterConfig = FilterConfig()
    source: str = "<default>"

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self.kit.sample_hz

    @property
    def tick_period_s(self) -> float:
        """The kit's true tick [s]: the nominal period over the measured clock rate
        ([kit] clock_ppm). Every filter's period (the yaw step, the per-sample process
        noise and time regressor of zaru, the encoder rate of the straight threshold) is
        this one; the logs' time axis stays nominal (seq / sample_hz)."""
        return self.sample_period_s / (1.0 + self.kit.clock_ppm * 1e-6)

    @property
    def datasheet_sensitivity_lsb_per_dps(self) -> float:
        """S of the datasheet for the range: what the chip delivers (the simulator's)."""
        return SENSITIVITY_LSB_PER_DPS[self.gyro.full_scale_dps]

    @property
    def sensitivity_lsb_per_dps(self) -> float:
        """The effective S every filter divides by: the datasheet's over the measured
        [gyro] scale_correction, so that the float reference, the peers and the
        fixed-point constants (yaw_k, thresholds, attenuator table) all take the
        correction here, and the AVR pays no cycle for it."""
        return self.datasheet_sensitivity_lsb_per_dps / self.gyro.scale_correction

    @property
    def top_spin_rate_dps(self) -> float:
        """The fastest spin of the base [deg/s]: on the spot, both wheels at [encoders]
        max_wheel_rpm in opposite directions, 2 v / wheelbase (0 when the key is 0)."""
        e = self.encoders
        v_mps = e.max_wheel_rpm / 60.0 * math.pi * e.wheel_diameter_m
        return math.degrees(2.0 * v_mps / e.wheelbase_m)

    @property
    def tick_length_m(self) -> float:
        return math.pi * self.encoders.wheel_diameter_m / self.encoders.ticks_per_rev

    @property
    def straight_mismatch_q16(self) -> int:
        """straight_mismatch as the Q16 integer the classification uses."""
        return int(round(self.filter.straight_mismatch * 65536))

    @property
    def n_straight_ticks(self) -> int:
        """|DR - DL| over the window at or below which the robot counts as straight.

        The encoder yaw rate is (DR - DL) * tick / wheelbase / (W T); the deg/s threshold of
        the profile is turned into ticks here, rounded down."""
        f = self.filter
        window_s = f.window_samples * self.tick_period_s
        ticks = math.radians(f.straight_rate_dps) * window_s * self.encoders.wheelbase_m \
            / self.tick_length_m
        return int(math.floor(ticks + 1e-9))

    def with_method(self, method: str) -> Profile:
        return self.replace(filter={"method": method})

    def replace(self, **sections: dict[str, Any]) -> Profile:
        """A copy with some keys changed, e.g. replace(filter={"theta_dps": 2.0}); validated."""
        data = self.to_dict()
        for name, values in sections.items():
            data.setdefault(name, {}).update(values)
        return from_dict(data, source=self.source)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def to_toml(self) -> str:
        lines = []
        for name in SECTIONS:
            lines.append(f"[{name}]")
            for key, value in dataclasses.asdict(getattr(self, name)).items():
                lines.append(f"{key} = {_toml_value(value)}")
            lines.append("")
        return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _check(source: str, section: str, key: str, value: Any, fdef: dataclasses.Field) -> Any:
    spec = fdef.metadata
    where = f"{source}: [{section}] {key} = {value!r}"
    unit = f" {spec['unit']}" if spec.get("unit") else ""
    want = fdef.type if isinstance(fdef.type, str) else fdef.type.__name__
    if want == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ProfileError(f"{where}: expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise ProfileError(f"{where}: expected a finite number")
    elif want == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProfileError(f"{where}: expected an integer")
    elif want == "str":
        if not isinstance(value, str):
            raise ProfileError(f"{where}: expected a string")
    elif want == "bool":
        if not isinstance(value, bool):
            raise ProfileError(f"{where}: expected true or false")
    if spec.get("choices") is not None and value not in spec["choices"]:
        allowed = ", ".join(repr(c) for c in spec["choices"])
        raise ProfileError(f"{where}: must be one of {allowed}{unit}")
    lo, hi = spec.get("lo"), spec.get("hi")
    if lo is not None and not (lo <= value <= hi):
        raise ProfileError(f"{where}: must be in [{lo}, {hi}]{unit}")
    return value


def _is_pow2(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def _cross_checks(p: Profile) -> None:
    src, f, e = p.source, p.filter, p.encoders

    def fail(section: str, key: str, value: Any, why: str) -> None:
        raise ProfileError(f"{src}: [{section}] {key} = {value!r}: {why}")

    for key in ("calib_samples", "reset_samples", "stop_mean_max_samples"):
        n = getattr(f, key)
        if not _is_pow2(n):
            fail("filter", key, n, "must be a power of two (the AVR divides by shifting), "
                 f"e.g. {1 << max(0, n.bit_length() - 1)} or {1 << n.bit_length()}")
    if f.zaru_block_samples & (f.zaru_block_samples - 1):
        fail("filter", "zaru_block_samples", f.zaru_block_samples,
             "must be a power of two (the AVR divides by shifting)")
    if f.odo_block_samples & (f.odo_block_samples - 1):
        fail("filter", "odo_block_samples", f.odo_block_samples,
             "must be a power of two (the AVR divides by shifting)")
    if f.zaru_lookahead_samples >= f.zaru_block_samples:
        fail("filter", "zaru_lookahead_samples", f.zaru_lookahead_samples,
             f"must be < zaru_block_samples ({f.zaru_block_samples}): one block held at a time")
    if f.stop_mean_max_samples < f.reset_samples:
        fail("filter", "stop_mean_max_samples", f.stop_mean_max_samples,
             f"must be >= reset_samples ({f.reset_samples})")
    if f.window_samples % f.window_blocks:
        fail("filter", "window_blocks", f.window_blocks,
             f"must divide window_samples ({f.window_samples}) into equal blocks")
    if f.window_samples // f.window_blocks > 255:
        fail("filter", "window_blocks", f.window_blocks,
             f"blocks of {f.window_samples // f.window_blocks} samples exceed the 255 the "
             "filter's block counter holds; use more blocks")
    for key in ("left_b", "right_b"):
        if getattr(e, key) != NO_PIN:
            continue
        if e.mode == "single":
            fail("encoders", key, NO_PIN, "mode = 'single' needs a direction line on this "
                 "pin (high: counting up), e.g. the motor driver's DIR input: one channel "
                 "alone cannot tell forward from back, and counting every edge as forward "
                 "would turn each reversal and each chatter at rest into motion; a base with "
                 "neither quadrature nor a direction line cannot be used")
        fail("encoders", key, NO_PIN, f"mode = {e.mode!r} decodes quadrature and needs "
             "channel B on a pin; for a single-channel encoder set mode = 'single' and a "
             "direction line on this pin")
    if e.left_a == e.right_a:
        fail("encoders", "right_a", e.right_a, "left_a and right_a need different INT pins")
    pins = [e.left_a, e.left_b, e.right_a, e.right_b]
    if len(set(pins)) != 4:
        fail("encoders", "left_b", e.left_b, f"encoder pins must be distinct, got {pins}")
    reserved = {"PC4": "SDA", "PC5": "SCL", "PD0": "RXD", "PD1": "TXD"}
    for key in ("left_b", "right_b"):
        pin = getattr(e, key)
        if pin in reserved:
            fail("encoders", key, pin, f"pin is the {reserved[pin]} line")
    top_dps = p.top_spin_rate_dps
    if p.gyro.full_scale_dps < top_dps:
        ranges = tuple(SENSITIVITY_LSB_PER_DPS)
        fits = [fs for fs in ranges if fs >= top_dps]
        choose = (f"choose full_scale_dps = {fits[0]}" + (f" (or {', '.join(map(str, fits[1:]))})"
                                                          if fits[1:] else "")
                  if fits else f"no range of the MPU-6050 ({', '.join(map(str, ranges))}) covers "
                  "it: lower max_wheel_rpm to what the robot really drives")
        fail("gyro", "full_scale_dps", p.gyro.full_scale_dps,
             f"below the robot's top spin rate, {top_dps:.0f} deg/s (on the spot, both wheels "
             f"at [encoders] max_wheel_rpm = {e.max_wheel_rpm:g}: 2 v / wheelbase_m "
             f"{e.wheelbase_m:g} with v = pi x wheel_diameter_m {e.wheel_diameter_m:g} x rpm "
             f"/ 60); a faster spin saturates the gyro at +-32767 LSB and loses the rest; "
             f"{choose}")
    # Window sums and their difference are int16 on the AVR.
    if 2 * e.max_ticks_per_sample * f.window_samples > 32767:
        fail("encoders", "max_ticks_per_sample", e.max_ticks_per_sample,
             f"2 x {f.window_samples} window samples x this must stay within int16 (32767)")


def from_dict(data: dict[str, Any], source: str = "<dict>") -> Profile:
    """Build and validate a Profile from nested dicts as read from TOML."""
    if not isinstance(data, dict):
        raise ProfileError(f"{source}: expected tables [kit], [gyro], [encoders], [filter]")
    sections: dict[str, Any] = {}
    for name, values in data.items():
        if name not in SECTIONS:
            raise ProfileError(f"{source}: unknown section [{name}]; known: "
                               + ", ".join(f"[{s}]" for s in SECTIONS))
        if not isinstance(values, dict):
            raise ProfileError(f"{source}: [{name}] must be a table of keys")
    for name, cls in SECTIONS.items():
        values = data.get(name, {})
        fields = {fd.name: fd for fd in dataclasses.fields(cls)}
        for key in values:
            if key not in fields:
                raise ProfileError(f"{source}: [{name}] unknown key '{key}'; known keys: "
                                   + ", ".join(fields))
        checked = {key: _check(source, name, key, val, fields[key]) for key, val in values.items()}
        sections[name] = cls(**checked)
    profile = Profile(**sections, source=source)
    _cross_checks(profile)
    # The fixed-point formats are part of the profile's validity: check them on load.
    fixed_params(profile, profile.filter.method)
    return profile


PACKAGE = "yawkit.host.profiles"        # where the packaged profiles travel (the wheel too)
PROFILE_HELP = ("kit profile: a TOML file, or a packaged profile by name (kit, create2; "
                "`yawkit profile list`); a file of that name, if one exists, wins")


def packaged_names() -> list[str]:
    """The packaged profiles by name, sorted: host/profiles/NAME.toml ("create2", "kit")."""
    return sorted(f.name.removesuffix(".toml") for f in resources.files(PACKAGE).iterdir()
                  if f.name.endswith(".toml"))


def packaged_name(spec: str | Path) -> str | None:
    """The packaged profile `spec` names ("kit", "kit.toml"), or None: a name with a folder
    in it is a path."""
    text = str(spec)
    if "/" in text or "\\" in text:
        return None
    name = text.removesuffix(".toml")
    return name if name in packaged_names() else None


def packaged_text(name: str) -> str:
    """The TOML text of a packaged profile ("kit" or "kit.toml"); ProfileError naming the
    packaged ones for any other name."""
    found = packaged_name(name)
    if found is None:
        raise ProfileError(f"{name}: no such packaged profile; packaged: "
                           + ", ".join(packaged_names()))
    return resources.files(PACKAGE).joinpath(f"{found}.toml").read_text(encoding="utf-8")


def load(path: str | Path | None = None) -> Profile:
    """Load a kit profile; None gives the packaged default (kit.toml).

    `path` is a TOML file or the name of a packaged profile ("kit", "create2", with or
    without ".toml"): a file of that name, when one exists, wins (so `--profile kit` on a
    folder holding a file `kit` reads the file); a name with a folder in it is always a
    path. Neither: a ProfileError naming the packaged profiles."""
    if path is None:
        text = resources.files(PACKAGE).joinpath("kit.toml").read_text(encoding="utf-8")
        return _parse(text, "kit.toml (default)")
    given = str(path)
    path = Path(path)
    if not path.is_file():
        name = packaged_name(given)
        if name is not None:
            return packaged(name)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        hint = ""
        if isinstance(exc, FileNotFoundError):
            known = packaged_names()
            stem = path.name.removesuffix(".toml")
            hint = (f" (the packaged profile of that name is --profile {stem})"
                    if stem in known and packaged_name(given) is None else
                    f"; nor is it a packaged profile: {', '.join(known)} "
                    "(`yawkit profile list`)")
        raise ProfileError(f"{given}: cannot read profile: {exc.strerror}{hint}") from None
    source = str(path)
    return _parse(_utf8(raw, source), source)


def _parse(text: str, source: str) -> Profile:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{source}: not valid TOML: {exc}") from None
    return from_dict(data, source=source)


def _utf8(raw: bytes, source: str) -> str:
    """A profile's bytes as text: TOML is UTF-8 (a byte order mark at the start is
    dropped); anything else is a ProfileError naming the line and column."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ProfileError(f"{source}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line "
                           f"{line}, column {column}): a TOML file is UTF-8") from None


def packaged(name: str) -> Profile:
    """A profile shipped in host/profiles, by name with or without ".toml": "kit" (the
    default) or an example such as "create2" (the iRobot Create 2's base)."""
    found = packaged_name(name)
    if found == "kit":
        return load(None)
    return _parse(packaged_text(name), f"{found}.toml (packaged)")


# The geometry the simulator's reference robot takes from the Create 2 example profile.
REFERENCE_GEOMETRY = ("ticks_per_rev", "wheel_diameter_m", "wheelbase_m")


def reference() -> Profile:
    """The simulator's reference kit: the packaged kit.toml on the iRobot Create 2's base
    (the wheel diameter, wheelbase and counts per turn of host/profiles/create2.toml, and
    its gyro range), the
    robot the paper's scenarios (cleaning, ratetable, brush, still), the tuning, the
    benchmarks and the tests simulate. The scenario families draw robots of their own.
    Keeping it the Create 2 keeps every simulated log and figure as it was when kit.toml
    described that base; `load(None)` is the packaged kit.toml itself, the one the
    commands use."""
    kit = load(None)
    c2 = packaged("create2.toml")
    base = {key: getattr(c2.encoders, key) for key in REFERENCE_GEOMETRY}
    # The Create 2's range (kit.toml's faster, smaller robot needs a wider one); its top
    # speed left unset (0): the scenario families redraw the geometry from this profile,
    # and their robots' turn rates are bounded by the simulator's motion limits.
    return kit.replace(gyro={"full_scale_dps": c2.gyro.full_scale_dps},
                       encoders={**base, "max_wheel_rpm": 0.0})


def default() -> Profile:
    """The simulator's reference kit (reference()): what the tests and benchmarks simulate
    with. The commands' default profile is load(None), the packaged kit.toml."""
    return reference()
