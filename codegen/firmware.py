"""Kit profile -> the numbers the ATmega328P firmware needs, and the generated firmware files.

Python computes every register value here (Timer1 for the sample rate, UBRR/U2X for the
baud, TWBR/TWPS for the I2C clock, the MPU-6050 configuration bytes, the encoder pin
mapping); the templates `kit_config.h.j2` and `enc_isr.c.j2` only place them. A profile
value the hardware cannot make is a FirmwareConfigError (a ProfileError) naming the key,
the value and what the clock can make instead.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2

from yawkit.host import __version__ as FW_VERSION
from yawkit.host.kit.frames import sample_frame_bytes
from yawkit.host.kit.motion import STILL_S, still_ticks
from yawkit.host.spec.mpu6050 import DLPF_CFG_BY_HZ, accepted_who_am_i
from yawkit.host.spec.profile import KitConfig, Profile, ProfileError

TEMPLATE_DIR = Path(__file__).parent / "templates"
FIRMWARE_TEMPLATES = {"kit_config.h.j2": "kit_config.h", "enc_isr.c.j2": "enc_isr.c"}

# Timer1 clock select CS12:0 per prescaler (ATmega328P datasheet table 15-6).
TIMER1_PRESCALERS = {1: ("CS10",), 8: ("CS11",), 64: ("CS11", "CS10"), 256: ("CS12",),
                     1024: ("CS12", "CS10")}
TIMER1_TOP_MAX = 65535
# TWI bit-rate prescaler TWPS1:0 -> 1, 4, 16, 64 (datasheet table 22-7).
TWI_PRESCALERS = (1, 4, 16, 64)
TWI_TOLERANCE = 0.02               # |SCL / i2c_hz - 1| accepted
UBRR_MAX = 4095
BAUD_TOLERANCE = 0.02              # |actual / wanted - 1| the UART accepts
STANDARD_BAUDS = (1200, 2400, 4800, 9600, 14400, 19200, 28800, 38400, 57600, 76800,
                  115200, 230400, 250000, 500000, 1000000)
LINK_MAX_LOAD = 0.75               # share of the line the sample frames may take
# MPU-6050 timing, datasheet PS-MPU-6000A-00 rev 3.4 (sections 6.1, 4.28): 100 ms after
# a device reset before registers are reliable, 30 ms gyro start-up (ZRO settled to
# +-1 deg/s). A wait of n ticks spans n periods less the time into its first tick at
# which the write went out: one tick more than the time asks makes it at least that long
# (wait_ticks).
MPU_RESET_S = 0.100
MPU_START_S = 0.030
# After the start-up the output still settles (the wake step through the DLPF): the
# samples of ten time constants of a first-order low-pass at the DLPF bandwidth are
# dropped as well (the step falls to e^-10 of itself; [CHOSEN], the datasheet gives no
# finer settling figure): 80 ms at 20 Hz. The FIFO is reset at the end of the wait.
MPU_SETTLE_TAUS = 10.0
# A FIFO read after k periods (k ticks since the FIFO was last emptied: one, or more
# after ticks without a sample, docs/firmware.md "No rotation lost over a gap") may hold
# at most k + MPU_FIFO_SLACK_PERIODS periods of samples (the part's clock is its own);
# more are dropped (mpu.c). The 512-byte FIFO of the MPU-6500 family, the smallest of the
# accepted parts, bounds the periods one read can cover (256 samples), and so does the
# firmware's 8-bit sample count (255).
MPU_FIFO_SLACK_PERIODS = 0.5
MPU_FIFO_MIN_BYTES = 512
MPU_READ_MAX_SAMPLES = min(MPU_FIFO_MIN_BYTES // 2, 255)
# The firmware reads the MPU-6050's configuration back this often besides after a fault
# (docs/firmware.md, "Sensor health").
MPU_CHECK_S = 1.0
# A command frame may arrive in pieces: a Bluetooth module (an HC-05) forwards what it
# received in radio packets, with gaps of tens of ms between them. The parser keeps a
# frame it has begun across this many seconds without a byte before it starts over.
RX_GAP_S = 0.1
FS_SEL_BY_DPS = {250: 0, 500: 1, 1000: 2, 2000: 3}
MPU_OUTPUT_HZ = 1000               # register update rate chosen with SMPLRT_DIV (see docs)
# Watchdog periods of avr/wdt.h [ms]; the firmware takes the shortest >= WDT_MIN_PERIODS
# tick periods and >= WDT_MIN_MS.
WDT_CHOICES_MS = (15, 30, 60, 120, 250, 500, 1000, 2000, 4000, 8000)
WDT_MIN_PERIODS = 4
WDT_MIN_MS = 120
# TWINT wait bound: this many byte times, counted in loop passes of >= 4 cycles each.
TWI_TIMEOUT_BYTES = 4
TWI_LOOP_MIN_CYCLES = 4
# Pins the firmware uses itself (besides TWI and UART, which profile.py guards).
BUSY_PIN = "PB0"
RESERVED_PINS = {BUSY_PIN: "the firmware's busy pin", "PB6": "a crystal pin (XTAL1)",
                 "PB7": "a crystal pin (XTAL2)", "PC6": "the RESET pin",
                 "PC7": "not a pin of the ATmega328P"}
INT_OF_PIN = {"PD2": 0, "PD3": 1}
# Pin-change interrupt groups (ATmega328P datasheet 12.2.4-12.2.8): the port of a pin
# names its vector, its mask register and its enable bit in PCICR.
PCINT_OF_PORT = {"B": 0, "C": 1, "D": 2}
PCINT_BASE = {"B": 0, "C": 8, "D": 16}          # PCINTn of bit 0 of the port
# The quadrature state table ([encoders] mode x4 / x2): the state is (A << 1) | B, the
# entry for (previous << 2) | now is the count of that transition, or ENC_INVALID when
# both channels changed between two reads (a transition missed: its direction is
# unknown, so it is counted apart, never added).
ENC_INVALID = 2
_GRAY_POSITION = {0b00: 0, 0b10: 1, 0b11: 2, 0b01: 3}   # A leads B when counting up


def quadrature_table(mode: str) -> list[int]:
    """The 16 entries of the decoder's table for mode "x4" (every valid transition) or
    "x2" (those of channel A only), as the firmware's ISRs use them."""
    if mode not in ("x4", "x2"):
        raise ValueError(f"no quadrature table for mode {mode!r}")
    table = []
    for prev in range(4):
        for now in range(4):
            step = (_GRAY_POSITION[now] - _GRAY_POSITION[prev]) % 4
            if step == 2:
                table.append(ENC_INVALID)
            elif step == 0 or (mode == "x2" and (prev ^ now) & 0b10 == 0):
                table.append(0)
            else:
                table.append(1 if step == 1 else -1)
    return table


