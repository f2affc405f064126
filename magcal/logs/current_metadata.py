"""The calibration a log was flown with, carried in a recording CSV's metadata, so that `magcal convert` loses it
not: `# current_calibration: {compact JSON of the calibration file}`. Reading the CSV back restores
Recording.current, and fitting the CSV is then judged against the same calibration as fitting the log."""

from __future__ import annotations

import json

from magcal.errors import RecordingError

KEY = "current_calibration"


def to_metadata(cal) -> str:
    """One line of JSON (the calibration file's content)."""
    return json.dumps(cal.to_dict(), separators=(",", ":"), allow_nan=False)


def from_metadata(metadata: dict, source: str):
    """The Calibration in `metadata`, None when it holds none; a broken one is refused naming the file."""
    text = metadata.get(KEY)
    if text is None:
        return None
    from magcal.calibration import Calibration, CalibrationError  # calibration files are not a reader's concern

    try:
        return Calibration.from_dict(json.loads(text), source=f"its {KEY} metadata")
    except (json.JSONDecodeError, CalibrationError) as exc:
        raise RecordingError(source, None, f"has a {KEY} metadata line that is not a calibration ({exc})") from None
