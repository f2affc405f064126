"""The recording CSV of docs/design.md: reading (strict, fast) and writing (streaming, crash-safe).

A recording has the required columns t,ax,ay,az,gx,gy,gz,mx,my,mz in any order (s, m/s², rad/s, µT), a header
line, `#` comment lines that may carry `# key: value` metadata, and any extra columns, which are kept. Rows without
a new magnetometer reading leave mx,my,mz empty together; in memory those rows hold NaN.
"""

from __future__ import annotations

import io
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from magcal.errors import OutputError, RecordingError, reading
from magcal.logs import log_kind, read_log, refuse_foreign_options
from magcal.logs.current_metadata import from_metadata
from magcal.outputs import open_atomic, open_streaming

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")
MAG = ("mx", "my", "mz")


@dataclass
class Recording:
    """One recording in memory. Rows without a new magnetometer reading have NaN in `mag`."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"
    # The calibration in force when a log was written (ArduPilot's COMPASS_*, PX4's CAL_MAG*), as the log states
    # it; its readings are then raw (that calibration undone). None for a recording CSV: the board's is unknown.
    current: object = None

    def __post_init__(self):
        n = len(self.t)
        for name in ("accel", "gyro", "mag"):
            if getattr(self, name).shape != (n, 3):
                raise ValueError(f"{name} must have shape ({n}, 3)")

    def __len__(self):
        return len(self.t)

    @property
    def has_mag(self) -> np.ndarray:
        """Boolean mask of the rows that carry a new magnetometer reading."""
        return ~np.isnan(self.mag[:, 0])

    @property
    def rate_hz(self) -> float:
        """Median sample rate of the rows."""
        return 1.0 / float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    def column(self, name: str) -> np.ndarray:
        """A column by its CSV name, required or extra."""
        if name == "t":
            return self.t
        if name in REQUIRED:
            block = {"a": self.accel, "g": self.gyro, "m": self.mag}[name[0]]
            return block[:, "xyz".index(name[1])]
        return self.extra[name]

    @property
    def column_names(self) -> list[str]:
        return list(REQUIRED) + list(self.extra)

    @classmethod
    def from_columns(cls, columns: dict[str, np.ndarray], metadata=None, source="<memory>") -> "Recording":
        """Build from a dict of 1-D arrays keyed by CSV column name (as the simulator returns)."""
        missing = [c for c in REQUIRED if c not in columns]
        if missing:
            raise ValueError(f"missing columns: {', '.join(missing)}")
        stack = lambda names: np.column_stack([np.asarray(columns[c], dtype=float) for c in names])  # noqa: E731
        extra = {k: np.asarray(v) for k, v in columns.items() if k not in REQUIRED}
        return cls(
            t=np.asarray(columns["t"], dtype=float),
            accel=stack(("ax", "ay", "az")),
            gyro=stack(("gx", "gy", "gz")),
            mag=stack(MAG),
            extra=extra,
            metadata=dict(metadata or {}),
            source=source,
        )

    def select(self, mask_or_slice) -> "Recording":
        """A sub-recording of the chosen rows (metadata kept)."""
        pick = lambda a: a[mask_or_slice]  # noqa: E731
        return Recording(
            pick(self.t), pick(self.accel), pick(self.gyro), pick(self.mag),
            {k: pick(v) for k, v in self.extra.items()}, dict(self.metadata), self.source, self.current,
        )


# ---------------------------------------------------------------------------------------------------------------
# Reading


# A recording larger than this is refused before it is read: a calibration takes minutes (100 Hz for an hour is
# ~35 MB), and the fit holds several copies of every row, so a bigger file would take gigabytes of memory.
MAX_RECORDING_BYTES = 256_000_000
_BOM = b"\xef\xbb\xbf"  # what Excel's "CSV UTF-8" puts first


def read_recording(path, **log_options) -> Recording:
    """Read and validate a recording file; raise RecordingError naming the line and the problem.

    An ArduPilot DataFlash log or a ROS 2 bag (known by suffix, folder or first bytes) is read as a recording by
    magcal.logs; `log_options` (imu_topic, mag_topic, compass, imu_instance) choose what to take from it. A CSV
    above MAX_RECORDING_BYTES is refused before any of it is read; below it, the C reader reads the file itself (a
    memory map), so the file's bytes are held in memory only when a bad row has to be found and named.
    """
    path = Path(path)
    kind = log_kind(path)
    if kind is not None:
        return Recording(**read_log(path, kind, **log_options))
    refuse_foreign_options(path, None, log_options)
    with reading(path):
        size = path.stat().st_size
        if path.is_file() and size > MAX_RECORDING_BYTES:
            raise RecordingError(path, None, f"is {size / 1e6:,.0f} MB, and magcal reads recordings up to "
                                 f"{MAX_RECORDING_BYTES / 1e6:.0f} MB (about 7 hours at 100 Hz); cut the calibration "
                                 "motion out of it first")
        with open(path, "rb") as handle:
            head = handle.read(_HEAD_BYTES)
        if size > len(head):
            recording = _read_large(path, head)
            if recording is not None:
                return recording
        data = head if size <= len(head) else path.read_bytes()
    return parse_recording(data, source=str(path))


_HEAD_BYTES = 1 << 20  # a file longer than this is parsed from a memory map; its header must lie in this part


def _read_large(path: Path, head: bytes) -> Recording | None:
    """A file longer than _HEAD_BYTES parsed in place by the fast reader; None when that cannot take it (a bad row,
    no pyarrow, a header beyond the first _HEAD_BYTES): the caller then parses the bytes and names the bad line."""
    source = str(path)
    text = _utf8_text(head, source)
    skipped = len(head) - len(text)
    text = text[:text.rfind(b"\n") + 1]
    if not text:
        return None
    try:
        metadata, header, header_line, body_start = _split_header(text, source)
    except RecordingError:
        return None
    names = _check_header(header, header_line, source)
    try:
        import pyarrow as pa
    except ImportError:
        return None
    with pa.memory_map(str(path)) as mapped:
        mapped.seek(skipped + body_start)
        table = _read_with_pyarrow(mapped, names)
    if table is None:
        return None

    def line_of(row):  # only on an error: the file's bytes are read then
        return _line_of_row(path.read_bytes()[skipped + body_start:], header_line, row)

    return _recording_from_table(table, names, metadata, line_of, source)


def parse_recording(data: bytes | str, source: str = "<text>") -> Recording:
    """Parse recording CSV text (bytes or str)."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    data = _utf8_text(data, source)
    if not data.endswith(b"\n"):
        data += b"\n"
    metadata, header, header_line, body_start = _split_header(data, source)
    names = _check_header(header, header_line, source)
    body = data[body_start:]
    line_of = lambda row: _line_of_row(body, header_line, row)  # noqa: E731  (only computed on an error)

    # Fast path: a C reader over the whole body (pyarrow's, else numpy's); a non-numeric cell or a ragged row makes
    # it fail, and then the slow line-by-line pass names the line.
    table = _read_fast(body, names)
    if table is None:
        columns = _parse_slowly(body.decode("utf-8", errors="replace"), names, header_line, source)
        if len(columns["t"]) == 0:
            raise RecordingError(source, None, "has a header but no data rows")
        _validate(columns, line_of, source)
        return Recording.from_columns(columns, metadata, source)
    return _recording_from_table(table, names, metadata, line_of, source)


