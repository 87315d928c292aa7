"""Is a kit recording bit-identical to the fixed-point model, and consistent in every
other way that can be checked? Loading a recording (the raw UART bytes, or the CSV of
`yawkit record`), the --command list, the replay (host/kit/replay.py) and the checks
below. `yawkit verify` (host/cli/verify.py) prints the verdict.

A raw recording is decoded with yawkit.host.kit.frames.FrameDecoder a block of bytes at a
time (DECODE_BLOCK), its sample frames kept as columns (replay.SampleFrames) and the
stream's order as `DecodedFrames`, so a day's recording holds no object per frame; a CSV has the log
columns plus seq, kit_flags, yaw_bam, bias_q, manoeuvre, filter_flags (and yaw_sd_q16, the
heading's sigma, for a method that has one: gyro-odometry). A file that is
neither .csv nor .bin / .raw / .dat / .uart is sniffed: a text header with gyro_z is a
CSV, anything else raw bytes.

Checks besides the replay (`problems()`, each a Problem that says what and where; any one
fails the verification):

- **The link** (raw bytes): every byte from the first valid frame on belongs to a valid
  frame. Bytes that are none (a CRC error, a bad header, garbage) are a damaged frame,
  wherever they are, also after the last good frame, where no later seq can reveal the
  loss. Three cases are reported but are no fault: bytes before the first valid frame
  (the port opened mid-stream); right before a BOOT frame, the start of a frame shorter
  than its header says (the kit reset in the middle of a frame, and the run before ends
  there); at the end, the start of a frame cut off by the end of the recording (stopped
  mid-frame). A command frame (host to kit) is not something the kit sends.
- **Refusals** (raw bytes): a reply refusing reset-yaw or recalibrate (the wheels moved,
  the command not forced) must follow a frame after which the encoder counts show the
  wheels moving by the firmware's rule (host/kit/motion.py); a note lists the refusals.
- **Each sample frame** (raw and CSV): I2C_ERROR, SENSOR_MISSING and SENSOR_REINIT only
  with NO_SAMPLE (a failed or untrusted read never steps the filter); NO_SAMPLE only with
  one of them (the firmware skips a step for no other reason); gyro_z and temp 0 in a
  NO_SAMPLE frame (the firmware sends 0 there); a BOOT frame has seq 0, NO_SAMPLE and
  SENSOR_MISSING (the first tick probes the sensor) and no command or REINIT flag;
  manoeuvre is a YF_MANOEUVRE_* (0, 1, 2); a span (type 0x03 frame) of at least 2 and only
  on a frame that stepped (docs/firmware.md, "No rotation lost over a gap"; the replay
  checks that it covers the NO_SAMPLE periods right before it). The replay checks the rest of what a frame
  holds: a stepped frame's outputs against the model fed its inputs, a NO_SAMPLE frame's
  outputs against the held ones (the heading's sigma among them for a method that has
  one; a frame with a sigma for a method without one, or without for one with, is an
  input error naming the frame: the kit runs another method's firmware), seq against the
  frames before it.
- **A CSV's derived columns** (no CRC protects a CSV): t is the tick unwrapped from seq
  over the sample rate as the recorder writes it, yaw_deg (if present) is yaw_bam in
  degrees, both to the recorder's 6 decimals.

What no check can see: in a CSV, an input (gyro_z, temp, enc_left, enc_right) of a
stepped frame changed so that the model's outputs do not change (e.g. gyro_z during the
calibration, when yaw is held and only the sum of the samples counts, and the encoder
counts, which the classification sums over windows); the recording is then consistent,
only with other inputs. In a raw recording the CRC catches any change of up to 16 bits
in a frame. Frames before the first BOOT frame cannot be replayed (the filter state is
unknown there); only their flags are checked."""
from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from yawkit.host import logio
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp
from yawkit.host.kit.motion import STILL_S, Motion
from yawkit.host.kit.recorder import SeqClock
from yawkit.host.spec import profile as profile_mod


class VerifyInputError(Exception):
    """Input verify cannot use (the message names the file or argument)."""