def decode_states(mode: str, states: list[int], start: int) -> tuple[int, int]:
    """The Python model of the firmware's decoder: the net count and the invalid
    transitions of the (A << 1) | B levels read in turn, from the state `start`. In single
    mode the low bit is the direction line's level and only a change of A counts."""
    count = invalid = 0
    prev = start
    table = quadrature_table(mode) if mode != "single" else None
    for now in states:
        if table is None:
            if (now ^ prev) & 0b10:
                count += 1 if now & 1 else -1
            prev = now
            continue
        d = table[(prev << 2) | now]
        prev = now
        if d == ENC_INVALID:
            invalid += 1
        else:
            count += d
    return count, invalid


class FirmwareConfigError(ProfileError):
    """A profile value the ATmega328P cannot make; names the key, the value and the options."""


@dataclass(frozen=True)
class Timer1Setting:
    prescaler: int
    ocr1a: int              # CTC top: f_cpu / (prescaler * sample_hz) - 1
    cs_bits: tuple[str, ...]

    @property
    def cs_expr(self) -> str:
        return " | ".join(f"_BV({b})" for b in self.cs_bits)


@dataclass(frozen=True)
class UartSetting:
    ubrr: int
    u2x: int
    actual_baud: float
    error: float            # actual / wanted - 1


