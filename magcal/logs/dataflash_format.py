"""The ArduPilot DataFlash binary format (.bin): every message of a log, by name, as numpy column arrays.

Written by hand because no maintained library reads it fast: pymavlink's DFReader builds one Python object per
message (about 1 MB/s). The format is fully self-describing, so a structured numpy view of each message type is
exact. Facts from ArduPilot's libraries/AP_Logger/LogStructure.h and pymavlink's DFReader.py:

- Every message is 0xA3 0x95, a type byte, then its fields packed little-endian, no padding.
- Type 128 is FMT (Type u8, Length u8 counting the 3 header bytes, Name char[4], Format char[16], Columns
  char[64]) and describes one type. Every log starts with the FMT of FMT itself; newer ArduPilot writes the other
  FMT records lazily, just before a type's first use, so they appear anywhere in the log.
- Format characters: a int16[32], b int8, B uint8, h int16, H uint16, i int32, I uint32, f float32, d float64,
  g float16, n char[4], N char[16], Z char[64], c int16·0.01, C uint16·0.01, e int32·0.01, E uint32·0.01,
  L int32 latitude/longitude ·1e-7 degrees, M uint8 flight mode, q int64, Q uint64. The 0.01 and 1e-7 scalings
  are applied here as DFReader applies them (dividing by 100 or 1e7, for the same floating-point result).
- Newer logs add UNIT (Id, Label), MULT (Id, Mult) and FMTU (FmtType, UnitIds, MultIds): a unit and a multiplier
  for each column, '#' marking the instance column. They are reported (`MessageFormat.units`, `.multipliers`)
  and, as in DFReader, not applied to the values.

Damage is handled as DFReader does, a little stricter: a message counts only when the bytes after it start the
next message (or nothing of the log follows it), so a record cut short by lost bytes is dropped; after damage
the reader resynchronises on the next 0xA3 0x95 whose type is known and whose successor checks out. A cut-off
last message is dropped and counted. A file that does not start like a DataFlash log is refused at once, from its
first bytes, with what it looks like.
"""

from __future__ import annotations

import bisect
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from magcal.errors import RecordingError, reading
from magcal.progress import progress

HEADER = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LENGTH = 89
# The record every DataFlash log begins with: the FMT message describing FMT itself (type 128, length 89).
FMT_OF_FMT = HEADER + bytes([FMT_TYPE, FMT_TYPE, FMT_LENGTH]) + b"FMT"
# How far into the file the FMT of FMT may start (a few bytes of junk before it are tolerated, as DFReader does).
_START_SEARCH_BYTES = 4096
_CHUNK_BYTES = 4 << 20  # progress is reported this often

# format character -> (numpy dtype, divisor applied after the read or None)
_FIELD_TYPES = {
    "a": (("<i2", (32,)), None), "b": ("i1", None), "B": ("u1", None), "h": ("<i2", None), "H": ("<u2", None),
    "i": ("<i4", None), "I": ("<u4", None), "f": ("<f4", None), "d": ("<f8", None), "g": ("<f2", None),
    "n": ("S4", None), "N": ("S16", None), "Z": ("S64", None), "M": ("u1", None), "q": ("<i8", None),
    "Q": ("<u8", None),
    # scaled as DFReader does: value / (1 / multiplier)
    "c": ("<i2", 1 / 0.01), "C": ("<u2", 1 / 0.01), "e": ("<i4", 1 / 0.01), "E": ("<u4", 1 / 0.01),
    "L": ("<i4", 1 / 1.0e-7),
}
_FMT_STRUCT = struct.Struct("<BB4s16s64s")


@dataclass(frozen=True)
class MessageFormat:
    """One message type as its FMT record (and FMTU, when the log has one) describes it."""

    type_id: int
    name: str
    length: int  # bytes, with the 3 header bytes
    format: str
    columns: tuple[str, ...]
    units: dict = field(default_factory=dict, compare=False)  # column -> unit name ("" when none)
    multipliers: dict = field(default_factory=dict, compare=False)  # column -> multiplier (not applied)
    instance_field: str | None = field(default=None, compare=False)

    @property
    def decodable(self) -> bool:
        """True when every format character is known and the fields fill exactly Length - 3 bytes."""
        try:
            return _dtype_of(self.format).itemsize == self.length - 3
        except KeyError:
            return False


