"""Replay a kit recording through the fixed-point model and compare it field by field.

Every sample frame carries the raw inputs of its tick's filter step (gyro_z, d_left,
d_right) next to the outputs the kit computed (yaw_bam, bias_q, manoeuvre, filter_flags,
and for a method with the heading's sigma, gyro-odometry, yaw_sd_q16), so the integer model
(host/spec/fixed.py; gyro-odometry's host/spec/gyro_odometry_fixed.py, `fixed_model`), fed
the same inputs in the same order, must give the same outputs bit for bit:

    result = replay(frames, profile)            # frames: SampleFrame objects in arrival
    result.identical, result.steps, result.first_mismatch    # order, or SampleFrames

`SampleFrames` holds the frames as one numpy array per field (a day of frames in 100 MB,
not gigabytes of objects); replay takes them a block at a time and runs the steps between
two events (a BOOT frame, a command, a NO_SAMPLE frame) as one batch through the native
build of the model (yawkit.codegen.native, the generated C: bit-identical to
host/spec/fixed.py, tested), compared as arrays. Without a code generator, cffi or a C
compiler, or with YAWKIT_PURE_PYTHON=1, the Python model steps; the results are the same
(tests/test_verify_scale.py). The hint of a first mismatch replays the Python model.

Rules (docs/firmware.md, docs/firmware_contract.md):

- **Power-on.** The model starts from yf_init at a BOOT frame (and again at every later
  BOOT frame after which the kit started afresh). A kit that kept its filter's state
  over a watchdog or brown-out reset (docs/firmware.md, "Resets while driving") sends a
  BOOT frame holding the outputs of its last step, not zeros: when they are the model's
  held outputs the model goes on (`kept`). It repeats the kit's last step, inputs and
  outputs: when they are not the model's last step (that frame was lost as the reset
  came), the model steps the BOOT frame's inputs and compares it as a step; when the
  model has lost sync, the state cannot be known and nothing is compared until the next
  BOOT frame of a fresh start (`kept_unknown`, not `identical`).  The filter state cannot be recovered from the frames, so
  frames before the first BOOT frame are not compared (`leading_frames`), unless
  `assume_boot` says the first frame is the first after a reset whose BOOT frame was lost.
  Before the first step the held outputs are those of a zeroed yf_output_t.
- **NO_SAMPLE** frames: the firmware did not step its filter; they are not fed to the
  model (`skipped`), and their outputs must equal the held ones: those of the last step
  (or zeros since the BOOT).  A difference counts in `held_mismatches`.
- **Spans** (docs/firmware.md, "No rotation lost over a gap"): a frame with `span` k > 1
  (type 0x03) took the FIFO samples of its own periods and of the NO_SAMPLE frames just
  before it, k periods in all (a frame's periods: 1, or 1 + the ticks a LOOP_OVERRUN
  skipped). The model steps k times with the frame's gyro_z and temp, the encoder
  increments of those frames added (in int16, as the firmware does) and shared out by
  `span_shares`, and compares the outputs after the last. A span whose periods are not
  those of NO_SAMPLE frames right before it (a period stepped twice, or frames that are
  not in the recording) is a `span_errors` (not `identical`; the model then steps the
  frame once, with its own increments). NO_SAMPLE periods between two steps that no span
  covers lost their rotation (`lost_periods`: their samples were dropped).
- **Lost frames.** `seq` is the kit's 32-bit tick count, so no realistic outage hides
  in it.  A gap of at most 254 ticks (the firmware's pending-tick count is a uint8) into
  a frame flagged LOOP_OVERRUN is the firmware skipping missed ticks (it did not step for
  them; their encoder counts are in the frame's increments): replay goes on.  Any other
  gap, or `seq` going back without a BOOT frame, lost frames on the link that may have
  stepped the filter: the model's state is unknown from there, so nothing is compared
  until the next BOOT frame (`unsynced_frames`, `first_loss`), and the replay is not
  `identical`.
- **Commands.** The firmware handles commands after the tick's sample frame is queued;
  they act from the next step, and the next sample frame carries KIT_CMD_RESET_YAW (0x20)
  or KIT_CMD_RECAL (0x40): replay applies the command to the model before that frame's
  step, so a recording with commands verifies as it is. For a recording from firmware
  without those flags, an explicit list `commands=[(index, command)]` does the same:
  `index` is the position in `frames` of the frame whose tick handled the command; it is
  applied to the model after that frame, before the next step (applying a command twice
  at one place is harmless: both are idempotent).  Ping (0x12) does not touch the filter.
  Without flag or list, the first step after such a command mismatches; the mismatch's
  `hint` then says which command, applied after which frame, would explain it.

`expected` is always the model's value, `got` the kit's (the frame's).

From a log CSV written by the recorder (host/logio.py's columns plus `seq`, `kit_flags`,
`yaw_bam`, `bias_q`, `manoeuvre`, `filter_flags`; optionally `d_left`, `d_right`):
`frames_from_log(log)` rebuilds the frames, `replay_log(log_or_path, profile)` replays it.
"""
from __future__ import annotations

import copy
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from yawkit.host import logio
from yawkit.host.kit import frames as fr
from yawkit.host.spec.fixed import FixedFilter, FixedStep
from yawkit.host.spec.profile import Profile

# Output fields compared: SampleFrame attribute -> FixedStep attribute.
COMPARED = (("yaw_bam", "yaw_bam"), ("bias_q", "bias_q"), ("manoeuvre", "manoeuvre"),
            ("filter_flags", "flags"))
FIELDS = tuple(name for name, _ in COMPARED)
# ... and of a method with the heading's sigma (frames.SD_METHODS), the sigma too.
SD_FIELD = "yaw_sd_q16"
COMPARED_SD = COMPARED + ((SD_FIELD, SD_FIELD),)
FIELDS_SD = FIELDS + (SD_FIELD,)
# Columns a recorder CSV has on top of the log CSV's (host/logio.py); a recording of a
# method with a sigma has SD_FIELD too.
RECORD_COLUMNS = ("seq", "kit_flags", "yaw_bam", "bias_q", "manoeuvre", "filter_flags")