class DecodedFrames(Sequence[fr.Frame]):
    """Every frame of a raw recording in order, without an object per sample frame: which
    position holds a sample frame (`kinds`), the sample frames as columns, the few others
    (replies, command frames) by position."""

    def __init__(self, samples: rp.SampleFrames, is_sample: np.ndarray,
                 others: dict[int, fr.Frame]):
        self.samples = samples
        self.is_sample = is_sample
        self.others = others
        # the index among the sample frames of each position (of the next one for others)
        self._before = np.cumsum(is_sample, dtype=np.int64) - is_sample

    def __len__(self) -> int:
        return len(self.is_sample)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = int(index) + (len(self) if int(index) < 0 else 0)
        if not 0 <= i < len(self):
            raise IndexError(f"frame {index} of {len(self)}")
        return self.samples[int(self._before[i])] if self.is_sample[i] else self.others[i]

    def __iter__(self) -> Iterator[fr.Frame]:
        for i in range(len(self)):
            yield self[i]

    def samples_before(self, index: int) -> int:
        """Sample frames at positions before index."""
        if index <= 0:
            return 0
        index = min(index, len(self))
        return int(self._before[index - 1] + self.is_sample[index - 1])


DECODE_BLOCK = 1 << 20       # bytes decoded at a time: the frame objects of one block live


@dataclass
class Recording:
    """The sample frames of a recording and what else is known about it."""
    path: Path
    frames: Sequence[fr.SampleFrame]             # rp.SampleFrames (columns) when loaded
    kind: str                                    # "bin" or "csv"
    size: int                                    # bytes in the file
    replies: list[fr.ReplyFrame] = field(default_factory=list)
    decoder: dict[str, int] | None = None        # FrameDecoder statistics (bin), + pending
    decoded: Sequence[fr.Frame] = field(default_factory=list)   # every frame, in order (bin)
    damage: list[fr.Damage] = field(default_factory=list)   # bytes no valid frame (bin)
    data: bytes = b""                            # the file's bytes (bin)
    log: logio.Log | None = None                 # the CSV as read (csv)


@dataclass(frozen=True)
class Problem:
    """Something in a recording that is not what the kit sends: what, and where."""
    where: str
    what: str

    def describe(self) -> str:
        return f"{self.where}: {self.what}"


@dataclass
class Verification:
    """A recording replayed through the fixed-point model, and checked."""
    recording: Recording
    commands: list[tuple[int, int]]              # (frame index, command code) given
    result: rp.ReplayResult
    assume_boot: bool = False
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)   # harmless oddities worth a line

    @property
    def identical(self) -> bool:
        """Bit-identical to the model and no problem found."""
        return self.result.identical and not self.problems


def _is_csv(path: Path, head: bytes) -> bool:
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return True
    if suffix in (".bin", ".raw", ".dat", ".uart"):
        return False
    line = head.split(b"\n", 1)[0]
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        return False
    return "gyro_z" in [c.strip() for c in text.split(",")]


OLD_SAMPLE_PAYLOAD = 21      # the sample payload of firmware with a 16-bit seq


def _old_format_frames(data: bytes) -> int:
    """CRC-valid sample frames of the old 21-byte payload in data."""
    head = fr.SYNC + bytes((OLD_SAMPLE_PAYLOAD, fr.TYPE_SAMPLE))
    n, at = 0, data.find(head)
    while at >= 0:
        end = at + fr.OVERHEAD + OLD_SAMPLE_PAYLOAD
        body = data[at + 2:end - 2]
        if len(data) >= end and fr.crc16_ccitt_false(body) == data[end - 2] | data[end - 1] << 8:
            n += 1
        at = data.find(head, at + 1)
    return n


