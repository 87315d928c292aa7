"""The log CSV that crosses every boundary: simulator, recorder and evaluation.

Columns: t [s], gyro_z [raw LSB], enc_left, enc_right [cumulative ticks], optional temp
[raw LSB], optional yaw_true [deg], optional bias_true [deg/s] (kept in Log.extra); other
columns are kept as extras. The encoder columns come as a pair or not at all: a log
without them is a gyro-only log (Log.has_encoders False, the counts held as zeros: no
tick), which the methods that need no encoders run on. Every cell must be a finite decimal number. A malformed file
is a LogError naming the file and line (docs/formats.md, "Log CSV").

Reading works on whole arrays: the file is taken a block of lines at a time (about 4 MB,
so memory does not grow with anything but the columns read), each block's values written
straight into the columns' arrays (sized from the file's size, grown if need be). A block that holds only the
bytes numbers are made of goes through numpy's CSV parser (np.loadtxt: on those bytes it
takes exactly the decimal numbers, tests/test_logio.py); any other block (blank lines,
quotes, a wrong cell) is cut into cells with numpy and parsed column by column. Then the
checks run on the columns, and only the first wrong cell (in file order) is looked at on
its own, to say what is wrong with it and where.
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
import stat
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

REQUIRED = ("t", "gyro_z")
ENCODER_COLUMNS = ("enc_left", "enc_right")     # both or neither (a gyro-only log)
OPTIONAL = (*ENCODER_COLUMNS, "temp", "yaw_true")
INTEGER_COLUMNS = ("gyro_z", "enc_left", "enc_right", "temp")
KNOWN = REQUIRED + OPTIONAL
# Register values of the MPU-6050 (GYRO_ZOUT, TEMP_OUT): int16 as the chip sends them.
INT16_COLUMNS = ("gyro_z", "temp")
INT16_RANGE = (-32768, 32767)
# Number columns with a magnitude limit: name -> (limit, unit).
# bias_true [deg/s]: the true gyro bias (simulator); 250 deg/s is 12 x the datasheet's
# +-20 deg/s zero-rate offset, so a larger value is a unit mistake (LSB for deg/s).
# yaw_true [deg]: 1e9 deg is 2.8 million turns, 2000 deg/s (the MPU-6050's widest range)
# for 5.8 days; beyond it the value is a unit or format mistake (the scores wrap the
# error to +-180 deg, which at 1e300 leaves no digit of the heading).
LIMITS = {"bias_true": (250.0, "deg/s"), "yaw_true": (1e9, "deg")}
CHECKED_EXTRA = {"bias_true": 250.0}   # extra columns always floats (their limit: LIMITS)
INTEGER_LIMIT = 2.0 ** 53     # larger cells cannot be whole numbers exactly in a float
# With a sample rate, the mean spacing over the whole log must match the period within
# this fraction (plus what a quarter period of jitter at each end can do): one integer Hz
# apart is at least 0.5 % up to 200 Hz, so a log read under the rate of another profile
# is refused, while a kit clocked by a ceramic resonator (+-0.5 %) still passes.
RATE_TOLERANCE = 0.005
BLOCK_BYTES = 1 << 22         # bytes read at a time
LONG_CELL = 40                # cells longer than this are parsed one by one
BOM = b"\xef\xbb\xbf"

# A number: decimal, optional sign, fraction and exponent; ASCII digits only (Python's
# float() would also take '1_0' as 10 and other scripts' digits).
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NONFINITE = re.compile(r"[+-]?(?:inf(?:inity)?|nan)", re.IGNORECASE)
_BLANKS = " \t"


def _table(chars: bytes) -> np.ndarray:
    out = np.zeros(256, dtype=bool)
    out[list(chars)] = True
    return out


# Bytes a number cell may hold (NUL: the padding of numpy's fixed-width strings), the
# letters only for inf, infinity and nan, which then fail as not finite.
_NUMBER_BYTES = b"0123456789+-.eE \tinfatyINFATY"
_ALLOWED = _table(b"\x00" + _NUMBER_BYTES)
_ALLOWED_BYTES = _NUMBER_BYTES + b",\n"      # what a block of number rows may hold


class LogError(ValueError):
    """A log CSV that cannot be used; the message names the file and line."""


class GapWarning(UserWarning):
    """Samples are missing from a log that was let through with allow_gaps."""


@dataclass
class Log:
    t: np.ndarray                      # [s]
    gyro_z: np.ndarray                 # raw LSB, int64
    enc_left: np.ndarray               # cumulative ticks, int64 (zeros without encoders)
    enc_right: np.ndarray              # cumulative ticks, int64 (zeros without encoders)
    temp: np.ndarray | None = None     # raw LSB
    yaw_true: np.ndarray | None = None  # [deg]
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = "<memory>"
    missing_samples: int = 0
    lines: np.ndarray | None = None     # file line of each sample (read from a CSV)
    has_encoders: bool = True           # False: a gyro-only log (no enc_left, enc_right)

    def line_of(self, i: int) -> int:
        """The file line of sample i (header = line 1) for error messages."""
        return int(self.lines[i]) if self.lines is not None else i + 2

    def __len__(self) -> int:
        return len(self.t)

    def increments(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample encoder increments [ticks]; the first sample's is 0 (no previous)."""
        d_left = np.diff(self.enc_left, prepend=self.enc_left[:1])
        d_right = np.diff(self.enc_right, prepend=self.enc_right[:1])
        return d_left, d_right

    def require_truth(self) -> np.ndarray:
        if self.yaw_true is None:
            raise LogError(f"{self.source}: no 'yaw_true' column: evaluation needs the true "
                           "yaw (a simulated log, or one recorded with a reference system)")
        return self.yaw_true


