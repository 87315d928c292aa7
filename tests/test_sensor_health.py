"""Sensor health: the kit firmware in the virtual kit with the MPU-6050 faults the virtual
sensor models (docs/virtual_kit.md, "Fault injection"; docs/firmware.md, "Sensor health").

The one property every test checks: **no reading the kit cannot trust is sent as a good
sample**. Frame k belongs to log sample k (the alignment rule), so every frame that stepped
the filter must carry log sample k's gyro_z and temp; a frame that carries anything else
(a zero read from a sensor that came back asleep, a value frozen in a stuck sensor) fails
it. Besides: every tick sends its frame (the firmware never hangs on a bus fault, no
watchdog reset), the frames from the fault to the first verified sample say NO_SAMPLE and
SENSOR_REINIT, the sensor is back within a bounded number of ticks, and the recording
replays bit for bit through the fixed-point model.

On the firmware before this issue the 1- and 2-tick power glitches, the glitch between two
ticks, the stuck sensor and the sleeping sensor all send zeros or frozen values as good
samples (the first glitch is `codegen sim --absent-samples 1000:1001`)."""
from __future__ import annotations

import re

import numpy as np
import pytest
import zaru_kit

from yawkit.codegen import firmware as fw
from yawkit.codegen import loop_budget as lb
from yawkit.codegen import virtual_kit as vk
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay
from yawkit.host.sim import simulate

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

HZ = 50
PERIOD_S = 1.0 / HZ
LOOP_BUDGET_CYCLES = 16_000 + 62 * 160   # 5 % of the period and the FIFO read (test_end_to_end.py)
K = 600                          # the sample at which faults start (after the calibration)
NO_SAMPLE = fr.KIT_NO_SAMPLE
REINIT = fr.KIT_SENSOR_REINIT
MISSING = fr.KIT_SENSOR_MISSING
I2C_ERROR = fr.KIT_I2C_ERROR
REG_PWR_MGMT_1, REG_GYRO_CONFIG = 0x6B, 0x1B
LATE_PART = vk.MpuPhase(0.99)    # the part's first sample of a period 0.99 ms into it (15,840 cycles)



@pytest.fixture(scope="module")
def firmware(firmware_build):
    return firmware_build


@pytest.fixture(scope="module")
def start_up_frames(firmware):
    """NO_SAMPLE frames of a (re)initialisation from the probe to the first read."""
    cfg = (firmware.elf.parent / "gen" / "kit_config.h").read_text()
    reset = int(re.search(r"#define KIT_MPU_RESET_TICKS\s+(\d+)u", cfg).group(1))
    start = int(re.search(r"#define KIT_MPU_START_TICKS\s+(\d+)u", cfg).group(1))
    return reset + start


@pytest.fixture(scope="module")
def log(profile):
    return simulate.simulate("cleaning", profile, duration_s=24, seed=21)


def run(firmware, harness, profile, log, *faults, replayed=True):
    """The kit through the faults: every frame sent and trusted (check_trusted) and, if
    `replayed`, the frames bit-identical to the model (a run without a sample has none)."""
    r = vk.run(firmware.elf, log, profile=profile, harness=harness, faults=list(faults))
    assert not r.crashed and r.stop_reason == "log_done", r.summary()
    assert r.measurements["mcu_resets"] == 0, "the watchdog fired: the loop hung"
    dec = fr.FrameDecoder()
    samples = [f for f in dec.feed(r.uart) if isinstance(f, fr.SampleFrame)]
    n = len(log)
    # every tick sent its frame, in order, nothing lost or damaged
    assert [f.seq for f in samples] == list(range(n))
    assert dec.crc_errors == dec.bytes_skipped == dec.lost_frames == 0
    assert np.array_equal(r.ticks["sample"], np.arange(n))
    # a step over a gap of k periods reads k periods' samples and steps k times
    extra = max(f.span for f in samples) - 1
    per_period = (lb.FILTER_WORST_CYCLES[profile.filter.method]
                  + 2 * fw.mpu_fifo_max(profile) * 160)
    assert r.busy_cycles_max < LOOP_BUDGET_CYCLES + extra * per_period, r.summary()
    check_trusted(samples, log)
    if replayed:
        res = replay.replay(samples, profile)
        assert res.identical, res.summary()
    return r, samples


