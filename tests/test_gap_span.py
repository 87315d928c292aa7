"""No rotation lost over a gap (issue 18, item 3; docs/firmware.md, "No rotation lost over
a gap"): after ticks without a sample the next good read takes the FIFO's samples of all
their periods, the firmware steps its filter once a period (the span's mean, the encoder
increments of those periods shared out), and the frame of that step is a type 0x03 frame
that says how many periods it covers, so replay and verify follow it bit for bit.

On the firmware before, a 2-tick bus glitch in a 90 deg/s spin lost 3 periods (the
glitched ticks and the one that emptied the FIFO), 5.4 deg of yaw; every test below that
runs the virtual kit fails there (no span frame, the yaw short), and the host ones fail
on the host code before (no type 0x03 frame, no span in the replay)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import zaru_kit

from yawkit.codegen import firmware as fw
from yawkit.codegen import loop_budget as lb
from yawkit.codegen import virtual_kit as vk
from yawkit.codegen.build import build_firmware
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp
from yawkit.host.kit import verify as kv
from yawkit.host.kit.recorder import Recorder
from yawkit.host.spec.fixed import FixedFilter

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

SPIN_DPS = 90.0
GLITCH_AT = 300                  # the sample at which the glitch starts (in the spin)



def spin_log(profile, seconds=8.0, spin_from_s=4.0):
    """At rest (the start-up calibration), then a spin on the spot at SPIN_DPS: the gyro
    and both encoders agree."""
    hz = profile.kit.sample_hz
    e = profile.encoders
    tick = math.pi * e.wheel_diameter_m / e.ticks_per_rev
    d = round(math.radians(SPIN_DPS) * e.wheelbase_m / 2 / tick / hz)
    n, start = int(seconds * hz), int(spin_from_s * hz)
    gyro = np.zeros(n, int)
    gyro[start:] = round(SPIN_DPS * profile.datasheet_sensitivity_lsb_per_dps)
    d_left = np.zeros(n, int)
    d_right = np.zeros(n, int)
    d_left[start:], d_right[start:] = -d, d
    return vk.log_from_increments(gyro, d_left, d_right, sample_hz=hz)


def samples(r):
    return [f for f in fr.decode_frames(r.uart) if isinstance(f, fr.SampleFrame)]


def yaw_deg(frames) -> float:
    """The last frame's yaw, unwrapped over the run [deg]."""
    y = np.array([f.yaw_deg for f in frames])
    return float(np.degrees(np.unwrap(np.radians(y)))[-1])


@pytest.fixture(scope="module")
def spin(profile):
    return spin_log(profile)


@pytest.fixture(scope="module")
def clean(firmware_build, harness, profile, spin):
    return samples(vk.run(firmware_build.elf, spin, profile=profile, harness=harness))


@pytest.mark.parametrize("ticks", [1, 2])
def test_a_bus_glitch_in_a_spin_loses_no_yaw(ticks, firmware_build, harness, profile, spin,
                                             clean):
    """The issue's target: a 2-tick glitch in a 90 deg/s spin loses <= 0.1 deg of yaw (a
    bus-only glitch: the part goes on sampling into its FIFO)."""
    r = vk.run(firmware_build.elf, spin, profile=profile, harness=harness,
               faults=[vk.Absent(GLITCH_AT, GLITCH_AT + ticks, by_sample=True,
                                 keep_state=True)])
    assert not r.crashed and r.measurements["mcu_resets"] == 0
    got = samples(r)
    assert [f.seq for f in got] == [f.seq for f in clean]
    assert all(not f.has_sample for f in got[GLITCH_AT:GLITCH_AT + ticks])
    step = got[GLITCH_AT + ticks]
    assert step.has_sample and step.span == ticks + 1 and step.type == fr.TYPE_SPAN
    assert abs(yaw_deg(got) - yaw_deg(clean)) <= 0.1
    # the step over the gap and every frame after it as the model computes them
    v = kv.verify_recording(kv.recording_from_bytes(r.uart), profile)
    assert v.identical and not v.problems, v.result.summary()
    assert v.result.span_frames == 1 and v.result.span_periods == ticks
    assert v.result.lost_periods == 0


