"""Telemetry frame codec: the byte format of docs/firmware_contract.md, both ways.

    0xA5 0x5A | len u8 | type u8 | payload (len bytes) | crc16 u16 (low byte first)

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) over
len, type and the payload. All fields are little-endian.

`FrameDecoder` is the receiving side used by the host tools: feed it whatever bytes the
serial port gives (any split, any garbage) and it returns the valid frames, never raising;
it counts CRC errors, skipped bytes and sample frames lost to gaps in the sequence number
(a 32-bit tick count: no realistic outage aliases), and can list where in the stream the
bytes that were no valid frame lie (`track_damage`, for `yawkit verify`).
"""
from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

SYNC = b"\xA5\x5A"
HEADER_SIZE = 4                 # sync (2), len, type
OVERHEAD = HEADER_SIZE + 2      # + crc16
MAX_PAYLOAD = 255
MAX_REPLY_PAYLOAD = 96          # the kit's replies are shorter (firmware TX_MAX = 80 bytes)

TYPE_SAMPLE = 0x01
TYPE_REPLY = 0x02
TYPE_SPAN = 0x03                # a sample over several periods: the sample payload + span u8
CMD_RESET_YAW = 0x10
CMD_RECALIBRATE = 0x11
CMD_PING = 0x12
COMMANDS = (CMD_RESET_YAW, CMD_RECALIBRATE, CMD_PING)
# The commands that change the kit's state: the firmware refuses them while the wheels
# move (host/kit/motion.py) unless their flags byte has CMD_FORCE.
STATE_COMMANDS = (CMD_RESET_YAW, CMD_RECALIBRATE)
CMD_FORCE = 0x01                # a command's optional one-byte payload: its flags
# The text of the reply to a command refused while the wheels move (firmware frame.h
# FRAME_REFUSED_TEXT); the reply echoes the command.
REFUSED_TEXT = "refused: wheels moving"

# Kit flags (sample payload offset 2).
KIT_SENSOR_MISSING = 0x01   # MPU-6050 not initialised / not answering
KIT_I2C_ERROR = 0x02        # the read of this tick failed
KIT_LOOP_OVERRUN = 0x04     # the previous tick's work did not finish in its period
KIT_NO_SAMPLE = 0x08        # the filter did not step: outputs are the held ones
KIT_BOOT = 0x10             # first frame after reset
KIT_CMD_RESET_YAW = 0x20    # a reset-yaw command was applied before this frame's step
KIT_CMD_RECAL = 0x40        # a recalibrate command was applied before this frame's step
KIT_SENSOR_REINIT = 0x80    # the sensor is re-checked / re-initialised after a fault
KIT_FLAG_NAMES = {KIT_SENSOR_MISSING: "SENSOR_MISSING", KIT_I2C_ERROR: "I2C_ERROR",
                  KIT_LOOP_OVERRUN: "LOOP_OVERRUN", KIT_NO_SAMPLE: "NO_SAMPLE",
                  KIT_BOOT: "BOOT", KIT_CMD_RESET_YAW: "CMD_RESET_YAW",
                  KIT_CMD_RECAL: "CMD_RECALIBRATE", KIT_SENSOR_REINIT: "SENSOR_REINIT"}
KIT_FLAGS_KNOWN = 0xFF
# A frame without a sample has one of these reasons (docs/firmware_contract.md).
KIT_NO_SAMPLE_REASONS = KIT_SENSOR_MISSING | KIT_I2C_ERROR | KIT_SENSOR_REINIT

# seq: the kit's tick counter, u32 from reset (2.7 years at 50 Hz before it wraps).
SEQ_BITS = 32
SEQ_MODULUS = 1 << SEQ_BITS
SEQ_MASK = SEQ_MODULUS - 1
# A step of seq of this or more (mod 2^32) is seq going backwards: a kit restart.
SEQ_BACKWARDS = SEQ_MODULUS >> 1
# Ticks the firmware can skip at most in one LOOP_OVERRUN frame: its pending-tick count is
# a uint8 that saturates at 255, and one of those ticks is the frame's own.
MAX_OVERRUN_SKIP = 254