def load_recording(path: str | Path) -> Recording:
    """The recording at path; VerifyInputError naming it if it is not one."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise VerifyInputError(f"{path}: cannot read recording: {exc.strerror}") from None
    if not data:
        raise VerifyInputError(f"{path}: empty file")
    if _is_csv(path, data[:4096]):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", logio.GapWarning)   # the replay reports gaps
                log = logio.read(path)
            frames = rp.frames_from_log(log)
        except (logio.LogError, rp.ReplayError) as exc:
            raise VerifyInputError(str(exc)) from None
        return Recording(path, frames, "csv", len(data), log=log)
    return recording_from_bytes(data, path)


def recording_from_bytes(data: bytes, path: str | Path = "<bytes>") -> Recording:
    """A raw recording (the kit's UART bytes) held in memory, named path."""
    path = Path(path)
    if not data:
        raise VerifyInputError(f"{path}: empty file")
    decoder = fr.FrameDecoder(track_damage=True)
    builder = rp.SampleFramesBuilder()
    kinds: list[np.ndarray] = []
    others: dict[int, fr.Frame] = {}
    replies: list[fr.ReplyFrame] = []
    position = 0
    view = memoryview(data)
    for lo in range(0, len(data), DECODE_BLOCK):
        block = decoder.feed(view[lo:lo + DECODE_BLOCK])
        is_sample = np.fromiter((isinstance(f, fr.SampleFrame) for f in block), dtype=bool,
                                count=len(block))
        builder.extend(f for f in block if isinstance(f, fr.SampleFrame))
        for k in np.flatnonzero(~is_sample).tolist():
            others[position + k] = block[k]
            if isinstance(block[k], fr.ReplyFrame):
                replies.append(block[k])     # type: ignore[arg-type]
        kinds.append(is_sample)
        position += len(block)
        del block
    samples = builder.build()
    decoded = DecodedFrames(samples, np.concatenate(kinds) if kinds else np.zeros(0, bool),
                            others)
    if not len(samples):
        old = _old_format_frames(data)
        why = (f"{old} frames of the sample format before the 32-bit seq (a 21-byte "
               "payload): flash the current firmware (codegen flash) and record again" if old
               else "not a raw UART capture of the kit at its baud rate?")
        raise VerifyInputError(
            f"{path}: no sample frame in {len(data)} bytes ({decoder.crc_errors} CRC errors, "
            f"{decoder.bytes_skipped} bytes skipped): {why}")
    stats = decoder.stats()
    stats["pending"] = decoder.pending
    return Recording(path, samples, "bin", len(data), replies, stats, decoded,
                     list(decoder.damage), data)


def parse_command(spec: str, n_frames: int | None = None) -> tuple[int, int]:
    """'FRAME:NAME' -> (frame index, command code)."""
    index, sep, name = spec.partition(":")
    if not sep:
        raise VerifyInputError(f"--command {spec!r}: expected FRAME:NAME, e.g. 1500:reset-yaw")
    try:
        i = int(index, 0)
    except ValueError:
        raise VerifyInputError(f"--command {spec!r}: frame {index!r} is not a number") from None
    try:
        code = rp.command_code(name)
    except rp.ReplayError as exc:
        raise VerifyInputError(f"--command {spec!r}: {exc}") from None
    if i < 0 or (n_frames is not None and i >= n_frames):
        raise VerifyInputError(f"--command {spec!r}: frame must be in [0, "
                               f"{(n_frames or 1) - 1}] (the recording's sample frames)")
    return i, code


def flag_counts(frames: Sequence[fr.SampleFrame]) -> dict[str, int]:
    """Frames per kit flag name, in the flags' order, the flags that occur only."""
    if isinstance(frames, rp.SampleFrames):
        flags = frames.columns["kit_flags"]
        found = {name: int(np.count_nonzero(flags & bit))
                 for bit, name in fr.KIT_FLAG_NAMES.items()}
        return {name: found[name] for name in fr.KIT_FLAG_NAMES.values() if found[name]}
    counts: Counter[str] = Counter()
    for f in frames:
        counts.update(f.flag_names())
    return {name: counts[name] for name in fr.KIT_FLAG_NAMES.values() if counts[name]}


# --------------------------------------------------------------------------- checks

def _frame_name(i: int, f: fr.SampleFrame) -> str:
    return f"sample frame {i} (seq {f.seq})"


def frame_problems(frames: Sequence[fr.SampleFrame]) -> list[Problem]:
    """Flag combinations and values no kit frame can have (module docstring)."""
    out = []
    reasons = fr.KIT_NO_SAMPLE_REASONS
    for i, f in _suspects(frames):
        k = f.kit_flags
        where = _frame_name(i, f)
        if not k & fr.KIT_NO_SAMPLE:
            for bit in (fr.KIT_I2C_ERROR, fr.KIT_SENSOR_MISSING, fr.KIT_SENSOR_REINIT):
                if k & bit:
                    out.append(Problem(where, f"kit flags {'|'.join(f.flag_names())}: "
                                       f"{fr.KIT_FLAG_NAMES[bit]} without NO_SAMPLE (a "
                                       "failed or untrusted read never steps the filter)"))
        else:
            if not k & reasons:
                out.append(Problem(where, f"kit flags {'|'.join(f.flag_names())}: NO_SAMPLE "
                                   "without SENSOR_MISSING, I2C_ERROR or SENSOR_REINIT (the "
                                   "firmware skips a step for no other reason)"))
            for name in ("gyro_z", "temp"):
                value = getattr(f, name)
                if value and not f.kept:        # a kept BOOT repeats the last step's
                    out.append(Problem(where, f"{name} = {value} in a NO_SAMPLE frame (the "
                                       "firmware sends 0 when it has no sample)"))
        if k & fr.KIT_BOOT:
            if f.seq != 0:
                out.append(Problem(where, f"a BOOT frame with seq {f.seq} (the first frame "
                                   "after a reset has seq 0)"))
            missing = [fr.KIT_FLAG_NAMES[b] for b in (fr.KIT_NO_SAMPLE, fr.KIT_SENSOR_MISSING)
                       if not k & b]
            if missing:
                out.append(Problem(where, f"a BOOT frame without {' and '.join(missing)} "
                                   "(the first tick after a reset probes the sensor)"))
            extra = [fr.KIT_FLAG_NAMES[b] for b in (fr.KIT_CMD_RESET_YAW, fr.KIT_CMD_RECAL,
                                                     fr.KIT_SENSOR_REINIT) if k & b]
            if extra:
                out.append(Problem(where, f"a BOOT frame with {' and '.join(extra)} (nothing "
                                   "has happened before the first frame after a reset)"))
        if f.manoeuvre > MAX_MANOEUVRE:
            out.append(Problem(where, f"manoeuvre = {f.manoeuvre}: not a YF_MANOEUVRE_* "
                               f"(0 STOP, 1 STRAIGHT, 2 CURVE)"))
        if f.span == 0:
            out.append(Problem(where, "span = 0: a step covers at least its own period"))
        elif f.span != 1 and not f.has_sample:
            out.append(Problem(where, f"span = {f.span} in a NO_SAMPLE frame (only a step "
                               "covers periods)"))
    return out


MAX_MANOEUVRE = 2


def _suspects(frames: Sequence[fr.SampleFrame]) -> Iterator[tuple[int, fr.SampleFrame]]:
    """(index, frame) of the frames frame_problems must look at: of columns, only those
    whose flags or values could be a problem (found on whole arrays), in order."""
    if not isinstance(frames, rp.SampleFrames):
        yield from enumerate(frames)
        return
    c = frames.columns
    for lo in range(0, len(frames), rp.BLOCK):
        k = c["kit_flags"][lo:lo + rp.BLOCK]
        no_sample = (k & fr.KIT_NO_SAMPLE) != 0
        why = (k & fr.KIT_NO_SAMPLE_REASONS) != 0
        maybe = (~no_sample & why) | (no_sample & ~why) | ((k & fr.KIT_BOOT) != 0) \
            | (c["manoeuvre"][lo:lo + rp.BLOCK] > MAX_MANOEUVRE)
        maybe |= no_sample & ((c["gyro_z"][lo:lo + rp.BLOCK] != 0)
                              | (c["temp"][lo:lo + rp.BLOCK] != 0))
        span = c["span"][lo:lo + rp.BLOCK]
        maybe |= (span == 0) | (no_sample & (span != 1))
        for j in np.flatnonzero(maybe).tolist():
            yield lo + j, frames[lo + j]


def _after(rec: Recording, index: int) -> str:
    """'after sample frame i (seq s)' for the frames decoded before position index."""
    if isinstance(rec.decoded, DecodedFrames):
        n = rec.decoded.samples_before(index)
        if not n:
            return "before the first sample frame"
        return f"after {_frame_name(n - 1, rec.decoded.samples[n - 1])}"
    samples = [f for f in rec.decoded[:index] if isinstance(f, fr.SampleFrame)]
    if not samples:
        return "before the first sample frame"
    return f"after {_frame_name(len(samples) - 1, samples[-1])}"


def _cut_off(run: bytes) -> bool:
    """The bytes are the start of one frame and fewer than its header declares (a frame
    cut off, not a complete frame damaged)."""
    if not run.startswith(fr.SYNC[:len(run)]) or not run:
        return False
    if len(run) < fr.HEADER_SIZE:
        return True
    length, frame_type = run[2], run[3]
    return fr._header_ok(frame_type, length) and len(run) < fr.OVERHEAD + length


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def link_problems(rec: Recording) -> tuple[list[Problem], list[str]]:
    """Damaged frames in a raw recording (module docstring); and notes on what is
    harmless (bytes before the first frame, a reset mid-frame, a frame cut off at the end)."""
    problems: list[Problem] = []
    notes: list[str] = []
    if rec.kind != "bin":
        return problems, notes
    for d in rec.damage:
        what = f"{_count(d.size, 'byte')} that are no valid frame"
        detail = [_count(n, name) for n, name in ((d.crc_errors, "CRC error"),
                                                  (d.bad_headers, "bad header")) if n]
        if detail:
            what += f" ({', '.join(detail)})"
        where = f"bytes {d.start}..{d.end - 1}"
        nxt = rec.decoded[d.frames_before] if d.frames_before < len(rec.decoded) else None
        if d.frames_before == 0:
            notes.append(f"{where}: {what} before the first frame (the port opened in the "
                         "middle of the stream)")
        elif isinstance(nxt, fr.SampleFrame) and nxt.kit_flags & fr.KIT_BOOT and \
                _cut_off(rec.data[d.start:d.end]):
            notes.append(f"{where}: the start of a frame {_after(rec, d.frames_before)}, "
                         "cut off by a BOOT frame (the kit reset in the middle of a frame)")
        elif nxt is None:
            problems.append(Problem(where, f"{what} {_after(rec, d.frames_before)}, the last "
                                    "good frame: a frame damaged at the end of the "
                                    "recording, whose loss no later seq can show"))
        else:
            problems.append(Problem(where, f"{what} {_after(rec, d.frames_before)}: a frame "
                                    "damaged on the link"))
    decoded = rec.decoded
    others = sorted(decoded.others.items()) if isinstance(decoded, DecodedFrames) \
        else enumerate(decoded)
    for i, f in others:
        if isinstance(f, fr.RawFrame):
            problems.append(Problem(f"frame {i} of the stream, {_after(rec, i)}",
                                    f"a command frame (type 0x{f.type:02X}, host to kit): "
                                    "the kit sends none"))
    pending = (rec.decoder or {}).get("pending", 0)
    if pending:
        notes.append(f"the last {pending} bytes are the start of a frame cut off by the end "
                     "of the recording (not verified)")
    return problems, notes


def _yaw_deg(yaw_bam: int) -> float:
    return fr.SampleFrame(yaw_bam=yaw_bam).yaw_deg


def csv_problems(rec: Recording, sample_hz: int) -> list[Problem]:
    """t and yaw_deg of a recorder CSV against seq and yaw_bam (module docstring)."""
    log = rec.log
    if rec.kind != "csv" or log is None:
        return []
    out = []
    # the recorder writes both to 6 decimals: within half of the last digit
    resolution = 0.5e-6
    clock = SeqClock()
    yaw_col = log.extra.get("yaw_deg")
    for i, f in enumerate(rec.frames):
        ticks = clock.advance(f)
        t_expected = ticks / sample_hz
        t = float(log.t[i])
        where = f"{log.source}:{log.line_of(i)}"
        if not abs(t - t_expected) <= resolution + 1e-12 * abs(t_expected):
            out.append(Problem(where, f"t = {t:.6f} disagrees with seq {f.seq}: the recorder "
                               f"writes t = {t_expected:.6f} (the tick unwrapped from seq "
                               f"over {sample_hz} Hz)"))
        if yaw_col is not None:
            try:
                yaw = float(yaw_col[i])
            except (TypeError, ValueError):
                yaw = float("nan")
            want = _yaw_deg(f.yaw_bam)
            diff = abs((yaw - want + 180.0) % 360.0 - 180.0)
            if not diff <= resolution + 1e-12:
                out.append(Problem(where, f"yaw_deg = {yaw_col[i]} disagrees with yaw_bam "
                                   f"{f.yaw_bam} ({want:.6f} deg)"))
    return out


def refusal_problems(rec: Recording, sample_hz: int) -> tuple[list[Problem], list[str]]:
    """The kit's refusals of reset-yaw / recalibrate (a reply frame `frames.is_refusal`)
    in a raw recording: each must come where the encoder counts of the frames before it
    show the wheels moving (host/kit/motion.py, the firmware's rule); a note lists them.
    A refused command changed nothing and no frame flags it, so the replay has nothing
    to follow; a CSV holds no replies."""
    decoded = rec.decoded
    if rec.kind != "bin" or not isinstance(decoded, DecodedFrames):
        return [], []
    refusals = [(i, f) for i, f in sorted(decoded.others.items())
                if isinstance(f, fr.ReplyFrame) and fr.is_refusal(f)]
    if not refusals:
        return [], []
    cols = decoded.samples.columns
    last = max(decoded.samples_before(i) for i, _ in refusals)    # frames to follow
    seq = cols["seq"][:last].tolist()
    kit = cols["kit_flags"][:last].tolist()
    d_left = cols["d_left"][:last].tolist()
    d_right = cols["d_right"][:last].tolist()
    motion = Motion(sample_hz)
    state: list[tuple[bool, bool]] = []          # (known, moving) after each frame
    for j in range(last):
        if kit[j] & fr.KIT_BOOT:
            motion.boot()
        else:
            if j:
                gap = (fr.seq_step(seq[j], seq[j - 1]) - 1) & fr.SEQ_MASK
                if gap and not (gap <= fr.MAX_OVERRUN_SKIP and kit[j] & fr.KIT_LOOP_OVERRUN):
                    motion.lost()
            else:
                motion.lost()                    # the frames before are not recorded
            motion.update(d_left[j], d_right[j])
        state.append((motion.known, motion.moving))
    out: list[Problem] = []
    seen = []
    for i, f in refusals:
        j = decoded.samples_before(i) - 1
        name = next((n for n, c in rp.COMMAND_NAMES.items() if c == f.command),
                    f"0x{f.command:02X}")
        seen.append(f"{name} after seq {seq[j]}" if j >= 0 else name)
        if j >= 0 and state[j] == (True, False):
            out.append(Problem(f"frame {i} of the stream, {_after(rec, i)}",
                               f"the kit refused a {name} command although the encoder "
                               f"counts show the wheels still for {STILL_S:g} s (the firmware "
                               "refuses only while they move: host/kit/motion.py)"))
    shown = ", ".join(seen[:5]) + (f", ... {len(seen) - 5} more" if len(seen) > 5 else "")
    note = (f"{_count(len(refusals), 'command')} refused by the kit while the wheels moved "
            f"({shown}): they changed nothing, and no frame flags them")
    return out, [note]


def problems(rec: Recording, sample_hz: int) -> tuple[list[Problem], list[str]]:
    """Every problem the checks besides the replay find, and the notes."""
    link, notes = link_problems(rec)
    refused, refusal_notes = refusal_problems(rec, sample_hz)
    return (link + frame_problems(rec.frames) + csv_problems(rec, sample_hz) + refused,
            notes + refusal_notes)


def verify(path: str | Path, prof: profile_mod.Profile, commands: Sequence[str] = (),
           assume_boot: bool = False) -> Verification:
    """Replay the recording at path through the fixed-point model of prof and run the
    checks. commands: 'FRAME:NAME' for firmware without the command kit flags;
    assume_boot: the first frame is the first after a reset (its BOOT frame was lost)."""
    return verify_recording(load_recording(path), prof, commands, assume_boot)


def verify_recording(recording: Recording, prof: profile_mod.Profile,
                     commands: Sequence[str] = (), assume_boot: bool = False) -> Verification:
    """verify() of a recording already loaded (load_recording, recording_from_bytes)."""
    cmds = [parse_command(spec, len(recording.frames)) for spec in commands]
    try:
        result = rp.replay(recording.frames, prof, commands=cmds, assume_boot=assume_boot)
    except rp.ReplayError as exc:        # frames with(out) the sigma the method has
        raise VerifyInputError(f"{recording.path}: {exc}") from None
    found, notes = problems(recording, prof.kit.sample_hz)
    return Verification(recording, cmds, result, assume_boot, found, notes)


__all__ = ["DecodedFrames", "MAX_MANOEUVRE", "Problem", "Recording", "Verification", "VerifyInputError",
           "csv_problems", "flag_counts", "frame_problems", "link_problems", "load_recording",
           "parse_command", "problems", "recording_from_bytes", "refusal_problems", "verify",
           "verify_recording"]