def test_a_gap_the_tick_cannot_step_loses_its_samples_and_says_so(tmp_path, harness):
    """A kit whose tick has room for one step only (160 Hz, zaru: KIT_SPAN_MAX 1) drops a
    gap's samples: the frames stay NO_SAMPLE, the next step is a plain one, and the replay
    counts the periods whose rotation was lost."""
    from yawkit.host.spec import profile as prof
    p = prof.load(None).replace(kit={"sample_hz": 160, "baud": 250_000},
                                filter={"method": "zaru"})
    assert lb.span_max(p) == 1
    elf = build_firmware(p, tmp_path / "fw").elf
    at = 3 * p.kit.sample_hz
    r = vk.run(elf, spin_log(p, 5.0, 2.5), profile=p, harness=harness,
               faults=[vk.Absent(at, at + 2, by_sample=True, keep_state=True)])
    got = samples(r)
    assert all(f.span == 1 for f in got)
    first = next(k for k in range(at, len(got)) if got[k].has_sample)
    res = rp.replay(got, p)
    assert res.identical and res.span_frames == 0
    assert res.lost_periods == first - at


# --------------------------------------------------------------------------- the budget

def test_the_span_is_bounded_by_the_fifo_and_the_tick(profile):
    # 50 Hz: 20 samples a period, 255 a read at most: 12 periods fit the FIFO; the tick
    # that reads 10 periods and steps zaru 10 times still fits its 20 ms, 11 do not
    assert fw.mpu_fifo_span_max(profile) == 12
    assert [fw.mpu_fifo_max(profile, k) for k in (1, 2, 12)] == [31, 51, 251]
    k = lb.span_max(profile)
    assert lb.loop_budget(profile, k).cpu_s <= 1 / profile.kit.sample_hz
    assert k == 12 or lb.loop_budget(profile, k + 1).cpu_s > 1 / profile.kit.sample_hz
    assert lb.check_loop_budget(profile).span == k
    b1, b2 = lb.loop_budget(profile, 1), lb.loop_budget(profile, 2)
    assert b2.filter_cycles == 2 * b1.filter_cycles
    assert b2.twi_s > b1.twi_s
    cfg = fw.firmware_context(profile)
    assert cfg["span_max"] == k and len(cfg["mpu_fifo_max_by_span"]) == k


def test_the_worst_tick_measured_fits_the_budget(firmware_build, harness, profile, spin):
    """simavr's worst tick (a ping reply, and the tick after a glitch that steps the filter
    KIT_SPAN_MAX times) within what the budget counts for it: the rest of the tick and the
    filter's steps (simavr's bus time is in the measurement and not in those, so this
    errs on the safe side). The budget before (10,562 cycles of rest) was short of the
    ping tick alone."""
    k = lb.span_max(profile)
    gap = min(k - 1, 2)             # three failed transfers in a row re-initialise the part
    r = vk.run(firmware_build.elf, spin, profile=profile, harness=harness,
               rx=[(GLITCH_AT / profile.kit.sample_hz - 1.0 + 0.005,
                    fr.encode_command(fr.CMD_PING))],
               faults=[vk.Absent(GLITCH_AT, GLITCH_AT + gap, by_sample=True, keep_state=True)])
    assert max(f.span for f in samples(r)) == gap + 1
    b = lb.loop_budget(profile, gap + 1)
    assert r.busy_cycles_max <= b.rest_cycles + b.filter_cycles, r.summary()


# --------------------------------------------------------------------------- host side

def test_the_span_frame_round_trips_and_old_frames_are_unchanged():
    plain = fr.SampleFrame(seq=7, gyro_z=-120, d_left=3, d_right=4, yaw_bam=0x40000000)
    assert fr.encode_sample(plain) == fr.encode_sample(seq=7, gyro_z=-120, d_left=3,
                                                       d_right=4, yaw_bam=0x40000000)
    assert len(fr.encode_sample(plain)) == fr.SAMPLE_FRAME_SIZE == 29
    wide = fr.SampleFrame(**{**plain.__dict__, "span": 3})
    data = fr.encode_sample(wide)
    assert len(data) == fr.SPAN_FRAME_SIZE == 30 and data[2:4] == bytes((24, fr.TYPE_SPAN))
    assert data[4:-3] == plain.payload() and data[-3] == 3
    assert fr.decode_frames(data + fr.encode_sample(plain)) == [wide, plain]


