"""The loop's time budget on silicon: does one tick's work fit the sample period?

simavr 1.6 does not model the TWI bit rate (docs/virtual_kit.md), so the virtual kit
cannot show a profile whose loop is too slow for the chip. `check_loop_budget` computes
it from the profile before the firmware is built (`codegen build`, `flash`, `sim`,
`generate --firmware`), and refuses a profile that cannot fit, saying by how much:

- **CPU**, in the longest tick that steps the filter: the MPU-6050 reads (the TWI driver
  polls TWINT, so the CPU waits for the bus: `twi_tick_bit_times` SCL periods at
  `[gyro] i2c_hz`: the configuration check, INT_STATUS .. TEMP_OUT, FIFO_COUNT, the
  FIFO's samples of up to 1.5 periods and the reads that prove the FIFO read), the
  filter's worst step (`FILTER_WORST_CYCLES`, per method), the rest of the tick's work
  (`TICK_REST_CYCLES`) and the interrupts of one period (every edge that interrupts, of A
  and of B, with both wheels at `[encoders] max_ticks_per_sample` in the profile's mode,
  at the cost measured in simavr, `ENCODER_EDGE_CYCLES`; the UART's bytes of the tick,
  Timer1) at
  `[kit] f_cpu_hz` must fit one period of `[kit] sample_hz`: a tick that does not
  overruns (LOOP_OVERRUN), and the tick it skips is a gap in the recording;
- **the line**: the tick's bytes at `[kit] baud` (10 bits a byte, 8N1) must leave within
  the period; the UDRE interrupt sends them while the CPU works or sleeps, so the line
  runs beside the CPU, not after it. (codegen/firmware.py asks more of the line: at most
  75 % of it, to leave room for replies.)

**Gaps** (docs/firmware.md, "No rotation lost over a gap"): after ticks without a sample
the next read takes the samples of all of them, and that tick steps the filter once a
period, k times. `span_max` is the largest k whose tick (the FIFO read of k periods and
k worst steps) still fits the period, within what the FIFO holds
(codegen/firmware.py `mpu_fifo_span_max`); the firmware drops a longer gap's samples
(KIT_SPAN_MAX). A profile is refused only when a tick of one period does not fit;
`check_loop_budget` returns the budget of the span_max tick, the longest the firmware
runs.

The bytes per tick are `sample_frame_bytes(method)` of host/kit/frames.py (one sample
frame: `SAMPLE_FRAME_BYTES`, 4 more with the heading's sigma of a method that has one),
read when the budget is computed: the frame format lives there.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from yawkit.host.kit import frames
from yawkit.host.spec.profile import KitConfig, Profile, ProfileError

from .firmware import FirmwareConfigError

# Worst cycles of one step of the generated fixed-point filter on the ATmega328P
# (avr-gcc -Os, simavr's cycle counter, from the caller's argument set-up to the
# return), measured by `python benchmarks/avr_cycles.py` on its bench sequence
# (calibration, a long stop with every I-controller reset, straights, curves, encoder
# glitches; 3000 steps): raw 576, hdr 620, ehdr 814, augmented 1312 at the default
# profile; zaru 6209 at its tuned profile (the step that fuses a block; its table in
# docs/fixed_point.md, "ZARU", "On the AVR").
# gyro-odometry: its worst stage of a block's end, measured by `python benchmarks/odo_avr.py`
# on its bench (docs/fixed_point.md, "gyro-odometry", "On the AVR"); a span steps it as
# often as the other methods, so a gap's tick is bounded by span x this worst.
FILTER_WORST_CYCLES = {"raw": 576, "hdr": 620, "ehdr": 814, "augmented": 1312, "zaru": 6209,
                       "gyro-odometry": 21_986}
# The rest of a tick: the worst busy time measured by `python benchmarks/firmware.py`
# (default profile, the virtual kit on 60 s of `cleaning` seed 1, plain and with a ping,
# a reset-yaw and a recalibrate: the ping tick, which builds the 94-byte reply; PB0 high
# from the wake-up to the end of the tick's work), taken whole as a safe bound: it holds
# that tick's filter step (counted again in FILTER_WORST_CYCLES) and the time simavr
# charges for its TWI bytes (about 10 us a byte whatever TWBR says, counted again at the
# profile's SCL in twi_tick_bit_times), so it errs on the safe side by those (about
# 11,000 cycles). tests/test_loop_budget.py measures the worst tick again, a gap's tick
# that steps the filter KIT_SPAN_MAX times among them, and fails if it outgrows the budget.
# Measured 24,195 with the steps over a gap (item 3), 23,933 before; 24,500 keeps a
# margin. (Before issue 18 it was 12,962 - 2,400, the worst tick before the bursts were
# proven, the ping reply lengthened and the frame buffer made static.)
TICK_REST_CYCLES = 24_500


def twi_read_bit_times(n_bytes: int) -> int:
    """SCL periods of one register read of n bytes (firmware/avr/twi.c twi_read): START,
    SLA+W, the register, repeated START, SLA+R, the data, STOP: 9 periods a byte (8 bits
    and the acknowledge), about one for each START, repeated START and STOP."""
    return (3 + n_bytes) * 9 + 3


# The reads of the longest tick that steps the filter (firmware/avr/mpu.c, mpu_read): the
# configuration check (mpu_verify: USER_CTRL .. PWR_MGMT_1, SMPLRT_DIV .. GYRO_CONFIG,
# FIFO_EN, INT_ENABLE; once a second and after a fault), then INT_STATUS .. TEMP_OUT and
# FIFO_COUNT, the FIFO's samples (at most KIT_MPU_FIFO_MAX_BY_SPAN's for the periods the
# read covers, 2 bytes each: 31 at 50 Hz after one period), and the reads that prove the
# FIFO read (FIFO_COUNT, USER_CTRL .. PWR_MGMT_1; not counted before issue 18's item 3).
TWI_CHECK_READS = (2, 3, 1, 1)
TWI_SAMPLE_READS = (9, 2)
TWI_PROOF_READS = (2, 2)
TWI_TICK_BIT_TIMES = sum(twi_read_bit_times(n) for n in
                         TWI_CHECK_READS + TWI_SAMPLE_READS + TWI_PROOF_READS)


def twi_tick_bit_times(profile: Profile, span: int = 1) -> int:
    """SCL periods of the longest tick's reads after `span` periods: TWI_TICK_BIT_TIMES
    and the FIFO read."""
    from .firmware import mpu_fifo_max
    return TWI_TICK_BIT_TIMES + twi_read_bit_times(2 * mpu_fifo_max(profile, span))


# Encoder interrupts: what one edge costs the code it interrupts [cycles], per [encoders]
# mode, (an edge of A on INT0/INT1, an edge of B on the pin-change interrupt): measured in
# simavr by `python benchmarks/isr_cycles.py` (codegen/bench/isr.py: the vector's jmp, the
# ISR, reti; the worst edge of the default pins and of both B pins on port B), plus the
# 4-cycle interrupt response (the PC pushed) that simavr 1.6 does not charge (ATmega328P
# datasheet, "Interrupt Response Time"). B's figure is the pin-change ISR of a port that
# holds both B pins (it reads both wheels); a B pin alone on its port costs what A does
# (encoder_edge_cycles). In single mode B is a level, not an interrupt.
# tests/test_loop_budget.py measures them again and fails if an edge costs more.
ISR_RESPONSE_CYCLES = 4
ENCODER_EDGE_CYCLES = {"x4": (80, 124), "x2": (80, 124), "single": (72, 0)}
# The other interrupts (avr-gcc 5.4 -Os, counted in avr-objdump -d of the firmware: the
# 4-cycle response and the vector's jmp, the pushes, the body, the pops, reti):
UART_ISR_CYCLES = 61            # USART_UDRE, one per byte sent, and one more that stops it
TIMER_ISR_CYCLES = 39           # TIMER1_COMPA, once a tick
UART_BITS_PER_BYTE = 10         # 8N1: start, 8 data, stop


def encoder_edges_per_tick(mode: str, counts: int) -> tuple[int, int]:
    """Interrupts of one wheel in a tick that counts `counts` [ticks] in `mode`: (edges of
    A, edges of B). x4 counts every edge, A and B alternating; x2 counts the edges of A,
    and B moves once between two of them (up to one more at the ends of the tick); single
    counts the channel's edges, its B a level that raises none."""
    if mode == "x4":
        return (counts + 1) // 2, (counts + 1) // 2
    if mode == "x2":
        return counts, counts + 1
    return counts, 0