@dataclass
class Messages:
    """All messages of one name, in log order: each column as a numpy array (strings as str arrays), and
    `offsets`, each message's byte offset in the file (the log's own order, for messages without a time)."""

    name: str
    format: MessageFormat
    columns: dict[str, np.ndarray]
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets)

    def __getitem__(self, column: str) -> np.ndarray:
        return self.columns[column]

    def __contains__(self, column: str) -> bool:
        return column in self.columns


@dataclass
class DataFlashLog:
    """A parsed log: `messages` by name (only the names asked for), `counts` of every name, the formats, and
    what damage was met (`skipped_bytes` in `resyncs` places, `trailing_bytes` cut off at the end)."""

    source: str
    size: int
    messages: dict[str, Messages]
    counts: dict[str, int]
    formats: dict[str, MessageFormat]
    skipped_bytes: int = 0
    resyncs: int = 0
    trailing_bytes: int = 0

    def __contains__(self, name: str) -> bool:
        return name in self.messages and len(self.messages[name]) > 0

    def __getitem__(self, name: str) -> Messages:
        return self.messages[name]

    def get(self, name: str) -> Messages | None:
        return self.messages.get(name) if name in self else None


# ---------------------------------------------------------------------------------------------------------------
# Reading


def read_dataflash_log(path, names=None, *, describe_progress: str | None = None) -> DataFlashLog:
    """Parse the DataFlash log at `path`; decode the messages named in `names` (all when None). A file that is not
    a DataFlash log is a RecordingError naming what it looks like."""
    path = Path(path)
    with reading(path, "an ArduPilot DataFlash log"):
        with open(path, "rb") as handle:
            _refuse_unless_dataflash(handle.read(_START_SEARCH_BYTES + len(FMT_OF_FMT)), path)  # a large file of
            handle.seek(0)  # another kind is refused before it is read
            data = handle.read()
    return parse_dataflash(data, names, source=str(path), describe_progress=describe_progress or f"reading {path.name}")


def parse_dataflash(data: bytes, names=None, *, source: str = "<bytes>", describe_progress: str | None = None
                    ) -> DataFlashLog:
    """Parse DataFlash bytes (see read_dataflash_log)."""
    start = _refuse_unless_dataflash(data[:_START_SEARCH_BYTES + len(FMT_OF_FMT)], source)
    # the bar counts each byte twice: once when the messages are found, once when they are decoded
    with progress(2 * len(data), describe_progress or "reading log", unit="B") as advance:
        walk = _walk_fast(data, start, advance) or _walk(data, start, advance)
        return _decode(data, walk, names, source, advance)


def _refuse_unless_dataflash(head: bytes, source) -> int:
    """Where the log starts (the FMT of FMT record); a RecordingError saying what the file looks like otherwise."""
    start = head.find(FMT_OF_FMT)
    if start < 0:
        raise RecordingError(source, None, f"is not an ArduPilot DataFlash log: {looks_like(head[:512])}")
    return start


def looks_like(head: bytes) -> str:
    """What the first bytes of a file look like, as the end of a sentence (for a refusal)."""
    if not head:
        return "the file is empty."
    for magic, what in ((b"ULog", "a PX4 ULog (.ulg)"), (b"#ROSBAG", "a ROS 1 bag"),
                        (b"\x89MCAP", "an MCAP file (a ROS 2 bag)"), (b"SQLite format 3\x00", "an SQLite database"),
                        (b"\x1f\x8b", "gzip-compressed data; uncompress it first"),
                        (b"PK\x03\x04", "a zip archive; unpack it first"), (b"\x89PNG", "a PNG image"),
                        (b"%PDF", "a PDF document")):
        if head.startswith(magic):
            return f"it looks like {what}."
    if len(head) > 8 and head[8] in (0xFE, 0xFD):
        return "it looks like a MAVLink telemetry log (.tlog: a timestamp, then a MAVLink packet)."
    if head.startswith(HEADER):
        return "it starts like a DataFlash record but not with the FMT record every ArduPilot log begins with."
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is not None and all(c.isprintable() or c in "\r\n\t" for c in text[:-4]):
        if text.startswith("FMT,") or text.startswith("FMT, "):
            return "it looks like an ArduPilot text log (.log); give the binary .bin log instead."
        return "it looks like text" + (" (a CSV file?)." if "," in text else ".")
    return f"it looks like binary data of another kind (it starts {head[:8].hex(' ')})."