# seq u32, kit_flags u8, gyro_z i16, temp i16, d_left i16, d_right i16, yaw_bam u32,
# bias_q i32, manoeuvre u8, filter_flags u8
_SAMPLE = struct.Struct("<IBhhhhIiBB")
SAMPLE_PAYLOAD_SIZE = _SAMPLE.size          # 23
_SD = struct.Struct("<I")                   # yaw_sd_q16, after the sample payload
SAMPLE_FRAME_SIZE = OVERHEAD + SAMPLE_PAYLOAD_SIZE   # 29 bytes on the wire per tick
# The step after ticks without a sample covers their periods too: the same payload and
# the periods it covers (span, 2 .. 255), type 0x03 (docs/formats.md). Only such a step
# sends it; every other tick a type 0x01 frame, as before.
SPAN_PAYLOAD_SIZE = SAMPLE_PAYLOAD_SIZE + 1         # 24
SPAN_FRAME_SIZE = OVERHEAD + SPAN_PAYLOAD_SIZE      # 30
# A method with a sigma (SD_METHODS) sends the heading's 1-sigma after the sample payload:
# yaw_sd_q16 u32 [deg / 2^16]; a span frame has the span after it (docs/formats.md).
SD_SIZE = 4
SAMPLE_SD_PAYLOAD_SIZE = SAMPLE_PAYLOAD_SIZE + SD_SIZE      # 27
SAMPLE_SD_FRAME_SIZE = OVERHEAD + SAMPLE_SD_PAYLOAD_SIZE    # 33
SPAN_SD_PAYLOAD_SIZE = SAMPLE_SD_PAYLOAD_SIZE + 1           # 28
SPAN_SD_FRAME_SIZE = OVERHEAD + SPAN_SD_PAYLOAD_SIZE        # 34
SAMPLE_MAX_FRAME_SIZE = SPAN_SD_FRAME_SIZE                  # the largest sample frame
# The (type, payload length) pairs of a sample frame: (type, has sigma) by them.
SAMPLE_LENGTHS = {(TYPE_SAMPLE, SAMPLE_PAYLOAD_SIZE): False,
                  (TYPE_SPAN, SPAN_PAYLOAD_SIZE): False,
                  (TYPE_SAMPLE, SAMPLE_SD_PAYLOAD_SIZE): True,
                  (TYPE_SPAN, SPAN_SD_PAYLOAD_SIZE): True}
# The methods whose filter gives the heading's sigma, which their frames carry.
SD_METHODS = ("gyro-odometry",)
# The UART bytes the kit sends every tick (one sample frame) of a method without a sigma:
# for link-load and loop-time budgets (sample_frame_bytes(method) for any method).
SAMPLE_FRAME_BYTES = SAMPLE_FRAME_SIZE


def method_has_sd(method: str | None) -> bool:
    """Whether a filter method's sample frames carry the heading's sigma (yaw_sd_q16)."""
    return method in SD_METHODS


def sample_frame_bytes(method: str | None = None) -> int:
    """The UART bytes of one ordinary tick's sample frame (type 0x01) of a method: 29, or
    33 with the sigma; for link-load and loop-time budgets."""
    return SAMPLE_FRAME_BYTES + (SD_SIZE if method_has_sd(method) else 0)