def encoder_isr_cycles(profile: Profile) -> int:
    """Cycles of the encoder interrupts of one tick, both wheels at [encoders]
    max_ticks_per_sample (the most a tick may count)."""
    e = profile.encoders
    a, b = encoder_edges_per_tick(e.mode, e.max_ticks_per_sample)
    cost_a, cost_b = encoder_edge_cycles(profile)
    return 2 * (a * cost_a + b * cost_b)


def encoder_edge_cycles(profile: Profile) -> tuple[int, int]:
    """(an edge of A, an edge of B) for the profile's mode and pins [cycles]: a B pin
    alone on its port has the vector of its wheel's A ISR (enc_isr.c.j2, ISR_ALIASOF)."""
    e = profile.encoders
    cost_a, cost_b = ENCODER_EDGE_CYCLES[e.mode]
    if cost_b and e.left_b[1] != e.right_b[1]:
        return cost_a, cost_a
    return cost_a, cost_b


def frame_bytes_per_tick(method: str | None = None) -> int:
    """Bytes the kit sends every tick: one sample frame of the filter method
    (host/kit/frames.py)."""
    return int(frames.sample_frame_bytes(method))


@dataclass(frozen=True)
class LoopBudget:
    """One tick's time on silicon against the period [s] (cycles at f_cpu_hz)."""
    sample_hz: int
    f_cpu_hz: int
    i2c_hz: int
    baud: int
    method: str
    twi_s: float                # the tick's reads on the bus (the CPU polls meanwhile)
    filter_cycles: int          # the filter's worst step, times `span`
    rest_cycles: int            # the rest of the tick's work
    isr_cycles: int             # interrupts of one period
    frame_bytes: int            # UART bytes of one tick
    span: int = 1               # periods the tick's read covers, filter steps in the tick

    @property
    def period_s(self) -> float:
        return 1.0 / self.sample_hz

    @property
    def cycles(self) -> int:
        """CPU cycles of one tick besides the wait for the bus."""
        return self.filter_cycles + self.rest_cycles + self.isr_cycles

    @property
    def cpu_s(self) -> float:
        return self.twi_s + self.cycles / self.f_cpu_hz

    @property
    def line_s(self) -> float:
        return self.frame_bytes * UART_BITS_PER_BYTE / self.baud

    @property
    def cpu_share(self) -> float:
        return self.cpu_s / self.period_s

    @property
    def line_share(self) -> float:
        return self.line_s / self.period_s

    def describe(self) -> str:
        """One line: each share of the period."""
        return (f"loop at {self.sample_hz} Hz ({self.period_s * 1e3:.3f} ms): CPU "
                f"{self.cpu_s * 1e3:.3f} ms ({self.cpu_share * 100:.1f} %: MPU-6050 reads "
                f"{self.twi_s * 1e3:.3f} ms at {self.i2c_hz} Hz, {self.method} filter "
                f"{self.filter_cycles}"
                + (f" ({self.span} steps: a gap of {self.span} periods)" if self.span > 1
                   else "") + f" + rest {self.rest_cycles} + interrupts "
                f"{self.isr_cycles} cycles at {self.f_cpu_hz / 1e6:g} MHz); line "
                f"{self.line_s * 1e3:.3f} ms ({self.line_share * 100:.1f} %: "
                f"{self.frame_bytes} bytes at {self.baud} baud)")


