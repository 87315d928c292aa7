"""End to end: the real kit firmware, built from the default profile, in the virtual kit.

    simulated log -> virtual kit (simavr: firmware.elf, MPU-6050, encoders) -> UART bytes
    -> yawkit.host.kit.frames.FrameDecoder -> sample frames -> yawkit.host.kit.replay (the fixed-point model)

Each run checks the whole chain: every tick's frame arrives, frame k carries log sample k
(docs/virtual_kit.md, "The alignment rule"), and the kit's outputs are bit for bit those of
the fixed-point model fed the frames' raw inputs.  Faults: the sensor absent at boot, gone
mid-run (power lost) and a bus glitch; garbage on the RX line; the commands.  The firmware
and the harness are built once per module into a temporary folder; the runs take a few
seconds in all (the kit firmware simulates at ~200x real time).

The harness and the firmware are built once per session (tests/conftest.py); a machine
without simavr or avr-gcc fails them: scripts/setup installs both."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from yawkit.codegen import build as fb
from yawkit.codegen import firmware as fw
from yawkit.codegen import loop_budget as lb
from yawkit.codegen import virtual_kit as vk
from yawkit.host import logio
from yawkit.host.cli import verify as cli_verify
from yawkit.host.kit import frames, replay
from yawkit.host.sim import simulate
from yawkit.host.spec.manoeuvre import FLAG_CALIBRATING

HZ = 50
PERIOD_CYCLES = 320_000          # 16 MHz / 50 Hz
# project target: 5 % of the 20 ms period, and the FIFO read since issue 13 (up to 62
# bytes at the ~10 us a byte simavr charges: firmware.md, "Sampling through the FIFO")
LOOP_BUDGET_CYCLES = 16_000 + 62 * 160
MISSING = frames.KIT_SENSOR_MISSING
I2C_ERROR = frames.KIT_I2C_ERROR
NO_SAMPLE = frames.KIT_NO_SAMPLE
BOOT = frames.KIT_BOOT
OVERRUN = frames.KIT_LOOP_OVERRUN
REINIT = frames.KIT_SENSOR_REINIT


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def firmware(firmware_build):
    return firmware_build


@pytest.fixture(scope="module")
def start_up_frames(firmware):
    """Frames before the first sample after a (re)start of the MPU-6050 driver: the probe,
    KIT_MPU_RESET_TICKS of reset wait (the last one configures), KIT_MPU_START_TICKS of
    start-up wait (the last one reads): 7 with the default profile (docs/firmware.md)."""
    cfg = (firmware.elf.parent / "gen" / "kit_config.h").read_text()
    reset = int(re.search(r"#define KIT_MPU_RESET_TICKS\s+(\d+)u", cfg).group(1))
    start = int(re.search(r"#define KIT_MPU_START_TICKS\s+(\d+)u", cfg).group(1))
    return reset + start


def kit_run(firmware, harness, profile, log, **kw) -> vk.SimResult:
    r = vk.run(firmware.elf, log, profile=profile, harness=harness, **kw)
    assert not r.crashed and r.stop_reason == "log_done", r.summary()
    assert r.measurements["mcu_resets"] == 0
    return r


@dataclasses.dataclass
class Decoded:
    samples: list[frames.SampleFrame]
    replies: list[frames.ReplyFrame]
    order: list[frames.Frame]
    stats: dict


def decode(uart: bytes) -> Decoded:
    dec = frames.FrameDecoder()
    got = dec.feed(uart)
    stats = {**dec.stats(), "pending": dec.pending}
    return Decoded([f for f in got if isinstance(f, frames.SampleFrame)],
                   [f for f in got if isinstance(f, frames.ReplyFrame)], got, stats)


def check_link(d: Decoded, n: int) -> None:
    """One frame per tick, seq 0..n-1, nothing lost, damaged or left over."""
    assert d.stats["crc_errors"] == 0 and d.stats["bad_headers"] == 0
    assert d.stats["bytes_skipped"] == 0 and d.stats["pending"] == 0
    assert d.stats["lost_frames"] == 0 and d.stats["resets"] == 1
    assert len(d.samples) == n
    assert [f.seq for f in d.samples] == list(range(n))
    assert [bool(f.kit_flags & BOOT) for f in d.samples] == [True] + [False] * (n - 1)
    assert not any(f.kit_flags & OVERRUN for f in d.samples)


def check_inputs(d: Decoded, log: logio.Log) -> None:
    """Frame k carries sample k: the encoder increments always, gyro and temperature when
    the filter stepped (0 in NO_SAMPLE frames, as the contract says)."""
    d_left, d_right = log.increments()
    s = d.samples
    assert [f.d_left for f in s] == d_left.tolist()
    assert [f.d_right for f in s] == d_right.tolist()
    stepped = np.array([f.has_sample for f in s])
    gyro = np.array([f.gyro_z for f in s])
    temp = np.array([f.temp for f in s])
    # a step over a gap of `span` periods (type 0x03) carries the mean of their samples,
    # rounded half away from zero (test_sensor_health.check_trusted)
    want = log.gyro_z.astype(np.int64).copy()
    for k, f in enumerate(s):
        if f.has_sample and f.span > 1:
            total = int(log.gyro_z[k - f.span + 1:k + 1].sum())
            want[k] = (abs(total) * 2 + f.span) // (2 * f.span) * (1 if total >= 0 else -1)
    assert np.array_equal(gyro[stepped], want[stepped])
    assert np.array_equal(temp[stepped], log.temp[stepped])
    assert not gyro[~stepped].any() and not temp[~stepped].any()


def check_ticks(r: vk.SimResult, n: int) -> None:
    """Every tick ran on time and read its own sample (the harness's own record)."""
    t = r.ticks
    assert len(t) == n
    assert np.array_equal(t["tick"], np.arange(n))
    assert np.array_equal(t["sample"], np.arange(n))
    spacing = np.diff(t["rise_cycle"])
    assert np.all(np.abs(spacing - PERIOD_CYCLES) < 200), (spacing.min(), spacing.max())
    assert r.measurements["overruns"] == 0


def calibrating(d: Decoded) -> np.ndarray:
    return np.array([bool(f.filter_flags & FLAG_CALIBRATING) for f in d.samples])


def handling_tick(r: vk.SimResult, t_rx: float, n_bytes: int, profile) -> int:
    """The tick whose handle_commands() took a command sent at t_rx (n_bytes long): the
    first tick to rise after its last byte.  Asserts the bytes did not arrive during a
    tick's work, where it would be a matter of cycles."""
    f_cpu = profile.kit.f_cpu_hz
    byte = 11 * f_cpu / profile.kit.baud
    first, last = t_rx * f_cpu, t_rx * f_cpu + (n_bytes + 1) * byte
    for rise, busy in zip(r.ticks["rise_cycle"].tolist(), r.ticks["busy_cycles"].tolist()):
        assert not (first <= rise + busy and rise <= last), "command arrives during a tick"
    return int(np.flatnonzero(r.ticks["rise_cycle"] > last)[0])


# --------------------------------------------------------------------------- (a) a cleaning run

@pytest.fixture(scope="module")
def cleaning(profile):
    return simulate.simulate("cleaning", profile, duration_s=60, seed=11)


@pytest.fixture(scope="module")
def cleaning_run(firmware, harness, profile, cleaning):
    r = kit_run(firmware, harness, profile, cleaning)
    return r, decode(r.uart)


def test_cleaning_run_link_is_clean(cleaning_run, cleaning, profile):
    r, d = cleaning_run
    check_link(d, len(cleaning))
    check_ticks(r, len(cleaning))
    assert d.replies == []
    assert r.measurements["uart_tx_bytes"] == len(cleaning) * frames.sample_frame_bytes(
        profile.filter.method)


def test_cleaning_run_carries_every_sample(cleaning_run, cleaning, start_up_frames, profile):
    _, d = cleaning_run
    check_inputs(d, cleaning)
    flags = [f.kit_flags for f in d.samples]
    # start-up: BOOT on frame 0, the sensor initialised over the first frames, then samples
    # (6 ticks for the 100 ms after DEVICE_RESET, one more than the time; 7 for the 30 ms
    # start-up and the 80 ms of settling after wake, whose samples are dropped)
    assert start_up_frames == 13
    assert flags[:start_up_frames] == [BOOT | MISSING | NO_SAMPLE] + \
        [MISSING | NO_SAMPLE] * (start_up_frames - 1)
    assert not any(flags[start_up_frames:])
    # the calibration takes the first calib_samples samples, then the filter runs
    n_cal = profile.filter.calib_samples
    cal = calibrating(d)
    assert not cal[:start_up_frames].any()
    assert cal[start_up_frames:start_up_frames + n_cal].all()
    assert not cal[start_up_frames + n_cal:].any()
    assert {f.manoeuvre for f in d.samples} == {0, 1, 2}


def test_cleaning_run_replays_bit_identical(cleaning_run, cleaning, start_up_frames, profile):
    _, d = cleaning_run
    res = replay.replay(d.samples, profile)
    assert res.first_mismatch is None, res.first_mismatch.describe()
    assert res.identical
    assert res.steps == len(cleaning) - start_up_frames
    assert res.skipped == start_up_frames
    assert (res.resets, res.leading_frames, res.unsynced_frames, res.lost_frames) == (1, 0, 0, 0)
    # the robot turned: the yaw left 0 and the comparison was not over constant outputs
    assert len({f.yaw_bam for f in d.samples}) > len(cleaning) // 2


def test_verify_cli_on_the_uart_bytes(cleaning_run, cleaning, start_up_frames, tmp_path,
                                      capsys, profile_toml):
    r, d = cleaning_run
    ref = ["--profile", str(profile_toml)]      # the firmware's profile, not kit.toml
    path = tmp_path / "run.bin"
    path.write_bytes(r.uart)
    assert cli_verify.main(["verify", str(path), *ref]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{path}: bit-identical over {len(cleaning) - start_up_frames} "
                          "steps\n")
    assert f"{start_up_frames} skipped (NO_SAMPLE" in out
    assert "0 CRC errors" in out and "0 sample frames lost" in out

    # the same frames with one output bit changed: exit 1, the frame named
    k = 1234
    tampered = list(d.samples)
    tampered[k] = dataclasses.replace(tampered[k], bias_q=tampered[k].bias_q ^ 1)
    path.write_bytes(b"".join(frames.encode_sample(f) for f in tampered))
    assert cli_verify.main(["verify", str(path), *ref]) == 1
    out = capsys.readouterr().out
    assert f"first mismatch at step {k - start_up_frames} (frame {k}, seq {k}): bias_q " \
           f"expected {d.samples[k].bias_q}, got {d.samples[k].bias_q ^ 1}" in out
    assert f"1 of {len(cleaning) - start_up_frames} steps differ" in out


def test_verify_cli_on_a_recorder_csv(cleaning_run, cleaning, profile, tmp_path, capsys,
                                      profile_toml):
    """The CSV `yawkit record` writes (host/kit/recorder.py Recorder): the log columns plus seq,
    kit_flags and the outputs, one row per sample frame."""
    from yawkit.host.kit.recorder import Recorder
    _, d = cleaning_run
    path = tmp_path / "run.csv"
    rec = Recorder(path, profile.kit.sample_hz)
    for f in d.samples:
        rec.add(f)
    rec.flush()
    rec.close()
    log = logio.read(path, sample_hz=profile.kit.sample_hz)
    assert replay.frames_from_log(log) == d.samples
    res = replay.replay_log(path, profile)
    assert res.identical and res.steps == sum(f.has_sample for f in d.samples)
    assert cli_verify.main(["verify", str(path), "--profile", str(profile_toml)]) == 0
    assert capsys.readouterr().out.startswith(f"{path}: bit-identical over {res.steps} steps\n")

    # a plain log CSV (no outputs) is not a recording: exit 2, the file named
    plain = tmp_path / "plain.csv"
    logio.write(plain, cleaning)
    assert cli_verify.main(["verify", str(plain)]) == 2
    err = capsys.readouterr().err
    assert str(plain) in err and "seq, kit_flags" in err


def test_verify_cli_bad_input(tmp_path, capsys):
    missing = tmp_path / "nosuch.bin"
    assert cli_verify.main(["verify", str(missing)]) == 2
    assert f"{missing}: cannot read recording" in capsys.readouterr().err
    garbage = tmp_path / "noise.bin"
    garbage.write_bytes(bytes(np.random.default_rng(2).integers(0, 256, 5000, dtype=np.uint8)))
    assert cli_verify.main(["verify", str(garbage)]) == 2
    assert f"{garbage}: no sample frame in 5000 bytes" in capsys.readouterr().err
    assert cli_verify.main(["verify", str(garbage), "--profile", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


# --------------------------------------------------------------------------- replay can fail

def test_replay_detects_what_it_must(cleaning_run, start_up_frames, profile):
    """The checks the end-to-end tests rely on are not vacuous."""
    _, d = cleaning_run
    s = d.samples
    k = 2000
    # an input changed: the model diverges at that frame
    res = replay.replay(s[:k] + [dataclasses.replace(s[k], gyro_z=s[k].gyro_z + 1)]
                        + s[k + 1:], profile)
    assert not res.identical and res.first_mismatch.index == k
    # held outputs of a NO_SAMPLE frame that are not the held ones
    res = replay.replay([s[0], dataclasses.replace(s[1], yaw_bam=1)] + s[2:], profile)
    assert res.held_mismatches == 1 and res.mismatched_steps == 0
    assert res.first_mismatch.held and res.first_mismatch.index == 1
    # each output field, one at a time
    for name in replay.FIELDS:
        res = replay.replay(s[:k] + [dataclasses.replace(s[k], **{name: getattr(s[k], name) ^ 1})]
                            + s[k + 1:], profile)
        m = res.first_mismatch
        assert (m.index, m.seq, m.field, res.mismatched_steps) == (k, k, name, 1)
        assert (m.expected, m.got) == (getattr(s[k], name), getattr(s[k], name) ^ 1)
    # a frame lost on the link: nothing after it can be verified
    res = replay.replay(s[:k] + s[k + 1:], profile)
    assert not res.identical and res.mismatches == 0
    assert res.first_loss == replay.Loss(k, k + 1, 1)
    assert res.unsynced_frames == len(s) - k - 1
    # ... unless the firmware skipped the tick itself (LOOP_OVERRUN): a NO_SAMPLE one here
    j = start_up_frames - 2
    res = replay.replay(s[:j] + [dataclasses.replace(s[j + 1], kit_flags=s[j + 1].kit_flags
                                                     | OVERRUN)] + s[j + 2:], profile)
    assert res.identical and res.overrun_skipped == 1
    # no BOOT frame: the state is unknown, unless the caller says the stream starts at one
    res = replay.replay(s[1:], profile)
    assert not res.identical and res.steps == 0 and res.leading_frames == len(s) - 1
    assert replay.replay(s[1:], profile, assume_boot=True).identical


# --------------------------------------------------------------------------- (b) absent at boot

def test_sensor_absent_at_boot(zaru_firmware_build, harness, zaru_profile, start_up_frames):
    """The MPU-6050 does not answer its address for the first 50 ticks (1 s): the kit
    keeps sending a frame every tick, finds the sensor, initialises it and calibrates."""
    # the fault handling against zaru's 5 % tick budget (conftest.py, zaru_profile)
    firmware, profile = zaru_firmware_build, zaru_profile
    log = simulate.simulate("cleaning", profile, duration_s=20, seed=4)
    absent = 50
    r = kit_run(firmware, harness, profile, log,
                absent=[vk.Absent(0, absent, by_sample=True)])
    d = decode(r.uart)
    n = len(log)
    check_link(d, n)
    check_ticks(r, n)
    check_inputs(d, log)
    assert r.measurements["mpu"]["nacks"] >= absent
    flags = [f.kit_flags for f in d.samples]
    first = absent + start_up_frames
    assert flags[:first] == [BOOT | MISSING | NO_SAMPLE] + [MISSING | NO_SAMPLE] * (first - 1)
    assert not any(flags[first:])
    cal = calibrating(d)
    n_cal = profile.filter.calib_samples
    assert not cal[:first].any() and cal[first:first + n_cal].all()
    assert not cal[first + n_cal:].any()
    res = replay.replay(d.samples, profile)
    assert res.identical, res.summary()
    assert (res.steps, res.skipped) == (n - first, first)
    assert r.busy_cycles_max < LOOP_BUDGET_CYCLES


# --------------------------------------------------------------------------- (c) gone mid-run

def test_sensor_gone_mid_run(zaru_firmware_build, harness, zaru_profile, start_up_frames):
    """The sensor loses power for 50 ticks (1 s) while driving, and later the bus fails for
    two ticks without the sensor losing its state (it is checked, not re-initialised; its
    FIFO, which holds the glitched periods' samples too, gives the tick after the glitch
    a step over all three periods)."""
    # the fault handling against zaru's 5 % tick budget (conftest.py, zaru_profile)
    firmware, profile = zaru_firmware_build, zaru_profile
    log = simulate.simulate("cleaning", profile, duration_s=40, seed=5)
    out_lo, out_hi = 1000, 1050          # power lost: re-initialised when it answers again
    glitch_lo, glitch_hi = 1500, 1502    # bus only: the next read works
    r = kit_run(firmware, harness, profile, log, absent=[
        vk.Absent(out_lo, out_hi, by_sample=True),
        vk.Absent(glitch_lo, glitch_hi, by_sample=True, keep_state=True)])
    d = decode(r.uart)
    n = len(log)
    check_link(d, n)
    check_ticks(r, n)
    check_inputs(d, log)            # nothing lost: every other sample in its own frame
    flags = [f.kit_flags for f in d.samples]
    back = out_hi + start_up_frames
    expect = [0] * n
    expect[0] = BOOT | MISSING | NO_SAMPLE
    for k in range(1, start_up_frames):
        expect[k] = MISSING | NO_SAMPLE
    # three failed transfers (the read, then the configuration checks; the third gives
    # up: SENSOR_MISSING), then the probe until the sensor answers, then its
    # initialisation as at power-on; SENSOR_REINIT from the fault to the first sample
    expect[out_lo:out_lo + 2] = [I2C_ERROR | NO_SAMPLE | REINIT] * 2
    expect[out_lo + 2] = I2C_ERROR | NO_SAMPLE | MISSING | REINIT
    expect[out_lo + 3:back] = [MISSING | NO_SAMPLE | REINIT] * (back - out_lo - 3)
    # the bus glitch: the configuration is read back intact; the FIFO kept the glitched
    # periods' samples, and the tick after it steps over all of them (span 3, a clean frame)
    expect[glitch_lo:glitch_hi] = [I2C_ERROR | NO_SAMPLE | REINIT] * (glitch_hi - glitch_lo)
    assert flags == expect
    assert r.measurements["mpu"]["power_ons"] >= 1
    # the filter was held, not restarted: no new calibration after the outage
    assert not calibrating(d)[back:].any()
    res = replay.replay(d.samples, profile)
    assert res.identical, res.summary()
    marked = (back - out_lo) + (glitch_hi - glitch_lo) + start_up_frames
    assert (res.steps, res.skipped) == (n - marked, marked)
    # the step over the glitch reads 3 periods' samples and steps 3 times (as in
    # test_sensor_health.run): 2 periods' work beyond the budget
    extra = max(f.span for f in d.samples) - 1
    per_period = (lb.FILTER_WORST_CYCLES[profile.filter.method]
                  + 2 * fw.mpu_fifo_max(profile) * 160)
    assert r.busy_cycles_max < LOOP_BUDGET_CYCLES + extra * per_period


# --------------------------------------------------------------------------- (d) RX garbage

def _garbage(seed: int, n: int) -> bytes:
    data = bytes(np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8))
    # not a valid command by accident (the host decoder finds every frame the kit could)
    assert not any(isinstance(f, frames.RawFrame) for f in frames.decode_frames(data))
    return data


def _corrupted_commands() -> list[bytes]:
    reset = frames.encode_command(frames.CMD_RESET_YAW)
    return [
        reset[:-1] + bytes([reset[-1] ^ 0x01]),                   # CRC wrong
        reset[:3] + b"\x11" + reset[4:],                           # type changed, old CRC
        frames.encode_frame(frames.CMD_RESET_YAW, b"\x02"),        # valid, a flag unknown
        frames.encode_frame(frames.CMD_RESET_YAW, b"\x01\x00"),    # valid, 2 payload bytes
        frames.encode_frame(0x13),                                 # valid, unknown command
        frames.encode_frame(frames.CMD_RECALIBRATE, bytes(9)),     # longer than any command
        frames.encode_sample(seq=7, yaw_bam=5),                    # a kit frame echoed back
        b"\xa5\xa5\x5a\x5a\x00\x10",                               # sync bytes doubled
    ]


def test_rx_garbage_is_ignored(firmware, harness, profile):
    log = simulate.simulate("cleaning", profile, duration_s=20, seed=6)
    plain = kit_run(firmware, harness, profile, log)
    rx = [(2.0, _garbage(1, 300)), (5.5, _garbage(2, 40))]
    rx += [(7.0 + 0.5 * i, cmd) for i, cmd in enumerate(_corrupted_commands())]
    rx += [(12.0, _garbage(3, 1000)),
           (18.0, frames.encode_command(frames.CMD_RESET_YAW)[:4])]   # cut short: the end
    noisy = kit_run(firmware, harness, profile, log, rx=rx)
    assert noisy.measurements["uart_rx_bytes"] == sum(len(b) for _, b in rx)
    assert noisy.uart == plain.uart
    check_link(decode(noisy.uart), len(log))

    # after the same noise, a valid command is still answered, in the tick it arrives
    t_ping = 19.005
    ping = frames.encode_command(frames.CMD_PING)
    pinged = kit_run(firmware, harness, profile, log, rx=rx[:-1] + [(t_ping, ping)])
    d, base = decode(pinged.uart), decode(plain.uart)
    assert d.samples == base.samples
    k = handling_tick(pinged, t_ping, len(ping), profile)
    assert len(d.replies) == 1 and d.order.index(d.replies[0]) == k + 1


def test_command_after_a_cut_off_frame_is_handled(firmware, harness, profile):
    log = simulate.simulate("still", profile, duration_s=6, seed=1)
    ping = frames.encode_command(frames.CMD_PING)
    r = kit_run(firmware, harness, profile, log,
                rx=[(2.0, b"\xa5\x5a\x08\x10\x01"), (3.0, ping), (4.0, ping)])
    assert len(decode(r.uart).replies) == 2


# --------------------------------------------------------------------------- (e) commands

@pytest.fixture(scope="module")
def command_run(firmware, harness, profile):
    log = simulate.simulate("cleaning", profile, duration_s=40, seed=3)
    times = {"ping": 3.005, "reset-yaw": 20.005, "recalibrate": 30.005}
    # the robot drives at 20 s and 30 s: reset-yaw and recalibrate are forced (unforced
    # ones are refused then: tests/test_command_guard.py)
    rx = [(t, frames.encode_command(replay.COMMAND_NAMES[name], force=name != "ping"))
          for name, t in times.items()]
    r = kit_run(firmware, harness, profile, log, rx=rx)
    ticks = {name: handling_tick(r, t, len(data), profile)
             for (name, t), (_, data) in zip(times.items(), rx)}
    return log, r, decode(r.uart), ticks


def test_ping_gets_the_version_reply(command_run, profile):
    log, r, d, ticks = command_run
    check_link(d, len(log))
    assert len(d.replies) == 1
    reply = d.replies[0]
    assert reply.command == frames.CMD_PING
    assert reply.text == (f"yawkit-fw {fw.FW_VERSION} profile={fw.profile_id(profile)} "
                          "reset=0x01 whoami=0x68 txdrop=0x0000 kept=0 efuse=0xfd")
    # it follows the sample frame of the tick that handled the ping
    assert d.order.index(reply) == ticks["ping"] + 1
    assert d.order[ticks["ping"]] == d.samples[ticks["ping"]]


def test_reset_yaw_and_recalibrate_replay_with_the_commands(command_run, profile):
    log, r, d, ticks = command_run
    s = d.samples
    k, c = ticks["reset-yaw"], ticks["recalibrate"]
    deg = np.array([f.yaw_deg for f in s])
    # reset-yaw: from the next step the yaw starts again from 0 (one step's rotation)
    step_deg = (abs(s[k + 1].gyro_z) + 1000) / profile.sensitivity_lsb_per_dps / HZ
    assert abs(deg[k]) > 20 and abs(deg[k + 1]) < step_deg
    # recalibrate: calibration again, yaw and bias at 0, for calib_samples steps once the
    # wheels are still: the robot is driving, so the kit restarts it while they turn (its
    # own recalibrations, flagged CMD_RECAL on the next frame like a command's)
    n_cal = profile.filter.calib_samples
    cal = calibrating(d)
    own = [i for i, f in enumerate(s) if i > c + 1 and f.kit_flags & frames.KIT_CMD_RECAL]
    assert own and all(abs(s[i - 1].d_left) > 1 or abs(s[i - 1].d_right) > 1 for i in own)
    start = own[-1] if own else c + 1
    assert not cal[c] and cal[c + 1:start + n_cal].all() and not cal[start + n_cal:].any()
    assert all(f.yaw_bam == 0 and f.bias_q == 0 for f in s[c + 1:start + n_cal])
    # (this cleaning run drives on to its end: the calibration is still waiting there)
    assert start + n_cal <= len(s) or (abs(s[-1].d_left) > 1 or abs(s[-1].d_right) > 1)
    assert abs(deg[c]) > 1

    # The next sample frame says what was applied: the recording replays as it is.
    assert s[k + 1].kit_flags & frames.KIT_CMD_RESET_YAW
    assert s[c + 1].kit_flags & frames.KIT_CMD_RECAL
    flagged = [i for i, f in enumerate(s)
               if f.kit_flags & (frames.KIT_CMD_RESET_YAW | frames.KIT_CMD_RECAL)]
    assert flagged == [k + 1, c + 1] + own
    res = replay.replay(s, profile)
    assert res.identical, res.summary()
    assert res.commands_flagged == 2 + len(own)

    # Firmware without the flags of the host's commands: strip them; then the explicit
    # list does the same (the kit's own recalibrations keep theirs).
    bare = [dataclasses.replace(f, kit_flags=f.kit_flags & ~(frames.KIT_CMD_RESET_YAW
                                                             | frames.KIT_CMD_RECAL))
            if i in (k + 1, c + 1) else f for i, f in enumerate(s)]
    both = [(k, "reset-yaw"), (c, "recalibrate")]
    res = replay.replay(bare, profile, commands=both)
    assert res.identical, res.summary()
    assert res.commands_applied == 2
    # ping does not touch the filter
    res = replay.replay(bare, profile, commands=both + [(ticks["ping"], "ping")])
    assert res.identical and res.commands_applied == 2

    # without the commands: a mismatch at the next step, and a hint naming the command
    res = replay.replay(bare, profile, commands=[(c, "recalibrate")])
    m = res.first_mismatch
    assert (m.index, m.field) == (k + 1, "yaw_bam")
    assert f"reset-yaw command handled after frame {k}" in m.hint
    res = replay.replay(bare, profile, commands=[(k, "reset-yaw")])
    m = res.first_mismatch
    assert m.index == c + 1 and f"recalibrate command handled after frame {c}" in m.hint
    # one tick off is not the same
    assert not replay.replay(bare, profile, commands=[(k + 1, "reset-yaw"),
                                                      (c, "recalibrate")]).identical


# --------------------------------------------------------------------------- (f) loop time

def test_worst_case_loop_time(cleaning_run, command_run, profile, record_property):
    """The harness's busy time per tick (PB0 high), worst over a plain run and one with a
    ping (the 62-byte reply is encoded in its tick; since the FIFO read the longest tick
    can also be one with the once-a-second configuration check)."""
    plain, with_ping = cleaning_run[0], command_run[1]
    worst = max(plain.busy_cycles_max, with_ping.busy_cycles_max)
    record_property("busy_cycles_max", worst)
    record_property("busy_cycles_mean", plain.busy_cycles_mean)
    print(f"\nloop time per {PERIOD_CYCLES}-cycle period: worst {worst} cycles "
          f"({100 * worst / PERIOD_CYCLES:.2f} %; without a command "
          f"{plain.busy_cycles_max}), mean {plain.busy_cycles_mean:.0f}; "
          f"simavr leaves out ~2500 cycles of TWI transfer at 400 kHz")
    ping_tick = int(np.argmax(with_ping.ticks["busy_cycles"]))
    assert with_ping.ticks["busy_cycles"][ping_tick] > np.median(plain.ticks["busy_cycles"])
    # within what the loop budget takes for the tick (codegen/loop_budget.py: the rest of
    # the tick and the method's worst step), which the profile check relies on; the 5 %
    # budget is zaru's (tests/test_gap_span.py), the targets benchmarks/firmware.py's
    assert worst < lb.TICK_REST_CYCLES + lb.FILTER_WORST_CYCLES[profile.filter.method]
    for r in (plain, with_ping):
        assert r.measurements["overruns"] == 0
        # The kit's RAM, stack included, must fit the ATmega328P's 2 KB; the project's
        # 512 B target is a benchmark's (benchmarks/firmware.py), missed by zaru (600 B).
        assert r.measurements["ram"]["used_max_bytes"] <= fb.RAM_LIMIT