def _recording_from_table(table, names, metadata, line_of, source) -> Recording:
    if len(table["t"]) == 0:
        raise RecordingError(source, None, "has a header but no data rows")
    _refuse_literal_non_finite(table, names, line_of, source)
    columns = {name: _unmask(table[name]) for name in names}
    del table
    _validate(columns, line_of, source)
    rec = Recording.from_columns(columns, metadata, source)
    rec.current = from_metadata(metadata, source)  # a converted log's calibration in force (magcal convert)
    return rec


def _utf8_text(data: bytes, source) -> bytes:
    """The bytes without a UTF-8 BOM; UTF-16 text (a BOM, or NUL bytes in the first line) is refused by name."""
    if data.startswith(_BOM):
        return data[len(_BOM):]
    head = data[:4096]
    if head.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\x00" in head.split(b"\n", 1)[0]:
        raise RecordingError(source, None, "is UTF-16 (or binary), not UTF-8 text; save it as CSV in UTF-8")
    return data


def _read_fast(body: bytes, names):
    """{name: column} from the body, or None when a row is not clean (the slow pass then names it)."""
    try:
        import pyarrow as pa
    except ImportError:  # pyarrow is a dependency; numpy's slower reader keeps a stripped-down install working
        return _read_with_numpy(body, names)
    if not body.strip(b"\r\n\t #"):
        return {name: np.ma.masked_array(np.zeros(0)) for name in names}
    return _read_with_pyarrow(pa.py_buffer(body), names)


