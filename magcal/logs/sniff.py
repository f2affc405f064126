"""What a file looks like from its first bytes, for the formats that have no magic number (MAVLink telemetry logs)
and for the files magcal cannot read at all, so the refusal names what the file is instead of a CSV parse error.

Bounded work: only the head of the file is looked at (magcal.logs reads a few kilobytes).
"""

from __future__ import annotations

MAVLINK1, MAVLINK2 = 0xFE, 0xFD
_SIGNED = 0x01  # MAVLink 2 incompat_flags bit: a 13-byte signature follows the checksum
_CHECKED_RECORDS = 3

# (magic at offset 0, what it is); checked in order, so longer prefixes first where they share a start.
_SIGNATURES = (
    (b"PK\x03\x04", "looks like a ZIP archive (unpack it first)"),
    (b"PK\x05\x06", "looks like an empty ZIP archive"),
    (b"\x1f\x8b", "looks like a gzip-compressed file (unpack it first)"),
    (b"BZh", "looks like a bzip2-compressed file (unpack it first)"),
    (b"\xfd7zXZ\x00", "looks like an xz-compressed file (unpack it first)"),
    (b"7z\xbc\xaf\x27\x1c", "looks like a 7-Zip archive (unpack it first)"),
    (b"(\xb5/\xfd", "looks like a zstd-compressed file (unpack it first)"),
    (b"\x7fELF", "looks like an ELF executable or firmware image, not a log"),
    (b"\x89PNG", "looks like a PNG image"),
    (b"\xff\xd8\xff", "looks like a JPEG image"),
    (b"GIF8", "looks like a GIF image"),
    (b"%PDF", "looks like a PDF document"),
    (b"\xd4\xc3\xb2\xa1", "looks like a pcap network capture"),
    (b"\xa1\xb2\xc3\xd4", "looks like a pcap network capture"),
    (b"\x0a\x0d\x0d\x0a", "looks like a pcapng network capture"),
    (b"\xff\xfe", "looks like UTF-16 text; save it as UTF-8"),
    (b"\xfe\xff", "looks like UTF-16 text; save it as UTF-8"),
    (b"ULog", "looks like a PX4 ULog of a format version magcal does not know"),
    (b"#ROSBAG", "looks like a ROS bag of a version other than 2.0 (ROS 1 bags are V2.0)"),
)


def looks_like_tlog(head: bytes) -> bool:
    """A MAVLink telemetry log (what MAVProxy and Mission Planner record): each record is an 8-byte big-endian
    timestamp in µs, then one MAVLink v1 (0xFE) or v2 (0xFD) frame. The first records must chain exactly: each
    frame's length byte puts the next record's frame marker where it belongs."""
    offset, checked = 0, 0
    while checked < _CHECKED_RECORDS and offset + 9 < len(head):
        marker = head[offset + 8]
        if marker == MAVLINK1:
            size = 6 + head[offset + 9] + 2
        elif marker == MAVLINK2 and offset + 11 < len(head):
            size = 10 + head[offset + 9] + 2 + (13 if head[offset + 10] & _SIGNED else 0)
        else:
            return False
        offset += 8 + size
        checked += 1
    # One whole record is enough only when the file (the head is all of it) ends exactly there.
    return checked >= _CHECKED_RECORDS or (checked > 0 and offset == len(head))


def _mostly_text(data: bytes) -> bool:
    """Printable ASCII, line breaks and tabs make up nearly all of it: text in some 8-bit encoding."""
    printable = sum(1 for b in data if 32 <= b < 127 or b in (9, 10, 13))
    return printable >= 0.9 * len(data)


def describe_unknown(head: bytes) -> str | None:
    """None when `head` is text a recording CSV could be; else what the file looks like, as a phrase that follows
    "it" ("is empty", "looks like a ZIP archive", ...)."""
    if not head:
        return "is empty"
    for magic, what in _SIGNATURES:
        if head.startswith(magic):
            return what
    if head[:4] in (b"\x00\x00\xfe\xff", b"\xff\xfe\x00\x00"):
        return "looks like UTF-32 text; save it as UTF-8"
    text = head.lstrip(b"\xef\xbb\xbf")
    if b"\x00" in text:
        # UTF-16 without a byte-order mark: every other byte of ASCII text is zero.
        if text[1::2].count(0) > 0.9 * len(text[1::2]) or text[0::2].count(0) > 0.9 * len(text[0::2]):
            return "looks like UTF-16 text; save it as UTF-8"
        return f"holds binary data of no format magcal knows (it starts {text[:8].hex(' ')})"
    try:
        decoded = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(text) - 4:  # not merely a character cut at the end of the head
            if _mostly_text(text):  # a spreadsheet's "CSV" in Windows-1252 or Latin-1 (µ as 0xB5)
                return (f"is text, but not UTF-8 (byte {exc.start + 1} is 0x{text[exc.start]:02x}, as Latin-1 or "
                        "Windows-1252 write µ or °); save it as UTF-8")
            return f"holds binary data of no format magcal knows (it starts {text[:8].hex(' ')})"
        decoded = text[:exc.start].decode("utf-8")
    stripped = decoded.lstrip()
    if stripped.startswith("FMT,") or "\nFMT," in decoded[:2048]:
        return ("looks like an ArduPilot DataFlash log exported as text (.log); give magcal the binary .bin log "
                "from the vehicle's SD card or downloaded with the ground station")
    if stripped.startswith(":") and all(line.startswith(":") for line in stripped.splitlines()[:4] if line):
        return "looks like an Intel HEX firmware image, not a log"
    if stripped.startswith("{") and ('"image"' in decoded or '"board_id"' in decoded):
        return "looks like a firmware file (.apj/.px4 JSON), not a log"
    return None
