"""Frame codec (host/kit/frames.py) and its agreement with the firmware's C (frame.c, crc16.c).

The C side is compiled natively with the host's cc and driven through stdin/stdout, so
the bytes the kit sends and the bytes the host decodes are checked against each other
without an AVR."""
import random
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from yawkit.host.kit import frames as fr

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware" / "avr"

SAMPLE = fr.SampleFrame(seq=0xFEDCBA98, kit_flags=fr.KIT_BOOT | fr.KIT_NO_SAMPLE, gyro_z=-32768,
                        temp=-521, d_left=127, d_right=-128, yaw_bam=0xDEADBEEF,
                        bias_q=-2**31, manoeuvre=2, filter_flags=0x05)


def test_crc_known_vectors():
    assert fr.crc16_ccitt_false(b"123456789") == 0x29B1
    assert fr.crc16_ccitt_false(b"") == 0xFFFF
    assert fr.crc16_ccitt_false(b"\x00") == 0xE1F0


def test_sample_frame_layout_is_the_contract():
    data = fr.encode_sample(SAMPLE)
    assert len(data) == fr.SAMPLE_FRAME_SIZE == fr.SAMPLE_FRAME_BYTES == 29
    assert data[:2] == b"\xA5\x5A" and data[2] == 23 and data[3] == fr.TYPE_SAMPLE
    p = data[4:-2]
    assert struct.unpack_from("<I", p, 0)[0] == 0xFEDCBA98      # seq: the 32-bit tick
    assert p[4] == fr.KIT_BOOT | fr.KIT_NO_SAMPLE
    assert struct.unpack_from("<hhhh", p, 5) == (-32768, -521, 127, -128)
    assert struct.unpack_from("<Ii", p, 13) == (0xDEADBEEF, -2**31)
    assert (p[21], p[22]) == (2, 5)
    assert data[-2:] == struct.pack("<H", fr.crc16_ccitt_false(data[2:-2]))


def test_sample_frame_with_the_sigma_is_the_contract():
    """A method with the heading's sigma: the 23-byte payload, then yaw_sd_q16 u32 LE
    (27 bytes); a span frame those 27 and the span (28)."""
    s = SAMPLE.__class__(**{**SAMPLE.__dict__, "yaw_sd_q16": 0x89ABCDEF})
    plain = fr.encode_sample(SAMPLE)
    data = fr.encode_sample(s)
    assert len(data) == fr.SAMPLE_SD_FRAME_SIZE == 33
    assert data[2] == 27 and data[3] == fr.TYPE_SAMPLE
    assert data[4:4 + 23] == plain[4:4 + 23]                     # the sample payload first
    assert struct.unpack_from("<I", data, 4 + 23)[0] == 0x89ABCDEF
    assert data[-2:] == struct.pack("<H", fr.crc16_ccitt_false(data[2:-2]))
    span = fr.encode_sample(s, span=7)
    assert len(span) == fr.SPAN_SD_FRAME_SIZE == fr.SAMPLE_MAX_FRAME_SIZE == 34
    assert span[2:4] == bytes((28, fr.TYPE_SPAN)) and span[4:4 + 27] == data[4:4 + 27]
    assert span[4 + 27] == 7
    assert fr.decode_frames(plain + data + span) == [
        SAMPLE, s, fr.SampleFrame(**{**s.__dict__, "span": 7})]
    assert s.has_sd and not SAMPLE.has_sd and SAMPLE.yaw_sd_deg is None
    assert fr.SampleFrame(yaw_sd_q16=3 << 15).yaw_sd_deg == 1.5
    assert fr.SampleFrame.from_payload(data[4:-2]) == s
    with pytest.raises(ValueError, match="25 bytes"):
        fr.SampleFrame.from_payload(bytes(25))


def test_the_sample_frame_bytes_of_a_method():
    assert fr.sample_frame_bytes("gyro-odometry") == 33
    for method in ("raw", "hdr", "ehdr", "augmented", "zaru", None):
        assert fr.sample_frame_bytes(method) == fr.SAMPLE_FRAME_BYTES == 29
    assert fr.method_has_sd("gyro-odometry") and not fr.method_has_sd("zaru")