def check_trusted(samples, log):
    """Every frame that stepped the filter carries its own log sample; the others carry
    zeros and say why they have none."""
    d_left, d_right = log.increments()
    for k, f in enumerate(samples):
        assert (f.d_left, f.d_right) == (d_left[k], d_right[k]), k
        if f.has_sample:
            # a step over a gap: the mean of the periods' samples (the same number of
            # each in the virtual part), rounded half away from zero
            total = int(log.gyro_z[k - f.span + 1:k + 1].sum())
            mean = (abs(total) * 2 + f.span) // (2 * f.span) * (1 if total >= 0 else -1)
            assert (f.gyro_z, f.temp) == (mean, log.temp[k]), \
                f"frame {k} sent gyro_z {f.gyro_z}, temp {f.temp} as a good sample; the " \
                f"sensor held gyro_z {log.gyro_z[k]}, temp {log.temp[k]}"
        else:
            assert (f.gyro_z, f.temp) == (0, 0)
            assert f.kit_flags & fr.KIT_NO_SAMPLE_REASONS, (k, f.flag_names())


def flags(samples):
    return [f.kit_flags for f in samples]


def recovery(samples, start: int) -> int:
    """The first frame from `start` on that stepped the filter; asserts every frame from
    there on is clean."""
    first = next(k for k in range(start, len(samples)) if samples[k].has_sample)
    assert not any(flags(samples)[first:]), "kit flags after the recovery"
    return first


def check_outage(samples, start: int, max_ticks: int) -> int:
    """Frames from `start` to the recovery say NO_SAMPLE and SENSOR_REINIT; the recovery
    comes within max_ticks. Returns the first good frame."""
    assert not any(flags(samples)[K - 100:start]), "kit flags before the fault"
    first = recovery(samples, start)
    assert start < first <= start + max_ticks, (start, first, max_ticks)
    for k in range(start, first):
        assert samples[k].kit_flags & NO_SAMPLE and samples[k].kit_flags & REINIT, \
            (k, samples[k].flag_names())
    return first


# --------------------------------------------------------------------------- power glitches

@pytest.mark.parametrize("ticks", [1, 2, 3])
def test_power_glitch(ticks, firmware, harness, profile, log, start_up_frames):
    """The MPU-6050 loses power for 1, 2 or 3 ticks: it NACKs meanwhile and comes back
    asleep with its registers at their reset values. The glitched ticks say I2C_ERROR; the
    sensor is then re-initialised (DEVICE_RESET, configuration read back) before its next
    sample is used. (Before this issue, after 1 or 2 failed reads the firmware read the
    sleeping sensor's zeros as samples for the rest of the run.)"""
    r, s = run(firmware, harness, profile, log, vk.Absent(K, K + ticks, by_sample=True))
    f = flags(s)
    assert all(f[k] & I2C_ERROR for k in range(K, K + ticks))
    # the tick after a short glitch reads PWR_MGMT_1 back (asleep: 0x40) and starts over;
    # after 3 failed transfers in a row it starts over at once
    first = check_outage(s, K, ticks + 1 + start_up_frames)
    assert first == K + ticks + (0 if ticks == 3 else 1) + start_up_frames
    mpu = r.measurements["mpu"]
    assert mpu["power_ons"] == 1 and mpu["device_resets"] == 2    # at boot and after
    assert mpu["registers"]["PWR_MGMT_1"] == 0x01                 # awake again


@pytest.mark.parametrize("ticks", [1, 2])
def test_bus_glitch_keeps_the_sensor(ticks, firmware, harness, profile, log):
    """Only the bus fails (the sensor keeps its state and goes on sampling into its
    FIFO): the configuration reads back intact, and the FIFO, which holds the glitched
    periods' samples too, gives the mean of all of them: the tick after the glitch steps
    the filter once for each of its periods (span), so no rotation is lost; no
    re-initialisation. (Before issue 18's item 3 the FIFO was emptied and the glitched
    periods and the one after them were lost.)"""
    r, s = run(firmware, harness, profile, log,
               vk.Absent(K, K + ticks, by_sample=True, keep_state=True))
    assert flags(s)[K:K + ticks] == [I2C_ERROR | NO_SAMPLE | REINIT] * ticks
    assert check_outage(s, K, ticks) == K + ticks
    assert s[K + ticks].span == ticks + 1
    assert r.measurements["mpu"]["device_resets"] == 1