@dataclass(frozen=True)
class TwiSetting:
    twbr: int
    twps: int               # TWSR prescaler bits
    prescaler: int
    actual_hz: float


def _mhz(f_cpu: int) -> str:
    return f"{f_cpu / 1e6:g} MHz"


def timer1_setting(f_cpu: int, sample_hz: int, where: str = "kit.sample_hz") -> Timer1Setting:
    """Timer1 CTC prescaler and OCR1A that make sample_hz exactly from f_cpu."""
    for prescaler, bits in TIMER1_PRESCALERS.items():
        counts, rest = divmod(f_cpu, prescaler * sample_hz)
        if rest == 0 and 1 <= counts <= TIMER1_TOP_MAX + 1:
            return Timer1Setting(prescaler, counts - 1, bits)
    lo, hi = KitConfig.__dataclass_fields__["sample_hz"].metadata["lo"], \
        KitConfig.__dataclass_fields__["sample_hz"].metadata["hi"]
    exact = [hz for hz in range(int(lo), int(hi) + 1) if _timer1_exact(f_cpu, hz)]
    nearest = sorted(exact, key=lambda hz: (abs(hz - sample_hz), hz))[:4]
    raise FirmwareConfigError(
        f"{where} = {sample_hz}: Timer1 cannot make {sample_hz} Hz exactly from "
        f"{_mhz(f_cpu)} (prescaler 1/8/64/256/1024, OCR1A <= {TIMER1_TOP_MAX}); "
        f"exact rates nearby: {', '.join(f'{hz} Hz' for hz in sorted(nearest)) or 'none'}")


def _timer1_exact(f_cpu: int, hz: int) -> bool:
    return any(f_cpu % (p * hz) == 0 and 1 <= f_cpu // (p * hz) <= TIMER1_TOP_MAX + 1
               for p in TIMER1_PRESCALERS)


def _best_uart(f_cpu: int, baud: int) -> UartSetting:
    best = None
    for u2x in (0, 1):                      # U2X = 0 first: it wins ties (16x sampling)
        div = 8 if u2x else 16
        ubrr = min(max(round(f_cpu / (div * baud)) - 1, 0), UBRR_MAX)
        actual = f_cpu / (div * (ubrr + 1))
        setting = UartSetting(ubrr, u2x, actual, actual / baud - 1.0)
        if best is None or abs(setting.error) < abs(best.error) - 1e-12:
            best = setting
    assert best is not None
    return best


def uart_setting(f_cpu: int, baud: int, where: str = "kit.baud") -> UartSetting:
    """UBRR0 and U2X0 for baud at f_cpu; an error when no setting is within 2 %."""
    best = _best_uart(f_cpu, baud)
    if abs(best.error) <= BAUD_TOLERANCE + 1e-12:
        return best
    ok = [b for b in STANDARD_BAUDS if abs(_best_uart(f_cpu, b).error) <= BAUD_TOLERANCE]
    raise FirmwareConfigError(
        f"{where} = {baud}: {_mhz(f_cpu)} cannot make it within "
        f"{BAUD_TOLERANCE * 100:g} % (best {best.actual_baud:.0f} baud, "
        f"{best.error * 100:+.1f} %, U2X={best.u2x} UBRR={best.ubrr}); "
        f"rates within {BAUD_TOLERANCE * 100:g} % at this clock: "
        + ", ".join(str(b) for b in ok))


def check_link_load(baud: float, sample_hz: int, where: str = "kit.baud",
                    configured: int | None = None, method: str | None = None) -> float:
    """Share of the line the sample frames of the filter method take (10 bits a byte; a
    method with the heading's sigma sends 4 bytes more: frames.sample_frame_bytes) at the
    achieved baud; an error above 75 %, naming the configured value."""
    size = sample_frame_bytes(method)
    load = size * 10 * sample_hz / baud
    if load > LINK_MAX_LOAD:
        need = size * 10 * sample_hz / LINK_MAX_LOAD
        shown = f"{configured}" if configured is not None else f"{baud:.0f}"
        raise FirmwareConfigError(
            f"{where} = {shown}: {size}-byte frames at kit.sample_hz = "
            f"{sample_hz} take {load * 100:.0f} % of the line (at most "
            f"{LINK_MAX_LOAD * 100:g} % leaves room for replies); use {need:.0f} baud or more")
    return load