def _read_with_pyarrow(source, names):
    """pyarrow's multi-threaded C++ reader, which parses 1M rows in a fraction of a second where numpy's loadtxt
    takes several. Comment and blank lines are skipped; any other row it cannot take makes it return None.

    Numbers come back as float arrays with NaN for empty cells and the empty cells' mask beside them (a required
    cell written as nan must be told from an empty one); text extras as object arrays with "" for empty cells."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    def on_bad_row(row):
        return "skip" if row.text.lstrip().startswith("#") or not row.text.strip() else "error"

    required = {name: pa.float64() for name in names if name in REQUIRED}
    try:
        table = pa_csv.read_csv(
            source,
            read_options=pa_csv.ReadOptions(column_names=list(names), block_size=1 << 24),
            parse_options=pa_csv.ParseOptions(invalid_row_handler=on_bad_row),
            convert_options=pa_csv.ConvertOptions(column_types=required, null_values=[""],
                                                  strings_can_be_null=True),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, ValueError):
        return None
    columns = {}
    for name in names:
        column = table.column(name)
        if pa.types.is_floating(column.type) or pa.types.is_integer(column.type) or pa.types.is_null(column.type):
            values = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)  # nulls arrive as NaN
            if not values.flags.writeable:  # a view of Arrow's buffer; the Recording's arrays are numpy's own
                values = values.copy()
            empty = column.is_null().to_numpy(zero_copy_only=False) if column.null_count else False
            columns[name] = np.ma.masked_array(values, mask=empty)
        else:
            columns[name] = np.array(column.fill_null("").to_pylist(), dtype=object)
        table = table.drop_columns([name])  # frees each column's Arrow buffers once it is copied out
    return columns


def _read_with_numpy(body: bytes, names):
    """numpy's C reader; it cannot take empty cells, so they become a sentinel first (a value no sensor or clock
    produces) that marks them after the parse."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loadtxt warns on a body with no rows; that case is refused by the caller
            table = np.loadtxt(io.BytesIO(_fill_empty_cells(body)), delimiter=",", comments="#", dtype=np.float64,
                               ndmin=2, encoding=None)
    except ValueError:
        return None
    if table.shape[0] and table.shape[1] != len(names):
        return None
    return {name: np.ma.masked_equal(table[:, i] if table.shape[0] else np.zeros(0), _EMPTY)
            for i, name in enumerate(names)}


def _unmask(column):
    """A parsed column as the Recording keeps it: empty cells NaN (numbers), text as it is."""
    if isinstance(column, np.ma.MaskedArray):
        data = column.data
        if column.mask is not np.ma.nomask and column.mask.any():
            data[column.mask] = np.nan
        return data
    return column


_EMPTY = -9.87654321e300
_EMPTY_BYTES = b"-9.87654321e300"


def _fill_empty_cells(body: bytes) -> bytes:
    """Put the sentinel into every empty cell. Each pass costs ~0.2 s on 100 MB, so rare cases are checked first."""
    sentinel = _EMPTY_BYTES
    if b"\r" in body:
        body = body.replace(b"\r\n", b"\n")
    if b",,,," in body:  # the common case in one pass: a row without a new reading leaves mx,my,mz empty
        body = body.replace(b",,,,", b"," + sentinel + b"," + sentinel + b"," + sentinel + b",")
    if b",," in body:  # twice: ",,," holds two empty cells that overlap in one pass
        body = body.replace(b",,", b"," + sentinel + b",").replace(b",,", b"," + sentinel + b",")
    if b",\n" in body:
        body = body.replace(b",\n", b"," + sentinel + b"\n")
    if b"\n," in body:
        body = body.replace(b"\n,", b"\n" + sentinel + b",")
    return sentinel + body if body.startswith(b",") else body