COMMAND_NAMES = {"reset-yaw": fr.CMD_RESET_YAW, "recalibrate": fr.CMD_RECALIBRATE,
                 "ping": fr.CMD_PING}
_NAME_OF = {code: name for name, code in COMMAND_NAMES.items()}

def compared(method: str | None) -> tuple[tuple[str, str], ...]:
    """The output fields replay compares for a method: (SampleFrame attribute, the model's
    step attribute); with the sigma for a method that has one."""
    return COMPARED_SD if fr.method_has_sd(method) else COMPARED


def fixed_model(profile: Profile, method: str | None = None):
    """The fixed-point model (the specification) of the method (default: the profile's):
    gyro-odometry's GyroOdometryFixedFilter, any other FixedFilter (which gives zaru's)."""
    if (method or profile.filter.method) == "gyro-odometry":
        from yawkit.host.spec.gyro_odometry_fixed import GyroOdometryFixedFilter

        return GyroOdometryFixedFilter(profile)
    return FixedFilter(profile, method)


class ReplayError(ValueError):
    """Input replay cannot use (a bad command list, a CSV without the recorder's columns)."""


@dataclass(frozen=True)
class Mismatch:
    """One output field of one frame that differs from the model."""
    index: int              # position of the frame in the list replayed
    seq: int                # its sequence number
    step: int | None        # number of the model step (0-based over the replay), None: held
    field: str              # yaw_bam, bias_q, manoeuvre, filter_flags or yaw_sd_q16
    expected: int           # the model's value
    got: int                # the kit's value (the frame's)
    hint: str = ""          # a command that would explain it, when one does

    @property
    def held(self) -> bool:
        """A NO_SAMPLE frame whose outputs are not the held ones."""
        return self.step is None

    def describe(self) -> str:
        where = (f"held outputs of NO_SAMPLE frame {self.index}" if self.held
                 else f"step {self.step} (frame {self.index}")
        where += f", seq {self.seq}" + ("" if self.held else ")")
        text = f"{where}: {self.field} expected {_fmt(self.field, self.expected)}, got " \
               f"{_fmt(self.field, self.got)}"
        return text + (f" ({self.hint})" if self.hint else "")


@dataclass(frozen=True)
class Loss:
    """Where the replay lost track: frames missing before frame `index`."""
    index: int
    seq: int
    missing: int            # frames missing by seq (2^31 and more: seq went back without BOOT)


@dataclass
class ReplayResult:
    frames: int = 0                 # sample frames given
    steps: int = 0                  # frames that stepped the model and were compared
    skipped: int = 0                # NO_SAMPLE frames (held outputs compared)
    mismatched_steps: int = 0       # stepped frames with at least one differing field
    held_mismatches: int = 0        # NO_SAMPLE frames whose outputs are not the held ones
    first_mismatch: Mismatch | None = None
    resets: int = 0                 # BOOT frames: the model restarted from power-on
    kept: int = 0                   # BOOT frames after which the kit kept its filter state
    #                                 (a watchdog or brown-out reset): the model goes on
    kept_unknown: int = 0           # ... kept a state this recording does not show
    leading_frames: int = 0         # frames before the first BOOT frame, not compared
    unsynced_frames: int = 0        # frames after a loss until the next BOOT, not compared
    first_loss: Loss | None = None
    lost_frames: int = 0            # frames missing by seq (not explained by LOOP_OVERRUN)
    overrun_skipped: int = 0        # ticks the firmware skipped after LOOP_OVERRUN
    commands_applied: int = 0       # reset-yaw / recalibrate applied from the command list
    commands_flagged: int = 0       # ... applied because a frame's kit flags said so
    span_frames: int = 0            # frames whose step covered more than their own periods
    span_periods: int = 0           # ... the NO_SAMPLE periods before them they covered
    span_errors: int = 0            # spans that are not the NO_SAMPLE periods before them
    first_span_error: int | None = None     # index of the first such frame
    lost_periods: int = 0           # NO_SAMPLE periods between two steps no span covered
    mismatch_counts: dict[str, int] = field(default_factory=dict)   # per field

    @property
    def mismatches(self) -> int:
        return self.mismatched_steps + self.held_mismatches

    @property
    def identical(self) -> bool:
        """Every frame from the first BOOT on was compared and matched, and there was at
        least one step to compare."""
        return (self.steps > 0 and self.mismatches == 0 and self.unsynced_frames == 0
                and self.span_errors == 0)

    def summary(self) -> str:
        if self.identical:
            text = f"bit-identical over {self.steps} steps"
        elif self.first_mismatch is not None:
            text = (f"MISMATCH at {self.first_mismatch.describe()}; "
                    f"{self.mismatched_steps} of {self.steps} steps differ"
                    + (f", {self.held_mismatches} held-output mismatches"
                       if self.held_mismatches else ""))
        elif self.span_errors:
            text = (f"SPAN MISMATCH at frame {self.first_span_error}: its span is not the "
                    f"NO_SAMPLE periods right before it; {self.span_errors} such frames")
        elif self.steps == 0:
            text = "nothing compared: no frame stepped the filter after a BOOT frame"
        else:
            text = f"identical over {self.steps} steps, but not verified to the end"
        parts = [f"{self.frames} sample frames", f"{self.skipped} skipped (NO_SAMPLE)"]
        if self.resets:
            parts.append(f"{self.resets} BOOT")
        if self.kept:
            parts.append(f"{self.kept} kept the filter's state over the reset")
        if self.kept_unknown:
            parts.append(f"{self.kept_unknown} kept a state from frames not received: not "
                         "compared to the next power-on")
        if self.leading_frames:
            parts.append(f"{self.leading_frames} before the first BOOT frame not compared")
        if self.first_loss is not None:
            loss = self.first_loss
            parts.append(f"{self.lost_frames} lost (first before frame {loss.index}, seq "
                         f"{loss.seq}); {self.unsynced_frames} frames after a loss not "
                         "compared")
        if self.overrun_skipped:
            parts.append(f"{self.overrun_skipped} ticks skipped by LOOP_OVERRUN")
        if self.commands_applied:
            parts.append(f"{self.commands_applied} commands applied")
        if self.commands_flagged:
            parts.append(f"{self.commands_flagged} commands replayed from the kit flags")
        if self.span_errors:
            parts.append(f"{self.span_errors} spans not the NO_SAMPLE periods right before "
                         f"them (first at frame {self.first_span_error})")
        if self.span_frames:
            parts.append(f"{self.span_frames} steps over a gap covered {self.span_periods} "
                         "NO_SAMPLE periods")
        if self.lost_periods:
            parts.append(f"{self.lost_periods} NO_SAMPLE periods between steps lost their "
                         "rotation (samples dropped)")
        return f"{text} ({', '.join(parts)})"