def twi_setting(f_cpu: int, i2c_hz: int, where: str = "gyro.i2c_hz") -> TwiSetting:
    """TWBR and prescaler for SCL = f_cpu / (16 + 2 TWBR 4^TWPS) within 2 % of i2c_hz."""
    for twps, prescaler in enumerate(TWI_PRESCALERS):
        exact = (f_cpu / i2c_hz - 16) / (2 * prescaler)
        if exact > 255.5:
            continue                        # a larger prescaler may reach it
        options = [TwiSetting(twbr, twps, prescaler, f_cpu / (16 + 2 * twbr * prescaler))
                   for twbr in {math.floor(exact), math.ceil(exact)} if 0 <= twbr <= 255]
        if options:
            best = min(options, key=lambda s: (abs(s.actual_hz - i2c_hz), -s.twbr))
            if abs(best.actual_hz / i2c_hz - 1) <= TWI_TOLERANCE + 1e-12:
                return best
        break
    fastest = f_cpu / 16
    slowest = f_cpu / (16 + 2 * 255 * 64)
    near = set()
    for prescaler in TWI_PRESCALERS:
        exact = (f_cpu / i2c_hz - 16) / (2 * prescaler)
        for twbr in (math.floor(exact), math.ceil(exact)):
            if 0 <= twbr <= 255:
                near.add(round(f_cpu / (16 + 2 * twbr * prescaler)))
    nearest = sorted(sorted(near, key=lambda n: abs(n - i2c_hz))[:2])
    raise FirmwareConfigError(
        f"{where} = {i2c_hz}: the TWI clock at {_mhz(f_cpu)} spans {slowest:.0f}..{fastest:.0f}"
        f" Hz and cannot make {i2c_hz} Hz within {TWI_TOLERANCE * 100:g} %"
        + (f"; nearest: {', '.join(f'{n} Hz' for n in nearest)}" if nearest else ""))


def twi_timeout_loops(f_cpu: int, scl_hz: float) -> int:
    """Passes of the TWINT wait loop that cover TWI_TIMEOUT_BYTES byte times (9 SCL each)."""
    cycles = TWI_TIMEOUT_BYTES * 9 * f_cpu / scl_hz
    loops = math.ceil(cycles / TWI_LOOP_MIN_CYCLES)
    if loops > 65535:
        raise FirmwareConfigError(f"gyro.i2c_hz = {scl_hz:.0f}: too slow for the TWI timeout "
                                  f"counter at {_mhz(f_cpu)}")
    return loops


def wdt_timeout(sample_hz: int) -> str:
    """The avr/wdt.h WDTO_ constant: shortest >= 4 tick periods and >= 120 ms."""
    need_ms = max(WDT_MIN_PERIODS * 1000.0 / sample_hz, WDT_MIN_MS)
    for ms in WDT_CHOICES_MS:
        if ms >= need_ms:
            return f"WDTO_{ms // 1000}S" if ms >= 1000 else f"WDTO_{ms}MS"
    return "WDTO_8S"


def wait_ticks(seconds: float, sample_hz: int) -> int:
    """Ticks to wait after a write so that the next write is >= seconds later wherever
    in their ticks both fall: the periods that cover the time, plus one."""
    return math.ceil(seconds * sample_hz - 1e-9) + 1


def mpu_start_s(profile: Profile) -> float:
    """The start-up time and the DLPF's settling after wake [s] (MPU_SETTLE_TAUS)."""
    return MPU_START_S + MPU_SETTLE_TAUS / (2.0 * math.pi * profile.gyro.dlpf_hz)


