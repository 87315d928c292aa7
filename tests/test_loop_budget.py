"""The loop's time budget on silicon (codegen/loop_budget.py): the build refuses a profile
whose tick cannot fit its period on the chip, which the virtual kit cannot show (simavr
does not model the TWI bit rate), and says by how much."""
import re

import pytest

from yawkit.codegen import cli as codegen_cli
from yawkit.codegen import loop_budget as lb
from yawkit.codegen.build import build_firmware
from yawkit.codegen.firmware import FirmwareConfigError
from yawkit.host.kit import frames
from yawkit.host.spec import profile as prof


def zaru_kit() -> prof.Profile:
    """The packaged kit with zaru, the method these budgets were measured with: the
    machinery is the method's worst step plus the rest of the tick (conftest.py,
    zaru_profile); the packaged method's own budget is test_the_packaged_method_fits."""
    return prof.default().with_method("zaru")


def test_the_packaged_method_fits_the_period():
    """gyro-odometry's tick fits its period, with less room than zaru's (its worst step;
    the room targets are benchmarks/firmware.py's and odo_avr.py's), and frames of 33 bytes."""
    packaged = prof.default()
    assert packaged.filter.method == "gyro-odometry"
    b = lb.loop_budget(packaged)
    assert b.cpu_share < 1.0 and b.line_share < 0.5
    assert b.filter_cycles == lb.FILTER_WORST_CYCLES["gyro-odometry"]
    assert b.cpu_share > lb.loop_budget(zaru_kit()).cpu_share
    assert b.frame_bytes == frames.sample_frame_bytes("gyro-odometry") == 33
    assert lb.check_loop_budget(packaged).cpu_share <= 1.0


def test_every_method_has_its_measured_worst_step():
    assert set(lb.FILTER_WORST_CYCLES) == set(prof.SPEC_METHODS)
    assert all(c > 0 for c in lb.FILTER_WORST_CYCLES.values())


def test_the_default_kit_fits_with_room():
    b = lb.loop_budget(zaru_kit())
    assert b.cpu_share < 0.4 and b.line_share < 0.5
    # 1026 SCL periods at 400 kHz: the configuration check (4 reads), INT_STATUS .. TEMP_OUT,
    # FIFO_COUNT, the FIFO read of up to 31 samples (62 bytes, 588 periods) and the two
    # reads that prove it
    assert lb.TWI_TICK_BIT_TIMES == 438
    assert lb.twi_tick_bit_times(zaru_kit()) == 1026 and b.twi_s == pytest.approx(0.002565)
    # the tick after a gap of 10 periods (KIT_SPAN_MAX) still fits
    worst = lb.check_loop_budget(zaru_kit())
    assert worst.span == 10 and worst.cpu_share <= 1.0
    assert b.frame_bytes == frames.SAMPLE_FRAME_BYTES


def test_the_tick_bytes_follow_the_frame_format(monkeypatch):
    base = lb.loop_budget(zaru_kit())
    monkeypatch.setattr(frames, "SAMPLE_FRAME_BYTES", frames.SAMPLE_FRAME_BYTES + 10)
    longer = lb.loop_budget(zaru_kit())
    assert longer.frame_bytes == base.frame_bytes + 10
    assert longer.line_s == pytest.approx(base.line_s + 100 / base.baud)
    assert longer.isr_cycles == base.isr_cycles + 10 * lb.UART_ISR_CYCLES


def slow_i2c():
    # 100 Hz with a 50 kHz I2C clock: the sensor reads alone (the FIFO's 1 kHz samples
    # among them) outlast the 10 ms period (the line is fast enough: the firmware's own
    # checks passed it, and the build went on)
    return zaru_kit().replace(kit={"sample_hz": 100, "baud": 250_000},
                                  gyro={"i2c_hz": 50_000})


def test_a_loop_the_chip_cannot_keep_up_with_is_refused_saying_by_how_much():
    with pytest.raises(FirmwareConfigError) as err:
        lb.check_loop_budget(slow_i2c())
    msg = str(err.value)
    assert msg.startswith("kit.toml (default): the loop cannot keep up on silicon: "
                          "[kit] sample_hz = 100: a tick's work takes 19.722 ms on the chip, "
                          "9.722 ms (97 %) more than the 10.000 ms period: the MPU-6050 "
                          "reads 15.120 ms ([gyro] i2c_hz = 50000: 756 SCL periods")
    assert "the zaru filter's worst step 6209" in msg
    assert ("interrupts 42917, of which the encoders 41048: 2 wheels x (100 edges of A x 80 "
            "+ 101 of B x 124 cycles) at [encoders] max_ticks_per_sample = 100 in mode x2"
            in msg)
    assert msg.endswith("it fits with sample_hz <= 32 or [gyro] i2c_hz >= 140043")


