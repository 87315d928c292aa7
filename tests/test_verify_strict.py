"""`yawkit verify` checks everything it can (host/kit/verify.py): a damaged frame anywhere,
also the last one; flag combinations and values no kit frame has; a CSV's derived
columns. And a property test: every byte of a short recording flipped, every flip caught
or provably harmless.

The short recording is the real firmware in the virtual kit, built for a profile with a
16-sample calibration so that most of its frames step the filter past the calibration:
the start-up, a ping and its reply, a 1-tick power glitch of the MPU-6050 (I2C_ERROR,
SENSOR_REINIT frames), a reset-yaw command (CMD_RESET_YAW), and a last frame cut off by
the end of the recording."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from yawkit.codegen import build
from yawkit.codegen import virtual_kit as vk
from yawkit.host import logio
from yawkit.host.cli import verify as cli_verify
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp
from yawkit.host.kit import verify as kv
from yawkit.host.kit.recorder import Recorder
from yawkit.host.sim import simulate
from yawkit.host.spec.fixed import FixedFilter

N_SAMPLES = 80
GLITCH = 40
CUT = 11                         # bytes of the last frame left at the end of the recording
INPUTS = ("gyro_z", "temp", "d_left", "d_right")


@pytest.fixture(scope="module")
def short_profile(profile):
    # zaru's 29-byte frames: the byte counts below are theirs (the packaged method's
    # 33-byte frames verify through the same code: tests/test_odo_replay.py)
    return profile.replace(filter={"calib_samples": 16, "method": "zaru"})


@pytest.fixture(scope="module")
def short_run(short_profile, build_dir, harness):
    """(uart bytes with the last frame cut, the sample frames, the decoded stream)."""
    fw = build.build_firmware(short_profile, build_dir / "firmware_calib16")
    log = simulate.simulate("cleaning", short_profile, duration_s=N_SAMPLES / 50, seed=5)
    rx = [(0.3, fr.encode_command(fr.CMD_PING)), (1.3, fr.encode_command(fr.CMD_RESET_YAW))]
    r = vk.run(fw.elf, log, profile=short_profile, harness=harness, rx=rx,
               faults=[vk.Absent(GLITCH, GLITCH + 1, by_sample=True)])
    assert r.stop_reason == "log_done" and not r.crashed
    data = r.uart[:-(fr.SAMPLE_FRAME_SIZE - CUT)]
    decoded = fr.decode_frames(data)
    samples = [f for f in decoded if isinstance(f, fr.SampleFrame)]
    flags = {name for f in samples for name in f.flag_names()}
    assert {"BOOT", "I2C_ERROR", "SENSOR_REINIT", "CMD_RESET_YAW"} <= flags
    assert any(isinstance(f, fr.ReplyFrame) for f in decoded)
    assert sum(f.has_sample and not f.filter_flags & 1 for f in samples) > 30
    return data, samples, decoded


def verdict(data: bytes, prof) -> kv.Verification:
    return kv.verify_recording(kv.recording_from_bytes(data, "short.bin"), prof)


def encode(stream) -> bytes:
    out = b""
    for f in stream:
        if isinstance(f, fr.SampleFrame):
            out += fr.encode_sample(f)
        elif isinstance(f, fr.ReplyFrame):
            out += fr.encode_reply(f.command, f.text)
        else:
            out += fr.encode_frame(f.type, f.data)
    return out


def frame_offsets(decoded) -> list[int]:
    offsets, at = [], 0
    for f in decoded:
        offsets.append(at)
        at += len(encode([f]))
    return offsets


def test_the_short_recording_verifies(short_run, short_profile):
    data, samples, _ = short_run
    v = verdict(data, short_profile)
    assert v.identical, (v.problems, v.result.summary())
    assert v.notes == [f"the last {CUT} bytes are the start of a frame cut off by the end "
                       "of the recording (not verified)"]


# --------------------------------------------------------------------------- the link

def test_a_trailing_crc_error_fails(short_run, short_profile, tmp_path, capsys):
    """The last complete frame damaged: no later seq shows the loss, the CRC error does.
    (Before this issue: exit 0.)"""
    data, samples, decoded = short_run
    start = frame_offsets(decoded)[-1]
    bad = bytearray(data)
    bad[start + 10] ^= 0x04
    path = tmp_path / "trailing.bin"
    path.write_bytes(bytes(bad))
    code = cli_verify.main(["verify", str(path), "--profile", str(_toml(short_profile,
                                                                        tmp_path))])
    out = capsys.readouterr().out
    assert code == 1
    last = samples[-2]
    assert out.startswith(f"{path}: NOT verified: bytes {start}..{start + 28}: 29 bytes that "
                          f"are no valid frame (1 CRC error) after sample frame "
                          f"{len(samples) - 2} (seq {last.seq}), the last good frame: a frame "
                          "damaged at the end of the recording")
    assert "  replay: bit-identical over" in out


def _toml(prof, tmp_path):
    path = tmp_path / "calib16.toml"
    path.write_text(prof.to_toml())
    return path


def test_frames_after_the_last_good_one(short_run, short_profile):
    """Several damaged frames at the end: one run of damage after the last good frame."""
    data, samples, decoded = short_run
    offsets = frame_offsets(decoded)
    bad = bytearray(data)
    for start in offsets[-3:]:
        bad[start + 5] ^= 0xFF
    v = verdict(bytes(bad), short_profile)
    assert not v.identical and v.result.identical        # only the link check sees it
    (p,) = v.problems
    assert p.where == f"bytes {offsets[-3]}..{len(data) - CUT - 1}"
    assert "(3 CRC errors)" in p.what and "the last good frame" in p.what


def test_a_damaged_frame_between_good_ones_is_named(short_run, short_profile):
    data, samples, decoded = short_run
    offsets = frame_offsets(decoded)
    k = 30                                                # a sample frame after the reply
    before = samples.index(decoded[k]) - 1
    bad = bytearray(data)
    bad[offsets[k]] = 0x00                                # its sync byte
    v = verdict(bytes(bad), short_profile)
    assert not v.identical
    assert v.problems[0].describe() == (
        f"bytes {offsets[k]}..{offsets[k + 1] - 1}: 29 bytes that are no valid frame after "
        f"sample frame {before} (seq {samples[before].seq}): a frame damaged on the link")


def test_a_kit_reset_mid_frame_is_no_fault(short_run, short_profile):
    """The kit resets while a frame is on the wire: the start of a frame, then a BOOT
    frame. That is the end of a run, not damage; a complete damaged frame there is."""
    data, samples, decoded = short_run
    offsets = frame_offsets(decoded)
    k = 30
    cut = data[:offsets[k] + 12] + data                   # frame k cut after 12 bytes, reset
    v = verdict(cut, short_profile)
    assert v.identical, [p.describe() for p in v.problems]
    assert v.result.resets == 2
    assert any("cut off by a BOOT frame" in n for n in v.notes)
    damaged = bytearray(data[:offsets[k + 1]])
    damaged[offsets[k] + 7] ^= 1                          # all of frame k, one bit wrong
    v = verdict(bytes(damaged) + data, short_profile)
    assert not v.identical and "a frame damaged on the link" in v.problems[0].what


def test_a_command_frame_is_not_from_the_kit(short_run, short_profile):
    data, samples, decoded = short_run
    offsets = frame_offsets(decoded)
    v = verdict(data[:offsets[20]] + fr.encode_command(fr.CMD_PING) + data[offsets[20]:],
                short_profile)
    assert not v.identical and "a command frame (type 0x12" in v.problems[0].what


# --------------------------------------------------------------------------- frames

def _first(samples, predicate) -> int:
    return next(i for i, f in enumerate(samples) if predicate(f))


def _stepped(f):
    return f.has_sample and not f.kit_flags & fr.KIT_BOOT


def _no_sample(f):
    return not f.has_sample and not f.kit_flags & fr.KIT_BOOT


BAD_FRAMES = {
    # name: (which frame, the change, what the message says)
    "I2C_ERROR without NO_SAMPLE": (_stepped, lambda f: {"kit_flags": f.kit_flags | 0x02},
                                    "I2C_ERROR without NO_SAMPLE"),
    "SENSOR_MISSING without NO_SAMPLE": (_stepped, lambda f: {"kit_flags": 0x01},
                                         "SENSOR_MISSING without NO_SAMPLE"),
    "SENSOR_REINIT without NO_SAMPLE": (_stepped, lambda f: {"kit_flags": 0x80},
                                        "SENSOR_REINIT without NO_SAMPLE"),
    "NO_SAMPLE without a reason": (_no_sample, lambda f: {"kit_flags": fr.KIT_NO_SAMPLE},
                                   "NO_SAMPLE without SENSOR_MISSING, I2C_ERROR or SENSOR_REINIT"),
    "gyro in a NO_SAMPLE frame": (_no_sample, lambda f: {"gyro_z": 17},
                                  "gyro_z = 17 in a NO_SAMPLE frame"),
    "temp in a NO_SAMPLE frame": (_no_sample, lambda f: {"temp": -3000},
                                  "temp = -3000 in a NO_SAMPLE frame"),
    "BOOT without SENSOR_MISSING": (lambda f: f.kit_flags & fr.KIT_BOOT,
                                    lambda f: {"kit_flags": fr.KIT_BOOT | fr.KIT_NO_SAMPLE},
                                    "a BOOT frame without SENSOR_MISSING"),
    "BOOT with a command": (lambda f: f.kit_flags & fr.KIT_BOOT,
                            lambda f: {"kit_flags": f.kit_flags | fr.KIT_CMD_RESET_YAW},
                            "a BOOT frame with CMD_RESET_YAW"),
    "manoeuvre out of range": (lambda f: f.kit_flags & fr.KIT_BOOT, lambda f: {"manoeuvre": 3},
                               "manoeuvre = 3: not a YF_MANOEUVRE_*"),
}


@pytest.mark.parametrize("name", list(BAD_FRAMES))
def test_a_frame_no_kit_sends_fails(name, short_run, short_profile):
    """Each frame re-encoded with a valid CRC: only the frame checks can see it. (Before
    this issue they passed: the replay reads NO_SAMPLE and BOOT only.)"""
    data, samples, decoded = short_run
    which, change, message = BAD_FRAMES[name]
    k = _first(samples, which)
    bad = [dataclasses.replace(f, **change(f)) if f is samples[k] else f for f in decoded]
    v = verdict(encode(bad), short_profile)
    assert not v.identical
    # the replay alone, all verify checked before this issue, passes them (a manoeuvre out
    # of range in a frame it compares is also a mismatch)
    assert v.result.identical == (name != "manoeuvre out of range")
    where = f"sample frame {k} (seq {samples[k].seq}): "
    assert v.problems[0].describe().startswith(where)
    assert any(p.describe().startswith(where) and message in p.what for p in v.problems)


def test_a_boot_frame_with_a_seq_fails(short_run, short_profile):
    data, samples, decoded = short_run
    bad = [dataclasses.replace(f, seq=5) if f is samples[0] else f for f in decoded]
    v = verdict(encode(bad), short_profile)
    assert v.problems[0].describe() == ("sample frame 0 (seq 5): a BOOT frame with seq 5 (the "
                                        "first frame after a reset has seq 0)")


# --------------------------------------------------------------------------- CSV

@pytest.fixture(scope="module")
def short_csv(short_run, short_profile, tmp_path_factory):
    _, samples, _ = short_run
    path = tmp_path_factory.mktemp("strict") / "short.csv"
    rec = Recorder(path, short_profile.kit.sample_hz)
    for f in samples:
        rec.add(f)
    rec.flush()
    rec.close()
    return path


def test_the_short_csv_verifies(short_csv, short_profile):
    v = kv.verify(short_csv, short_profile)
    assert v.identical and not v.notes, v.problems


@pytest.mark.parametrize("column, value, message", [
    ("t", "0.410000", "t = 0.410000 disagrees with seq 20: the recorder writes t = 0.400000"),
    ("yaw_deg", "1.000000", "yaw_deg = 1.0 disagrees with yaw_bam"),
])
def test_a_csv_derived_column_that_disagrees_fails(column, value, message, short_csv,
                                                    short_profile, tmp_path):
    """t and yaw_deg are derived from seq and yaw_bam: a CSV has no CRC, so they are
    checked. (Before this issue verify never read them.)"""
    rows = short_csv.read_text().splitlines()
    col = rows[0].split(",").index(column)
    cells = rows[21].split(",")                          # frame 20
    cells[col] = value
    rows[21] = ",".join(cells)
    path = tmp_path / "tampered.csv"
    path.write_text("\n".join(rows) + "\n")
    v = kv.verify(path, short_profile)
    assert not v.identical and v.result.identical
    assert v.problems[0].describe().startswith(f"{path}:22: {message}")


# --------------------------------------------------------------------------- every byte flipped

def _outcome(load, prof) -> tuple[int, kv.Verification | None]:
    """verify's exit status for a recording, and its Verification (None: bad input)."""
    try:
        v = kv.verify_recording(load(), prof)
    except kv.VerifyInputError:
        return 2, None
    return (0 if v.identical else 1), v