def seq_step(seq: int, last: int) -> int:
    """Ticks from seq `last` to `seq`, modulo 2^32 (>= SEQ_BACKWARDS: seq went back)."""
    return (seq - last) & SEQ_MASK


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of data (check value of b"123456789": 0x29B1)."""
    table = _CRC_TABLE
    for byte in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc


def encode_frame(frame_type: int, payload: bytes = b"") -> bytes:
    """One frame of any type: sync, len, type, payload, CRC."""
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f"frame type {frame_type!r} is not a byte")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes((len(payload), frame_type)) + bytes(payload)
    return SYNC + body + struct.pack("<H", crc16_ccitt_false(body))


@dataclass(frozen=True)
class SampleFrame:
    """Type 0x01: one 50 Hz tick of the kit (raw inputs of the step and the filter outputs)."""
    seq: int = 0             # tick counter since the kit's reset, u32
    kit_flags: int = 0
    gyro_z: int = 0          # raw GYRO_ZOUT [LSB], 0 when no sample
    temp: int = 0            # raw TEMP_OUT [LSB], 0 when no sample
    d_left: int = 0          # left encoder increment [ticks]
    d_right: int = 0         # right encoder increment [ticks]
    yaw_bam: int = 0         # yaw, 2^32 per turn, CCW positive
    bias_q: int = 0          # I-controller state [LSB / 2^YF_RATE_FRAC_BITS]
    manoeuvre: int = 0       # YF_MANOEUVRE_*
    filter_flags: int = 0    # YF_FLAG_*
    span: int = 1            # periods the step covers (> 1: a type 0x03 frame, after ticks
    #                          without a sample whose samples it took; the filter stepped
    #                          once a period)
    yaw_sd_q16: int | None = None   # the heading's 1-sigma [deg / 2^16], u32, of a method
    #                          with a sigma (SD_METHODS); None: the frame has none

    @property
    def type(self) -> int:
        return TYPE_SPAN if self.span != 1 else TYPE_SAMPLE

    @property
    def yaw_deg(self) -> float:
        """Yaw in degrees, wrapped to (-180, 180]."""
        signed = self.yaw_bam - (1 << 32) if self.yaw_bam >= 1 << 31 else self.yaw_bam
        deg = signed * 360.0 / (1 << 32)
        return 180.0 if deg == -180.0 else deg

    @property
    def has_sd(self) -> bool:
        """The frame carries the heading's sigma (a payload of 27 bytes, a span's 28)."""
        return self.yaw_sd_q16 is not None

    @property
    def yaw_sd_deg(self) -> float | None:
        """The heading's 1-sigma in degrees, or None (the frame has no sigma)."""
        return None if self.yaw_sd_q16 is None else self.yaw_sd_q16 / 65536.0

    @property
    def has_sample(self) -> bool:
        """The filter stepped on this tick (replay uses only such frames)."""
        return not self.kit_flags & KIT_NO_SAMPLE

    @property
    def kept(self) -> bool:
        """A BOOT frame after which the kit kept its filter's state (a watchdog or
        brown-out reset): it repeats the kit's last step, inputs and outputs, where a
        fresh start holds zeros (docs/firmware.md, "Resets while driving")."""
        return bool(self.kit_flags & KIT_BOOT) and (
            self.yaw_bam, self.bias_q, self.manoeuvre, self.filter_flags,
            self.yaw_sd_q16 or 0) != (0, 0, 0, 0, 0)

    def flag_names(self) -> list[str]:
        return [name for bit, name in KIT_FLAG_NAMES.items() if self.kit_flags & bit]

    def payload(self) -> bytes:
        body = _SAMPLE.pack(self.seq, self.kit_flags, self.gyro_z, self.temp, self.d_left,
                            self.d_right, self.yaw_bam, self.bias_q, self.manoeuvre,
                            self.filter_flags)
        if self.yaw_sd_q16 is not None:
            body += _SD.pack(self.yaw_sd_q16)
        return body if self.span == 1 else body + bytes((self.span,))

    @classmethod
    def from_payload(cls, payload: bytes) -> SampleFrame:
        """A type 0x01 payload (23 bytes, 27 with the sigma) or a type 0x03 one (24 or 28:
        the span last)."""
        n = len(payload)
        if n not in (SAMPLE_PAYLOAD_SIZE, SPAN_PAYLOAD_SIZE, SAMPLE_SD_PAYLOAD_SIZE,
                     SPAN_SD_PAYLOAD_SIZE):
            raise ValueError(f"a sample payload of {n} bytes (23, 24, 27 or 28)")
        fields = _SAMPLE.unpack_from(payload)
        span = payload[-1] if n in (SPAN_PAYLOAD_SIZE, SPAN_SD_PAYLOAD_SIZE) else 1
        sd = _SD.unpack_from(payload, SAMPLE_PAYLOAD_SIZE)[0] if n >= SAMPLE_SD_PAYLOAD_SIZE \
            else None
        seq, kit_flags, gyro_z, temp, d_left, d_right, yaw_bam, bias_q, manoeuvre, flags = fields
        return cls(seq, kit_flags, gyro_z, temp, d_left, d_right, yaw_bam, bias_q, manoeuvre,
                   flags, span=span, yaw_sd_q16=sd)