def mpu_fifo_max(profile: Profile, span: int = 1) -> int:
    """Most FIFO samples a read after `span` periods takes: span + MPU_FIFO_SLACK_PERIODS
    periods of the part's samples, and at least 2 (at most MPU_READ_MAX_SAMPLES)."""
    per_tick = mpu_registers(profile)["output_hz"] / profile.kit.sample_hz
    most = max(2, math.floor((span + MPU_FIFO_SLACK_PERIODS) * per_tick) + 1)
    return min(most, MPU_READ_MAX_SAMPLES)


def mpu_fifo_span_max(profile: Profile) -> int:
    """The most periods one FIFO read can cover: those whose samples (with the slack) fit
    MPU_READ_MAX_SAMPLES; at least 1."""
    per_tick = mpu_registers(profile)["output_hz"] / profile.kit.sample_hz
    span = 1
    while math.floor((span + 1 + MPU_FIFO_SLACK_PERIODS) * per_tick) + 1 <= MPU_READ_MAX_SAMPLES:
        span += 1
    return span


def mpu_registers(profile: Profile) -> dict[str, int]:
    """MPU-6050 configuration bytes: SMPLRT_DIV (0x19), CONFIG (0x1A), GYRO_CONFIG (0x1B)."""
    g = profile.gyro
    dlpf_cfg = DLPF_CFG_BY_HZ[g.dlpf_hz]
    gyro_rate = 8000 if dlpf_cfg in (0, 7) else 1000    # gyro output rate [Hz], register map 4.2
    smplrt_div = gyro_rate // MPU_OUTPUT_HZ - 1
    return {"smplrt_div": smplrt_div, "config": dlpf_cfg,
            "gyro_config": FS_SEL_BY_DPS[g.full_scale_dps] << 3,
            "output_hz": gyro_rate // (1 + smplrt_div), "dlpf_cfg": dlpf_cfg,
            "fs_sel": FS_SEL_BY_DPS[g.full_scale_dps]}


def _pin(name: str) -> dict[str, Any]:
    port, bit = name[1], int(name[2])
    return {"name": name, "bit": bit, "pin_reg": f"PIN{port}", "port_reg": f"PORT{port}",
            "ddr_reg": f"DDR{port}", "pin_bit": f"PIN{port}{bit}",
            "port_bit": f"PORT{port}{bit}", "ddr_bit": f"DD{port}{bit}"}


def encoder_wheels(profile: Profile) -> list[dict[str, Any]]:
    """Per wheel: A on INT0/INT1 (vector, sense bits), B's port registers and, for the
    quadrature modes, its pin-change interrupt."""
    e = profile.encoders
    wheels = []
    for side in ("left", "right"):
        a_name, b_name = getattr(e, f"{side}_a"), getattr(e, f"{side}_b")
        for key, pin in ((f"{side}_a", a_name), (f"{side}_b", b_name)):
            if pin in RESERVED_PINS:
                raise FirmwareConfigError(f"{profile.source}: encoders.{key} = {pin!r}: "
                                          f"pin is {RESERVED_PINS[pin]}")
        n = INT_OF_PIN[a_name]
        port = b_name[1]
        wheels.append({"side": side, "upper": side.upper(), "int": n,
                       "vector": f"INT{n}_vect", "isc": f"ISC{n}0", "int_bit": f"INT{n}",
                       "intf_bit": f"INTF{n}", "a": _pin(a_name), "b": _pin(b_name),
                       "pcint": PCINT_BASE[port] + int(b_name[2]),
                       "pcint_group": PCINT_OF_PORT[port]})
    return wheels