def loop_budget(profile: Profile, span: int = 1) -> LoopBudget:
    """The budget of one tick for the profile (nominal clock rates: the firmware checks
    that the hardware makes them within 2 %), whose read covers `span` periods and which
    steps the filter as often."""
    k, g = profile.kit, profile.gyro
    frame_bytes = frame_bytes_per_tick(profile.filter.method)
    isr = (TIMER_ISR_CYCLES + encoder_isr_cycles(profile)
           + (frame_bytes + 1) * UART_ISR_CYCLES)
    return LoopBudget(sample_hz=k.sample_hz, f_cpu_hz=k.f_cpu_hz, i2c_hz=g.i2c_hz,
                      baud=k.baud, method=profile.filter.method,
                      twi_s=twi_tick_bit_times(profile, span) / g.i2c_hz,
                      filter_cycles=span * FILTER_WORST_CYCLES[profile.filter.method],
                      rest_cycles=TICK_REST_CYCLES, isr_cycles=isr, frame_bytes=frame_bytes,
                      span=span)


def span_max(profile: Profile) -> int:
    """The most periods one tick's read may cover (KIT_SPAN_MAX): the largest span whose
    tick fits the period, within what the FIFO holds; 1 when no longer one fits (the
    firmware then drops a gap's samples)."""
    from .firmware import mpu_fifo_span_max
    best = 1
    for span in range(2, mpu_fifo_span_max(profile) + 1):
        b = loop_budget(profile, span)
        if b.cpu_s > b.period_s:
            break
        best = span
    return best