def test_a_kept_boot_frame_may_hold_only_a_sigma():
    boot = fr.KIT_BOOT | fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING
    assert not fr.SampleFrame(kit_flags=boot, yaw_sd_q16=0).kept
    assert fr.SampleFrame(kit_flags=boot, yaw_sd_q16=5).kept


def test_round_trip_sample_reply_command():
    stream = (fr.encode_sample(SAMPLE) + fr.encode_reply(fr.CMD_PING, "yawkit-fw 0.1.0")
              + fr.encode_command(fr.CMD_RESET_YAW))
    out = fr.decode_frames(stream)
    assert out == [SAMPLE, fr.ReplyFrame(fr.CMD_PING, "yawkit-fw 0.1.0"),
                   fr.RawFrame(fr.CMD_RESET_YAW, b"")]
    assert fr.encode_sample(seq=3, gyro_z=-5) == fr.encode_sample(fr.SampleFrame(3, 0, -5))


def test_encode_command_rejects_unknown():
    with pytest.raises(ValueError, match="0x10"):
        fr.encode_command(0x42)


def test_yaw_deg_and_flags():
    assert fr.SampleFrame(yaw_bam=1 << 30).yaw_deg == pytest.approx(90.0)
    assert fr.SampleFrame(yaw_bam=3 << 30).yaw_deg == pytest.approx(-90.0)
    assert fr.SampleFrame(yaw_bam=1 << 31).yaw_deg == 180.0
    s = fr.SampleFrame(kit_flags=fr.KIT_SENSOR_MISSING | fr.KIT_NO_SAMPLE)
    assert s.flag_names() == ["SENSOR_MISSING", "NO_SAMPLE"] and not s.has_sample


def _samples(n, start=0):
    return [fr.SampleFrame(seq=(start + i) & fr.SEQ_MASK, gyro_z=i, d_left=i % 7)
            for i in range(n)]


def test_decoder_any_split_gives_the_same_frames():
    frames = _samples(20)
    stream = b"".join(fr.encode_sample(s) for s in frames)
    rng = random.Random(1)
    dec = fr.FrameDecoder()
    got, i = [], 0
    while i < len(stream):
        n = rng.randint(1, 9)
        got += dec.feed(stream[i:i + n])
        i += n
    assert got == frames
    assert dec.stats() == {"frames": 20, "crc_errors": 0, "bad_headers": 0,
                           "bytes_skipped": 0, "lost_frames": 0, "resets": 0}
    byte_wise = fr.FrameDecoder()
    assert [f for b in stream for f in byte_wise.feed(bytes([b]))] == frames


def test_decoder_resyncs_after_garbage_and_corruption():
    a, b, c = _samples(3)
    bad = bytearray(fr.encode_sample(b))
    bad[10] ^= 0x40                                   # one bit flipped in the payload
    garbage = b"\x00\xA5\xA5\x5A\xFF\x13" + b"\xA5"     # a false sync, impossible header
    stream = garbage + fr.encode_sample(a) + bytes(bad) + b"xyz" + fr.encode_sample(c)
    dec = fr.FrameDecoder()
    assert dec.feed(stream) == [a, c]
    assert dec.crc_errors >= 1 and dec.bad_headers >= 1
    assert dec.lost_frames == 1                       # b is missing from the sequence
    assert dec.bytes_skipped == len(stream) - 2 * fr.SAMPLE_FRAME_SIZE
    assert dec.pending == 0


def test_decoder_holds_a_partial_frame_and_a_trailing_sync_byte():
    data = fr.encode_sample(SAMPLE)
    dec = fr.FrameDecoder()
    assert dec.feed(b"junk\xA5") == [] and dec.pending == 1 and dec.bytes_skipped == 4
    assert dec.feed(data[1:10]) == [] and dec.pending == 10
    assert dec.feed(data[10:]) == [SAMPLE]


