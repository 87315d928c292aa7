"""gyro-odometry recordings: the heading's sigma (yaw_sd_q16) on the wire, replayed and
verified bit for bit through GyroOdometryFixedFilter (its native build in batches, the
Python model without one), recorded to a CSV column and read back, shown by monitor and
put into a bag's Imu covariance. The frames are made here: a simulated log stepped
through the model, its outputs encoded as the firmware does."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from yawkit.host import logio, ros2
from yawkit.host.cli import export
from yawkit.host.cli.monitor import MonitorView
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp
from yawkit.host.kit import verify as kv
from yawkit.host.kit.recorder import SD_COLUMN, Recorder, RecordError
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec.gyro_odometry_fixed import GyroOdometryFixedFilter

N = 3000
SPAN_AT = 2203          # a step over 3 periods: frames 2201, 2202 had no sample
RESET_AT = 1700         # a reset-yaw the kit applied before this frame's step
BOOT = fr.KIT_BOOT | fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING


@pytest.fixture(scope="module")
def zaru_profile(profile):
    """A method without the sigma (the packaged profile's is gyro-odometry)."""
    return profile.with_method("zaru")


@pytest.fixture(scope="module")
def odo_profile(profile):
    return profile.with_method("gyro-odometry")


def _frames(prof, n: int = N) -> list[fr.SampleFrame]:
    """BOOT, then every sample through the model; NO_SAMPLE frames (I2C error) every 500
    frames holding the outputs, sigma included; a flagged reset-yaw; one span."""
    log = simulate("cleaning", prof, duration_s=n / prof.kit.sample_hz, seed=4)
    d_left, d_right = (np.diff(a, prepend=a[:1]) for a in (log.enc_left, log.enc_right))
    temp = log.temp if log.temp is not None else np.zeros(len(log), np.int64)
    filt = GyroOdometryFixedFilter(prof)
    out = [fr.SampleFrame(0, BOOT, yaw_sd_q16=0)]
    held = (0, 0, 0, 0, 0)

    def frame(i: int, flags: int, g: int, t: int, span: int = 1) -> fr.SampleFrame:
        return fr.SampleFrame(i, flags, g, t, int(d_left[i]), int(d_right[i]), *held[:4],
                              span=span, yaw_sd_q16=held[4])

    for i in range(1, len(log)):
        g, t = int(log.gyro_z[i]), int(temp[i])
        flags = 0
        if i == RESET_AT:
            filt.reset_yaw()
            flags |= fr.KIT_CMD_RESET_YAW
        if i % 500 == 0 or i in (SPAN_AT - 2, SPAN_AT - 1):
            out.append(frame(i, fr.KIT_NO_SAMPLE | fr.KIT_I2C_ERROR, 0, 0))
            continue
        if i == SPAN_AT:
            dl = sum(int(d_left[k]) for k in range(i - 2, i + 1))
            dr = sum(int(d_right[k]) for k in range(i - 2, i + 1))
            for sl, sr in zip(rp.span_shares(dl, 3), rp.span_shares(dr, 3)):
                s = filt.step(g, sl, sr, t)
        else:
            s = filt.step(g, int(d_left[i]), int(d_right[i]), t)
        held = (s.yaw_bam, s.bias_q, s.manoeuvre, s.flags, s.yaw_sd_q16)
        out.append(frame(i, flags, g, t, 3 if i == SPAN_AT else 1))
    return out


@pytest.fixture(scope="module")
def stream(odo_profile) -> list[fr.SampleFrame]:
    return _frames(odo_profile)


def _with(frames, index, **fields):
    out = list(frames)
    out[index] = dataclasses.replace(out[index], **fields)
    return out


def test_the_stream_is_what_a_kit_of_gyro_odometry_sends(stream):
    data = b"".join(fr.encode_sample(f) for f in stream)
    assert len(data) == (N - 1) * 33 + 34                # one span frame: 28-byte payload
    assert fr.decode_frames(data) == stream
    sigmas = {f.yaw_sd_q16 for f in stream}
    assert len(sigmas) > 100 and all(f.has_sd for f in stream)


def test_replay_is_bit_identical_natively_and_in_python(stream, odo_profile, monkeypatch):
    res = rp.replay(stream, odo_profile)
    assert res.identical, res.summary()
    assert res.steps == N - 8 and res.skipped == 1 + 5 + 2      # BOOT, I2C errors, span
    assert res.span_frames == 1 and res.span_periods == 2 and res.commands_flagged == 1
    assert set(res.mismatch_counts) == set(rp.FIELDS_SD)
    columns = rp.SampleFrames.from_frames(stream)
    assert columns.has_sd and list(columns) == stream
    assert rp.replay(columns, odo_profile) == res
    monkeypatch.setenv(rp.PURE_PYTHON_ENV, "1")
    assert rp.replay(stream, odo_profile) == res


def test_the_native_odo_core_replays_in_batches(odo_profile):
    pytest.importorskip("cffi")
    assert isinstance(rp._model(odo_profile, None), rp._NativeOdoModel)
    assert isinstance(rp.fixed_model(odo_profile), GyroOdometryFixedFilter)


def test_a_changed_sigma_is_a_mismatch_of_yaw_sd_q16_at_that_frame(stream, odo_profile,
                                                                  monkeypatch):
    k = 1234
    bad = _with(stream, k, yaw_sd_q16=stream[k].yaw_sd_q16 + 1)
    for pure in ("0", "1"):
        monkeypatch.setenv(rp.PURE_PYTHON_ENV, pure)
        res = rp.replay(bad, odo_profile)
        m = res.first_mismatch
        assert not res.identical and res.mismatched_steps == 1
        assert (m.index, m.seq, m.field) == (k, k, "yaw_sd_q16") and not m.held
        assert (m.expected, m.got) == (stream[k].yaw_sd_q16, stream[k].yaw_sd_q16 + 1)
        assert res.mismatch_counts == {"yaw_bam": 0, "bias_q": 0, "manoeuvre": 0,
                                       "filter_flags": 0, "yaw_sd_q16": 1}
        assert f"(frame {k}, seq {k}): yaw_sd_q16 expected {m.expected} (" in m.describe()


def test_the_held_outputs_of_a_no_sample_frame_include_the_sigma(stream, odo_profile):
    k = 1000
    assert not stream[k].has_sample
    res = rp.replay(_with(stream, k, yaw_sd_q16=stream[k].yaw_sd_q16 ^ 0x100), odo_profile)
    m = res.first_mismatch
    assert res.held_mismatches == 1 and res.mismatched_steps == 0
    assert (m.index, m.field, m.held) == (k, "yaw_sd_q16", True)


def test_a_kept_boot_frame_compares_the_sigma(stream, odo_profile):
    """A reset that kept the filter's state: the BOOT frame repeats the last step, sigma
    included; with the sigma changed it is no repeat, and it mismatches."""
    last = stream[-1]
    kept = dataclasses.replace(last, seq=0, kit_flags=BOOT)
    res = rp.replay(stream + [kept], odo_profile)
    assert res.identical and res.kept == 1, res.summary()
    wrong = dataclasses.replace(kept, yaw_sd_q16=last.yaw_sd_q16 + 1)
    res = rp.replay(stream + [wrong], odo_profile)
    assert not res.identical and res.first_mismatch.index == len(stream)


def test_frames_without_the_sigma_the_method_has_are_an_error_naming_the_frame(
        stream, odo_profile, zaru_profile):
    plain = [dataclasses.replace(f, yaw_sd_q16=None) for f in stream]
    with pytest.raises(rp.ReplayError, match=r"^frame 0 \(seq 0\) has no sigma \(a 29-byte "
                       r"frame\), but gyro-odometry sends"):
        rp.replay(plain, odo_profile)
    with pytest.raises(rp.ReplayError, match=r"^frame 0 \(seq 0\) carries the heading's "
                       r"sigma \(a 33-byte frame\), but zaru has none"):
        rp.replay(stream, zaru_profile)
    mixed = stream[:700] + plain[700:]
    for frames in (mixed, rp.SampleFrames.from_frames(mixed)):
        with pytest.raises(rp.ReplayError, match=r"^frame 700 \(seq 700\) has no sigma"):
            rp.replay(frames, odo_profile)
    with pytest.raises(rp.ReplayError, match=r"^frame 9 \(seq 8\) carries"):
        rp.replay(plain[:8] + [fr.ReplyFrame(fr.CMD_PING, "x")] + stream[8:20], zaru_profile)


def test_a_raw_recording_verifies_and_a_method_mismatch_is_an_input_error(
        stream, odo_profile, zaru_profile, capsys):
    data = b"".join(fr.encode_sample(f) for f in stream)
    v = kv.verify_recording(kv.recording_from_bytes(data, "odo.bin"), odo_profile)
    assert v.identical and not v.problems, v.result.summary()
    with pytest.raises(kv.VerifyInputError, match=r"^odo\.bin: frame 0 \(seq 0\) carries "
                       r"the heading's sigma"):
        kv.verify_recording(kv.recording_from_bytes(data, "odo.bin"), zaru_profile)
    bad = bytearray(data)
    at = 1234 * 33 + 4 + 23                             # frame 1234's sigma, CRC fixed
    bad[at] ^= 1
    bad[at + 4:at + 6] = fr.crc16_ccitt_false(bytes(bad[1234 * 33 + 2:at + 4])).to_bytes(2, "little")
    v = kv.verify_recording(kv.recording_from_bytes(bytes(bad), "odo.bin"), odo_profile)
    assert not v.identical and v.result.first_mismatch.field == "yaw_sd_q16"
    assert v.result.first_mismatch.index == 1234


def _record(path, frames, **options) -> Recorder:
    rec = Recorder(path, 50, **options)
    for f in frames:
        rec.add(f)
    rec.flush()
    rec.close()
    return rec


def test_the_recorder_csv_holds_the_sigma_and_verifies(stream, odo_profile, tmp_path):
    path = tmp_path / "odo.csv"
    _record(path, stream)
    header = path.read_text().splitlines()[0]
    assert header.endswith(",yaw_deg,span,yaw_sd_q16")
    log = logio.read(path)
    assert log.extra[SD_COLUMN].tolist() == [f.yaw_sd_q16 for f in stream]
    frames = rp.frames_from_log(log)
    assert frames.has_sd and list(frames) == stream
    v = kv.verify(path, odo_profile)
    assert v.identical and not v.problems, v.result.summary()
    # a sigma changed in the CSV: a mismatch of yaw_sd_q16 at that row's frame
    lines = path.read_text().splitlines()
    cells = lines[1 + 1500].split(",")
    cells[-1] = str(int(cells[-1]) + 3)
    lines[1 + 1500] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    m = kv.verify(path, odo_profile).result.first_mismatch
    assert (m.index, m.field, m.got - m.expected) == (1500, "yaw_sd_q16", 3)


def test_a_recording_without_the_sigma_has_no_column(stream, profile, tmp_path):
    plain = [dataclasses.replace(f, yaw_sd_q16=None) for f in stream[:50]]
    _record(tmp_path / "plain.csv", plain)
    assert (tmp_path / "plain.csv").read_text().splitlines()[0].endswith(",yaw_deg,span")
    assert not rp.frames_from_log(logio.read(tmp_path / "plain.csv")).has_sd
    _record(tmp_path / "told.csv", stream[:5], yaw_sd=True, host_times=True)
    assert (tmp_path / "told.csv").read_text().splitlines()[0].endswith(
        ",span,yaw_sd_q16,host_s")


def test_a_frame_the_recording_columns_cannot_hold_is_a_record_error(stream, tmp_path):
    rec = Recorder(tmp_path / "mixed.csv", 50)
    rec.add(stream[0])
    with pytest.raises(RecordError, match=r"frame seq 1: no sigma of the heading \(a "
                       r"29-byte frame\) after 1 rows with it"):
        rec.add(dataclasses.replace(stream[1], yaw_sd_q16=None))
    rec.close()
    rec = Recorder(tmp_path / "plain.csv", 50, yaw_sd=False)
    with pytest.raises(RecordError, match=r"frame seq 0: a sigma"):
        rec.add(stream[0])
    rec.close()


class _Link:
    """What MonitorView asks of a link."""
    samples = bytes_received = 0
    last_frame_at = None

    def stats(self):
        return {"frames": 1, "lost_frames": 0, "crc_errors": 0, "bytes_skipped": 0}


def test_monitor_shows_the_sigma_when_frames_carry_it(stream, odo_profile, profile):
    view = MonitorView(odo_profile, _Link())
    view.add(stream[:1500])
    sd = stream[1499].yaw_sd_q16 / 65536
    assert f" sd={sd:.3f} " in view.line()
    assert f"sigma {sd:.3f} deg" in view.block("title")[1]
    plain = MonitorView(profile, _Link())
    plain.add([dataclasses.replace(f, yaw_sd_q16=None) for f in stream[:1500]])
    assert " sd=" not in plain.line() and "sigma" not in plain.block("title")[1]


def test_the_bag_has_the_sigma_squared_in_the_yaw_covariance(stream, odo_profile, tmp_path):
    f = stream[1499]
    sample = ros2.sample_of_frame(f, 29.98, 0, 0)
    assert sample.yaw_sd_deg == f.yaw_sd_q16 / 65536
    cov = ros2.Messages(odo_profile).imu(sample)[4:13]
    assert cov[8] == pytest.approx(math.radians(f.yaw_sd_q16 / 65536) ** 2)
    assert ros2.sample_of_frame(dataclasses.replace(f, yaw_sd_q16=None), 0.0, 0, 0) \
        .yaw_sd_deg is None
    path = tmp_path / "odo.csv"
    _record(path, stream[:100])
    method, yaw, sd = export.yaw_of(logio.read(path), odo_profile, None)
    assert method == export.KIT
    assert sd.tolist() == [g.yaw_sd_q16 / 65536 for g in stream[:100]]


def test_the_link_load_counts_the_sigma():
    from yawkit.codegen.firmware import FirmwareConfigError, check_link_load

    assert check_link_load(20000, 50) == pytest.approx(29 * 10 * 50 / 20000)
    with pytest.raises(FirmwareConfigError, match="33-byte frames"):
        check_link_load(20000, 50, method="gyro-odometry")