def _fastest_rate(profile: Profile) -> int:
    """The highest sample_hz whose tick fits its period (the FIFO read shrinks as the rate
    grows, so this is searched, not solved); 0 if none of the allowed rates does."""
    lo = dataclasses.fields(KitConfig)[0].metadata["lo"]
    for hz in range(profile.kit.sample_hz - 1, int(lo) - 1, -1):
        try:
            b = loop_budget(profile.replace(kit={"sample_hz": hz}))
        except ProfileError:
            continue
        if b.cpu_s <= b.period_s:
            return hz
    return 0


def _most_ticks_per_sample(profile: Profile) -> int:
    """The largest max_ticks_per_sample whose tick fits the period at this rate (the
    encoder interrupts shrink with it); 0 if none does."""
    for n in range(profile.encoders.max_ticks_per_sample - 1, 0, -1):
        b = loop_budget(profile.replace(encoders={"max_ticks_per_sample": n}))
        if b.cpu_s <= b.period_s:
            return n
    return 0


def check_loop_budget(profile: Profile) -> LoopBudget:
    """The budget, or a FirmwareConfigError (a ProfileError) saying which part does not fit
    the period, by how much, and what would."""
    b = loop_budget(profile)
    src, period = profile.source, b.period_s
    problems = []
    if b.cpu_s > period:
        over = b.cpu_s - period
        fastest = _fastest_rate(profile)
        fits = [f"sample_hz <= {fastest}"] if fastest else []
        rest_s = b.cycles / b.f_cpu_hz
        bits = twi_tick_bit_times(profile)
        if rest_s < period:
            need_i2c = math.ceil(bits / (period - rest_s))
            if need_i2c <= 400_000 and need_i2c > b.i2c_hz:
                fits.append(f"[gyro] i2c_hz >= {need_i2c}")
        ticks = _most_ticks_per_sample(profile)
        if ticks:
            fits.append(f"[encoders] max_ticks_per_sample <= {ticks}")
        e = profile.encoders
        edges_a, edges_b = encoder_edges_per_tick(e.mode, e.max_ticks_per_sample)
        cost_a, cost_b = encoder_edge_cycles(profile)
        encoders = (f"the encoders {encoder_isr_cycles(profile)}: 2 wheels x ({edges_a} edges "
                    f"of A x {cost_a}" + (f" + {edges_b} of B x {cost_b}" if edges_b else "")
                    + f" cycles) at [encoders] max_ticks_per_sample = "
                    f"{e.max_ticks_per_sample} in mode {e.mode}")
        problems.append(
            f"[kit] sample_hz = {b.sample_hz}: a tick's work takes {b.cpu_s * 1e3:.3f} ms on "
            f"the chip, {over * 1e3:.3f} ms ({over / period * 100:.0f} %) more than the "
            f"{period * 1e3:.3f} ms period: the MPU-6050 reads {b.twi_s * 1e3:.3f} ms "
            f"([gyro] i2c_hz = {b.i2c_hz}: {bits} SCL periods with the "
            f"configuration check, the CPU polling), then {b.cycles} cycles at [kit] "
            f"f_cpu_hz = {b.f_cpu_hz} "
            f"({b.cycles / b.f_cpu_hz * 1e3:.3f} ms: the {b.method} filter's worst step "
            f"{b.filter_cycles}, the rest of the tick {b.rest_cycles}, interrupts "
            f"{b.isr_cycles}, of which {encoders})" + (f"; it fits with {' or '.join(fits)}" if fits else
                                   "; no sample_hz or i2c_hz makes it fit"))
    if b.line_s > period:
        over = b.line_s - period
        need = math.ceil(b.frame_bytes * UART_BITS_PER_BYTE * b.sample_hz)
        problems.append(
            f"[kit] baud = {b.baud}: the tick's {b.frame_bytes}-byte sample frame takes "
            f"{b.line_s * 1e3:.3f} ms on the line, {over * 1e3:.3f} ms "
            f"({over / period * 100:.0f} %) more than the {period * 1e3:.3f} ms period at "
            f"[kit] sample_hz = {b.sample_hz}; it needs {need} baud or more")
    if problems:
        raise FirmwareConfigError(f"{src}: the loop cannot keep up on silicon: "
                                  + "; and ".join(problems))
    return loop_budget(profile, span_max(profile))