def test_lost_frames_sequence_wrap_and_boot():
    top = fr.SEQ_MODULUS
    seqs = [top - 3, top - 2, top - 1, 0, 1, 4, 5]
    frames = [fr.SampleFrame(seq=s) for s in seqs]
    frames.append(fr.SampleFrame(seq=0, kit_flags=fr.KIT_BOOT))   # kit reset: no loss
    frames.append(fr.SampleFrame(seq=1))
    dec = fr.FrameDecoder()
    dec.feed(b"".join(fr.encode_sample(f) for f in frames))
    assert dec.lost_frames == 2 and dec.resets == 1


def test_a_header_no_frame_has_is_garbage():
    dec = fr.FrameDecoder()
    for frame in (fr.encode_frame(fr.TYPE_SAMPLE, b"\x00" * 5),   # sample of the wrong size
                  fr.encode_frame(0x33, b"abc"),                  # unknown type
                  fr.encode_frame(fr.TYPE_REPLY, b"x" * 200),     # longer than any reply
                  fr.encode_frame(fr.CMD_PING, b"xy")):           # command, 2 payload bytes
        assert dec.feed(frame) == []
    assert dec.bad_headers == 4 and dec.frames == 0 and dec.pending == 0


def test_only_the_four_sample_lengths_are_frames():
    """(type, length): (0x01, 23), (0x03, 24), with the sigma (0x01, 27), (0x03, 28); a
    span's length under type 0x01, a sample's under 0x03, or any other is garbage."""
    accepted = {(t, n) for t in (fr.TYPE_SAMPLE, fr.TYPE_SPAN) for n in range(256)
                if fr._header_ok(t, n)}
    assert accepted == {(1, 23), (3, 24), (1, 27), (3, 28)}
    for t, n in [(1, 24), (1, 28), (3, 23), (3, 27), (1, 25), (1, 26), (3, 25), (3, 29)]:
        payload = bytes(n - 1) + b"\x02"        # a span byte of 2 where one would be
        dec = fr.FrameDecoder()
        assert dec.feed(fr.encode_frame(t, payload)) == [] and dec.bad_headers == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 400), max_size=6))
def test_decoder_never_raises_and_finds_embedded_frames(garbage, cuts):
    frame = fr.encode_sample(SAMPLE)
    dec = fr.FrameDecoder()
    # Whatever false candidate the garbage starts, the bytes after the frame complete it.
    stream = garbage + frame + bytes(fr.OVERHEAD + fr.MAX_REPLY_PAYLOAD)
    pos = 0
    out = []
    for cut in sorted(cuts) + [len(stream)]:
        out += dec.feed(stream[pos:max(pos, cut)])
        pos = max(pos, cut)
    # The frame after the garbage is always found (a false sync costs one byte, not more).
    assert SAMPLE in out


# ------------------------------------------------------------------ properties (hypothesis)

sample_frames = st.builds(
    fr.SampleFrame, seq=st.integers(0, 0xFFFF), kit_flags=st.integers(0, 0xFF),
    gyro_z=st.integers(-32768, 32767), temp=st.integers(-32768, 32767),
    d_left=st.integers(-32768, 32767), d_right=st.integers(-32768, 32767),
    yaw_bam=st.integers(0, 2**32 - 1), bias_q=st.integers(-2**31, 2**31 - 1),
    manoeuvre=st.integers(0, 0xFF), filter_flags=st.integers(0, 0xFF),
    span=st.one_of(st.just(1), st.integers(2, 0xFF)),
    yaw_sd_q16=st.one_of(st.none(), st.integers(0, 2**32 - 1)))
reply_frames = st.builds(
    fr.ReplyFrame, command=st.integers(0, 0xFF),
    text=st.text(st.characters(min_codepoint=0, max_codepoint=127),
                 max_size=fr.MAX_REPLY_PAYLOAD - 1))
command_frames = st.sampled_from(fr.COMMANDS).map(lambda c: fr.RawFrame(c, b""))
any_frame = st.one_of(sample_frames, reply_frames, command_frames)
# Garbage that holds no sync pattern: then no false candidate can start in it, and the
# properties below are exact instead of "except with probability 2^-16".
no_sync_garbage = st.binary(max_size=120).filter(lambda b: fr.SYNC not in b)