def pcint_groups(wheels: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The pin-change interrupt groups the B channels use: vector, mask and the wheels."""
    groups: dict[int, dict[str, Any]] = {}
    for w in wheels:
        g = groups.setdefault(w["pcint_group"], {
            "n": w["pcint_group"], "vector": f"PCINT{w['pcint_group']}_vect",
            "msk": f"PCMSK{w['pcint_group']}", "ie": f"PCIE{w['pcint_group']}",
            "if": f"PCIF{w['pcint_group']}", "wheels": [], "bits": []})
        g["wheels"].append(w)
        g["bits"].append(f"PCINT{w['pcint']}")
    return [groups[k] for k in sorted(groups)]


def profile_id(profile: Profile) -> str:
    """8 hex digits identifying the profile's values (shown in the kit's version reply)."""
    return hashlib.sha256(profile.to_toml().encode()).hexdigest()[:8]


def firmware_context(profile: Profile) -> dict[str, Any]:
    """Everything the firmware templates place, computed from the profile."""
    k, g = profile.kit, profile.gyro
    src = profile.source
    t1 = timer1_setting(k.f_cpu_hz, k.sample_hz, f"{src}: kit.sample_hz")
    uart = uart_setting(k.f_cpu_hz, k.baud, f"{src}: kit.baud")
    load = check_link_load(uart.actual_baud, k.sample_hz, f"{src}: kit.baud", k.baud,
                           profile.filter.method)
    twi = twi_setting(k.f_cpu_hz, g.i2c_hz, f"{src}: gyro.i2c_hz")
    mpu = mpu_registers(profile)
    wheels = encoder_wheels(profile)
    from .loop_budget import span_max  # the loop budget bounds it (it imports this module)
    span = span_max(profile)
    return {
        "source": src,
        "profile_id": profile_id(profile),
        "fw_version": FW_VERSION,
        "f_cpu_hz": k.f_cpu_hz,
        "sample_hz": k.sample_hz,
        "timer1": t1,
        "uart": uart,
        "baud": k.baud,
        "baud_error_pct": f"{uart.error * 100:+.2f}",
        "link_load_pct": f"{load * 100:.0f}",
        "twi": twi,
        "i2c_hz": g.i2c_hz,
        "twi_timeout_loops": twi_timeout_loops(k.f_cpu_hz, twi.actual_hz),
        "mpu": mpu,
        "mpu_addr": f"0x{g.address:02X}",
        "full_scale_dps": g.full_scale_dps,
        "dlpf_hz": g.dlpf_hz,
        "mpu_reset_ticks": wait_ticks(MPU_RESET_S, k.sample_hz),
        "mpu_start_ticks": max(2, wait_ticks(mpu_start_s(profile), k.sample_hz)),
        "mpu_start_ms": f"{mpu_start_s(profile) * 1000:.0f}",
        "mpu_fifo_max_by_span": [mpu_fifo_max(profile, k) for k in range(1, span + 1)],
        "span_max": span,
        "span_fifo_max": mpu_fifo_span_max(profile),
        "mpu_who_am_i": ", ".join(f"0x{w:02X}u" for w in accepted_who_am_i(mpu["config"])),
        "mpu_check_ticks": max(1, round(MPU_CHECK_S * k.sample_hz)),
        "mpu_check_s": f"{MPU_CHECK_S:g}",
        "wdt_timeout": wdt_timeout(k.sample_hz),
        "wheels": wheels,
        "enc_mode": profile.encoders.mode,
        "enc_table": (quadrature_table(profile.encoders.mode)
                      if profile.encoders.mode != "single" else None),
        "enc_invalid": ENC_INVALID,
        "pcint_groups": pcint_groups(wheels) if profile.encoders.mode != "single" else [],
        "rx_gap_ticks": max(2, math.ceil(RX_GAP_S * k.sample_hz - 1e-9)),
        "rx_gap_ms": f"{RX_GAP_S * 1000:g}",
        "enc_event_ticks": k.sample_hz,
        "still_ticks": still_ticks(k.sample_hz),
        "still_ms": f"{STILL_S * 1000:g}",
    }


def _environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              trim_blocks=True, lstrip_blocks=True)


def render_firmware_sources(profile: Profile, out_dir: str | Path) -> list[Path]:
    """Write kit_config.h and enc_isr.c for the profile into out_dir; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctx = firmware_context(profile)
    env = _environment()
    paths = []
    for template, name in FIRMWARE_TEMPLATES.items():
        path = out / name
        text = env.get_template(template).render(**ctx)
        if not path.exists() or path.read_text() != text:   # keep mtimes for make-like tools
            path.write_text(text)
        paths.append(path)
    return paths
