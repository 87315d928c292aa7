"""A link that cannot hide a gap: the kit's seq is a 32-bit tick count, so outages of
40,000 frames (13.3 min at 50 Hz, more than half the old 16-bit wrap) and of exactly
65,536 frames (the old wrap: invisible before) are seen as what they are by the decoder,
the recorder (t covers the kit's whole time, the missing samples are counted) and verify
(frames lost on the link, not a filter mismatch).

One run of the real firmware in the virtual kit for 67,100 ticks (22 min of kit time, about
10 s here) gives the frames; the outages are cut out of its UART bytes. On the firmware and
host tools before this issue, seq wrapped at 65,536: the 40,000-frame outage was taken for
a kit restart (the CSV 13 min short, 0 missing) and the 65,536-frame one was invisible
(verify: NOT bit-identical)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import zaru_kit

from yawkit.codegen import virtual_kit as vk
from yawkit.codegen.firmware import firmware_context
from yawkit.host import logio
from yawkit.host.cli import verify as cli_verify
from yawkit.host.kit import frames as fr
from yawkit.host.kit import verify as kv
from yawkit.host.kit.recorder import Recorder, SeqClock

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

HZ = 50
N = 67_100
START = 1_000                    # the outage begins at this frame
FRAME = fr.SAMPLE_FRAME_BYTES



@pytest.fixture(scope="module")
def long_run(firmware_build, harness, profile):
    """The UART bytes and sample frames of N ticks of the kit (no replies: frame k starts
    at byte k * FRAME)."""
    rng = np.random.default_rng(3)
    k = np.arange(N)
    gyro = np.round(120 + 20 * np.sin(k / 700) + rng.normal(0, 3, N)).astype(int)
    phase = (k // 1500) % 3                     # still, straight, curving
    d_left = np.where(phase == 1, 4, np.where(phase == 2, 3, 0))
    d_right = np.where(phase == 1, 4, np.where(phase == 2, 5, 0))
    d_left[0] = d_right[0] = 0
    temp = np.round(-4000 + 300 * np.sin(k / 20000) + rng.normal(0, 2, N)).astype(int)
    log = vk.log_from_increments(gyro, d_left, d_right, temp=temp, sample_hz=HZ)
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness)
    assert r.stop_reason == "log_done" and not r.crashed
    samples = fr.decode_frames(r.uart)
    assert len(r.uart) == N * FRAME and all(isinstance(f, fr.SampleFrame) for f in samples)
    return r.uart, samples


def test_the_firmware_counts_ticks_past_65535(long_run):
    _, samples = long_run
    assert [f.seq for f in samples] == list(range(N))
    assert samples[65_536].seq == 65_536 and samples[-1].seq == N - 1


def test_seq_clock_does_not_alias_any_outage():
    """SeqClock: a step of seq forward is that many ticks, up to 2^31 - 1 (a kit at 50 Hz
    for 16 months); a step backwards (or a BOOT frame) is a restart."""
    for gap in (1, 40_000, 65_535, 65_536, 65_537, 10**9, 2**31 - 2):
        clock = SeqClock()
        clock.advance(fr.SampleFrame(seq=7))
        assert clock.advance(fr.SampleFrame(seq=(8 + gap) & fr.SEQ_MASK)) == 8 + gap
        assert (clock.gaps, clock.missing, clock.restarts) == (1, gap, 0)
    clock = SeqClock()
    clock.advance(fr.SampleFrame(seq=fr.SEQ_MASK - 1))
    assert clock.advance(fr.SampleFrame(seq=3)) == fr.SEQ_MASK + 4    # across the wrap
    assert clock.missing == 4
    assert clock.advance(fr.SampleFrame(seq=2)) == fr.SEQ_MASK + 5    # backwards: restart
    assert clock.restarts == 1


@pytest.mark.parametrize("gap", [40_000, 65_536])
def test_an_outage_is_seen_by_decoder_recorder_and_verify(gap, long_run, profile, tmp_path,
                                                          capsys, profile_toml):
    uart, samples = long_run
    cut = uart[:START * FRAME] + uart[(START + gap) * FRAME:]
    kept = samples[:START] + samples[START + gap:]

    # the decoder counts the frames lost
    dec = fr.FrameDecoder()
    assert dec.feed(cut) == kept
    assert dec.lost_frames == gap and dec.resets == 1

    # the recorder: t covers the kit's whole time, the gap is counted, no restart
    path = tmp_path / "outage.csv"
    rec = Recorder(path, HZ)
    for f in kept:
        rec.add(f)
    rec.flush()
    rec.close()
    assert (rec.clock.gaps, rec.clock.missing, rec.clock.restarts) == (1, gap, 0)
    assert rec.kit_seconds == pytest.approx(N / HZ)
    with pytest.raises(logio.LogError, match=f"{gap} samples missing"):
        logio.read(path, sample_hz=HZ)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", logio.GapWarning)
        log = logio.read(path, sample_hz=HZ, allow_gaps=True)
    assert log.missing_samples == gap
    assert log.t[START] == pytest.approx((START + gap) / HZ) and log.t[-1] == (N - 1) / HZ

    # verify: frames lost on the link, nothing blamed on the filter
    for recording in (tmp_path / "outage.bin", path):
        if recording.suffix == ".bin":
            recording.write_bytes(cut)
        # the profile the firmware was built from (kit.toml's gyro range is not the
        # reference's any more)
        assert cli_verify.main(["verify", "--profile", str(profile_toml), str(recording)]) == 1
        out = capsys.readouterr().out
        ctx = firmware_context(profile)
        start_up = ctx["mpu_reset_ticks"] + ctx["mpu_start_ticks"]     # frames, no sample
        assert out.startswith(f"{recording}: identical over {START - start_up} steps, but not "
                              "verified to the end")
        assert f"{gap} frames lost on the link (first before frame {START}, seq " \
               f"{START + gap})" in out
        assert "NOT" not in out and "mismatch" not in out
    v = kv.verify(tmp_path / "outage.bin", profile)
    assert v.result.first_mismatch is None and v.result.lost_frames == gap
    assert v.result.unsynced_frames == N - START - gap and not v.problems


@pytest.mark.parametrize("gap, skipped", [(254, True), (255, False), (40_000, False)])
def test_a_loop_overrun_skips_at_most_254_ticks(gap, skipped, profile):
    """A gap of seq into a LOOP_OVERRUN frame is the firmware skipping missed ticks only
    as far as its uint8 pending-tick count reaches (254 besides the frame's own); a longer
    one is frames lost on the link, whatever the flag says."""
    from yawkit.host.kit import replay
    flags = fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING
    frames = [fr.SampleFrame(seq=0, kit_flags=fr.KIT_BOOT | flags),
              fr.SampleFrame(seq=1, kit_flags=flags),
              fr.SampleFrame(seq=2 + gap, kit_flags=flags | fr.KIT_LOOP_OVERRUN)]
    res = replay.replay(frames, profile)
    if skipped:
        assert res.overrun_skipped == gap and res.lost_frames == 0 and res.unsynced_frames == 0
    else:
        assert res.overrun_skipped == 0 and res.lost_frames == gap
        assert res.first_loss is not None and res.first_loss.missing == gap