@dataclass(frozen=True)
class ReplyFrame:
    """Type 0x02: the kit's answer to a command (u8 command echoed, then ASCII text)."""
    command: int
    text: str

    type = TYPE_REPLY

    def payload(self) -> bytes:
        return bytes((self.command,)) + self.text.encode("ascii", "replace")


@dataclass(frozen=True)
class RawFrame:
    """A CRC-valid command frame (host -> kit): type 0x10..0x12, an empty payload or one
    flags byte (CMD_FORCE)."""
    type: int
    data: bytes

    def payload(self) -> bytes:
        return self.data


Frame = SampleFrame | ReplyFrame | RawFrame


def encode_sample(sample: SampleFrame | None = None, /, **fields: int) -> bytes:
    """A sample frame from a SampleFrame or from its fields as keywords (missing ones 0)."""
    if sample is None:
        sample = SampleFrame(**fields)
    elif fields:
        sample = SampleFrame(**{**sample.__dict__, **fields})
    return encode_frame(sample.type, sample.payload())


def encode_reply(command: int, text: str) -> bytes:
    return encode_frame(TYPE_REPLY, ReplyFrame(command, text).payload())


def encode_command(command: int, force: bool = False) -> bytes:
    """A command frame host -> kit: CMD_RESET_YAW, CMD_RECALIBRATE, CMD_PING; an empty
    payload, or with force (a state command only) the flags byte CMD_FORCE: the kit acts
    even while the wheels move (firmware before this flag ignores such a frame)."""
    if command not in COMMANDS:
        raise ValueError(f"unknown command 0x{command:02X}; known: "
                         + ", ".join(f"0x{c:02X}" for c in COMMANDS))
    if force and command not in STATE_COMMANDS:
        raise ValueError(f"command 0x{command:02X} is never refused: force means nothing "
                         "to it")
    return encode_frame(command, bytes((CMD_FORCE,)) if force else b"")


def is_refusal(frame: object) -> bool:
    """A reply saying the kit refused a state command because the wheels moved."""
    return (isinstance(frame, ReplyFrame) and frame.command in STATE_COMMANDS
            and frame.text == REFUSED_TEXT)


def _header_ok(frame_type: int, length: int) -> bool:
    """Whether a length fits the type: anything else after a sync is garbage."""
    if frame_type in (TYPE_SAMPLE, TYPE_SPAN):
        return (frame_type, length) in SAMPLE_LENGTHS
    if frame_type == TYPE_REPLY:
        return 1 <= length <= MAX_REPLY_PAYLOAD
    return frame_type in COMMANDS and length <= 1


def _decode(frame_type: int, payload: bytes) -> Frame:
    """The typed frame of a CRC-valid frame whose header passed _header_ok."""
    if frame_type in (TYPE_SAMPLE, TYPE_SPAN):
        return SampleFrame.from_payload(payload)
    if frame_type == TYPE_REPLY:
        return ReplyFrame(payload[0], payload[1:].decode("ascii", "replace"))
    return RawFrame(frame_type, bytes(payload))


@dataclass(frozen=True)
class Damage:
    """A run of bytes in the stream that belonged to no valid frame."""
    start: int              # stream offset of its first byte
    end: int                # stream offset after its last byte
    crc_errors: int         # candidate frames in it whose CRC failed
    bad_headers: int        # syncs in it followed by a type/length no frame has
    frames_before: int      # valid frames decoded before it: the index of the next one

    @property
    def size(self) -> int:
        return self.end - self.start


