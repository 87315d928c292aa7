"""verify in bounded memory: a raw recording decoded a block of bytes at a time into
columns (replay.SampleFrames, no object per frame), replayed through the native build of
the fixed-point model a batch of steps at a time; the same results and the same messages
(what and where) as frame objects through the Python model."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp
from yawkit.host.kit import verify as kv
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec.fixed import FixedFilter

N = 3000


@pytest.fixture(scope="module")
def profile(profile):
    """The replay machinery at scale on zaru's frames (the packaged method, gyro-odometry,
    replays through the same code: tests/test_odo_replay.py, native and Python)."""
    return profile.with_method("zaru")


@pytest.fixture(scope="module")
def stream(profile) -> list[fr.SampleFrame]:
    """A kit's sample frames: BOOT, then every sample through the Python model, a
    NO_SAMPLE frame (I2C error) every 500 frames, a reset-yaw flagged at frame 1700."""
    log = simulate("cleaning", profile, duration_s=N / 50, seed=4)
    d_left, d_right = (np.diff(a, prepend=a[:1]) for a in (log.enc_left, log.enc_right))
    temp = log.temp if log.temp is not None else np.zeros(len(log), np.int64)
    filt = FixedFilter(profile)
    out = [fr.SampleFrame(0, fr.KIT_BOOT | fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING)]
    held = (0, 0, 0, 0)
    for i in range(1, len(log)):
        flags = 0
        if i == 1700:
            filt.reset_yaw()
            flags |= fr.KIT_CMD_RESET_YAW
        if i % 500 == 0:
            out.append(fr.SampleFrame(i, flags | fr.KIT_NO_SAMPLE | fr.KIT_I2C_ERROR, 0, 0,
                                      int(d_left[i]), int(d_right[i]), *held))
            continue
        s = filt.step(int(log.gyro_z[i]), int(d_left[i]), int(d_right[i]), int(temp[i]))
        held = (s.yaw_bam, s.bias_q, s.manoeuvre, s.flags)
        out.append(fr.SampleFrame(i, flags, int(log.gyro_z[i]), int(temp[i]),
                                  int(d_left[i]), int(d_right[i]), *held))
    return out


def _variants(s: list[fr.SampleFrame]):
    yield "clean", s, {}
    yield "yaw mismatch", s[:900] + [dataclasses.replace(s[900], yaw_bam=s[900].yaw_bam ^ 4)] \
        + s[901:], {}
    yield "input changed", s[:1200] + [dataclasses.replace(s[1200], gyro_z=s[1200].gyro_z + 9)] \
        + s[1201:], {}
    yield "held mismatch", s[:1000] + [dataclasses.replace(s[1000], bias_q=7)] + s[1001:], {}
    yield "lost frame", s[:1300] + s[1301:], {}
    yield "second boot", s + [dataclasses.replace(s[0])] + s[1:200], {}
    unflagged = [dataclasses.replace(f, kit_flags=f.kit_flags & ~fr.KIT_CMD_RESET_YAW)
                 for f in s]
    yield "command without flag", unflagged, {}
    yield "command listed", unflagged, {"commands": [(1699, "reset-yaw")]}
    yield "no boot", s[1:], {}
    yield "assumed boot", s[1:], {"assume_boot": True}
    yield "with replies", s[:50] + [fr.ReplyFrame(fr.CMD_PING, "yawkit")] + s[50:], {}


def test_columns_and_the_native_model_replay_as_the_python_model(stream, profile,
                                                                  monkeypatch):
    for name, frames, options in _variants(stream):
        columns = rp.SampleFrames.from_frames(frames) if all(
            isinstance(f, fr.SampleFrame) for f in frames) else frames
        fast = rp.replay(columns, profile, **options)
        monkeypatch.setenv(rp.PURE_PYTHON_ENV, "1")
        python = rp.replay(frames, profile, **options)
        monkeypatch.delenv(rp.PURE_PYTHON_ENV)
        assert fast == python, name
        assert fast.summary() == python.summary(), name
    assert not rp.replay(list(_variants(stream))[1][1], profile).identical
    hinted = rp.replay(list(_variants(stream))[6][1], profile).first_mismatch
    assert hinted is not None and "reset-yaw" in hinted.hint


def test_the_native_model_is_used_where_it_builds(profile):
    pytest.importorskip("cffi")
    assert isinstance(rp._model(profile, None), rp._NativeModel)


def test_a_failed_native_build_is_said_and_the_python_model_replays(stream, profile,
                                                                     monkeypatch):
    from yawkit.codegen import native

    def no_compiler(*args, **kwargs):
        raise native.NativeBuildError("no C compiler (test)")

    monkeypatch.setattr(native, "build_native", no_compiler)
    monkeypatch.setattr(rp, "_natives", {})
    with pytest.warns(RuntimeWarning, match=r"no C compiler \(test\).*Python model"):
        model = rp._model(profile, None)
    assert isinstance(model, rp._PythonModel)
    with_python = rp.replay(stream, profile)
    assert with_python.identical


def test_sample_frames_are_a_sequence_of_frames(stream):
    cols = rp.SampleFrames.from_frames(stream)
    assert len(cols) == len(stream)
    assert cols == stream and list(cols) == stream
    assert cols[-1] == stream[-1] and cols[5] == stream[5]
    assert cols[10:20] == stream[10:20]
    with pytest.raises(IndexError):
        cols[len(stream)]


def _encoded(frames) -> bytes:
    out = bytearray(b"\x00\xA5\x13")            # the port opened mid-stream
    for k, f in enumerate(frames):
        if k == 777:
            out += fr.encode_reply(fr.CMD_PING, "yawkit fw=1")
        if k == 1500:
            bad = bytearray(fr.encode_sample(f))
            bad[9] ^= 1                         # a frame damaged on the link
            out += bad
            continue
        if k == 2100:
            out += fr.encode_command(fr.CMD_PING)   # not something the kit sends
        out += fr.encode_sample(f)
    out += fr.encode_sample(frames[-1])[:11]    # cut off at the end
    return bytes(out)


def test_a_raw_recording_decoded_in_blocks_says_what_the_whole_did(stream, profile,
                                                                  monkeypatch):
    bad = [dataclasses.replace(f, manoeuvre=5) if k == 400 else
           dataclasses.replace(f, gyro_z=3) if k == 1000 else f for k, f in enumerate(stream)]
    data = _encoded(bad)
    monkeypatch.setattr(kv, "DECODE_BLOCK", 1000)       # frames split between blocks
    rec = kv.recording_from_bytes(data, "day.bin")
    assert isinstance(rec.frames, rp.SampleFrames)
    assert isinstance(rec.decoded, kv.DecodedFrames)
    # the same recording as frame objects, as it was held before
    decoder = fr.FrameDecoder(track_damage=True)
    decoded = decoder.feed(data)
    samples = [f for f in decoded if isinstance(f, fr.SampleFrame)]
    assert rec.frames == samples
    assert list(rec.decoded) == decoded
    assert rec.damage == decoder.damage and rec.decoder["pending"] == decoder.pending
    old = kv.Recording(rec.path, samples, "bin", len(data),
                       [f for f in decoded if isinstance(f, fr.ReplyFrame)], rec.decoder,
                       decoded, list(decoder.damage), data)
    found, notes = kv.problems(rec, profile.kit.sample_hz)
    assert (found, notes) == kv.problems(old, profile.kit.sample_hz)
    whats = " / ".join(p.describe() for p in found)
    assert "sample frame 400" in whats and "manoeuvre = 5" in whats
    assert "gyro_z = 3 in a NO_SAMPLE frame" in whats
    assert "a command frame" in whats and "CRC error" in whats
    assert kv.flag_counts(rec.frames) == kv.flag_counts(samples)
    v = kv.verify_recording(rec, profile)
    assert v.result == rp.replay(samples, profile)
    assert not v.identical