def _fmt(name: str, value: int) -> str:
    if name == "yaw_bam":
        signed = value - (1 << 32) if value >= 1 << 31 else value
        return f"0x{value:08x} ({signed * 360.0 / (1 << 32):+.4f} deg)"
    if name == "filter_flags":
        return f"0x{value:02x}"
    if name == SD_FIELD:
        return f"{value} ({value / 65536:.4f} deg)"
    return str(value)


def command_code(command: int | str) -> int:
    """0x10/0x11/0x12 from a code or a name (reset-yaw, recalibrate, ping)."""
    if isinstance(command, str):
        key = command.strip().lower().replace("_", "-")
        if key in COMMAND_NAMES:
            return COMMAND_NAMES[key]
        try:
            command = int(key, 0)
        except ValueError:
            raise ReplayError(f"unknown command {command!r}; known: "
                              + ", ".join(COMMAND_NAMES)) from None
    if command not in fr.COMMANDS:
        raise ReplayError(f"unknown command 0x{command:02X}; known: " + ", ".join(
            f"0x{c:02X} {_NAME_OF[c]}" for c in fr.COMMANDS))
    return int(command)


def _commands_by_index(commands: Iterable[tuple[int, int | str]], n: int) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for item in commands:
        try:
            index, command = item
        except (TypeError, ValueError):
            raise ReplayError(f"command {item!r}: expected (frame index, command)") from None
        if not isinstance(index, (int, np.integer)) or not 0 <= index < n:
            raise ReplayError(f"command {item!r}: frame index must be in [0, {n - 1}]")
        out.setdefault(int(index), []).append(command_code(command))
    return out


def _apply(filt: FixedFilter, command: int) -> bool:
    """Apply a command to the model as handle_commands() does; True if it touched it."""
    if command == fr.CMD_RESET_YAW:
        filt.reset_yaw()
    elif command == fr.CMD_RECALIBRATE:
        filt.recalibrate()
    else:
        return False
    return True


def _outputs(step: FixedStep) -> tuple[int, ...]:
    """A model step's compared outputs (with the sigma where the step has one)."""
    pairs = COMPARED_SD if hasattr(step, SD_FIELD) else COMPARED
    return tuple(int(getattr(step, attr)) for _, attr in pairs)


def _frame_outputs(frame: fr.SampleFrame) -> tuple[int, ...]:
    """A frame's compared outputs (with the sigma where the frame has one)."""
    return tuple(int(getattr(frame, name)) for name in (FIELDS_SD if frame.has_sd else FIELDS))


def _frame_inputs(frame: fr.SampleFrame) -> tuple[int, int, int, int]:
    """A frame's inputs, in FixedFilter.step's order (gyro_z, d_left, d_right, temp)."""
    return (frame.gyro_z, frame.d_left, frame.d_right, frame.temp)


def _boot_kind(f: fr.SampleFrame, synced: bool, held: tuple, last_in: tuple | None) -> str:
    """What a BOOT frame is: 'fresh' (a power-on: the model restarts), 'kept' (the kit
    went on from its last step, whose frame the model has stepped), 'step' (it went on
    from a step whose frame was lost: the BOOT frame repeats it, so the model steps it)
    or 'unknown' (a state kept from frames the model has not seen)."""
    if not f.kept:
        return "fresh"
    if not synced:
        return "unknown"
    if _frame_outputs(f) == held and _frame_inputs(f) == last_in:
        return "kept"
    return "step"


def _hint(before: FixedFilter, frame: fr.SampleFrame, prev_index: int) -> str:
    """Which command, handled in the tick of frame prev_index, would make frame match."""
    got = _frame_outputs(frame)
    for code in (fr.CMD_RESET_YAW, fr.CMD_RECALIBRATE):
        trial = copy.deepcopy(before)
        _apply(trial, code)
        if _outputs(trial.step(frame.gyro_z, frame.d_left, frame.d_right, frame.temp)) == got:
            return (f"matches a {_NAME_OF[code]} command handled after frame {prev_index}: "
                    f"commands=[({prev_index}, '{_NAME_OF[code]}')], verify --command "
                    f"{prev_index}:{_NAME_OF[code]}")
    return ""


def span_shares(total: int, n: int) -> list[int]:
    """The firmware's split of a span's encoder increments over its n steps (main.c
    span_share): the quotient truncated toward zero, one count more in the total's
    direction for the first |remainder| steps; they add up to the total."""
    q = abs(total) // n * (1 if total >= 0 else -1)
    rem = total - q * n
    return [q + (1 if i < rem else 0) - (1 if i < -rem else 0) for i in range(n)]


def _int16(v: int) -> int:
    return ((v + 0x8000) & 0xFFFF) - 0x8000