def test_power_glitch_between_two_ticks(firmware, harness, profile, log, start_up_frames):
    """A power glitch of 2 ms between two ticks: no transfer fails, yet the sensor is
    asleep at its reset values when the next tick reads it. Its INT_STATUS says no new
    data: that reading is not used, and the sensor is re-initialised."""
    t0 = (K + 1) * PERIOD_S + 0.008         # tick K's work is done by then, K+1's not begun
    r, s = run(firmware, harness, profile, log, vk.Absent(t0, t0 + 0.002))
    mpu = r.measurements["mpu"]
    assert mpu["nacks"] == 0 and mpu["power_ons"] == 1 and mpu["stale_reads"] >= 1
    j = K + 1                               # the first tick after the glitch
    assert not any(flags(s)[:j][-50:]) and s[j].kit_flags == NO_SAMPLE | REINIT
    # the next tick reads PWR_MGMT_1 back (asleep: 0x40) and starts over
    assert s[j + 1].kit_flags == NO_SAMPLE | REINIT | MISSING
    first = check_outage(s, j, 2 + start_up_frames)
    assert first == j + 2 + start_up_frames


# --------------------------------------------------------------------------- stuck, asleep

def test_stuck_sensor(firmware, harness, profile, log, start_up_frames):
    """For 1 s the sensor answers with its configuration intact but writes no new data
    (its registers keep their last values, DATA_RDY stays clear): none of those frozen
    readings is used; after 3 of them the sensor is reset, again until it recovers."""
    end = K + HZ
    # the fault starts when sample K is loaded, at the end of tick K - 1's work; an ordinary
    # tick's work (~14,400 cycles) now ends about when the part writes period K's first
    # sample at the nominal 0.9 ms: the part writes it later, so that no sample of period K
    # is fresh (the firmware would rightly take a fresh one)
    r, s = run(firmware, harness, profile, log, vk.Stuck(K, end, by_sample=True), LATE_PART)
    assert flags(s)[K:K + 2] == [NO_SAMPLE | REINIT] * 2      # read, but nothing new
    assert s[K + 2].kit_flags == NO_SAMPLE | REINIT | MISSING   # the third: reset
    assert not any(f.has_sample for f in s[K:end])
    check_outage(s, K, HZ + 3 + start_up_frames)
    mpu = r.measurements["mpu"]
    assert mpu["stuck_events"] == 1 and mpu["stuck_loads"] > 0 and mpu["nacks"] == 0
    assert mpu["device_resets"] >= 3


def test_sensor_put_to_sleep(firmware, harness, profile, log, start_up_frames):
    """PWR_MGMT_1 gets its SLEEP bit (a register corrupted while the sensor runs): the data
    freeze; the next read says nothing new and is not used, and the check that follows
    re-initialises the sensor."""
    # the poke comes when sample K is loaded, at the end of tick K - 1's work: the part's
    # first sample of period K later (LATE_PART, as in test_stuck_sensor)
    r, s = run(firmware, harness, profile, log, vk.Poke(K, REG_PWR_MGMT_1, 0x41), LATE_PART)
    assert s[K].kit_flags == NO_SAMPLE | REINIT                 # asleep: DATA_RDY clear
    assert s[K + 1].kit_flags & MISSING                          # PWR_MGMT_1 read back: 0x41
    check_outage(s, K, 2 + start_up_frames)
    assert r.measurements["mpu"]["registers"]["PWR_MGMT_1"] == 0x01


def test_corrupted_configuration_is_found_by_the_periodic_check(firmware, harness, profile,
                                                               log, start_up_frames):
    """GYRO_CONFIG changes to +-2000 deg/s while the sensor runs on: the readings still
    come (a register cannot be watched every tick for free), and the once-a-second check
    finds it and re-initialises the sensor to the profile's range."""
    check_ticks = fw.firmware_context(profile)["mpu_check_ticks"]
    r, s = run(firmware, harness, profile, log, vk.Poke(K, REG_GYRO_CONFIG, 0x18))
    found = next(k for k in range(K, len(s)) if not s[k].has_sample)
    assert found - K <= check_ticks
    assert s[found].kit_flags == NO_SAMPLE | REINIT | MISSING
    check_outage(s, found, 2 + start_up_frames)
    expected = fw.mpu_registers(profile)["gyro_config"]
    assert r.measurements["mpu"]["registers"]["GYRO_CONFIG"] == expected