def _encode(frame) -> bytes:
    return fr.encode_frame(frame.type, frame.payload())


def _crc_valid_candidate_before(stream: bytes, end: int) -> bool:
    """Whether any sync at a position < end starts a CRC-valid frame candidate (header
    rules ignored): bytes that a CRC cannot tell from a real frame."""
    p = stream.find(fr.SYNC)
    while 0 <= p < end:
        if p + fr.HEADER_SIZE <= len(stream):
            n = stream[p + 2]
            total = fr.OVERHEAD + n
            if p + total <= len(stream):
                body = stream[p + 2:p + fr.HEADER_SIZE + n]
                crc = stream[p + total - 2] | (stream[p + total - 1] << 8)
                if crc == fr.crc16_ccitt_false(body):
                    return True
        p = stream.find(fr.SYNC, p + 1)
    return False


def _feed_all(dec: fr.FrameDecoder, stream: bytes, cuts=()) -> list:
    out, pos = [], 0
    for cut in sorted(cuts) + [len(stream)]:
        cut = max(pos, min(cut, len(stream)))
        out += dec.feed(stream[pos:cut])
        pos = cut
    return out


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=10))
def test_property_random_bytes_never_raise_and_every_byte_is_accounted(data, cuts):
    dec = fr.FrameDecoder()
    out = _feed_all(dec, data, cuts)
    framed = sum(len(_encode(f)) for f in out)
    assert dec.bytes_skipped + dec.pending + framed == len(data)
    assert dec.frames == len(out) and dec.pending <= len(data)


@settings(max_examples=60, deadline=None)
@given(st.lists(any_frame, min_size=1, max_size=4))
def test_property_a_split_at_any_byte_boundary_decodes_the_same(frames):
    stream = b"".join(_encode(f) for f in frames)
    assert fr.decode_frames(stream) == frames
    for cut in range(len(stream) + 1):
        dec = fr.FrameDecoder()
        assert dec.feed(stream[:cut]) + dec.feed(stream[cut:]) == frames, cut
        assert dec.bytes_skipped == 0 and dec.crc_errors == 0 and dec.pending == 0


@settings(max_examples=100, deadline=None)
@given(any_frame, any_frame, st.data())
def test_property_a_truncated_frame_is_not_accepted(frame, after, data):
    enc = _encode(frame)
    n = data.draw(st.integers(0, len(enc) - 1), label="bytes kept")
    dec = fr.FrameDecoder()
    assert dec.feed(enc[:n]) == []                 # at the end of the stream: held, not taken
    assert dec.pending + dec.bytes_skipped == n
    # followed by a complete frame: that one is found, the truncated one never appears
    # (unless the bytes after the cut complete a CRC-valid candidate by chance: excluded)
    nxt = _encode(after)
    stream = enc[:n] + nxt + bytes(fr.OVERHEAD + fr.MAX_PAYLOAD)
    assume(not _crc_valid_candidate_before(stream, n))
    assert fr.FrameDecoder().feed(stream) == [after]


@settings(max_examples=150, deadline=None)
@given(any_frame, any_frame, st.data())
def test_property_a_bit_flip_is_rejected_and_the_next_frame_found(frame, after, data):
    enc = bytearray(_encode(frame))
    bit = data.draw(st.integers(0, 8 * len(enc) - 1), label="bit")
    enc[bit // 8] ^= 1 << (bit % 8)
    enc = bytes(enc)
    if bit // 8 >= fr.HEADER_SIZE - 1:
        # a flip in type, payload or CRC: CRC-16/CCITT-FALSE detects every single-bit
        # error, so the candidate at the frame's sync always fails (no assumption)
        n = enc[2]
        body, crc = enc[2:fr.HEADER_SIZE + n], enc[-2] | (enc[-1] << 8)
        assert crc != fr.crc16_ccitt_false(body)
    nxt = _encode(after)
    stream = enc + nxt + bytes(fr.OVERHEAD + fr.MAX_PAYLOAD)
    # a flip in sync or len moves the candidate; bytes that happen to form a CRC-valid
    # frame cannot be told from one (2^-16): excluded
    assume(not _crc_valid_candidate_before(stream, len(enc)))
    dec = fr.FrameDecoder()
    out = dec.feed(stream)
    assert out == [after]
    assert dec.crc_errors + dec.bad_headers >= (1 if fr.SYNC in enc[:2] else 0)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(no_sync_garbage, any_frame), max_size=6), no_sync_garbage,
       st.lists(st.integers(0, 2000), max_size=8))