def _refuse_literal_non_finite(table, names, line_of, source):
    """A required cell written as nan or inf (rather than left empty) is an error; empty cells are masked."""
    for name in names:
        if name not in REQUIRED:
            continue
        column = table[name]
        bad = np.flatnonzero(~np.isfinite(column.data) & ~np.ma.getmaskarray(column))
        if bad.size:
            cell = "inf" if np.isinf(column.data[bad[0]]) else "nan"
            raise RecordingError(source, line_of(bad[0]), f"column {name} is {cell}; required cells must be finite")


def _split_header(data: bytes, source):
    """Return (metadata, header fields, header line number, offset where the data starts)."""
    metadata = {}
    offset = 0
    line_no = 0
    while offset < len(data):
        end = data.index(b"\n", offset)
        line = data[offset:end].decode("utf-8", errors="replace").rstrip("\r")
        line_no += 1
        next_offset = end + 1
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep and key.strip():
                metadata[key.strip()] = value.strip()
        elif line.strip():
            return metadata, [c.strip() for c in line.split(",")], line_no, next_offset
        offset = next_offset
    raise RecordingError(source, None, "is empty: no header line and no data")


def _check_header(names, line, source):
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise RecordingError(
            source, line, f"missing required column(s) {', '.join(missing)}; the header needs {','.join(REQUIRED)}"
        )
    dupes = sorted({c for c in names if names.count(c) > 1})
    if dupes:
        raise RecordingError(source, line, f"column(s) {', '.join(dupes)} appear more than once in the header")
    if any(not c for c in names):
        raise RecordingError(source, line, "the header has an empty column name")
    return names


def _parse_slowly(body, names, header_line, source):
    """Parse line by line, stopping at the first bad line with its number.

    Required cells must be numbers (or empty, checked later); an extra column that holds text is kept as text.
    """
    cells_by_column = [[] for _ in names]
    for line_no, line in enumerate(body.splitlines(), start=header_line + 1):
        line = line.rstrip("\r")
        if not line.strip() or line.startswith("#"):
            continue
        cells = line.split(",")
        if len(cells) != len(names):
            raise RecordingError(source, line_no, f"has {len(cells)} cells, the header has {len(names)}")
        for i, cell in enumerate(cells):
            cell = cell.strip()
            if names[i] in REQUIRED and cell:
                try:
                    value = float(cell)
                except ValueError:
                    raise RecordingError(source, line_no, f"column {names[i]} is not a number: {cell!r}") from None
                if not math.isfinite(value):
                    raise RecordingError(source, line_no, f"column {names[i]} is {cell}; required cells must be finite")
            cells_by_column[i].append(cell)
    return {name: _to_array(cells, name in REQUIRED) for name, cells in zip(names, cells_by_column)}


def _to_array(cells, numeric):
    """Cells of one column as floats (empty = NaN), or as text for an extra column that is not numeric."""
    try:
        return np.array([float(c) if c else math.nan for c in cells], dtype=np.float64)
    except ValueError:
        if numeric:
            raise
        return np.array(cells, dtype=object)


def _line_of_row(body: bytes, header_line, row):
    """File line number of data row `row` (0-based), counting comment and blank lines."""
    seen = -1
    for line_no, line in enumerate(body.splitlines(), start=header_line + 1):
        if line.strip() and not line.startswith(b"#"):
            seen += 1
            if seen == row:
                return line_no
    return None


def _validate(columns, line_of, source):
    """Vectorised checks on the parsed table; only a failure pays for finding its line number."""
    for name in REQUIRED:
        if name in MAG:
            continue
        bad = np.flatnonzero(~np.isfinite(columns[name]))
        if bad.size:
            raise RecordingError(source, line_of(bad[0]), f"column {name} is empty; only mx,my,mz may be left empty")
    mag_nan = np.column_stack([np.isnan(columns[c]) for c in MAG])
    partial = np.flatnonzero(mag_nan.any(axis=1) & ~mag_nan.all(axis=1))
    if partial.size:
        raise RecordingError(
            source, line_of(partial[0]), "has only some of mx,my,mz; leave all three empty or fill all three"
        )
    check_times(columns["t"], source, line_of)


