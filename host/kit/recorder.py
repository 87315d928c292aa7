"""Recording a kit's sample frames: the log CSV of host/logio.py plus the kit's outputs,
written so that a recording that ends at any moment (Ctrl-C, the port going away, a full
disk) leaves readable files. `yawkit record` (host/cli/record.py) drives it."""
from __future__ import annotations

import os
from pathlib import Path

from yawkit.host.kit import frames as fr
from yawkit.host.kit.clock import ClockTracker

RECORD_COLUMNS = ("t", "gyro_z", "enc_left", "enc_right", "temp", "seq", "kit_flags",
                  "yaw_bam", "bias_q", "manoeuvre", "filter_flags", "yaw_deg", "span")
# The heading's sigma [deg / 2^16], after span, in a recording of frames that carry it.
SD_COLUMN = "yaw_sd_q16"
HOST_TIME_COLUMN = "host_s"


class RecordError(ValueError):
    """A frame the recording's columns cannot hold: with the heading's sigma after frames
    without it, or without after frames with it (the kit's firmware changed method)."""


class SeqClock:
    """Unwraps the kit's 32-bit seq into a tick count that never goes backwards: across
    the wrap at 2^32 (2.7 years at 50 Hz) it keeps counting; a step forward is the ticks
    that passed (a gap of that many minus one: lost frames or loop overruns, however long
    the outage); after a kit restart (a BOOT frame, or seq going backwards) it goes on one
    tick after the last one."""

    def __init__(self) -> None:
        self.ticks: int | None = None     # unwrapped tick of the last frame
        self.last_seq: int | None = None
        self.restarts = 0
        self.gaps = 0                     # seq steps > 1 (lost frames, loop overruns)
        self.missing = 0                  # ticks in those gaps

    def advance(self, s: fr.SampleFrame) -> int:
        """The unwrapped tick of frame s (the next frame after the last one seen)."""
        if self.ticks is None or self.last_seq is None:
            ticks = s.seq
        else:
            step = fr.seq_step(s.seq, self.last_seq)
            if s.kit_flags & fr.KIT_BOOT or step == 0 or step >= fr.SEQ_BACKWARDS:
                self.restarts += 1
                step = 1
            elif step > 1:
                self.gaps += 1
                self.missing += step - 1
            ticks = self.ticks + step
        self.ticks, self.last_seq = ticks, s.seq
        return ticks