class _Spans:
    """The NO_SAMPLE frames since the last step, for the span of the next one: their
    periods and encoder increments, newest last (at most 255 periods are kept: no span is
    longer)."""

    def __init__(self) -> None:
        self.pending: list[tuple[int, int, int]] = []      # (periods, d_left, d_right)
        self.periods = 0

    def clear(self) -> None:
        self.pending.clear()
        self.periods = 0

    def no_sample(self, periods: int, d_left: int, d_right: int) -> None:
        self.pending.append((periods, d_left, d_right))
        self.periods += periods
        while self.periods - self.pending[0][0] >= 255:
            self.periods -= self.pending.pop(0)[0]

    def take(self, f: fr.SampleFrame, periods: int) -> tuple[list[tuple[int, int, int, int]] | None, int]:
        """The model's steps for stepped frame f of `periods` periods: (inputs of each
        step, NO_SAMPLE periods before it that no span covers), or (None, 0) when its span
        cannot be those periods. Clears the pending frames."""
        span = f.span
        if span <= 1:
            lost = self.periods
            self.clear()
            return [(f.gyro_z, f.d_left, f.d_right, f.temp)], lost
        need, left, right = span - periods, f.d_left, f.d_right
        used = 0
        while need > 0 and used < len(self.pending):
            p, dl, dr = self.pending[-1 - used]
            need -= p
            left, right = left + dl, right + dr
            used += 1
        if need != 0:
            self.clear()
            return None, 0
        lost = self.periods - (span - periods)
        self.clear()
        steps = zip(span_shares(_int16(left), span), span_shares(_int16(right), span))
        return [(f.gyro_z, dl, dr, f.temp) for dl, dr in steps], lost


class _Feeder:
    """The model side of a replay: power-on at BOOT frames, sync tracking by seq, steps and
    commands.  replay() compares what it gives; _model_before() rebuilds its state."""

    def __init__(self, profile: Profile, method: str | None, assume_boot: bool):
        self.filt = fixed_model(profile, method)
        self.synced = self.seen_boot = bool(assume_boot)
        self.zeros = (0,) * len(compared(method or profile.filter.method))
        self.held = self.zeros
        self.last_in: tuple[int, int, int, int] | None = None   # the last step's inputs
        self.last_seq: int | None = None
        self.gap = 0                # seq gap before the current frame
        self.overrun_gap = False    # ... explained by LOOP_OVERRUN
        self.spans = _Spans()

    def frame(self, f: fr.SampleFrame) -> str:
        """Take frame f; returns 'leading', 'unsynced', 'step' (call step()) or 'held'."""
        self.gap, self.overrun_gap = 0, False
        boot_step = False
        if f.kit_flags & fr.KIT_BOOT:
            kind = _boot_kind(f, self.synced and self.seen_boot, self.held, self.last_in)
            if kind in ("fresh", "unknown"):
                self.filt.reset()
                self.held = self.zeros
                self.last_in = None
                self.synced = kind == "fresh"
            boot_step = kind == "step"
            self.seen_boot = True
            self.spans.clear()
        elif self.last_seq is not None:
            gap = (fr.seq_step(f.seq, self.last_seq) - 1) & fr.SEQ_MASK
            if gap and gap <= fr.MAX_OVERRUN_SKIP and f.kit_flags & fr.KIT_LOOP_OVERRUN:
                self.gap, self.overrun_gap = gap, True
            elif gap:
                self.gap = gap
                self.synced = False
                self.spans.clear()
        self.last_seq = f.seq
        if not self.seen_boot:
            return "leading"
        if not self.synced:
            return "unsynced"
        if f.has_sample or boot_step:
            return "step"
        self.spans.no_sample(self.gap + 1, f.d_left, f.d_right)
        return "held"

    def step(self, f: fr.SampleFrame) -> tuple[int, ...]:
        steps, _ = self.spans.take(f, self.gap + 1)
        for inputs in steps or [_frame_inputs(f)]:
            self.held = _outputs(self.filt.step(*inputs))
            self.last_in = inputs
        return self.held

    def command(self, code: int) -> bool:
        return self.synced and self.seen_boot and _apply(self.filt, code)


def _model_before(frames: SampleFrames, is_sample: np.ndarray | None, stop: int,
                  pending: dict[int, list[int]], profile: Profile, method: str | None,
                  assume_boot: bool) -> FixedFilter:
    """The model's state just before the step of frames[stop] (replayed again, through the
    Python model: copying the state at every step would cost more than the steps)."""
    feeder = _Feeder(profile, method, assume_boot)
    for i, f in enumerate(frames[:stop + 1]):
        if (is_sample is None or is_sample[i]) and feeder.frame(f) == "step" and i < stop:
            feeder.step(f)
        if i < stop:
            for code in pending.get(i, ()):
                feeder.command(code)
    return feeder.filt


# --------------------------------------------------------------------------- columns
# The fields of a sample frame, in payload order, and the array types that hold them (the
# payload's own: 23 bytes a frame, where a SampleFrame object takes about 10 times that).
COLUMNS = ("seq", "kit_flags", "gyro_z", "temp", "d_left", "d_right", "yaw_bam", "bias_q",
           "manoeuvre", "filter_flags", "span")
# Optional columns: the heading's sigma (frames that carry it), and, only where some frames
# carry it and others do not, which do (SD_MASK).
SD_MASK = "has_sd"
OPTIONAL_COLUMNS = (SD_FIELD, SD_MASK)
DTYPES = {"seq": np.uint32, "kit_flags": np.uint8, "gyro_z": np.int16, "temp": np.int16,
          "d_left": np.int16, "d_right": np.int16, "yaw_bam": np.uint32, "bias_q": np.int32,
          "manoeuvre": np.uint8, "filter_flags": np.uint8, "span": np.uint8,
          SD_FIELD: np.uint32, SD_MASK: np.bool_}