class FrameDecoder:
    """Streaming decoder: feed(bytes) -> list of frames; resynchronises on sync + CRC.

    Only the frames of the contract are accepted: a sample (len 23, or 27 with the
    heading's sigma), a span sample (type 0x03, len 24, or 28 with the sigma), a reply (len
    1..96) or a command (len 0, or 1: its flags). A sync followed by any other type/length, or a candidate whose
    CRC fails, costs one byte: the search for the next sync starts at the byte after its
    first sync byte, so a sync pattern inside garbage never swallows a real frame; a
    false candidate holds decoding back by at most 102 bytes.

    track_damage: also keep `damage`, the list of runs of bytes that were no valid frame
    (Damage: where, how many CRC errors and bad headers, after which frame), so that a
    caller can tell a damaged frame between two good ones from garbage before the first.
    Off by default: a link that runs for days on a noisy line would keep a long list."""

    def __init__(self, track_damage: bool = False) -> None:
        self._buf = bytearray()
        self._offset = 0          # stream offset of _buf[0]
        self.frames = 0           # valid frames returned
        self.crc_errors = 0       # candidates (sync + complete length) with a bad CRC
        self.bad_headers = 0      # syncs followed by a type/length no frame has
        self.bytes_skipped = 0    # bytes that were not part of any valid frame
        self.lost_frames = 0      # sample frames missing from gaps in seq
        self.resets = 0           # BOOT frames seen (sequence restarts there)
        self.track_damage = track_damage
        self.damage: list[Damage] = []
        self._pending_crc = 0     # CRC errors / bad headers of the run being skipped
        self._pending_headers = 0
        self._last_seq: int | None = None

    def feed(self, data: bytes | bytearray | memoryview | Iterable[int]) -> list[Frame]:
        self._buf.extend(bytes(data))
        out: list[Frame] = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # Keep a trailing 0xA5: it may be the first half of the next sync.
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self._skip(len(buf) - keep)
                break
            if start:
                self._skip(start)
            if len(buf) < HEADER_SIZE:
                break
            length, frame_type = buf[2], buf[3]
            if not _header_ok(frame_type, length):
                self.bad_headers += 1
                self._pending_headers += 1
                self._skip(1)
                continue
            total = OVERHEAD + length
            if len(buf) < total:
                break
            body = bytes(buf[2:HEADER_SIZE + length])
            crc = buf[total - 2] | (buf[total - 1] << 8)
            if crc != crc16_ccitt_false(body):
                self.crc_errors += 1
                self._pending_crc += 1
                self._skip(1)
                continue
            frame = _decode(frame_type, body[2:])
            del buf[:total]
            self._offset += total
            self.frames += 1
            self._track(frame)
            out.append(frame)
        return out

    def _skip(self, n: int) -> None:
        """Drop n bytes that are no valid frame (extending the current damage run)."""
        if n <= 0:
            return
        self.bytes_skipped += n
        if self.track_damage:
            last = self.damage[-1] if self.damage else None
            if last is not None and last.end == self._offset and \
                    last.frames_before == self.frames:
                self.damage[-1] = Damage(last.start, self._offset + n,
                                         last.crc_errors + self._pending_crc,
                                         last.bad_headers + self._pending_headers,
                                         self.frames)
            else:
                self.damage.append(Damage(self._offset, self._offset + n, self._pending_crc,
                                          self._pending_headers, self.frames))
        self._pending_crc = self._pending_headers = 0
        del self._buf[:n]
        self._offset += n

    def _track(self, frame: Frame) -> None:
        if not isinstance(frame, SampleFrame):
            return
        if frame.kit_flags & KIT_BOOT:
            self.resets += 1
        elif self._last_seq is not None:
            gap = seq_step(frame.seq, self._last_seq) - 1
            if 0 < gap < SEQ_BACKWARDS - 1:  # a step backwards is a restart whose BOOT was lost
                self.lost_frames += gap
        self._last_seq = frame.seq

    @property
    def pending(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    @property
    def offset(self) -> int:
        """Stream offset of the first byte held (the bytes fed so far minus `pending`)."""
        return self._offset

    def stats(self) -> dict[str, int]:
        return {"frames": self.frames, "crc_errors": self.crc_errors,
                "bad_headers": self.bad_headers, "bytes_skipped": self.bytes_skipped,
                "lost_frames": self.lost_frames, "resets": self.resets}


def decode_frames(data: bytes) -> list[Frame]:
    """All valid frames in a byte string (a convenience over FrameDecoder)."""
    return FrameDecoder().feed(data)