def test_property_no_valid_frame_is_lost_in_garbage(pieces, tail, cuts):
    stream = b"".join(g + _encode(f) for g, f in pieces) + tail
    garbage = sum(len(g) for g, _ in pieces) + len(tail)
    dec = fr.FrameDecoder()
    out = _feed_all(dec, stream, cuts)
    assert out == [f for _, f in pieces]
    assert dec.crc_errors == 0 and dec.bad_headers == 0
    assert dec.bytes_skipped + dec.pending == garbage
    assert dec.pending <= 1                         # at most a trailing 0xA5 held


# ------------------------------------------------------------------ the firmware's C

C_DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include "frame.h"
#include "crc16.h"

int main(void)
{
    char cmd[16];
    while (scanf("%15s", cmd) == 1) {
        uint8_t buf[80];
        if (strcmp(cmd, "sample") == 0) {
            frame_sample_t s;
            unsigned seq, kf, man, ff; int g, t, dl, dr; unsigned long yaw; long bias;
            if (scanf("%u %u %d %d %d %d %lu %ld %u %u", &seq, &kf, &g, &t, &dl, &dr, &yaw,
                      &bias, &man, &ff) != 10) return 2;
            s.seq = (uint32_t)seq; s.kit_flags = (uint8_t)kf; s.gyro_z = (int16_t)g;
            s.temp = (int16_t)t; s.d_left = (int16_t)dl; s.d_right = (int16_t)dr;
            s.yaw_bam = (uint32_t)yaw; s.bias_q = (int32_t)bias;
            s.manoeuvre = (uint8_t)man; s.filter_flags = (uint8_t)ff;
            s.yaw_sd_q16 = 0xFFFFFFFFu; s.has_sd = 0u;  /* no sigma: not sent */
            uint8_t n = frame_encode_sample(buf, &s);
            for (uint8_t i = 0; i < n; i++) printf("%02x", buf[i]);
            printf("\n");
        } else if (strcmp(cmd, "span") == 0) {   /* span, has_sd, sigma, then a sample */
            frame_sample_t s;
            unsigned seq, kf, man, ff, span, has; int g, t, dl, dr;
            unsigned long yaw, sd; long bias;
            if (scanf("%u %u %lu %u %u %d %d %d %d %lu %ld %u %u", &span, &has, &sd, &seq, &kf,
                      &g, &t, &dl, &dr, &yaw, &bias, &man, &ff) != 13) return 2;
            memset(buf, 0xEE, sizeof buf);
            s.seq = (uint32_t)seq; s.kit_flags = (uint8_t)kf; s.gyro_z = (int16_t)g;
            s.temp = (int16_t)t; s.d_left = (int16_t)dl; s.d_right = (int16_t)dr;
            s.yaw_bam = (uint32_t)yaw; s.bias_q = (int32_t)bias;
            s.manoeuvre = (uint8_t)man; s.filter_flags = (uint8_t)ff;
            s.yaw_sd_q16 = (uint32_t)sd; s.has_sd = (uint8_t)has;
            uint8_t n = frame_encode_span(buf, &s, (uint8_t)span);
            if (n > FRAME_SAMPLE_MAX_SIZE || buf[n] != 0xEE) return 3;   /* wrote past it */
            for (uint8_t i = 0; i < n; i++) printf("%02x", buf[i]);
            printf("\n");
        } else if (strcmp(cmd, "reply") == 0) {
            unsigned c; char text[64];
            if (scanf("%u %63s", &c, text) != 2) return 2;
            uint8_t n = frame_encode_reply(buf, sizeof buf, (uint8_t)c, text,
                                           (uint8_t)strlen(text));
            for (uint8_t i = 0; i < n; i++) printf("%02x", buf[i]);
            printf("\n");
        } else if (strcmp(cmd, "parse") == 0) {
            frame_parser_t p; unsigned n, b;
            frame_parser_init(&p);
            if (scanf("%u", &n) != 1) return 2;
            for (unsigned i = 0; i < n; i++) {
                if (scanf("%x", &b) != 1) return 2;
                if (frame_parse(&p, (uint8_t)b)) printf("%u:%u ", p.type, p.len);
            }
            printf("\n");
        } else if (strcmp(cmd, "crc") == 0) {
            char hex[256]; uint8_t data[128]; unsigned n = 0, b;
            if (scanf("%255s", hex) != 1) return 2;
            for (char *h = hex; *h && h[1] && sscanf(h, "%2x", &b) == 1; h += 2) data[n++] = (uint8_t)b;
            printf("%04x\n", crc16(data, (uint8_t)n));
        }
        fflush(stdout);
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def c_frames(tmp_path_factory):
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "no native C compiler (scripts/setup installs gcc)"
    d = tmp_path_factory.mktemp("cframes")
    (d / "driver.c").write_text(C_DRIVER)
    exe = d / "driver"
    subprocess.run([cc, "-std=c99", "-O1", "-Wall", "-Wextra", "-Wconversion", "-Werror",
                    f"-I{FIRMWARE}", str(d / "driver.c"), str(FIRMWARE / "frame.c"),
                    str(FIRMWARE / "crc16.c"), "-o", str(exe)], check=True)

    def run(script: str) -> list[str]:
        out = subprocess.run([str(exe)], input=script, capture_output=True, text=True,
                             check=True)
        return out.stdout.splitlines()
    return run


def test_c_crc_matches_python(c_frames):
    rng = random.Random(7)
    blobs = [b"123456789", b"", bytes(range(100))] + \
        [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120))) for _ in range(50)]
    lines = c_frames("".join(f"crc {b.hex() or '-'}\n" for b in blobs))
    got = [int(x, 16) for x in lines]
    want = [fr.crc16_ccitt_false(b) if b else 0xFFFF for b in blobs]
    assert got == want
    assert got[0] == 0x29B1


