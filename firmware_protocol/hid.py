"""Carrying the frame byte stream in 64-byte HID reports (no report IDs).

Byte 0 of a report is n, the count of stream bytes that follow (1..63); the rest is zero padding.
hidapi's write() wants a leading report-ID byte 0x00 in front of the 64 bytes: use `for_hidapi_write`.
"""

from .errors import HidReportError

REPORT_SIZE = 64
MAX_STREAM_BYTES = REPORT_SIZE - 1  # 63


def to_reports(stream: bytes) -> list[bytes]:
    """Cut stream bytes into 64-byte reports, each as full as possible (an empty stream gives none)."""
    stream = bytes(stream)
    reports = []
    for start in range(0, len(stream), MAX_STREAM_BYTES):
        piece = stream[start:start + MAX_STREAM_BYTES]
        reports.append(bytes((len(piece),)) + piece.ljust(MAX_STREAM_BYTES, b"\x00"))
    return reports


def for_hidapi_write(report: bytes) -> bytes:
    """The buffer to pass to hidapi's write(): report-ID 0x00, then the 64-byte report."""
    report = bytes(report)
    if len(report) != REPORT_SIZE:
        raise HidReportError(f"A HID report is {REPORT_SIZE} bytes, got {len(report)}.")
    return b"\x00" + report


def from_report(report: bytes) -> bytes:
    """The stream bytes carried by one report; raises HidReportError for a report that must be ignored."""
    report = bytes(report)
    if not report:
        raise HidReportError("Empty HID report.")
    count = report[0]
    if not 1 <= count <= MAX_STREAM_BYTES:
        raise HidReportError(f"HID report length byte is {count}; it must be 1..{MAX_STREAM_BYTES}.")
    if len(report) < 1 + count:
        raise HidReportError(f"HID report length byte is {count} but only {len(report) - 1} bytes follow.")
    return report[1:1 + count]


class ReportReassembler:
    """Turns received reports back into the byte stream, counting the reports it had to ignore."""

    def __init__(self) -> None:
        self.ignored = 0

    def feed(self, report: bytes) -> bytes:
        """Stream bytes of `report` (b"" for an ignored report; see `ignored`)."""
        try:
            return from_report(report)
        except HidReportError:
            self.ignored += 1
            return b""