def test_span_shares_add_up_and_differ_by_at_most_one():
    for total in range(-40, 41):
        for n in range(1, 13):
            shares = rp.span_shares(total, n)
            assert sum(shares) == total and max(shares) - min(shares) <= 1
            assert all(abs(s) <= abs(total) // n + 1 for s in shares)
    assert rp.span_shares(5, 3) == [2, 2, 1] and rp.span_shares(-5, 3) == [-2, -2, -1]


def model_frames(profile, gap):
    """Frames as the firmware sends them: at rest (the calibration), then a turn with a
    gap of `gap` ticks from seq 200, the step after it over gap + 1 periods."""
    filt = FixedFilter(profile)
    out = [fr.SampleFrame(seq=0, kit_flags=fr.KIT_BOOT | fr.KIT_NO_SAMPLE
                          | fr.KIT_SENSOR_MISSING)]
    increments = [(-7, 8), (-8, 9), (-9, 7)]
    held = (0, 0, 0, 0)
    pending = []
    for seq in range(1, 260):
        dl, dr = increments[seq % 3] if seq >= 150 else (0, 0)    # at rest, then a turn
        gyro = 3000 if seq >= 150 else 0
        if 200 <= seq < 200 + gap:
            out.append(fr.SampleFrame(seq=seq, kit_flags=fr.KIT_NO_SAMPLE | fr.KIT_I2C_ERROR,
                                      d_left=dl, d_right=dr, yaw_bam=held[0], bias_q=held[1],
                                      manoeuvre=held[2], filter_flags=held[3]))
            pending.append((dl, dr))
            continue
        span = len(pending) + 1
        lefts = rp.span_shares(dl + sum(p[0] for p in pending), span)
        rights = rp.span_shares(dr + sum(p[1] for p in pending), span)
        for sl, sr in zip(lefts, rights):
            st = filt.step(gyro, sl, sr, -3000)
        pending = []
        held = (st.yaw_bam, st.bias_q, st.manoeuvre, st.flags)
        out.append(fr.SampleFrame(seq=seq, gyro_z=gyro, temp=-3000, d_left=dl, d_right=dr,
                                  yaw_bam=held[0], bias_q=held[1], manoeuvre=held[2],
                                  filter_flags=held[3], span=span))
    return out


def test_replay_steps_a_span_as_the_firmware_does(profile):
    frames = model_frames(profile, 2)
    res = rp.replay(frames, profile)
    assert res.identical and res.span_frames == 1 and res.span_periods == 2, res.summary()
    cols = rp.SampleFrames.from_frames(frames)
    assert rp.replay(cols, profile).identical
    assert frames[202].span == 3
    # one period too few: the model's yaw falls a step short
    wrong = list(frames)
    wrong[202] = fr.SampleFrame(**{**frames[202].__dict__, "span": 2})
    res = rp.replay(wrong, profile)
    assert res.mismatched_steps and res.first_mismatch.index == 202
    assert res.lost_periods == 1
    # one too many: a period the frame before stepped
    wrong = list(frames)
    wrong[202] = fr.SampleFrame(**{**frames[202].__dict__, "span": 4})
    res = rp.replay(wrong, profile)
    assert res.span_errors == 1 and res.first_span_error == 202
    assert "1 spans not the NO_SAMPLE periods right before them (first at frame 202)" \
        in res.summary()


def test_a_recorder_csv_keeps_the_span(tmp_path, profile):
    frames = model_frames(profile, 2)
    rec = Recorder(tmp_path / "run.csv", profile.kit.sample_hz)
    for f in frames:
        rec.add(f)
    rec.flush()
    rec.close()
    v = kv.verify(tmp_path / "run.csv", profile)
    assert v.identical and v.result.span_frames == 1, v.result.summary()
    assert list(v.recording.frames)[202].span == 3


def test_verify_refuses_a_span_on_a_frame_that_did_not_step(profile):
    frames = model_frames(profile, 2)
    frames[201] = fr.SampleFrame(**{**frames[201].__dict__, "span": 2})
    problems = kv.frame_problems(rp.SampleFrames.from_frames(frames))
    assert [p.what for p in problems] == ["span = 2 in a NO_SAMPLE frame (only a step "
                                          "covers periods)"]