def test_c_sample_encoder_matches_python(c_frames):
    rng = random.Random(3)
    samples = [SAMPLE, fr.SampleFrame()] + [
        fr.SampleFrame(rng.randrange(2**32), rng.randrange(256), rng.randrange(-32768, 32768),
                       rng.randrange(-32768, 32768), rng.randrange(-128, 128),
                       rng.randrange(-128, 128), rng.randrange(2**32),
                       rng.randrange(-2**31, 2**31), rng.randrange(3), rng.randrange(8))
        for _ in range(200)]
    script = "".join("sample " + " ".join(str(v) for v in s.__dict__.values()) + "\n"
                     for s in samples)
    got = [bytes.fromhex(x) for x in c_frames(script)]
    assert got == [fr.encode_sample(s) for s in samples]
    assert fr.decode_frames(b"".join(got)) == samples


def test_c_span_and_sigma_encoding_matches_python(c_frames):
    """frame_encode_span with and without the sigma (has_sd), span 1 (a sample frame) and
    more: the bytes of frames.py, no byte past the frame written, 23/24 unchanged."""
    rng = random.Random(11)
    samples = [fr.SampleFrame(rng.randrange(2**32), rng.randrange(256),
                              rng.randrange(-32768, 32768), rng.randrange(-32768, 32768),
                              rng.randrange(-128, 128), rng.randrange(-128, 128),
                              rng.randrange(2**32), rng.randrange(-2**31, 2**31),
                              rng.randrange(3), rng.randrange(8),
                              rng.choice((1, 1, 2, 3, 10, 255)),
                              rng.choice((None, 0, 0xFFFFFFFF, rng.randrange(2**32))))
               for _ in range(300)]
    fields = ("seq", "kit_flags", "gyro_z", "temp", "d_left", "d_right", "yaw_bam", "bias_q",
              "manoeuvre", "filter_flags")
    script = "".join(
        f"span {s.span} {int(s.has_sd)} {s.yaw_sd_q16 or 0} "
        + " ".join(str(getattr(s, k)) for k in fields) + "\n" for s in samples)
    got = [bytes.fromhex(x) for x in c_frames(script)]
    assert got == [fr.encode_sample(s) for s in samples]
    assert {len(g) for g in got} == {29, 30, 33, 34}
    assert fr.decode_frames(b"".join(got)) == samples