def check_times(t, source, line_of=None):
    """Refuse times that repeat or go back, naming the first such row: its file line through `line_of(row)`, else
    its row number (a log's rows have no lines). The recording reader and the fit's plausibility checks both use it."""
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = int(bad[0] + 1)
        line = line_of(i) if line_of is not None else None
        where = "" if line is not None else f"row {i + 1}: "
        raise RecordingError(
            source, line,
            f"{where}time does not increase (t = {t[i]:g} after {t[i - 1]:g}); times must be strictly increasing",
        )


# ---------------------------------------------------------------------------------------------------------------
# Writing


class RecordingWriter:
    """Writes a recording row by row, flushing at least every `flush_s` seconds so a crash loses almost nothing.

    Use as a context manager; `close()` flushes and fsyncs. Extra columns follow the required ones.
    """

    def __init__(self, path, extra_columns=(), metadata=None, flush_s=0.5, *, inputs=(), file=None):
        """`inputs`: files the command reads, which `path` must not be; `file`: an open text file to write into
        instead of opening `path` (the caller then owns it)."""
        self.path = Path(path)
        self.columns = list(REQUIRED) + [c for c in extra_columns if c not in REQUIRED]
        self._flush_s = flush_s
        self._owns_file = file is None
        self._file = open_streaming(self.path, inputs=inputs) if file is None else file
        self._last_flush = time.monotonic()
        self.rows_written = 0
        try:
            for key, value in (metadata or {}).items():
                self._file.write(f"# {key}: {value}\n")
            self._file.write(",".join(self.columns) + "\n")
            self.flush()
        except OSError as exc:  # a full disk before the first row: nothing recorded, so no file is left behind
            if self._owns_file:
                self._file.discard()
            raise OutputError(f"Cannot write {self.path} ({exc.strerror or exc}); nothing was recorded and nothing "
                              "there was changed, so free some space or choose another path.") from None

    def write_row(self, t, accel, gyro, mag=None, **extra):
        """One row; `mag=None` (or NaN) leaves mx,my,mz empty."""
        cells = [_fmt(t, time_column=True)]
        cells += [_fmt(v) for v in accel] + [_fmt(v) for v in gyro]
        if mag is None or any(math.isnan(v) for v in mag):
            cells += ["", "", ""]
        else:
            cells += [_fmt(v) for v in mag]
        cells += [_fmt(extra.get(c, math.nan)) for c in self.columns[len(REQUIRED):]]
        self._file.write(",".join(cells) + "\n")
        self.rows_written += 1
        if time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def write_recording(self, rec: Recording):
        """All rows of a recording (its extra columns must be among this writer's columns)."""
        extra_names = self.columns[len(REQUIRED):]
        for i in range(len(rec)):
            extra = {c: rec.extra[c][i] for c in extra_names if c in rec.extra}
            self.write_row(rec.t[i], rec.accel[i], rec.gyro[i], rec.mag[i], **extra)

    def flush(self):
        self._file.flush()
        self._last_flush = time.monotonic()

    def close(self):
        if self._owns_file:
            self._file.close()  # flush, fsync, and put it in place (magcal.outputs.StreamingOutput)
        else:
            self._file.flush()

    def abandon(self):
        """After a failed write: stop without putting a half-written file in place of an old one; returns the
        file that holds the rows so far."""
        if self._owns_file:
            return self._file.abandon()
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_recording(path, rec: Recording, *, inputs=()):
    """Write a whole recording (metadata, extra columns) to `path`, atomically (magcal.outputs)."""
    with open_atomic(path, inputs=inputs) as out:
        with RecordingWriter(path, extra_columns=list(rec.extra), metadata=rec.metadata, file=out) as writer:
            writer.write_recording(rec)


def _fmt(value, time_column=False):
    if isinstance(value, str):
        return value
    value = float(value)
    if math.isnan(value):
        return ""
    # 10 significant digits keep microseconds for an hour-long recording; sensors need far fewer.
    return f"{value:.10g}" if time_column else f"{value:.7g}"