BLOCK = 1 << 16          # frames handled at a time (replay, the checks)


class SampleFrames(Sequence[fr.SampleFrame]):
    """Sample frames held as one numpy array per field (`columns`, COLUMNS, DTYPES). A
    sequence of SampleFrame: an item is made when it is asked for, so a day of frames
    (4.3 M) takes 100 MB, not gigabytes of Python objects.  Frames with the heading's sigma
    have the column yaw_sd_q16 too (`has_sd`); a mix of frames with and without it (no kit
    sends that: replay refuses it) also has_sd, True where a frame has it."""

    def __init__(self, columns: dict[str, np.ndarray]):
        if "span" not in columns:       # columns of frames before spans: every span 1
            n = len(next(iter(columns.values()))) if columns else 0
            spans: dict[str, np.ndarray] = {**columns, "span": np.ones(n, dtype=np.uint8)}
            columns = spans
        names = COLUMNS + tuple(name for name in OPTIONAL_COLUMNS if name in columns)
        if SD_MASK in columns and SD_FIELD not in columns:
            raise ValueError(f"column {SD_MASK} without {SD_FIELD}")
        self.columns: dict[str, np.ndarray] = {
            name: np.asarray(columns[name], dtype=DTYPES[name]) for name in names}
        lengths = {len(a) for a in self.columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns of different lengths {sorted(lengths)}")
        self._n = lengths.pop() if lengths else 0

    @property
    def has_sd(self) -> bool:
        """Frames carry the heading's sigma (all of them, unless column has_sd says which)."""
        return SD_FIELD in self.columns

    def _sd(self, values: list[int], lo: int, hi: int) -> list[int | None]:
        """The sigma of frames lo..hi (None where a frame has none) from their column."""
        mask = self.columns.get(SD_MASK)
        if mask is None:
            return values                               # type: ignore[return-value]
        return [v if m else None for v, m in zip(values, mask[lo:hi].tolist())]

    @classmethod
    def from_frames(cls, frames: Iterable[fr.SampleFrame]) -> SampleFrames:
        builder = SampleFramesBuilder()
        builder.extend(frames)
        return builder.build()

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index):
        if isinstance(index, slice):
            return SampleFrames({name: a[index] for name, a in self.columns.items()})
        i = int(index)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(f"sample frame {index} of {self._n}")
        sd = None
        if self.has_sd:
            sd = self._sd([int(self.columns[SD_FIELD][i])], i, i + 1)[0]
        return fr.SampleFrame(*(int(self.columns[name][i]) for name in COLUMNS), sd)

    def __iter__(self):
        for lo in range(0, self._n, BLOCK):
            hi = min(lo + BLOCK, self._n)
            cols = [self.columns[name][lo:hi].tolist() for name in COLUMNS]
            cols.append(self._sd(self.columns[SD_FIELD][lo:hi].tolist(), lo, hi)
                        if self.has_sd else [None] * (hi - lo))
            yield from (fr.SampleFrame(*row) for row in zip(*cols))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, SampleFrames):
            return len(self) == len(other) and self.columns.keys() == other.columns.keys() \
                and all(np.array_equal(a, other.columns[n]) for n, a in self.columns.items())
        if isinstance(other, Sequence):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other))
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"SampleFrames({self._n} frames)"

    def ints(self, name: str, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """A column (or its frames lo..hi) as int64."""
        return self.columns[name][lo:hi].astype(np.int64)


class SampleFramesBuilder:
    """SampleFrames made a block at a time (the decoder's frames of each block of bytes),
    so that only one block of frame objects lives at once."""

    _NAMES = COLUMNS + OPTIONAL_COLUMNS

    def __init__(self) -> None:
        self._parts: dict[str, list[np.ndarray]] = {name: [] for name in self._NAMES}
        self.count = 0
        self.with_sd = 0            # frames with the heading's sigma

    def extend(self, frames: Iterable[fr.SampleFrame]) -> None:
        rows = [(f.seq, f.kit_flags, f.gyro_z, f.temp, f.d_left, f.d_right, f.yaw_bam,
                 f.bias_q, f.manoeuvre, f.filter_flags, f.span,
                 f.yaw_sd_q16 or 0, f.yaw_sd_q16 is not None) for f in frames]
        if not rows:
            return
        for name, values in zip(self._NAMES, zip(*rows)):
            self._parts[name].append(np.array(values, dtype=DTYPES[name]))
        self.with_sd += int(self._parts[SD_MASK][-1].sum())
        self.count += len(rows)

    def build(self) -> SampleFrames:
        """The frames so far (the sigma's column only where frames carry one, the mask
        only where some do not)."""
        names = COLUMNS + ((SD_FIELD,) if self.with_sd else ()) \
            + ((SD_MASK,) if 0 < self.with_sd < self.count else ())
        cols = {name: (np.concatenate(self._parts[name]) if self._parts[name]
                       else np.zeros(0, DTYPES[name])) for name in names}
        self._parts = {name: [] for name in self._NAMES}
        self.count = self.with_sd = 0
        return SampleFrames(cols)


def _as_columns(frames: Sequence[fr.Frame] | SampleFrames) -> tuple[SampleFrames, np.ndarray | None]:
    """The frames as columns, and which positions are sample frames (None: all): other
    frames (replies) keep their index with zero fields."""
    if isinstance(frames, SampleFrames):
        return frames, None
    frames = list(frames)
    is_sample = np.array([isinstance(f, fr.SampleFrame) for f in frames], dtype=bool)
    # other frames take the sigma (0) where the sample frames have one: no mix from them
    sd = 0 if any(isinstance(f, fr.SampleFrame) and f.has_sd for f in frames) else None
    zero = fr.SampleFrame(yaw_sd_q16=sd)
    cols = SampleFrames.from_frames(f if isinstance(f, fr.SampleFrame) else zero for f in frames)
    return cols, (None if is_sample.all() else is_sample)


def check_sd(frames: SampleFrames, is_sample: np.ndarray | None, method: str | None) -> None:
    """ReplayError naming the first sample frame that has the heading's sigma for a
    method without one, or has none for a method with one (frames.SD_METHODS)."""
    want = fr.method_has_sd(method)
    if not len(frames) or (frames.has_sd == want and SD_MASK not in frames.columns):
        return
    wrong = np.ones(len(frames), dtype=bool) if not frames.has_sd else \
        frames.columns.get(SD_MASK, np.ones(len(frames), dtype=bool)) != want
    if is_sample is not None:
        wrong &= is_sample
    hits = np.flatnonzero(wrong)
    if not hits.size:
        return
    i = int(hits[0])
    f = frames[i]
    size = fr.OVERHEAD + len(f.payload())
    if want:
        raise ReplayError(
            f"frame {i} (seq {f.seq}) has no sigma (a {size}-byte frame), but {method} sends "
            f"the heading's sigma in every sample frame ({fr.sample_frame_bytes(method)} "
            "bytes): the kit runs the firmware of a method without one; verify with the "
            "profile it was built from")
    raise ReplayError(
        f"frame {i} (seq {f.seq}) carries the heading's sigma (a {size}-byte frame), but "
        f"{method} has none ({fr.sample_frame_bytes(method)}-byte frames): the kit runs "
        f"the firmware of a method with a sigma ({', '.join(fr.SD_METHODS)}); verify with "
        "the profile it was built from")


# --------------------------------------------------------------------------- the model
PURE_PYTHON_ENV = "YAWKIT_PURE_PYTHON"      # as host/compare/peers.py: run the Python


class _PythonModel:
    """host/spec/fixed.py's FixedFilter (gyro-odometry's GyroOdometryFixedFilter), stepped a
    frame at a time (the specification)."""

    def __init__(self, profile: Profile, method: str | None):
        self.filt = fixed_model(profile, method)
        self.n = len(compared(method or profile.filter.method))

    def reset(self) -> None:
        self.filt.reset()

    def reset_yaw(self) -> None:
        self.filt.reset_yaw()

    def recalibrate(self) -> None:
        self.filt.recalibrate()

    def run(self, gyro: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
            temp: np.ndarray) -> tuple[np.ndarray, ...]:
        out = [_outputs(self.filt.step(*args)) for args in
               zip(gyro.tolist(), d_left.tolist(), d_right.tolist(), temp.tolist())]
        return tuple(np.array([o[k] for o in out], dtype=np.int64) for k in range(self.n))


class _NativeModel:
    """The generated filter C (yawkit.codegen.native, bit-identical to FixedFilter: tested)
    over a block of frames at a time."""

    def __init__(self, native_filter):
        self.nf = native_filter

    def reset(self) -> None:
        self.nf.reset()

    def reset_yaw(self) -> None:
        self.nf.reset_yaw()

    def recalibrate(self) -> None:
        self.nf.recalibrate()

    def run(self, gyro: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
            temp: np.ndarray) -> tuple[np.ndarray, ...]:
        trace = self.nf.run_int16(*(np.ascontiguousarray(a, dtype=np.int16)
                                    for a in (gyro, d_left, d_right, temp)))
        return tuple(getattr(trace, attr) for _, attr in COMPARED)


class _NativeOdoModel(_NativeModel):
    """gyro-odometry's generated C core (yawkit.codegen.native.NativeOdoFilter,
    bit-identical to GyroOdometryFixedFilter: tested), a block of frames at a time."""

    def run(self, gyro: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
            temp: np.ndarray) -> tuple[np.ndarray, ...]:
        outs = self.nf.run_arrays(gyro, d_left, d_right, temp)
        return tuple(outs[attr].astype(np.int64) for _, attr in COMPARED_SD)


_natives: dict[tuple[str, str | None], object] = {}


def _model(profile: Profile, method: str | None) -> _PythonModel | _NativeModel:
    """The native build of the model where it can be made, else the Python model."""
    if os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0"):
        return _PythonModel(profile, method)
    method = method or profile.filter.method
    odo = method == "gyro-odometry"
    key = (profile.to_toml(), method)
    built = _natives.get(key)
    if built is None:
        reason: Exception | None = None
        try:
            from yawkit.codegen import native
        except ImportError as exc:              # no cffi: the Python model
            reason = exc
        else:
            try:
                built = native.build_odo(profile) if odo else \
                    native.build_native(profile, method)
            except native.NativeBuildError as exc:     # no compiler, no writable cache
                reason = exc
        if reason is not None:
            built = False
            warnings.warn(f"the compiled fixed model is not available ({reason}); verify "
                          "replays through the Python model instead (the same results, "
                          f"slower; {PURE_PYTHON_ENV}=1 says so without this warning)",
                          RuntimeWarning, stacklevel=2)
        _natives[key] = built
    if built is False:
        return _PythonModel(profile, method)
    built.reset()               # type: ignore[attr-defined]
    return _NativeOdoModel(built) if odo else _NativeModel(built)


# --------------------------------------------------------------------------- replay

def replay(frames: Sequence[fr.Frame] | SampleFrames, profile: Profile, *,
           commands: Iterable[tuple[int, int | str]] = (), method: str | None = None,
           assume_boot: bool = False) -> ReplayResult:
    """Feed the frames' raw inputs through the fixed-point model (yawkit.host.spec.fixed's
    FixedFilter; its native build, bit-identical, where it can be made) and compare every
    output field with the frame (module docstring for the rules).

    frames: in arrival order, a list or SampleFrames; anything that is not a SampleFrame
    (replies) is passed over but keeps its index.  commands: [(index, command)], command a
    code or a name; applied after frame `index`.  method: the filter method (default: the
    profile's, which the firmware is built with).  assume_boot: the first frame is the
    first after a reset.  The frames of a method with the heading's sigma
    (frames.SD_METHODS) carry it, and it is compared too; a frame with a sigma for a method
    without one, or without for one with, is a ReplayError naming the frame.

    The frames are taken a block at a time; the steps between two events (a BOOT frame, a
    command, a NO_SAMPLE frame) run through the model as one batch and are compared as
    arrays."""
    cols, is_sample = _as_columns(frames)
    n = len(cols)
    method = method or profile.filter.method
    check_sd(cols, is_sample, method)
    fields = tuple(name for name, _ in compared(method))
    zeros = (0,) * len(fields)
    pending = _commands_by_index(commands, n)
    model = _model(profile, method)
    res = ReplayResult()
    counts = {name: 0 for name in fields}
    synced = seen_boot = bool(assume_boot)
    held = zeros
    last_in: tuple[int, int, int, int] | None = None     # the last step's inputs
    last_seq: int | None = None
    prev_index = -1
    first: tuple | None = None      # (index, step, expected, got, index before)
    batch: list[tuple[int, int]] = []       # (frame index, index before) of pending steps
    batch_step0 = 0
    spans_in: dict[int, list[tuple[int, int, int, int]]] = {}   # batch position -> the
    #                                         model's steps of a span frame
    spans = _Spans()
    stepped = False                 # a step since the last BOOT (lost periods count after it)

    def flush() -> None:
        nonlocal held, first
        if not batch:
            return
        idx = np.fromiter((i for i, _ in batch), dtype=np.int64, count=len(batch))
        inputs = [cols.columns[name][idx] for name in ("gyro_z", "d_left", "d_right", "temp")]
        if spans_in:                # a span frame is several steps; compare after its last
            rows: list[tuple[int, int, int, int]] = []
            last = np.zeros(len(batch), dtype=np.int64)
            plain = zip(*(a.tolist() for a in inputs))
            for b, row in enumerate(plain):
                rows.extend(spans_in.get(b, (row,)))
                last[b] = len(rows) - 1
            inputs = [np.array(col, dtype=np.int64) for col in zip(*rows)]
            expected = tuple(e[last] for e in model.run(*inputs))
            spans_in.clear()
        else:
            expected = model.run(*inputs)
        got = [cols.columns[name][idx].astype(np.int64) for name in fields]
        differ = np.zeros(len(idx), dtype=bool)
        for name, e, g in zip(fields, expected, got):
            d = e != g
            counts[name] += int(d.sum())
            differ |= d
        res.mismatched_steps += int(differ.sum())
        if first is None and differ.any():
            k = int(np.argmax(differ))
            first = (batch[k][0], batch_step0 + k, tuple(int(e[k]) for e in expected),
                     tuple(int(g[k]) for g in got), batch[k][1])
        held = tuple(int(e[-1]) for e in expected)
        batch.clear()

    def command(code: int) -> bool:
        if not (synced and seen_boot) or code not in (fr.CMD_RESET_YAW, fr.CMD_RECALIBRATE):
            return False
        flush()
        if code == fr.CMD_RESET_YAW:
            model.reset_yaw()
        else:
            model.recalibrate()
        return True

    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        seqs = cols.columns["seq"][lo:hi].tolist()
        kits = cols.columns["kit_flags"][lo:hi].tolist()
        samples = is_sample[lo:hi].tolist() if is_sample is not None else None
        outs = None
        for j in range(hi - lo):
            i = lo + j
            if samples is None or samples[j]:
                seq, k = seqs[j], kits[j]
                res.frames += 1
                # Commands the kit applied after the previous tick ride on this frame's flags.
                if not k & fr.KIT_BOOT:
                    if k & fr.KIT_CMD_RESET_YAW and command(fr.CMD_RESET_YAW):
                        res.commands_flagged += 1
                    if k & fr.KIT_CMD_RECAL and command(fr.CMD_RECALIBRATE):
                        res.commands_flagged += 1
                was_synced = synced
                boot_step = False
                own = 1                     # periods of this frame
                if k & fr.KIT_BOOT:
                    flush()
                    spans.clear()
                    stepped = False
                    res.resets += 1
                    kind = _boot_kind(cols[i], synced and seen_boot, held, last_in)
                    if kind in ("fresh", "unknown"):
                        model.reset()
                        held = zeros
                        last_in = None
                        synced = kind == "fresh"
                        res.kept_unknown += kind == "unknown"
                    else:                           # the kit went on from its last step
                        res.kept += 1
                        boot_step = kind == "step"  # ... whose frame was lost: step it
                    seen_boot = True
                elif last_seq is not None:
                    gap = (fr.seq_step(seq, last_seq) - 1) & fr.SEQ_MASK
                    if gap and gap <= fr.MAX_OVERRUN_SKIP and k & fr.KIT_LOOP_OVERRUN:
                        res.overrun_skipped += gap
                        own += gap
                    elif gap:
                        synced = False
                        spans.clear()
                        res.lost_frames += gap if gap < fr.SEQ_BACKWARDS else 1
                        if was_synced and seen_boot and res.first_loss is None:
                            res.first_loss = Loss(i, seq, gap)
                last_seq = seq
                if not seen_boot:
                    res.leading_frames += 1
                elif not synced:
                    res.unsynced_frames += 1
                elif not k & fr.KIT_NO_SAMPLE or boot_step:
                    if not batch:
                        batch_step0 = res.steps
                    last_in = (int(cols.columns["gyro_z"][i]), int(cols.columns["d_left"][i]),
                               int(cols.columns["d_right"][i]), int(cols.columns["temp"][i]))
                    span = int(cols.columns["span"][i])
                    if span != 1 or spans.periods:
                        steps, lost = spans.take(cols[i], own)
                        if steps is None:
                            res.span_errors += 1
                            if res.first_span_error is None:
                                res.first_span_error = i
                        else:
                            res.lost_periods += lost if stepped else 0
                            if span != 1:
                                res.span_frames += 1
                                res.span_periods += span - own
                                spans_in[len(batch)] = steps
                                last_in = steps[-1]
                    batch.append((i, prev_index))
                    res.steps += 1
                    stepped = True
                else:
                    flush()
                    spans.no_sample(own, int(cols.columns["d_left"][i]),
                                    int(cols.columns["d_right"][i]))
                    res.skipped += 1
                    if outs is None:
                        outs = [cols.columns[name][lo:hi].tolist() for name in fields]
                    got = tuple(o[j] for o in outs)
                    if held != got:
                        res.held_mismatches += 1
                        for name, e, g in zip(fields, held, got):
                            counts[name] += e != g
                        if first is None:
                            first = (i, None, held, got, prev_index)
                prev_index = i
            for code in pending.get(i, ()):
                if command(code):
                    res.commands_applied += 1
        flush()
    res.mismatch_counts = counts
    if first is not None:
        i, step, expected, got, before_index = first
        name, e, g = next((n, e, g) for n, e, g in zip(fields, expected, got) if e != g)
        hint = ""
        f = cols[i]
        if step is not None:
            hint = _hint(_model_before(cols, is_sample, i, pending, profile, method,
                                       assume_boot), f, before_index)
        res.first_mismatch = Mismatch(i, f.seq, step, name, e, g, hint)
    return res


# --------------------------------------------------------------------------- log CSV

def frames_from_log(log: logio.Log) -> SampleFrames:
    """The sample frames of a recorder CSV: Log.extra must hold `seq`, `kit_flags`,
    `yaw_bam`, `bias_q`, `manoeuvre`, `filter_flags`, and may hold `span` (1 when absent: a
    recording before spans) and `yaw_sd_q16` (the heading's sigma of a method that has one:
    the frames then carry it); other extras, e.g. `yaw_deg`, are ignored.  The increments come from `d_left`/`d_right` columns if present, else from
    the cumulative counts as `yawkit record` writes them (host/kit/recorder.py Recorder: the
    sums of the frames' increments from 0 before the first row, so the first row's
    increment is its count; a lost frame has no row and its ticks are in no count)."""
    missing = [c for c in RECORD_COLUMNS if c not in log.extra]
    if missing:
        raise ReplayError(f"{log.source}: not a kit recording: missing column(s) "
                          f"{', '.join(missing)} (a recorder CSV has the log columns plus "
                          f"{', '.join(RECORD_COLUMNS)})")
    if "d_left" in log.extra and "d_right" in log.extra:
        d_left, d_right = log.extra["d_left"], log.extra["d_right"]
    else:
        d_left = np.diff(log.enc_left, prepend=0)
        d_right = np.diff(log.enc_right, prepend=0)
    temp = log.temp if log.temp is not None else np.zeros(len(log), dtype=np.int64)
    cols = {"seq": log.extra["seq"], "kit_flags": log.extra["kit_flags"],
            "gyro_z": log.gyro_z, "temp": temp, "d_left": d_left, "d_right": d_right,
            "yaw_bam": log.extra["yaw_bam"], "bias_q": log.extra["bias_q"],
            "manoeuvre": log.extra["manoeuvre"], "filter_flags": log.extra["filter_flags"],
            "span": log.extra.get("span", np.ones(len(log), dtype=np.int64))}
    if SD_FIELD in log.extra:
        cols[SD_FIELD] = log.extra[SD_FIELD]
    limits = {"seq": (0, fr.SEQ_MASK), "kit_flags": (0, 0xFF), "gyro_z": (-32768, 32767),
              "temp": (-32768, 32767), "d_left": (-32768, 32767), "d_right": (-32768, 32767),
              "yaw_bam": (0, 0xFFFFFFFF), "bias_q": (-(1 << 31), (1 << 31) - 1),
              "manoeuvre": (0, 0xFF), "filter_flags": (0, 0xFF), "span": (0, 0xFF),
              SD_FIELD: (0, 0xFFFFFFFF)}
    ints: dict[str, np.ndarray] = {}
    for name, values in cols.items():
        arr = np.asarray(values)
        if arr.dtype.kind not in "biuf":       # yawkit.host.logio keeps a non-numeric column as text
            i = next(i for i, cell in enumerate(arr.tolist()) if not _is_number(cell))
            raise ReplayError(f"{log.source}:{log.line_of(i)}: column '{name}': "
                              f"{arr[i]!r} is not a number")
        as_int = np.rint(arr.astype(float)).astype(np.int64) if arr.dtype.kind == "f" else \
            arr.astype(np.int64)
        bad = np.flatnonzero((as_int != arr) | (as_int < limits[name][0])
                             | (as_int > limits[name][1]))
        if bad.size:
            lo, hi = limits[name]
            raise ReplayError(f"{log.source}:{log.line_of(int(bad[0]))}: column '{name}': "
                              f"{arr[bad[0]].item()!r} is not a whole number in [{lo}, {hi}]")
        ints[name] = as_int.astype(DTYPES[name])
        del as_int, arr
    return SampleFrames(ints)


def _is_number(cell) -> bool:
    try:
        float(cell)
    except (TypeError, ValueError):
        return False
    return True


def replay_log(log: logio.Log | str | Path, profile: Profile, **options) -> ReplayResult:
    """replay() over a recorder CSV (a path or a Log read with yawkit.host.logio.read)."""
    if not isinstance(log, logio.Log):
        log = logio.read(log)
    return replay(frames_from_log(log), profile, **options)


__all__ = ["COLUMNS", "COMMAND_NAMES", "COMPARED_SD", "FIELDS", "FIELDS_SD", "SD_FIELD",
           "check_sd", "compared", "fixed_model", "span_shares", "SampleFrames", "SampleFramesBuilder", "Loss", "Mismatch", "RECORD_COLUMNS", "ReplayError",
           "ReplayResult", "command_code", "frames_from_log", "replay", "replay_log"]