def test_c_reply_encoder_matches_python(c_frames):
    text = "yawkit-fw_0.1.0_profile=785d4c60"
    (line,) = c_frames(f"reply {fr.CMD_PING} {text}\n")
    assert bytes.fromhex(line) == fr.encode_reply(fr.CMD_PING, text)
    (line,) = c_frames(f"reply {fr.CMD_PING} {'x' * 63}\n")      # cut to fit 80 bytes
    assert len(bytes.fromhex(line)) == 6 + 1 + 63


def test_c_command_parser_finds_commands_in_garbage(c_frames):
    rng = random.Random(5)
    stream = bytearray()
    want = []
    for cmd in (fr.CMD_PING, fr.CMD_RESET_YAW, fr.CMD_RECALIBRATE, fr.CMD_PING):
        stream += bytes(rng.choice((0xA5, 0x5A, 0x00, rng.randrange(256))) for _ in range(9))
        stream += fr.encode_command(cmd)
        want.append(f"{cmd}:0")
    broken = bytearray(fr.encode_command(fr.CMD_RESET_YAW))
    broken[-1] ^= 1                                   # bad CRC: ignored
    stream += broken + fr.encode_sample(SAMPLE)       # too long for a command: ignored
    stream += b"\xA5" + fr.encode_command(fr.CMD_RECALIBRATE)   # sync byte repeated
    want.append(f"{fr.CMD_RECALIBRATE}:0")
    script = f"parse {len(stream)} " + " ".join(f"{b:x}" for b in stream) + "\n"
    (line,) = c_frames(script)
    assert line.split() == want


def _c_defines(path: Path) -> dict[str, int]:
    out = {}
    for name, value in re.findall(r"#define\s+(\w+)\s+\(?(0x[0-9A-Fa-f]+|\d+)u?\)?",
                                  path.read_text()):
        out[name] = int(value, 0)
    return out


def test_c_constants_match_python():
    d = _c_defines(FIRMWARE / "frame.h")
    assert (d["FRAME_SYNC0"], d["FRAME_SYNC1"]) == tuple(fr.SYNC)
    assert d["FRAME_TYPE_SAMPLE"] == fr.TYPE_SAMPLE and d["FRAME_TYPE_REPLY"] == fr.TYPE_REPLY
    assert d["FRAME_CMD_RESET_YAW"] == fr.CMD_RESET_YAW
    assert d["FRAME_CMD_RECALIBRATE"] == fr.CMD_RECALIBRATE
    assert d["FRAME_CMD_PING"] == fr.CMD_PING
    assert d["FRAME_SAMPLE_LEN"] == fr.SAMPLE_PAYLOAD_SIZE
    assert d["FRAME_SPAN_LEN"] == fr.SPAN_PAYLOAD_SIZE
    assert d["FRAME_SAMPLE_SD_LEN"] == fr.SAMPLE_SD_PAYLOAD_SIZE == 27
    assert d["FRAME_SPAN_SD_LEN"] == fr.SPAN_SD_PAYLOAD_SIZE == 28
    assert d["FRAME_SD_LEN"] == fr.SD_SIZE
    assert d["FRAME_OVERHEAD"] == fr.OVERHEAD
    for name in ("SENSOR_MISSING", "I2C_ERROR", "LOOP_OVERRUN", "NO_SAMPLE", "BOOT",
                 "CMD_RESET_YAW", "SENSOR_REINIT"):
        assert d[f"FRAME_KIT_{name}"] == getattr(fr, f"KIT_{name}")
    assert d["FRAME_KIT_CMD_RECAL"] == fr.KIT_CMD_RECAL