def test_no_rate_fits_an_i2c_clock_too_slow_for_the_fifo():
    # the FIFO's 1 kHz samples alone take 18,000 SCL periods a second
    p = zaru_kit().replace(kit={"sample_hz": 100, "baud": 250_000},
                               gyro={"i2c_hz": 10_000})
    with pytest.raises(FirmwareConfigError, match=r"it fits with \[gyro\] i2c_hz >= 140043$"):
        lb.check_loop_budget(p)


def test_what_the_message_says_would_fit_does_and_no_less():
    msg = ""
    try:
        lb.check_loop_budget(slow_i2c())
    except FirmwareConfigError as exc:
        msg = str(exc)
    hz = int(re.search(r"sample_hz <= (\d+)", msg).group(1))
    i2c = int(re.search(r"i2c_hz >= (\d+)", msg).group(1))
    lb.check_loop_budget(slow_i2c().replace(gyro={"i2c_hz": i2c}))
    with pytest.raises(FirmwareConfigError):
        lb.check_loop_budget(slow_i2c().replace(gyro={"i2c_hz": i2c - 1}))
    fits = slow_i2c().replace(kit={"sample_hz": hz})
    assert lb.loop_budget(fits).cpu_s <= 1 / hz
    assert lb.loop_budget(fits.replace(kit={"sample_hz": hz + 1})).cpu_s > 1 / (hz + 1)


def test_a_line_too_slow_for_one_frame_a_tick_is_refused():
    p = zaru_kit().replace(kit={"sample_hz": 200, "baud": 19_200})
    with pytest.raises(FirmwareConfigError, match=r"\[kit\] baud = 19200: the tick's 29-byte "
                                                  r"sample frame takes 15.104 ms on the line, "
                                                  r"10.104 ms \(202 %\) more than the 5.000 ms "
                                                  r"period .* it needs 58000 baud or more"):
        lb.check_loop_budget(p)


def test_build_refuses_before_compiling(tmp_path, monkeypatch):
    from yawkit.codegen import build

    def no_tool(name):
        raise AssertionError(f"{name} was looked for: the budget must come first")

    monkeypatch.setattr(build, "_tool", no_tool)
    with pytest.raises(FirmwareConfigError, match="the loop cannot keep up on silicon"):
        build_firmware(slow_i2c(), tmp_path / "fw")


@pytest.mark.parametrize("command", [["build", "--build-dir", "{out}"],
                                     ["generate", "--firmware", "-o", "{out}"]])
def test_codegen_refuses_such_a_profile_with_status_2(tmp_path, capsys, command):
    kit = tmp_path / "fast.toml"
    kit.write_text("[kit]\nsample_hz = 100\nbaud = 250000\n[gyro]\ni2c_hz = 10000\n"
                   "[filter]\nmethod = \"zaru\"\n")
    argv = [a.format(out=tmp_path / "out") for a in command] + ["--profile", str(kit)]
    assert codegen_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"codegen {command[0]}: error: {kit}: the loop cannot keep up on silicon: " \
           "[kit] sample_hz = 100" in err and "(689 %) more" in err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- encoder edges

def test_every_edge_that_interrupts_is_counted_per_mode():
    # x4: every edge counts, A and B in turn; x2: the counts are A's edges and B moves
    # between them (one more at the tick's ends); single: B is a level, no interrupt
    assert lb.encoder_edges_per_tick("x4", 100) == (50, 50)
    assert lb.encoder_edges_per_tick("x4", 5) == (3, 3)
    assert lb.encoder_edges_per_tick("x2", 100) == (100, 101)
    assert lb.encoder_edges_per_tick("single", 100) == (100, 0)
    for mode, (a, b) in (("x4", (50, 50)), ("x2", (100, 101)), ("single", (100, 0))):
        p = zaru_kit().replace(encoders={"mode": mode})
        cost_a, cost_b = lb.ENCODER_EDGE_CYCLES[mode]
        assert lb.encoder_isr_cycles(p) == 2 * (a * cost_a + b * cost_b)
        assert lb.loop_budget(p).isr_cycles == (lb.TIMER_ISR_CYCLES + lb.encoder_isr_cycles(p)
                                                + 30 * lb.UART_ISR_CYCLES)
    # the default kit's x2 wheels at 100 counts a tick: 402 interrupts a tick, 20,100 a
    # second at 50 Hz (not the 10,000 counts)
    assert sum(lb.encoder_edges_per_tick("x2", 100)) * 2 == 402
    # a B pin alone on its port: its wheel's A ISR, at A's cost
    apart = zaru_kit().replace(encoders={"left_b": "PB1", "right_b": "PC0"})
    assert lb.encoder_edge_cycles(apart) == (lb.ENCODER_EDGE_CYCLES["x2"][0],) * 2


# The edges' cost measured again in simavr (codegen/bench/isr.py), for the default pins
# and for both B pins on port B (the pin-change ISR then reads two ports), in every mode.
LAYOUTS = {"default": {}, "b_on_port_b": {"left_b": "PB1", "right_b": "PB2"},
           "b_on_two_ports": {"left_b": "PB1", "right_b": "PC0"}}