def _show(text: str) -> str:
    """A cell as an error message quotes it: repr, cut short if long."""
    if len(text) <= LONG_CELL:
        return repr(text)
    return f"{text[:24]!r}... ({len(text)} characters)"


def _number(text: str, source: str, line: int, column: str) -> float:
    """One cell as a finite number, or the LogError that says why not."""
    cell = text.strip(_BLANKS)
    if _NUMBER.fullmatch(cell):
        value = float(cell)
        if math.isfinite(value):
            return value
    elif not _NONFINITE.fullmatch(cell):
        raise LogError(f"{source}:{line}: column '{column}': {_show(cell)} is not a number")
    raise LogError(f"{source}:{line}: column '{column}': {_show(cell)} is not a finite number")


def _cell(raw: bytes, source: str, line: int, column: str) -> float:
    """One cell with every check of its column; the LogError names file, line, column."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise LogError(f"{source}:{line}: column '{column}': {raw[:LONG_CELL]!r} is not "
                       "UTF-8 text") from None
    value = _number(text, source, line, column)
    where = f"{source}:{line}: column '{column}'"
    if column in INTEGER_COLUMNS and (abs(value) > INTEGER_LIMIT or value != int(value)):
        raise LogError(f"{where}: {_show(text.strip(_BLANKS))} is not a whole number within "
                       "+-2^53 (raw LSB / ticks)")
    if column in INT16_COLUMNS and not INT16_RANGE[0] <= value <= INT16_RANGE[1]:
        raise LogError(f"{where}: {int(value)} is outside int16 [-32768, 32767]")
    if column in LIMITS:
        limit, unit = LIMITS[column]
        if abs(value) > limit:
            raise LogError(f"{where}: {value:g} is outside [-{limit:g}, {limit:g}] {unit}")
    return value


def _bad_rows(column: str, values: np.ndarray) -> np.ndarray:
    """Which parsed values break the column's checks (the vector form of _cell's; NaN
    fails every comparison, infinity every limit)."""
    if column in INT16_COLUMNS:
        ok = (values >= INT16_RANGE[0]) & (values <= INT16_RANGE[1])
        return ~(ok & (values == np.trunc(values)))
    if column in INTEGER_COLUMNS:
        return ~((np.abs(values) <= INTEGER_LIMIT) & (values == np.trunc(values)))
    if column in LIMITS:
        return ~(np.abs(values) <= LIMITS[column][0])
    return ~np.isfinite(values)


class _Filling:
    """An array filled block by block in place: room for `capacity` values made at once
    (pages not yet written take no memory), more room made when a block overflows it
    (realloc: on Linux the pages are remapped, not copied), cut to its length at the end.
    So a day's column is held once while it is read, not as blocks' parts and then a
    whole beside them (whose freed parts stayed resident as heap holes: 0.2 GB a day)."""

    def __init__(self, dtype: np.dtype, capacity: int) -> None:
        self.data = np.empty(max(1, capacity), dtype=dtype)
        self.size = 0

    def add(self, values: np.ndarray) -> None:
        end = self.size + len(values)
        if end > len(self.data):
            # nothing else refers to the buffer (views of it live only within add)
            self.data.resize(max(end, len(self.data) + len(self.data) // 2), refcheck=False)
        self.data[self.size:end] = values      # float -> int64: whole numbers, checked
        self.size = end

    def take(self) -> np.ndarray:
        """The values (the buffer cut to length), this filling left empty."""
        data, self.data = self.data, np.empty(0, dtype=self.data.dtype)
        if len(data) != self.size:
            data.resize(self.size, refcheck=False)
        return data


class _Column:
    """One column's values, gathered block by block into one array."""

    def __init__(self, name: str) -> None:
        self.name = name
        # integer columns are int64 from the start; an other column is float64 until its
        # end shows every value whole (then it becomes int64 in place)
        self.integer = name in INTEGER_COLUMNS
        self.maybe_whole = name not in KNOWN and name not in CHECKED_EXTRA
        self.whole = True          # every value so far is a whole number within +-2^53
        self.filling: _Filling | None = None

    def add(self, values: np.ndarray, capacity: int) -> None:
        if self.filling is None:
            self.filling = _Filling(np.dtype(np.int64 if self.integer else np.float64),
                                    capacity)
        self.filling.add(values)
        if self.whole and self.maybe_whole:
            self.whole = bool(np.all((np.abs(values) <= INTEGER_LIMIT)
                                     & (values == np.trunc(values))))

    def values(self) -> np.ndarray:
        """The whole column (int64 for integer columns and other columns of whole
        numbers)."""
        if self.filling is None:
            return np.empty(0, dtype=np.int64 if self.integer else np.float64)
        data = self.filling.take()
        if self.maybe_whole and self.whole:
            return _to_int64_in_place(data)
        return data


