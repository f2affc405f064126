"""A magnetometer calibration: the numbers a fit produces, how they correct a reading, and the JSON file.

    corrected = soft_iron @ (raw - hard_iron)                                    (µT, body frame FRD)
    h         = heading of the corrected field (2-D, or tilt-compensated with roll/pitch)
    heading   = h - (A + B sin h + C cos h + D sin 2h + E cos 2h)                 (degrees, [0, 360))

The file is JSON with a `format_version`. Each version ever written has its own reader (`_READERS`) that turns
its dict into the current constructor's arguments, so a newer magcal keeps reading older files; a file newer
than this magcal is refused. Every check that loading does also runs on construction, so a Calibration in
memory is always one that could be saved and used.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import ClassVar

import numpy as np

from firmware_protocol.record import METHOD_IDS

import magcal
from magcal.angles import deviation_deg, tilt_compensated, wrap_360
from magcal.errors import InputDataError
from magcal.methods import PLANAR_NAMES
from magcal.outputs import write_text

HEADING_MODES = ("2d", "tilt")
# Methods that calibrate only the horizontal plane of a level turn; their heading is never tilt-compensated.
PLANAR_METHODS = PLANAR_NAMES
# The soft-iron matrix must be safely invertible: a condition number beyond this means a degenerate fit.
MAX_SOFT_IRON_CONDITION = 1e6


class CalibrationError(InputDataError):
    """A calibration whose numbers are unusable (wrong shape, not finite, soft iron not invertible), or a bad file."""


def _same_number(a: float, b: float) -> bool:
    """a == b, with NaN (unknown) equal to NaN."""
    return a == b or (math.isnan(a) and math.isnan(b))


def _utc_now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


@dataclass(eq=False)  # the generated __eq__ would compare numpy arrays with `==`, whose truth value is ambiguous
class Calibration:
    """A magnetometer calibration, with units.

    hard_iron    (3,) µT, body frame FRD: the offset subtracted from the raw reading.
    soft_iron    (3, 3), dimensionless: corrected = soft_iron @ (raw - hard_iron). A 2-D method puts a 2x2 block
                 top-left and 1 at [2, 2].
    deviation    (5,) degrees: compass-swinging coefficients A, B, C, D, E, a function of the heading h of the
                 corrected field: heading = h - (A + B sin h + C cos h + D sin 2h + E cos 2h).
    heading_mode "2d" (atan2(-my', mx'), no tilt compensation; the paper's planar methods) or "tilt"
                 (tilt-compensated with roll/pitch, radians, from an attitude filter).
    field_uT     total field strength the calibration saw after correction, µT (NaN when unknown).
    dip_deg      inclination the calibration saw, degrees, positive down (NaN when a 2-D method can't tell).
    method       name of the fit method ("conventional", "linear", "sinusoidal", "ellipsoid", "joint", ...).
    quality      figures of merit, floats (e.g. fit_rms_deg, est_heading_rms_deg, coverage_deg, n_mag).
    device       board identity when known (name, uid, firmware), JSON-serialisable.
    forced       the gates `--force` overrode to give this calibration (one sentence each); empty when none was,
                 so a file says whether it is a forced calibration, and `export` warns about one.
    created      UTC ISO-8601 time of creation.
    tool_version magcal version that made it.
    """

    hard_iron: np.ndarray
    soft_iron: np.ndarray
    deviation: np.ndarray
    heading_mode: str
    field_uT: float
    dip_deg: float
    method: str
    quality: dict = field(default_factory=dict)
    device: dict | None = None
    forced: list = field(default_factory=list)
    created: str = field(default_factory=_utc_now)
    tool_version: str = magcal.__version__

    FORMAT_VERSION: ClassVar[int] = 1

    def __post_init__(self):
        self.hard_iron = _vector("hard_iron", self.hard_iron, (3,))
        self.soft_iron = _vector("soft_iron", self.soft_iron, (3, 3))
        self.deviation = _vector("deviation", self.deviation, (5,))
        cond = np.linalg.cond(self.soft_iron)
        if not cond < MAX_SOFT_IRON_CONDITION:
            raise CalibrationError(f"soft_iron is not invertible (condition number {cond:.3g}); the fit is degenerate.")
        if np.linalg.det(self.soft_iron) <= 0:
            raise CalibrationError("soft_iron has a non-positive determinant, so it would mirror the field; "
                                   "check the board's axis mapping.")
        if self.heading_mode not in HEADING_MODES:
            raise CalibrationError(f"heading_mode must be one of {', '.join(HEADING_MODES)}, "
                                   f"got {self.heading_mode!r}.")
        self.field_uT = _optional_number("field_uT", self.field_uT)
        if not (math.isnan(self.field_uT) or 0.0 < self.field_uT < 1000.0):
            raise CalibrationError(f"field_uT must be between 0 and 1000 µT, got {self.field_uT}.")
        self.dip_deg = _optional_number("dip_deg", self.dip_deg)
        if not (math.isnan(self.dip_deg) or -90.0 <= self.dip_deg <= 90.0):
            raise CalibrationError(f"dip_deg must be between -90 and 90 degrees, got {self.dip_deg}.")
        if not isinstance(self.method, str) or not self.method:
            raise CalibrationError(f"method must be a non-empty name, got {self.method!r}.")
        if not isinstance(self.quality, dict):
            raise CalibrationError(f"quality must be a dict of numbers, got {type(self.quality).__name__}.")
        self.quality = {str(k): _optional_number(f"quality[{k!r}]", v) for k, v in self.quality.items()}
        if self.device is not None and not isinstance(self.device, dict):
            raise CalibrationError(f"device must be a dict or None, got {type(self.device).__name__}.")
        if not isinstance(self.forced, (list, tuple)) or not all(isinstance(g, str) for g in self.forced):
            raise CalibrationError(f"forced must be a list of the gates overridden (text), got {self.forced!r}.")
        self.forced = list(self.forced)
        for name in ("created", "tool_version"):
            if not isinstance(getattr(self, name), str):
                raise CalibrationError(f"{name} must be text, got {getattr(self, name)!r}.")

    def __eq__(self, other):
        """The same calibration: every number exactly equal (an unknown field, dip or quality, NaN, equals an
        unknown one) and the same method, heading mode, device, creation time and tool version."""
        if not isinstance(other, Calibration):
            return NotImplemented
        return (all(np.array_equal(getattr(self, name), getattr(other, name))
                    for name in ("hard_iron", "soft_iron", "deviation"))
                and _same_number(self.field_uT, other.field_uT) and _same_number(self.dip_deg, other.dip_deg)
                and self.quality.keys() == other.quality.keys()
                and all(_same_number(v, other.quality[k]) for k, v in self.quality.items())
                and (self.heading_mode, self.method, self.device, self.forced, self.created, self.tool_version)
                == (other.heading_mode, other.method, other.device, other.forced, other.created, other.tool_version))

    __hash__ = None  # mutable, like the dataclass it is

    # -----------------------------------------------------------------------------------------------------------
    # Using it

    @classmethod
    def identity(cls, field_uT=math.nan, dip_deg=math.nan, heading_mode="tilt") -> "Calibration":
        """No correction at all (for data that is already calibrated); field and dip as given, else unknown."""
        return cls(hard_iron=np.zeros(3), soft_iron=np.eye(3), deviation=np.zeros(5), heading_mode=heading_mode,
                   field_uT=field_uT, dip_deg=dip_deg, method="identity")

    def correct(self, mag) -> np.ndarray:
        """Corrected field, µT: soft_iron @ (mag - hard_iron) for a (3,) reading or each row of an (N, 3) array.

        NaN rows (no reading) stay NaN.
        """
        m = np.asarray(mag, dtype=float)
        if m.shape[-1:] != (3,) or m.ndim > 2:
            raise CalibrationError(f"mag must have shape (3,) or (N, 3), got {m.shape}.")
        return (m - self.hard_iron) @ self.soft_iron.T

    def deviation_at(self, h_deg) -> np.ndarray:
        """The deviation A + B sin h + C cos h + D sin 2h + E cos 2h, degrees, at uncorrected heading(s) h."""
        return deviation_deg(h_deg, self.deviation)

    def heading(self, mag, roll=None, pitch=None) -> np.ndarray:
        """Heading in degrees [0, 360) of each reading, deviation applied; NaN where mag is NaN.

        "tilt" mode needs roll and pitch (radians, ZYX, scalars or one per reading); "2d" mode ignores them,
        because a planar calibration says nothing trustworthy about the vertical axis.
        """
        m = self.correct(mag)
        mx, my, mz = m[..., 0], m[..., 1], m[..., 2]
        if self.heading_mode == "tilt":
            if roll is None or pitch is None:
                raise CalibrationError("A tilt-mode calibration needs roll and pitch to compute a heading.")
            xh, yh = tilt_compensated(mx, my, mz, np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float))
        else:
            xh, yh = mx, my
        h = np.degrees(np.arctan2(-yh, xh))
        return np.asarray(wrap_360(h - self.deviation_at(h)))

    # -----------------------------------------------------------------------------------------------------------
    # The file

    def to_dict(self) -> dict:
        """The JSON-ready dict of the current format version (NaN becomes null); `forced` only when it was."""
        data = {
            "format_version": self.FORMAT_VERSION,
            "method": self.method,
            "heading_mode": self.heading_mode,
            "hard_iron_uT": [float(v) for v in self.hard_iron],
            "soft_iron": [[float(v) for v in row] for row in self.soft_iron],
            "deviation_deg": [float(v) for v in self.deviation],
            "field_uT": _json_number(self.field_uT),
            "dip_deg": _json_number(self.dip_deg),
            "quality": {k: _json_number(v) for k, v in self.quality.items()},
            "device": self.device,
            "created": self.created,
            "tool_version": self.tool_version,
        }
        if self.forced:  # an optional field: version-1 readers that predate it ignore it
            data["forced"] = list(self.forced)
        return data

    @classmethod
    def from_dict(cls, data, source: str = "calibration") -> "Calibration":
        """Build from a dict of any supported format version; errors name `source` (the file)."""
        if not isinstance(data, dict):
            raise CalibrationError(f"{source} is not a calibration file: it holds a JSON {type(data).__name__}, "
                                   "not an object.")
        version = data.get("format_version")
        if version is None:
            raise CalibrationError(f"{source} is not a calibration file: it has no format_version.")
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise CalibrationError(f"{source} has an invalid format version {version!r}; "
                                   "it must be a positive integer.")
        if version > cls.FORMAT_VERSION:
            raise CalibrationError(f"{source} has format version {version}; this magcal reads up to "
                                   f"{cls.FORMAT_VERSION} — upgrade magcal.")
        reader = _READERS.get(version)
        if reader is None:
            raise CalibrationError(f"{source} has format version {version}, which no magcal ever wrote.")
        try:
            return cls(**reader(data, source))
        except CalibrationError as exc:
            if str(exc).startswith(source):
                raise
            raise CalibrationError(f"{source}: {exc}") from None

    def save(self, path, *, inputs=()) -> None:
        """Write the JSON file the safe way (magcal.outputs): atomic, regular files only, never over an input."""
        write_text(path, _json_text(self.to_dict()), inputs=inputs)

    @classmethod
    def load(cls, path) -> "Calibration":
        """Read a calibration file; a missing, truncated, non-JSON or incomplete file is refused naming the file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise CalibrationError(f"{path} does not exist; check the path to the calibration file.") from None
        except IsADirectoryError:
            raise CalibrationError(f"{path} is a directory, not a calibration file.") from None
        except UnicodeDecodeError:
            raise CalibrationError(f"{path} is not a calibration file: it is not UTF-8 text.") from None
        except OSError as exc:
            raise CalibrationError(f"{path} cannot be read ({exc.strerror}).") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            where = f"line {exc.lineno} column {exc.colno}"
            raise CalibrationError(f"{path} is not a valid calibration file: its JSON is broken or truncated at "
                                   f"{where} ({exc.msg}).") from None
        return cls.from_dict(data, source=str(path))

    # -----------------------------------------------------------------------------------------------------------
    # The firmware record (firmware_protocol.record.CalibrationRecord)

    def to_record_fields(self) -> dict:
        """Keyword arguments for CalibrationRecord: `CalibrationRecord(**cal.to_record_fields())`.

        The record has no NaN: an unknown field or dip is sent as 0, an unknown quality as 0. Methods the
        protocol has no id for are sent as "external". heading_mode is not in the record (see from_record_fields).
        """
        quality = self.quality.get("est_heading_rms_deg", math.nan)
        return {
            "method": METHOD_IDS.get(self.method, METHOD_IDS["external"]),
            "hard_iron_uT": tuple(float(v) for v in self.hard_iron),
            "soft_iron": tuple(float(v) for v in self.soft_iron.ravel()),  # row-major
            "deviation_deg": tuple(float(v) for v in self.deviation),
            "field_uT": 0.0 if math.isnan(self.field_uT) else self.field_uT,
            "dip_deg": 0.0 if math.isnan(self.dip_deg) else self.dip_deg,
            "quality_deg": 0.0 if math.isnan(quality) else float(quality),
            "timestamp": _unix_seconds(self.created),
        }

    @classmethod
    def from_record_fields(cls, fields: dict, heading_mode: str | None = None,
                           device: dict | None = None) -> "Calibration":
        """The inverse of to_record_fields (accepts a CalibrationRecord's attributes as a dict, e.g. vars(record)).

        heading_mode is not stored on the board: by default the planar methods get "2d", all others "tilt".
        A field or dip of 0 means "unknown" in the record and becomes NaN.
        """
        names = {v: k for k, v in METHOD_IDS.items()}
        try:
            method_id = fields["method"]
            method = names.get(method_id)
            if method is None:
                raise CalibrationError(f"calibration record has an unknown method id {method_id!r}.")
            mode = heading_mode or ("2d" if method in PLANAR_METHODS else "tilt")
            field_uT = float(fields["field_uT"])
            dip = float(fields["dip_deg"])
            quality = float(fields["quality_deg"])
            created = datetime.fromtimestamp(int(fields["timestamp"]), timezone.utc).isoformat().replace("+00:00", "Z")
            return cls(
                hard_iron=fields["hard_iron_uT"],
                soft_iron=np.reshape(np.asarray(fields["soft_iron"], dtype=float), (3, 3)),
                deviation=fields["deviation_deg"],
                heading_mode=mode,
                field_uT=math.nan if field_uT == 0.0 else field_uT,
                dip_deg=math.nan if (dip == 0.0 and field_uT == 0.0) else dip,
                method=method,
                quality={"est_heading_rms_deg": quality} if quality > 0 else {},
                device=device,
                created=created,
            )
        except KeyError as exc:
            raise CalibrationError(f"calibration record fields lack {exc.args[0]!r}.") from None
        except (TypeError, ValueError, OverflowError) as exc:
            if isinstance(exc, CalibrationError):
                raise
            raise CalibrationError(f"calibration record fields are malformed ({exc}).") from None


# ---------------------------------------------------------------------------------------------------------------
# Format readers: one per version ever written. Each returns the current constructor's keyword arguments.


def _read_v1(data: dict, source: str) -> dict:
    def need(key):
        if key not in data:
            raise CalibrationError(f"{source} is missing the field {key!r}; the file is incomplete "
                                   "or not a calibration.")
        return data[key]

    def numbers(key, shape):
        value = need(key)
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or _holds_non_numbers(value):
            raise CalibrationError(f"{source} field {key!r} must be numbers of shape {shape}, got {value!r}.")
        return a

    def number(key):
        value = need(key)
        if value is None:
            return math.nan
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CalibrationError(f"{source} field {key!r} must be a number or null, got {value!r}.")
        return float(value)

    quality = data.get("quality", {})
    if not isinstance(quality, dict):
        raise CalibrationError(f"{source} field 'quality' must be an object of numbers, got {quality!r}.")
    return {
        "hard_iron": numbers("hard_iron_uT", (3,)),
        "soft_iron": numbers("soft_iron", (3, 3)),
        "deviation": numbers("deviation_deg", (5,)),
        "heading_mode": need("heading_mode"),
        "field_uT": number("field_uT"),
        "dip_deg": number("dip_deg"),
        "method": need("method"),
        "quality": {k: (math.nan if v is None else v) for k, v in quality.items()},
        "device": data.get("device"),
        "forced": data.get("forced", []),
        "created": need("created"),
        "tool_version": need("tool_version"),
    }


_READERS = {1: _read_v1}


# ---------------------------------------------------------------------------------------------------------------
# Small helpers


def _holds_non_numbers(value) -> bool:
    """True if a nested list holds anything but int/float (bools and strings would otherwise be coerced)."""
    if isinstance(value, list):
        return any(_holds_non_numbers(v) for v in value)
    return isinstance(value, bool) or not isinstance(value, (int, float))


def _vector(name, value, shape) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{name} must be numbers of shape {shape}, got {value!r}.") from None
    if a.shape != shape:
        raise CalibrationError(f"{name} must have shape {shape}, got {a.shape}.")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{name} must be finite numbers, got {a.tolist()}.")
    return a


def _optional_number(name, value) -> float:
    """A float that may be NaN (unknown) but not infinite, and not a bool or text."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CalibrationError(f"{name} must be a number, got {value!r}.")
    value = float(value)
    if math.isinf(value):
        raise CalibrationError(f"{name} must be finite (or NaN for unknown), got {value}.")
    return value


def _json_text(data: dict) -> str:
    """Indented JSON with each vector or matrix row on one line, so the file reads like the maths."""
    lines = []
    for key, value in data.items():
        if isinstance(value, list) and value and isinstance(value[0], list):
            rows = ",\n    ".join(json.dumps(row, allow_nan=False) for row in value)
            text = f"[\n    {rows}\n  ]"
        elif isinstance(value, list):
            text = json.dumps(value, allow_nan=False)
        else:
            text = json.dumps(value, indent=2, allow_nan=False).replace("\n", "\n  ")
        lines.append(f"  {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _json_number(value: float):
    return None if math.isnan(value) else float(value)


def _unix_seconds(iso: str) -> int:
    """Unix seconds of an ISO time; 0 when the text is not a time (the record's "unknown")."""
    try:
        moment = datetime.fromisoformat(iso.replace("Z", "+00:00"))
    except ValueError:
        return 0
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    return max(0, int(moment.timestamp()))