@pytest.fixture(scope="module")
def bench_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("enc_bench")


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("mode", ["x4", "x2", "single"])
def test_no_encoder_edge_costs_more_than_the_budget_counts(mode, layout, bench_dir):
    from yawkit.codegen.bench.isr import measure_isr_cycles
    p = zaru_kit().replace(encoders={"mode": mode, **LAYOUTS[layout]})
    measured = measure_isr_cycles(p, bench_dir)
    cost_a, cost_b = lb.encoder_edge_cycles(p)
    assert measured.edge_a + lb.ISR_RESPONSE_CYCLES <= cost_a, measured.describe()
    assert measured.edge_b + (lb.ISR_RESPONSE_CYCLES if measured.edge_b else 0) <= cost_b, \
        measured.describe()
    if layout == "b_on_port_b":     # the worst layout: the constants are its figures
        assert measured.edge_a + lb.ISR_RESPONSE_CYCLES >= cost_a - 2
        assert mode == "single" or measured.edge_b + lb.ISR_RESPONSE_CYCLES >= cost_b - 2


def fast_kit(hz):
    return prof.load(None).replace(kit={"sample_hz": hz, "baud": 250_000},
                                   filter={"method": "zaru"})


def test_a_tick_the_encoder_interrupts_overrun_is_refused(monkeypatch):
    # 250 Hz: 6.09 ms of work a 4 ms tick, 2.6 ms of it the encoders' 402 interrupts
    with pytest.raises(FirmwareConfigError, match=r"sample_hz = 250: a tick's work takes "
                       r"6\.087 ms on the chip, .* of which the encoders 41048: 2 wheels x "
                       r"\(100 edges of A x 80 \+ 101 of B x 124 cycles\)"):
        lb.check_loop_budget(fast_kit(250))
    # 160 Hz fits with the inlined ISRs (6.22 ms of 6.25, the measured worst tick as the rest); with the ISRs as they
    # were (a call each, every call-clobbered register saved: 128 and 181 cycles an edge,
    # measured the same way) it took 7.54 ms and is refused
    assert lb.check_loop_budget(fast_kit(160)).cpu_s == pytest.approx(6.222e-3, abs=1e-6)
    monkeypatch.setitem(lb.ENCODER_EDGE_CYCLES, "x2", (128, 181))
    with pytest.raises(FirmwareConfigError, match=r"sample_hz = 160: a tick's work takes "
                                                  r"7\.541 ms on the chip"):
        lb.check_loop_budget(fast_kit(160))


def test_codegen_build_refuses_a_rate_its_encoders_cannot_keep_up_with(tmp_path, capsys):
    kit = tmp_path / "fast.toml"
    kit.write_text(fast_kit(250).to_toml())
    assert codegen_cli.main(["build", "--build-dir", str(tmp_path / "out"),
                             "--profile", str(kit)]) == 2
    err = capsys.readouterr().err
    assert "the loop cannot keep up on silicon: [kit] sample_hz = 250" in err
    assert "max_ticks_per_sample = 100 in mode x2); it fits with sample_hz <= " in err
    assert not (tmp_path / "out").exists()


def test_an_accepted_fast_kit_keeps_its_worst_tick_within_the_period(tmp_path):
    # 160 Hz, the kit.toml wheels at the most a tick may count: J glitches toggle A and B of
    # both wheels every period / max_ticks_per_sample cycles, 400 interrupts a tick as at
    # 100 counts a tick in x2, landing in the tick's work as much as in its sleep
    import numpy as np

    from yawkit.codegen import virtual_kit as vk
    p = fast_kit(160)
    b = lb.check_loop_budget(p)
    elf = build_firmware(p, tmp_path / "fw").elf
    n = 3 * p.kit.sample_hz
    log = vk.log_from_increments(np.zeros(n, int), np.zeros(n, int), np.zeros(n, int),
                                 sample_hz=p.kit.sample_hz)
    period = p.kit.f_cpu_hz // p.kit.sample_hz
    every = period // p.encoders.max_ticks_per_sample
    r = vk.run(elf, log, profile=p,
               faults=[vk.Glitch("left", "J", every, 1), vk.Glitch("right", "J", every, 1)])
    assert r.stop_reason == "log_done" and not r.crashed
    enc = r.measurements["encoders"]
    assert enc["left_glitches"] >= 0.99 * n * p.encoders.max_ticks_per_sample
    assert r.measurements["overruns"] == 0
    # simavr's worst tick with the silicon's whole bus time on top (simavr charges less
    # for it) stays within the budget, and the budget within the period
    silicon = r.busy_cycles_max + b.twi_s * p.kit.f_cpu_hz
    assert silicon <= b.cpu_s * p.kit.f_cpu_hz <= period