CAST_CHUNK = 1 << 16          # values cast in place at a time (_to_int64_in_place)


def _to_int64_in_place(values: np.ndarray) -> np.ndarray:
    """values.astype(np.int64) (whole numbers within +-2^53: exact) in values' own
    memory, a chunk at a time (numpy copies an overlapping chunk before casting it)."""
    out = values.view(np.int64)
    for start in range(0, len(values), CAST_CHUNK):
        out[start:start + CAST_CHUNK] = values[start:start + CAST_CHUNK]
    return out


def _file_size(handle: BinaryIO) -> int:
    """The size of a regular file [bytes]; 0 for anything else (a pipe) or not known."""
    try:
        info = os.fstat(handle.fileno())
    except (OSError, AttributeError, ValueError, io.UnsupportedOperation):
        return 0
    return info.st_size if stat.S_ISREG(info.st_mode) else 0


def _parse_cells(column: str, cells: np.ndarray, long_rows: np.ndarray,
                 long_cells: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Values of one column's cells in a block and the rows that are wrong.

    `cells` is a fixed-width bytes array; the cells in `long_rows` (longer than
    LONG_CELL) were replaced in it by b"0" and are parsed one by one from `long_cells`."""
    width = cells.dtype.itemsize
    grid = cells.view(np.uint8).reshape(len(cells), width)
    bad = np.asarray(~_ALLOWED[grid].all(axis=1))
    try:
        values = cells.astype(np.float64)
    except ValueError:                  # some cell is not a number: find which, one by one
        values = np.zeros(len(cells))
        for i, cell in enumerate(cells.tolist()):
            try:
                values[i] = float(cell)
            except ValueError:
                bad[i] = True
    for i, raw in zip(long_rows.tolist(), long_cells):
        text = raw.decode("utf-8", "replace").strip(_BLANKS)
        if _NUMBER.fullmatch(text):
            values[i] = float(text)
        else:
            bad[i] = True
    return values, bad | _bad_rows(column, values)


class _Reader:
    """The parts of one log CSV as read (header, then blocks of rows)."""

    def __init__(self, handle: BinaryIO, source: str) -> None:
        self.handle = handle
        self.source = source
        self.header: list[str] = []
        self.columns: list[_Column] = []
        self.lines: _Filling | None = None    # the file line of each row kept
        self.size = _file_size(handle)       # bytes (0: not known, a pipe)
        self.bytes_read = 0

    def blocks(self) -> Iterator[tuple[int, int, bytes]]:
        """(number of the block's first line, its number of lines, whole lines each ending
        in b"\\n");
        CR LF and a lone CR end a line too, a UTF-8 byte order mark at the start is
        dropped (and nothing else of the file)."""
        line = 1
        pending: list[bytes] = []
        first = True
        while True:
            data = self.handle.read(BLOCK_BYTES)
            self.bytes_read += len(data)
            if first and data:
                if data.startswith(BOM):
                    data = data[len(BOM):]
                first = False
            if not data:
                tail = b"".join(pending)
                if tail:
                    tail = _newlines(tail)
                    tail = tail if tail.endswith(b"\n") else tail + b"\n"
                    yield line, tail.count(b"\n"), tail
                return
            cut = data.rfind(b"\n") + 1
            if not cut:
                pending.append(data)
                continue
            block = _newlines(b"".join(pending) + data[:cut])
            pending = [data[cut:]]
            n_lines = block.count(b"\n")
            yield line, n_lines, block
            line += n_lines

    def read_header(self, raw: bytes, line: int) -> None:
        src = self.source
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            hint = "; a UTF-16 file? save it as UTF-8" if raw[:2] in (b"\xff\xfe", b"\xfe\xff") \
                else ""
            raise LogError(f"{src}:{line}: the header is not UTF-8 text (byte "
                           f"0x{raw[exc.start]:02x} at column {exc.start + 1}){hint}") from None
        if '"' in text:
            try:
                names = next(csv.reader([text], strict=True))
            except csv.Error as exc:
                raise LogError(f"{src}:{line}: cannot split the header into cells: {exc}") \
                    from None
        else:
            names = text.split(",")
        header = [name.strip() for name in names]
        shown = ", ".join(h if h and len(h) <= LONG_CELL else _show(h) for h in header)
        for i, name in enumerate(header):
            if not name:
                raise LogError(f"{src}:{line}: column {i + 1} of the header has no name; "
                               f"the header has {shown}")
            if name in header[:i]:
                raise LogError(f"{src}:{line}: column {_show(name)} appears twice in the "
                               f"header (columns {header.index(name) + 1} and {i + 1}): "
                               "which one is meant cannot be known")
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise LogError(f"{src}:{line}: missing column(s) {', '.join(missing)}; "
                           f"the header has {shown}")
        encoders = [c for c in ENCODER_COLUMNS if c in header]
        if len(encoders) == 1:
            other = next(c for c in ENCODER_COLUMNS if c not in header)
            raise LogError(f"{src}:{line}: missing column(s) {other} (with {encoders[0]}: "
                           "the encoder columns come as a pair, or neither for a gyro-only "
                           f"log); the header has {shown}")
        self.header = header
        self.columns = [_Column(name) for name in header]

    def read_rows(self, block: bytes, first_line: int, n_lines: int) -> None:
        """Check and parse the rows of a block (n_lines whole lines, blank ones skipped)."""
        if b'"' in block:
            self._read_quoted(block, first_line)
            return
        if not block.translate(None, _ALLOWED_BYTES):       # only number bytes: numpy's parser
            try:
                table = np.loadtxt(io.StringIO(block.decode("ascii")), delimiter=",",
                                   comments=None, dtype=np.float64, ndmin=2)
            except ValueError:          # a cell that is no number, a row of other length
                table = None
            if table is not None and table.shape == (n_lines, len(self.header)):
                columns = list(np.ascontiguousarray(table.T))
                self._keep(columns, [_bad_rows(name, values)
                                     for name, values in zip(self.header, columns)],
                           first_line + np.arange(n_lines), _raw_cell_of(block))
                return
        # blank lines, a cell that is no number, a row of another length: cut every cell
        a = np.frombuffer(block, dtype=np.uint8)
        ends = np.flatnonzero(a == 10)
        starts = np.concatenate(([0], ends[:-1] + 1))
        is_comma = a == 44

        def per_line(mask: np.ndarray) -> np.ndarray:
            return np.bincount(np.searchsorted(ends, np.flatnonzero(mask)),
                               minlength=len(ends))

        commas = per_line(is_comma)
        blanks = per_line((a == 32) | (a == 9))
        rows = np.flatnonzero(ends - starts > commas + blanks)     # lines not blank
        if not rows.size:
            return
        line_of = first_line + rows
        n_cells = commas[rows] + 1
        wrong = np.flatnonzero(n_cells != len(self.header))
        short = int(wrong[0]) if wrong.size else len(rows)
        rows = rows[:short]
        if short:
            self._take_rows(block, a, rows, ends, starts, is_comma, line_of[:short])
        if short < len(line_of):
            raise LogError(f"{self.source}:{line_of[short]}: {n_cells[short]} cells, the "
                           f"header has {len(self.header)}")

    def _take_rows(self, block: bytes, a: np.ndarray, rows: np.ndarray, ends: np.ndarray,
                   starts: np.ndarray, is_comma: np.ndarray, line_of: np.ndarray) -> None:
        """Cut the cells of the given rows (each with as many cells as the header) out of
        the block, then parse and check them."""
        every = np.flatnonzero(is_comma)
        keep = np.zeros(len(ends), dtype=bool)
        keep[rows] = True
        commas = every[keep[np.searchsorted(ends, every)]].reshape(len(rows),
                                                                   len(self.header) - 1)
        cell_start = np.column_stack((starts[rows], commas + 1))
        cell_end = np.column_stack((commas, ends[rows]))

        def raw_cell(i: int, j: int) -> bytes:
            return block[int(cell_start[i, j]):int(cell_end[i, j])]

        cells = [_cut(a, cell_start[:, j], cell_end[:, j]) for j in range(len(self.header))]
        self._take(cells, line_of, raw_cell)

    def _read_quoted(self, block: bytes, first_line: int) -> None:
        """A block with quotes: the csv module cuts each line (slower, same checks)."""
        rows: list[list[bytes]] = []
        lines: list[int] = []
        bad_count: tuple[int, int] | None = None
        for k, raw in enumerate(block.split(b"\n")[:-1]):
            line = first_line + k
            text = raw.decode("utf-8", "surrogateescape")
            try:
                cells = next(csv.reader([text], strict=True), [])
            except csv.Error as exc:
                self._flush_quoted(rows, lines)
                raise LogError(f"{self.source}:{line}: cannot split the line into cells: "
                               f"{exc}") from None
            if all(not c.strip(_BLANKS) for c in cells):
                continue
            if len(cells) != len(self.header):
                bad_count = (line, len(cells))
                break
            rows.append([c.encode("utf-8", "surrogateescape") for c in cells])
            lines.append(line)
        self._flush_quoted(rows, lines)
        if bad_count is not None:
            raise LogError(f"{self.source}:{bad_count[0]}: {bad_count[1]} cells, the header "
                           f"has {len(self.header)}")

    def _flush_quoted(self, rows: list[list[bytes]], lines: list[int]) -> None:
        if not rows:
            return
        columns = []
        for j in range(len(self.header)):
            column = [r[j] if len(r[j]) <= LONG_CELL else b"0" for r in rows]
            long = [i for i, r in enumerate(rows) if len(r[j]) > LONG_CELL]
            width = max(1, max(len(c) for c in column))
            columns.append((np.array(column, dtype=f"S{width}"), np.array(long, dtype=np.int64),
                            [rows[i][j] for i in long]))
        self._take(columns, np.asarray(lines, dtype=np.int64), lambda i, j: rows[i][j])

    def _take(self, cells: list[tuple[np.ndarray, np.ndarray, list[bytes]]],
              line_of: np.ndarray, raw_cell: Callable[[int, int], bytes]) -> None:
        """Parse and check the columns of a block's rows; raise for the first wrong cell
        in file order (row, then column)."""
        if not len(line_of):
            return
        parsed, first_bad = [], []
        for name, (fixed, long_rows, long_cells) in zip(self.header, cells):
            values, bad = _parse_cells(name, fixed, long_rows, long_cells)
            parsed.append(values)
            first_bad.append(bad)
        self._keep(parsed, first_bad, line_of, raw_cell)

    def _keep(self, parsed: list[np.ndarray], bad: list[np.ndarray], line_of: np.ndarray,
              raw_cell: Callable[[int, int], bytes]) -> None:
        """Keep a block's columns, or raise for its first wrong cell in file order (row,
        then column): _cell says what is wrong with it."""
        first = [int(np.argmax(b)) if b.any() else len(line_of) for b in bad]
        row = min(first)
        if row < len(line_of):
            j = first.index(row)
            line = int(line_of[row])
            _cell(raw_cell(row, j), self.source, line, self.header[j])
            raise LogError(f"{self.source}:{line}: column '{self.header[j]}': "   # pragma: no cover
                           f"{_show(raw_cell(row, j).decode('utf-8', 'replace'))} cannot be read")
        if self.lines is None:
            self.lines = _Filling(np.dtype(np.int64), self._capacity(len(line_of)))
        capacity = len(self.lines.data)
        for col, values in zip(self.columns, parsed):
            col.add(values, capacity)
        self.lines.add(line_of)

    def _capacity(self, rows: int) -> int:
        """Room for the rows of the whole file, guessed from the first block's `rows`: by
        the file's size with a margin (rows further on are longer: more digits of t), or
        twice the rows when the size is not known (more room is made as needed)."""
        if self.size and self.bytes_read:
            return int(rows * (self.size / self.bytes_read) * 1.0625) + 1024
        return 2 * rows + 1024


def _raw_cell_of(block: bytes) -> Callable[[int, int], bytes]:
    """Cell j of line i of a block without blank lines (for error messages)."""
    def raw_cell(i: int, j: int) -> bytes:
        return block.split(b"\n")[i].split(b",")[j]
    return raw_cell


def _newlines(data: bytes) -> bytes:
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    return data


def _cut(a: np.ndarray, start: np.ndarray, end: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, list[bytes]]:
    """The cells a[start:end] as a fixed-width bytes array; cells longer than LONG_CELL
    come back on their own (their place in the array holds b"0")."""
    length = end - start
    long_rows = np.flatnonzero(length > LONG_CELL)
    long_cells = [a[s:e].tobytes() for s, e in zip(start[long_rows].tolist(),
                                                    end[long_rows].tolist())]
    width = max(1, min(int(length.max()), LONG_CELL))
    length = np.minimum(length, width)
    offsets = np.arange(width)
    index = np.minimum(start[:, None] + offsets, a.size - 1)
    grid = np.where(offsets < length[:, None], a[index], 0).astype(np.uint8)
    if long_rows.size:
        grid[long_rows] = 0
        grid[long_rows, 0] = ord("0")
    return np.ascontiguousarray(grid).view(f"S{width}").ravel(), long_rows, long_cells


def read(path: str | Path, sample_hz: float | None = None, allow_gaps: bool = False) -> Log:
    """Read and check a log CSV.

    With sample_hz, every spacing must be a whole number of sample periods (within a
    quarter period) and the mean spacing the period; more than one period is a gap: an
    error, or with allow_gaps a GapWarning that counts the missing samples."""
    path = Path(path)
    source = str(path)
    try:
        with path.open("rb") as handle:
            reader = _Reader(handle, source)
            for first_line, n_lines, block in reader.blocks():
                if not reader.header:
                    block, first_line, n_lines = _split_header(reader, block, first_line,
                                                               n_lines)
                if reader.header and block:
                    reader.read_rows(block, first_line, n_lines)
    except OSError as exc:
        raise LogError(f"{source}: cannot read log: {exc.strerror or exc}") from None
    if not reader.header:
        raise LogError(f"{source}:1: empty file, expected a header row "
                       + ",".join(REQUIRED + ENCODER_COLUMNS))
    if reader.lines is None or not reader.lines.size:
        raise LogError(f"{source}: no samples after the header")
    columns = {col.name: col.values() for col in reader.columns}
    lines = reader.lines.take()
    t = columns["t"]
    missing_samples = _check_time(t, source, sample_hz, allow_gaps, lines)
    has_encoders = "enc_left" in columns
    no_ticks = None if has_encoders else np.zeros(len(t), dtype=np.int64)
    return Log(t=t, gyro_z=columns["gyro_z"],
               enc_left=columns["enc_left"] if no_ticks is None else no_ticks,
               enc_right=columns["enc_right"] if no_ticks is None else no_ticks,
               temp=columns.get("temp"), yaw_true=columns.get("yaw_true"),
               extra={k: v for k, v in columns.items() if k not in KNOWN},
               source=source, missing_samples=missing_samples, lines=lines,
               has_encoders=has_encoders)


def _split_header(reader: _Reader, block: bytes, first_line: int,
                  n_lines: int) -> tuple[bytes, int, int]:
    """Take the header (the first line that is not blank) off the block: the rest, the
    number of its first line and its number of lines."""
    pos = 0
    line = first_line
    while pos < len(block):
        end = block.index(b"\n", pos)
        raw = block[pos:end]
        line += 1
        if raw.strip(b" \t,"):
            reader.read_header(raw, line - 1)
            return block[end + 1:], line, n_lines - (line - first_line)
        pos = end + 1
    return b"", line, 0


def _check_time(t: np.ndarray, source: str, sample_hz: float | None, allow_gaps: bool,
                lines: np.ndarray) -> int:
    """Time checks; `lines` maps sample index -> file line for the messages."""
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = back[0]
        raise LogError(f"{source}:{lines[i + 1]}: time goes backwards or repeats "
                       f"(t = {t[i + 1]} after {t[i]})")
    if sample_hz is None:
        return 0
    period = 1.0 / sample_hz
    # the same operations as np.abs(dt - np.rint(dt / period) * period), in place: a
    # day's spacings are 35 MB an array
    periods = np.divide(dt, period)
    np.rint(periods, out=periods)
    deviation = np.multiply(periods, period)
    np.subtract(dt, deviation, out=deviation)
    off = np.abs(deviation, out=deviation) > 0.25 * period
    del deviation
    off |= periods < 1
    bad = np.flatnonzero(off)
    if bad.size:
        i = bad[0]
        raise LogError(f"{source}:{lines[i + 1]}: sample spacing {dt[i]:.6f} s disagrees with the "
                       f"profile's {sample_hz} Hz ({period:.6f} s)")
    total = float(np.sum(periods))
    if total > 0:
        mean = (t[-1] - t[0]) / total
        # each spacing may be off by a quarter period; over the log that is at most a
        # quarter period at its two ends
        allowed = RATE_TOLERANCE + 0.25 / total
        if abs(mean / period - 1.0) > allowed:
            raise LogError(
                f"{source}: lines {lines[0]}-{lines[-1]}: the mean sample spacing "
                f"{mean:.6f} s ({1.0 / mean:.3f} Hz) disagrees with the profile's "
                f"{sample_hz} Hz ({period:.6f} s) by {(mean / period - 1.0) * 100:+.1f} % "
                f"(at most {allowed * 100:.1f} % here): the log was recorded at another "
                "rate than the profile's [kit] sample_hz")
    gaps = np.flatnonzero(periods > 1)
    if not gaps.size:
        return 0
    lost = int(np.sum(periods[gaps] - 1))
    if not allow_gaps:
        i = gaps[0]
        raise LogError(f"{source}:{lines[i + 1]}: gap in time of {dt[i]:.6f} s "
                       f"({int(periods[i]) - 1} samples missing; {lost} in {gaps.size} gaps "
                       "in all); pass --allow-gaps to evaluate anyway")
    warnings.warn(f"{source}: {lost} samples missing in {gaps.size} gaps", GapWarning,
                  stacklevel=3)
    return lost


def csv_columns(log: Log, extra_columns: dict[str, np.ndarray] | None = None
                ) -> list[tuple[str, np.ndarray, str]]:
    """The columns of a log CSV in their order, each with its printf format: integer
    columns as integers, t and yaw to 1e-6, other float columns to 9 significant digits.
    A gyro-only log has no encoder columns."""
    cols: list[tuple[str, np.ndarray, str]] = [("t", log.t, "%.6f"), ("gyro_z", log.gyro_z, "%d")]
    if log.has_encoders:
        cols += [("enc_left", log.enc_left, "%d"), ("enc_right", log.enc_right, "%d")]
    if log.temp is not None:
        cols.append(("temp", log.temp, "%d"))
    if log.yaw_true is not None:
        cols.append(("yaw_true", log.yaw_true, "%.6f"))
    for name, values in {**log.extra, **(extra_columns or {})}.items():
        fmt = "%d" if np.issubdtype(np.asarray(values).dtype, np.integer) else "%.9g"
        cols.append((name, np.asarray(values), fmt))
    return cols


def csv_rows(cols: list[tuple[str, np.ndarray, str]]) -> str:
    """The lines of csv_columns' columns (no header), each ending in a newline."""
    row = ",".join(fmt for _, _, fmt in cols) + "\n"
    return "".join([row % r for r in zip(*(v.tolist() for _, v, _ in cols))])


def write(path: str | Path, log: Log, extra_columns: dict[str, np.ndarray] | None = None) -> None:
    """Write a log CSV (csv_columns: integer columns as integers, yaw to 1e-6 deg)."""
    cols = csv_columns(log, extra_columns)
    with Path(path).open("w", newline="") as handle:
        handle.write(",".join(name for name, _, _ in cols) + "\n")
        handle.write(csv_rows(cols))
