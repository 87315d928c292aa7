"""No wrong sample ever leaves the kit: the MPU-6050 loses power or drops off the bus for
tens of microseconds inside a tick's transfers (vk.Dropout, placed to the CPU cycle), and
the FIFO's upkeep (docs/firmware.md, "Bursts proven" and "Sampling through the FIFO").

A part that leaves a read gives no bus error: every byte from there on reads 0xFF. The
firmware before this sent such a burst's bytes as a good sample (the FIFO mean, or
TEMP_OUT: 64 of the 240 windows of benchmarks/fault_sweep.py, 67 wrong frames), and a
FIFO read that failed part-way left its rest for the next tick's mean. It reset the FIFO
with USER_CTRL's FIFO_EN set (the register map resets it only while FIFO_EN is 0: such a
part never gave it a sample), treated an odd count as a fault, and compared USER_CTRL
whole (a self-clearing bit read back set re-initialised the sensor). Each test below
fails on it, but for power lost in the status burst, which it caught too (a part reset
there has an empty FIFO).

The sweep here is benchmarks/fault_sweep.py's, smaller (the full one has 240 windows)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import zaru_kit

from yawkit.codegen import virtual_kit as vk
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "fault_sweep.py"
spec = importlib.util.spec_from_file_location("fault_sweep", BENCH)
fs = importlib.util.module_from_spec(spec)
sys.modules["fault_sweep"] = fs            # its dataclasses look their module up
spec.loader.exec_module(fs)

HZ = 50
T = 170                         # an ordinary tick (no configuration check), calibration over
# [us] from the busy rise, in simavr (docs/virtual_kit.md: ~10 us a byte): ACCEL_ZOUT ..
# TEMP_OUT of the status burst, and the FIFO burst
TEMP_BYTES = (70.0, 80.0)
FIFO_BYTES = (250.0, 262.0)



@pytest.fixture(scope="module")
def ctx(firmware_build, harness, profile, tmp_path_factory):
    """The sweep's log and fault-free run, with a part that also resets its FIFO with
    FIFO_EN set, so that the firmware before this runs normally and fails here by what it
    sends (the default part is tested below)."""
    return fs.context(profile, tmp_path_factory.mktemp("sweep"), elf=firmware_build.elf,
                      harness=harness, faults=[vk.LaxFifoReset()])


@pytest.mark.parametrize("kind, where", [("bus", TEMP_BYTES), ("power", TEMP_BYTES),
                                         ("bus", FIFO_BYTES), ("power", FIFO_BYTES)],
                         ids=["bus-temp", "power-temp", "bus-fifo", "power-fifo"])
def test_a_fault_inside_a_burst_sends_no_wrong_sample(ctx, kind, where):
    """Off the bus or without power while TEMP_OUT or the FIFO is read: the frame of that
    tick carries the true sample or none, and so does the next (nothing left behind)."""
    case = fs.Case(kind, "ordinary", T, *where)
    r = fs.simulate_case(ctx, case)
    out = fs.judge(ctx, case, r)
    assert r.measurements["mpu"]["reads_unanswered"] > 0, "the window hit no read"
    assert not out.wrong, f"sent as good samples (seq, sent, true): {out.wrong}"
    assert not out.problems and out.yaw_step_dev_deg < fs.YAW_STEP_TOL_DEG, out
    frames = fs.sample_frames(r.uart)
    if kind == "bus" and where == TEMP_BYTES:
        assert frames[T].has_sample      # TEMP_OUT read again: the sample is kept
    if where == FIFO_BYTES:
        assert frames[T].kit_flags & fr.KIT_NO_SAMPLE


def test_fault_sweep(ctx):
    """48 windows of 10-200 us spread over the transfers of ordinary and check ticks,
    power and bus only: no wrong frame, every recording verifies, no yaw jump."""
    outcomes = fs.sweep(ctx, fs.plan(ctx, per_cell=12, seed=2), jobs=2)
    fig = fs.figures(outcomes)
    assert all(c["noticed"] for c in fig["cells"].values()), fig    # the windows hit
    misses = [(o.case, o.wrong[:2], o.problems[:1]) for o in outcomes if o.miss]
    assert not misses, misses


# --------------------------------------------------------------------------- FIFO upkeep

def still_log(n: int):
    z = np.zeros(n, dtype=np.int64)
    return vk.log_from_increments(np.full(n, -140), z, z, temp=np.full(n, -1200), sample_hz=HZ)


def frames_of(r):
    return [f for f in fr.FrameDecoder().feed(r.uart) if isinstance(f, fr.SampleFrame)]


def test_the_fifo_is_reset_in_the_register_maps_order(firmware_build, harness, profile):
    """The default virtual part resets its FIFO only while USER_CTRL's FIFO_EN is 0: FIFO
    off, reset, on. (Reset with FIFO_EN set, it keeps what the gyro wrote while it settled
    and overflows: no sample ever.)"""
    log = still_log(300)
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness)
    s = frames_of(r)
    m = r.measurements["mpu"]
    assert m["fifo_resets_ignored"] == 0 and m["fifo_resets"] >= 2 and m["fifo_overflows"] == 0
    assert all(f.has_sample and f.gyro_z == -140 for f in s[20:])


def test_an_odd_count_is_read_as_whole_samples(firmware_build, harness, profile):
    """A part that writes a sample's two bytes 0.5 ms apart: FIFO_COUNT is odd whenever it
    is read in between, as the status burst's count is. The whole samples are read and
    the odd byte is left for the next read, which completes it: samples, all true. (Taken
    for a fault, every such tick had no sample.)"""
    log = still_log(300)
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness,
               faults=[vk.FifoSplit(500.0)])
    s = frames_of(r)
    used = [f for f in s[20:] if f.has_sample]
    assert len(used) >= 0.95 * len(s[20:])
    assert all(f.gyro_z == -140 and f.temp == -1200 for f in used)
    assert r.measurements["mpu"]["fifo_underreads"] == 0
    assert replay.replay(s, profile).identical


def test_self_clearing_bits_are_not_compared(firmware_build, harness, profile):
    """USER_CTRL reads back with FIFO_RESET still set (a part that shows a reset bit
    before it clears): the FIFO is on, so the configuration holds and no frame is lost.
    (Compared whole, 0x44 != 0x40 re-initialised the sensor.)"""
    log = still_log(300)
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness,
               faults=[vk.Poke(100, 0x6A, 0x44)])
    s = frames_of(r)
    assert all(f.has_sample for f in s[20:])
    assert r.measurements["mpu"]["device_resets"] == 1