def test_every_byte_of_the_raw_recording_flipped(short_run, short_profile):
    """Each byte XORed with one of several masks (every bit of every byte position over the
    masks 0x01..0x80 in turn, and 0xFF): caught (exit 1 or 2), or provably harmless: the
    flip lies in the frame cut off at the end, which nothing verifies, and the frames
    decoded are the same (a flip in that frame's sync or header makes it garbage at the
    end: caught). The CRC (any change of up to 16 bits in a frame) makes every other flip
    a damaged frame."""
    data, samples, decoded = short_run
    masks = [1 << b for b in range(8)] + [0xFF]
    harmless = caught = 0
    tail = len(data) - CUT
    for i in range(len(data)):
        bad = bytearray(data)
        bad[i] ^= masks[i % len(masks)]
        code, _ = _outcome(lambda b=bytes(bad): kv.recording_from_bytes(b), short_profile)
        if code:
            caught += 1
            continue
        assert i >= tail, f"byte {i} flipped with 0x{masks[i % len(masks)]:02x} verified"
        assert fr.decode_frames(bytes(bad)) == decoded
        harmless += 1
    assert caught >= tail and harmless <= CUT
    print(f"\n{len(data)} bytes flipped: {caught} caught, {harmless} harmless (in the cut-off "
          "last frame)")