# --------------------------------------------------------------------------- bus held low

def test_bus_held_low(firmware, harness, profile, log, start_up_frames):
    """SDA held low for 1 s: every transfer times out (bounded waits), the recovery clocks
    find SDA still low; each tick still sends its frame in time and the watchdog never
    fires. Released, the sensor (which kept its state) is probed and re-initialised."""
    end = K + HZ
    r, s = run(firmware, harness, profile, log, vk.BusLow(K, end, by_sample=True))
    f = flags(s)
    assert f[K:K + 2] == [I2C_ERROR | NO_SAMPLE | REINIT] * 2
    assert f[K + 2] == I2C_ERROR | NO_SAMPLE | REINIT | MISSING
    assert all(x == I2C_ERROR | NO_SAMPLE | REINIT | MISSING for x in f[K + 3:end])
    check_outage(s, K, HZ + 1 + start_up_frames)
    mpu = r.measurements["mpu"]
    assert mpu["bus_low_events"] == 1 and mpu["bus_low_polls"] > 0
    assert mpu["power_ons"] == 0 and mpu["device_resets"] == 2
    assert r.measurements["overruns"] == 0


def test_bus_held_low_from_boot(firmware, harness, profile, log, start_up_frames):
    """The bus is held low from power-on for 1 s: the kit streams SENSOR_MISSING frames and
    finds the sensor once the bus is free."""
    r, s = run(firmware, harness, profile, log, vk.BusLow(0, HZ, by_sample=True))
    assert all(f.kit_flags & (I2C_ERROR | MISSING | NO_SAMPLE) == I2C_ERROR | MISSING
               | NO_SAMPLE for f in s[:HZ])
    assert not any(f.kit_flags & REINIT for f in s)               # nothing was ready yet
    first = recovery(s, HZ)
    assert first == HZ + start_up_frames


def test_a_part_that_does_not_keep_its_configuration(firmware, harness, profile, log,
                                                     start_up_frames):
    """CONFIG (the DLPF) is never kept: every configuration reads back wrong. No frame is a
    sample; from the first configuration on each says NO_SAMPLE, SENSOR_MISSING and
    SENSOR_REINIT, and none I2C_ERROR, since every transfer succeeded (the part, not the
    wiring); the kit keeps trying without hanging."""
    r, s = run(firmware, harness, profile, log, vk.DeafRegister(0x1A), replayed=False)
    assert not any(f.has_sample for f in s)
    for k, f in enumerate(s):
        assert f.kit_flags & NO_SAMPLE and f.kit_flags & MISSING, (k, f.flag_names())
        assert not f.kit_flags & I2C_ERROR, (k, f.flag_names())
    configured = start_up_frames             # the first configuration's frame and after
    assert all(f.kit_flags & REINIT for f in s[configured:]), \
        [k for k, f in enumerate(s) if not f.kit_flags & REINIT][-5:]
    assert r.measurements["mpu"]["device_resets"] > 10       # it keeps trying


@pytest.mark.parametrize("register, name", [(0x6B, "PWR_MGMT_1"), (0x6A, "USER_CTRL")])
def test_a_deaf_register_loses_its_self_clearing_bits_too(firmware, harness, profile, log,
                                                          register, name):
    """A part deaf to PWR_MGMT_1 never resets (DEVICE_RESET) nor wakes; one deaf to
    USER_CTRL never empties its FIFO (FIFO_RESET) nor turns it on: the writes are lost
    whole, as for any other register (the virtual part before acted on those bits and
    lost only the rest). The kit never takes a sample and never calls it a bus fault."""
    r, s = run(firmware, harness, profile, log, vk.DeafRegister(register), replayed=False)
    m = r.measurements["mpu"]
    assert not any(f.has_sample for f in s)
    assert not any(f.kit_flags & I2C_ERROR for f in s)
    assert m["writes_ignored"] > 10
    if name == "PWR_MGMT_1":
        assert m["device_resets"] == 0 and m["wakeups"] == 0 and not m["awake"]
    else:
        assert m["fifo_resets"] == 0 and m["fifo_bytes_read"] == 0