@dataclass
class _Walk:
    positions: np.ndarray  # byte offset of every accepted message, in log order
    definitions: list  # (offset, MessageFormat) of every FMT record accepted, in log order
    skipped: int
    resyncs: int
    trailing: int


def _walk_fast(data: bytes, start: int, advance) -> _Walk | None:
    """The walk of `_walk`, with the work per message done by numpy: every 0xA3 0x95 in the file, each one's
    length from one table of every FMT record in the file, and whether the next message starts right after it.
    Python visits only where that chain is not simply the next head: false heads inside a message, and damage.
    The one table is right only when no type is defined twice with two lengths and every message met is defined
    by an FMT record before it; otherwise this returns None and `_walk` follows the log in order."""
    b = np.frombuffer(data, dtype=np.uint8)
    n = len(b)
    if n < 3:
        return None
    heads = _heads(data, start)
    types = b[heads + 2]
    lengths = np.zeros(256, dtype=np.int64)
    lengths[FMT_TYPE] = FMT_LENGTH
    candidates = [f for p in heads[types == FMT_TYPE] if (f := _parse_fmt(data, int(p))) and _plausible(f)]
    for fmt in candidates:
        if lengths[fmt.type_id] and lengths[fmt.type_id] != fmt.length and fmt.type_id != FMT_TYPE:
            return None  # a type with two lengths: only the log's order says which holds where
        lengths[fmt.type_id] = fmt.length
    if lengths[FMT_TYPE] != FMT_LENGTH:
        return None
    size = lengths[types]
    after = heads + size
    following = np.searchsorted(heads, after)  # the head at `after`, if there is one there
    linked = (size > 0) & ((heads[np.minimum(following, len(heads) - 1)] == after) | (after == n))  # or the end
    following[~linked] = -1
    advance(n // 2)
    # The chain runs through consecutive heads wherever each links to the next one; Python visits only the heads
    # where that does not hold (false heads inside a message are jumped over, damage is resynchronised).
    irregular = np.flatnonzero(following != np.arange(1, len(heads) + 1)).tolist()
    last_header = data.rfind(HEADER)
    runs: list[tuple[int, int]] = []  # chain as ranges of head indices
    skips = [(0, start, True)] if start else []
    i, count = 0, len(heads)
    while i < count:
        k = bisect.bisect_left(irregular, i)
        stop = irregular[k] if k < len(irregular) else count
        if stop > i:
            runs.append((i, stop))
            i = stop
            continue
        j = int(following[i])
        if j >= 0:
            runs.append((i, i + 1))
            i = j
            continue
        # the successor fails (see _walk): the last message of the log, an FMT record that checks out, or damage
        at, length = int(heads[i]), int(size[i])
        end = int(heads[runs[-1][1] - 1] + size[runs[-1][1] - 1]) if runs else start
        if length and at + length <= n and at + length > last_header:
            runs.append((i, i + 1))
            break
        if length and at + length <= n and types[i] == FMT_TYPE and _fmt_checks_out(data, at):
            runs.append((i, i + 1))
            i = int(np.searchsorted(heads, at + length))
            if i < count:
                skips.append((at + length, int(heads[i]) - at - length, True))
            continue
        if i + 1 < count:
            skips.append((at, int(heads[i + 1]) - at, at == end))
        i += 1
    advance(n - n // 2)

    chain_array = (np.concatenate([np.arange(a, b) for a, b in runs]) if runs else np.zeros(0, np.int64))
    positions = heads[chain_array]
    chain_types = types[chain_array]
    definitions = [(int(p), f) for p in positions[chain_types == FMT_TYPE] if (f := _parse_fmt(data, int(p)))
                   and f.length >= 3]
    first_definition = np.full(256, n, dtype=np.int64)
    first_definition[FMT_TYPE] = start
    for at, fmt in reversed(definitions):
        first_definition[fmt.type_id] = at
    if np.any(positions < first_definition[chain_types]):
        return None  # a message before its type's FMT record on the chain: the log's order decides
    accepted_end = int(positions[-1] + size[chain_array[-1]]) if len(positions) else start
    damage = [(size_, first) for at, size_, first in skips if at < accepted_end]
    return _Walk(positions, definitions, sum(s for s, _ in damage), sum(f for _, f in damage), n - accepted_end)


def _heads(data: bytes, start: int) -> np.ndarray:
    """Offsets (>= start) of every 0xA3 0x95 followed by a type byte."""
    b = np.frombuffer(data, dtype=np.uint8)
    heads = np.flatnonzero((b[:-2] == 0xA3) & (b[1:-1] == 0x95))
    return heads[heads >= start]


def _walk(data: bytes, start: int, advance) -> _Walk:
    """Follow the chain of messages from `start`: each message's type gives its length, and the next message must
    start right after it. A Python loop over messages (not bytes): the lengths depend on FMT records met on the
    way, read in order; it runs at about 60 MB/s and is what `_walk_fast` falls back to."""
    n = len(data)
    # A header after the end makes "a message ends exactly at the end" pass the successor check; the zeros let a
    # message that runs past the end be looked at without an IndexError (it then fails the check).
    padded = data + HEADER + bytes(260)
    last_header = data.rfind(HEADER)
    lengths = [0] * 256
    lengths[FMT_TYPE] = FMT_LENGTH
    chain: list[int] = []
    append = chain.append
    definitions = []
    skips = [(0, start, True)] if start else []  # (offset, bytes skipped, first skip after a good message)
    accepted_end = start
    pos, stop = start, n - 2  # a header needs 3 bytes
    reported = 0
    while pos < stop:
        limit = min(pos + _CHUNK_BYTES, stop)
        while pos < limit:
            # here `pos` is known to start with the two header bytes
            t = padded[pos + 2]
            length = lengths[t]
            if length:
                nxt = pos + length
                if padded[nxt] == 0xA3 and padded[nxt + 1] == 0x95:  # (past the end this meets the padding)
                    append(pos)
                    if t == FMT_TYPE:
                        _define(padded, pos, lengths, definitions)
                    pos = accepted_end = nxt
                    continue
                # The successor fails. Keep the message when nothing of the log follows it (it is the last one;
                # padding or a cut-off message follows), or when it is an FMT record whose own fields check out
                # (dropping it would lose its whole type).
                if nxt <= n and nxt > last_header:
                    append(pos)
                    if t == FMT_TYPE:
                        _define(padded, pos, lengths, definitions)
                    accepted_end = nxt
                    break
                if nxt <= n and t == FMT_TYPE and _fmt_checks_out(padded, pos):
                    append(pos)
                    _define(padded, pos, lengths, definitions)
                    pos = accepted_end = nxt
            following = data.find(HEADER, pos + 1)
            if following < 0:
                break
            skips.append((pos, following - pos, pos == accepted_end))
            pos = following
        else:
            advance(pos - reported)
            reported = pos
            continue
        break
    advance(n - reported)
    # Bytes after the last accepted message are trailing: a message cut off at the end, or junk after the log.
    damage = [(size, first) for at, size, first in skips if at < accepted_end]
    return _Walk(np.array(chain, dtype=np.int64), definitions, sum(size for size, _ in damage),
                 sum(first for _, first in damage), n - accepted_end)


def _fmt_checks_out(data: bytes, pos: int) -> bool:
    fmt = _parse_fmt(data, pos)
    return fmt is not None and _checks_out(fmt)


def _plausible(fmt: MessageFormat) -> bool:
    """An FMT record that may be one (a format character unknown here still gives its type a length)."""
    return fmt.length >= 3 and bool(fmt.name) and fmt.name.isprintable() and fmt.format.isprintable()


def _checks_out(fmt: MessageFormat) -> bool:
    """An FMT record that is surely one: a printable name and a format that fills exactly its length."""
    return fmt.decodable and fmt.name.isprintable() and bool(fmt.name)


def _define(data: bytes, pos: int, lengths: list, definitions: list) -> None:
    fmt = _parse_fmt(data, pos)
    if fmt is None or fmt.length < 3:
        return
    lengths[fmt.type_id] = fmt.length
    definitions.append((pos, fmt))


def _parse_fmt(data: bytes, pos: int) -> MessageFormat | None:
    try:
        type_id, length, name, fmt, columns = _FMT_STRUCT.unpack_from(data, pos + 3)
    except struct.error:
        return None
    columns_text = _text(columns)
    return MessageFormat(type_id, _text(name), length, _text(fmt),
                         tuple(columns_text.split(",")) if columns_text else ())


def _text(raw: bytes) -> str:
    """A char[] field as DFReader reads it: up to the first NUL, UTF-8 or else Latin-1."""
    raw = raw.split(b"\0", 1)[0]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _dtype_of(fmt: str) -> np.dtype:
    """The packed (unaligned) structured dtype of a format string; fields named f0, f1, ..."""
    return np.dtype({"names": [f"f{i}" for i in range(len(fmt))],
                     "formats": [_FIELD_TYPES[c][0] for c in fmt]}, align=False)


# ---------------------------------------------------------------------------------------------------------------
# Decoding


def _decode(data: bytes, walk: _Walk, names, source: str, advance=lambda _: None) -> DataFlashLog:
    buffer = np.frombuffer(data, dtype=np.uint8)
    positions = walk.positions
    types = buffer[positions + 2] if len(positions) else np.zeros(0, np.uint8)
    order = np.argsort(types, kind="stable")  # grouped by type, each group in log order
    bounds = np.searchsorted(types[order], np.arange(257))
    groups = {}  # (name, MessageFormat) -> list of offset arrays
    for type_id in np.flatnonzero(np.diff(bounds)):
        at = positions[order[bounds[type_id]:bounds[type_id + 1]]]
        for fmt, part in _split_by_definition(int(type_id), at, walk.definitions):
            groups.setdefault(fmt.name, []).append((fmt, part))

    counts = {name: int(sum(len(p) for _, p in parts)) for name, parts in groups.items()}
    formats = {name: parts[-1][0] for name, parts in groups.items()}
    for _, fmt in walk.definitions:  # types declared but never written count too (0 messages)
        counts.setdefault(fmt.name, 0)
        formats.setdefault(fmt.name, fmt)
    units = _units(buffer, groups)
    formats = {name: units.get(fmt.type_id, lambda f: f)(fmt) for name, fmt in formats.items()}
    wanted = set(groups) if names is None else set(names) & set(groups)
    messages = {}
    done = 0
    for name in wanted:
        parts = [(formats[name] if fmt == formats[name] else fmt, offsets) for fmt, offsets in groups[name]]
        messages[name] = _messages(buffer, name, parts)
        size = sum(fmt.length * len(offsets) for fmt, offsets in parts)
        advance(size)
        done += size
    advance(len(data) - done)
    return DataFlashLog(source, len(data), messages, counts, formats, walk.skipped, walk.resyncs, walk.trailing)


def _split_by_definition(type_id: int, offsets: np.ndarray, definitions: list):
    """The offsets of one type cut where an FMT record redefines it (logs joined from different firmware)."""
    defs = [(pos, fmt) for pos, fmt in definitions if fmt.type_id == type_id]
    distinct = [defs[0]] if defs else []
    for pos, fmt in defs[1:]:
        if fmt != distinct[-1][1]:
            distinct.append((pos, fmt))
    if len(distinct) <= 1:
        return [(distinct[0][1], offsets)] if distinct else []
    cuts = np.searchsorted(offsets, [pos for pos, _ in distinct[1:]])
    return [(fmt, part) for (_, fmt), part in zip(distinct, np.split(offsets, cuts)) if len(part)]


def _messages(buffer: np.ndarray, name: str, parts) -> Messages:
    """Decode the messages of one name. Parts with different formats (a log joined from two firmware versions)
    keep the columns that all of them have."""
    decoded = [(fmt, offsets, _columns(buffer, fmt, offsets)) for fmt, offsets in parts]
    fmt = decoded[-1][0]
    if len(decoded) == 1:
        return Messages(name, fmt, decoded[0][2], decoded[0][1])
    common = [c for c in decoded[-1][2] if all(c in cols for _, _, cols in decoded)]
    columns = {c: np.concatenate([cols[c] for _, _, cols in decoded]) for c in common}
    return Messages(name, fmt, columns, np.concatenate([offsets for _, offsets, _ in decoded]))


def _columns(buffer: np.ndarray, fmt: MessageFormat, offsets: np.ndarray) -> dict[str, np.ndarray]:
    if not fmt.decodable:
        return {}
    size = fmt.length - 3
    # Every message body of this type as one row: a strided view of the file with one row per byte offset,
    # indexed by the offsets, copies exactly the bodies (no per-byte index array).
    windows = np.lib.stride_tricks.as_strided(buffer[3:], shape=(len(buffer) - 3 - size + 1, size), strides=(1, 1))
    rows = windows[offsets] if size else np.zeros((len(offsets), 0), np.uint8)
    table = rows.view(_dtype_of(fmt.format)).reshape(len(offsets))
    columns = {}
    for i, (char, column) in enumerate(zip(fmt.format, fmt.columns)):
        if column in columns or not column:
            continue
        values = table[f"f{i}"]
        divisor = _FIELD_TYPES[char][1]
        if divisor is not None:
            values = values.astype(np.float64) / divisor
        elif char in "nNZ":
            values = _strings(values)
        else:
            values = np.ascontiguousarray(values)
        columns[column] = values
    return columns


def _strings(raw: np.ndarray) -> np.ndarray:
    """char[] fields as str, each decoded once per distinct value."""
    distinct, inverse = np.unique(raw, return_inverse=True)
    text = np.array([_text(bytes(v)) for v in distinct] or [""], dtype=object)
    return text[inverse.reshape(-1)].astype(str) if len(raw) else np.zeros(0, dtype=str)


def _units(buffer: np.ndarray, groups: dict) -> dict:
    """type id -> a function that gives a MessageFormat its units from the FMTU/UNIT/MULT records, if any."""
    def decoded(name):
        return _messages(buffer, name, groups[name]) if name in groups else None

    fmtu, unit, mult = decoded("FMTU"), decoded("UNIT"), decoded("MULT")
    if fmtu is None or "FmtType" not in fmtu:
        return {}
    unit_names = {}
    if unit is not None and {"Id", "Label"} <= set(unit.columns):
        unit_names = {chr(int(i)): label for i, label in zip(unit["Id"], unit["Label"])}
    multipliers = {}
    if mult is not None and {"Id", "Mult"} <= set(mult.columns):
        multipliers = {chr(int(i)): float(f"{float(m):.7g}") for i, m in zip(mult["Id"], mult["Mult"])}
    result = {}
    for type_id, unit_ids, mult_ids in zip(fmtu["FmtType"], fmtu.columns.get("UnitIds", ()),
                                           fmtu.columns.get("MultIds", ())):
        result[int(type_id)] = _with_units(str(unit_ids), str(mult_ids), unit_names, multipliers)
    return result


def _with_units(unit_ids: str, mult_ids: str, unit_names: dict, multipliers: dict):
    def give(fmt: MessageFormat) -> MessageFormat:
        units = {c: unit_names.get(u, "") for c, u in zip(fmt.columns, unit_ids)}
        mults = {c: multipliers[m] for c, m in zip(fmt.columns, mult_ids) if m in multipliers}
        instance = next((c for c, u in zip(fmt.columns, unit_ids) if u == "#"), None)
        return MessageFormat(fmt.type_id, fmt.name, fmt.length, fmt.format, fmt.columns, units, mults, instance)

    return give