def _consistent(frames, prof) -> bool:
    """The fixed-point model fed the frames' inputs from their BOOT gives their outputs."""
    filt = FixedFilter(prof)
    held = (0, 0, 0, 0)
    for f in frames:
        if f.kit_flags & fr.KIT_BOOT:
            filt.reset()
            held = (0, 0, 0, 0)
        if f.kit_flags & fr.KIT_CMD_RESET_YAW and not f.kit_flags & fr.KIT_BOOT:
            filt.reset_yaw()
        if f.kit_flags & fr.KIT_CMD_RECAL and not f.kit_flags & fr.KIT_BOOT:
            filt.recalibrate()
        if f.has_sample:
            s = filt.step(f.gyro_z, f.d_left, f.d_right, f.temp)
            held = (s.yaw_bam, s.bias_q, s.manoeuvre, s.flags)
        if held != (f.yaw_bam, f.bias_q, f.manoeuvre, f.filter_flags):
            return False
    return True


def test_every_byte_of_the_csv_flipped(short_csv, short_run, short_profile, tmp_path):
    """The recorder CSV of the same frames, each byte XORed with 0x01 (a digit becomes
    another, a sign a comma, a separator a dash, a newline a vertical tab...): caught, or
    provably harmless. Harmless means the frames read back are the same (e.g. a flip in
    the header of a column nothing reads), or they differ only in inputs of stepped
    frames, in the encoder increments of NO_SAMPLE frames (which the filter never takes)
    or in kit flags the replay does not act on (which reason a NO_SAMPLE frame gives), and
    the fixed-point model fed those inputs and commands gives the recorded outputs bit for
    bit: the recording is consistent, with other inputs, which no check can see in a file
    without a CRC (documented in host/kit/verify.py and docs/formats.md)."""
    _, samples, _ = short_run
    data = short_csv.read_bytes()
    path = tmp_path / "flip.csv"
    counts = {"caught": 0, "same frames": 0, "inputs only": 0}
    fields_changed: set[str] = set()
    for i in range(len(data)):
        bad = bytearray(data)
        bad[i] ^= 0x01
        path.write_bytes(bytes(bad))
        code, v = _outcome(lambda: kv.load_recording(path), short_profile)
        if code:
            counts["caught"] += 1
            continue
        assert v is not None
        got = v.recording.frames
        if got == samples:
            counts["same frames"] += 1
            continue
        assert len(got) == len(samples), f"byte {i}: frames lost and verified"
        for k, (a, b) in enumerate(zip(got, samples)):
            changed = {name for name in dataclasses.asdict(a)
                       if getattr(a, name) != getattr(b, name)}
            # a stepped frame's inputs; a NO_SAMPLE frame's encoder increments, which the
            # filter never takes (it does not step there); kit flags the replay does not
            # act on (NO_SAMPLE and BOOT, which decide what is compared, unchanged)
            allowed = set(INPUTS) if b.has_sample else {"d_left", "d_right"}
            assert changed <= allowed | {"kit_flags"}, \
                f"byte {i}: frame {k} changed {changed} and verified"
            kept = fr.KIT_NO_SAMPLE | fr.KIT_BOOT
            assert a.kit_flags & kept == b.kit_flags & kept, f"byte {i}: frame {k}"
            kind = "stepped" if b.has_sample else "NO_SAMPLE"
            fields_changed |= {f"{name} ({kind})" for name in changed - {"kit_flags"}}
            fields_changed |= {f"kit flag {fr.KIT_FLAG_NAMES[bit]} ({kind})"
                               for bit in fr.KIT_FLAG_NAMES if (a.kit_flags ^ b.kit_flags) & bit}
        assert _consistent(got, short_profile), f"byte {i}: inconsistent and verified"
        counts["inputs only"] += 1
    assert counts["caught"] > 0.8 * len(data)
    print(f"\n{len(data)} CSV bytes flipped: {counts}; inputs changed unseen: "
          f"{sorted(fields_changed)}")


def test_the_replay_frames_of_the_csv_are_the_recording(short_csv, short_run):
    """The CSV holds the frames exactly (so the flips above start from the same frames)."""
    log = logio.read(short_csv)
    assert rp.frames_from_log(log) == short_run[1]
    assert np.all(np.diff(log.extra["seq"]) == 1)


def test_a_recording_of_the_old_frame_format_says_so(tmp_path, capsys):
    """Sample frames with the 16-bit seq (21-byte payload) are garbage to the decoder; the
    error says what they are and what to do."""
    import struct
    payload = struct.pack("<HBhhhhIiBB", 0, fr.KIT_BOOT | fr.KIT_NO_SAMPLE, 0, 0, 0, 0, 0, 0,
                          0, 0)
    path = tmp_path / "old.bin"
    path.write_bytes(fr.encode_frame(fr.TYPE_SAMPLE, payload) * 3)
    assert cli_verify.main(["verify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "3 frames of the sample format before the 32-bit seq" in err
    assert "flash the current firmware" in err