class SafeFile:
    """An output file written through os.write, for a recording that may end at any
    moment: data reaches the file at each flush(); when a write fails (disk full) a
    line-based file is cut back to its last complete line, so it stays readable."""

    def __init__(self, path: str | Path, lines: bool):
        self.path = Path(path)
        self.line_based = lines
        self.lines = 0           # newlines in the file
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self.pending = bytearray()
        self.size = 0            # bytes in the file
        self.complete = 0        # bytes up to and including the last newline written

    def append(self, data: bytes) -> None:
        self.pending += data

    def flush(self) -> None:
        """Write what is pending; OSError naming the file if a write fails."""
        while self.pending:
            try:
                n = os.write(self.fd, self.pending)
            except OSError as exc:
                self._cut()
                raise OSError(exc.errno, exc.strerror, str(self.path)) from None
            chunk = self.pending[:n]
            del self.pending[:n]
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                self.complete = self.size + nl + 1
                self.lines += chunk.count(b"\n")
            self.size += n

    def _cut(self) -> None:
        self.pending.clear()
        if self.line_based and self.size != self.complete:
            try:
                os.ftruncate(self.fd, self.complete)
                self.size = self.complete
            except OSError:
                pass

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class Recorder:
    """Sample frames -> the log CSV of host/logio.py plus the kit's outputs.

    Columns: t = tick / sample_hz with the tick unwrapped from seq (SeqClock: monotonic
    across the wrap at 2^32 and across kit restarts), gyro_z, enc_left / enc_right (the
    cumulative sum of the frames' d_left / d_right, from 0 before the first recorded
    frame), temp, then seq, kit_flags, yaw_bam, bias_q, manoeuvre, filter_flags, yaw_deg,
    span (the periods the row's step covered: 1, or more after NO_SAMPLE rows whose
    samples it took), yaw_sd_q16 (the heading's sigma [deg / 2^16]) when the frames carry
    it, and with host_times host_s (when the frame's bytes arrived, on the host's monotonic
    clock from the start of the recording: the kit's clock, host/kit/clock.py).
    yaw_sd: whether the frames carry the sigma (the column); None: as the first frame
    does, the header then written with it (RecordError for a frame that differs).
    Every sample frame is a row, NO_SAMPLE ones included (kit_flags tells; their gyro_z
    and temp are 0). A lost frame has no row: t jumps over it, and its encoder ticks are
    missing from the cumulative counts (they travelled in the lost frame)."""

    def __init__(self, csv_path: str | Path, sample_hz: int,
                 raw_path: str | Path | None = None, host_times: bool = False,
                 yaw_sd: bool | None = None):
        self.hz = sample_hz
        self.csv = SafeFile(csv_path, lines=True)
        try:
            self.raw = SafeFile(raw_path, lines=False) if raw_path else None
        except OSError:
            self.csv.close()
            raise
        self.clock = SeqClock()
        self.clock_fit = ClockTracker(sample_hz)    # the kit's clock against the host's
        self.rows = 0
        self.no_sample_rows = 0
        self.first_seq: int | None = None
        self.last_seq: int | None = None
        self.first_ticks = 0
        self.last_ticks = 0
        self.enc_left = 0
        self.enc_right = 0
        self.raw_bytes = 0
        self.host_times = host_times
        self.yaw_sd = yaw_sd
        if yaw_sd is not None:
            self._header()

    def _header(self) -> None:
        columns = RECORD_COLUMNS + ((SD_COLUMN,) if self.yaw_sd else ()) \
            + ((HOST_TIME_COLUMN,) if self.host_times else ())
        self.csv.append((",".join(columns) + "\n").encode())

    @property
    def columns_known(self) -> bool:
        """The header is decided (given, or the first frame came)."""
        return self.yaw_sd is not None

    def add_bytes(self, data: bytes) -> None:
        """Bytes as received, for the raw file (if any)."""
        if self.raw is not None and data:
            self.raw.append(data)
            self.raw_bytes += len(data)

    def add(self, s: fr.SampleFrame, host_s: float | None = None) -> None:
        """One row for sample frame s (written at the next flush); host_s: when it arrived
        [s], for the clock estimate. RecordError if s has the sigma and the recording's
        columns do not, or the other way round."""
        if self.yaw_sd is None:
            self.yaw_sd = s.has_sd
            self._header()
        elif s.has_sd != self.yaw_sd:
            have = "with" if self.yaw_sd else "without"
            raise RecordError(
                f"frame seq {s.seq}: " + ("no" if self.yaw_sd else "a") + " sigma of the "
                f"heading (a {fr.OVERHEAD + len(s.payload())}-byte frame) after "
                f"{self.rows} rows {have} it: the kit's firmware is of another method now; "
                "record it to another file")
        restarts = self.clock.restarts
        ticks = self.clock.advance(s)
        if self.clock.restarts != restarts:
            self.clock_fit.restart()
        if host_s is not None:
            self.clock_fit.add(ticks, host_s)
        self.enc_left += s.d_left
        self.enc_right += s.d_right
        row = (f"{ticks / self.hz:.6f},{s.gyro_z},{self.enc_left},{self.enc_right},{s.temp},"
               f"{s.seq},{s.kit_flags},{s.yaw_bam},{s.bias_q},{s.manoeuvre},"
               f"{s.filter_flags},{s.yaw_deg:.6f},{s.span}"
               + (f",{s.yaw_sd_q16}" if self.yaw_sd else "")
               + (f",{host_s if host_s is not None else 0.0:.6f}" if self.host_times else "")
               + "\n")
        self.csv.append(row.encode())
        self.rows += 1
        if not s.has_sample:
            self.no_sample_rows += 1
        if self.first_seq is None:
            self.first_seq, self.first_ticks = s.seq, ticks
        self.last_seq, self.last_ticks = s.seq, ticks

    def flush(self) -> None:
        """Everything so far to the files (OSError if a write fails)."""
        if self.raw is not None:
            self.raw.flush()
        self.csv.flush()

    def rows_on_disk(self) -> int:
        """Data rows in the CSV file (complete lines after the header)."""
        return max(0, self.csv.lines - 1)

    def close(self) -> None:
        if self.yaw_sd is None:             # no frame came: the header of frames without
            self.yaw_sd = False             # a sigma, so that the file says what it is
            self._header()
            try:
                self.csv.flush()
            except OSError:
                pass
        for f in (self.csv, self.raw):
            if f is not None:
                f.close()

    @property
    def kit_seconds(self) -> float:
        """Kit time from the first row to the end of the last one."""
        if self.first_seq is None:
            return 0.0
        return (self.last_ticks - self.first_ticks + 1) / self.hz


__all__ = ["HOST_TIME_COLUMN", "RECORD_COLUMNS", "RecordError", "Recorder", "SD_COLUMN",
           "SafeFile", "SeqClock"]
