"""A Calibration written in the formats other tools read: ArduPilot parameters, a C header, Adafruit's JSON.

magcal's model is   corrected = S @ (raw - h)   (µT, body frame FRD), with S = soft_iron and h = hard_iron.

ArduPilot (AP_Compass_Backend::correct_field): the field is in milligauss (1 µT = 10 mG); the offsets are ADDED
to the raw field, then the symmetric matrix [[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]
multiplies the sum:  corrected_mG = M @ (raw_mG + OFS).  So OFS = -10 h and M = S when S is symmetric. A
general S = R @ P (polar decomposition: R a rotation, P symmetric positive definite) cannot be expressed; the
export writes P and says in a comment how many degrees of rotation R that drops. ArduPilot's compass frame is
FRD after COMPASS_ORIENT, so the parameters hold when that rotation maps the chip to the same body axes as
magcal's board profile. The output scale (M) is dimensionless, so milligauss in gives milligauss out.

Adafruit_Sensor_Calibration (the JSON that MotionCal-style tools save as sensor_calib.json): keys
"mag_hardiron" [3] µT, "mag_softiron" [9], "mag_field" µT; the library computes m = raw - mag_hardiron, then
corrected[i] = sum_j mag_softiron[3 i + j] * m[j], i.e. the 9 values are S row-major. Keys it also knows
("gyro_zerorate", "accel_zerog") are left out, which the library reads as zero. The axes are those of the
sensor driver, so this matches magcal's FRD body frame only when the board profile maps the chip 1:1.

The C header is self-contained: a struct with hard iron, soft iron, deviation, field and dip, and two inline
functions that apply them exactly as Calibration.correct and the deviation formula do.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from devices.mavlink.compass import effective_scale, param_name
from magcal.calibration import Calibration, CalibrationError

MILLIGAUSS_PER_UT = 10.0
EXPORT_FORMATS = ("ardupilot", "px4", "c", "adafruit")


def _number(value: float) -> str:
    """Up to 7 significant digits (float32 precision), no '-0'."""
    text = f"{float(value):.7g}"
    return "0" if text in ("-0", "0") else text


# ---------------------------------------------------------------------------------------------------------------
# ArduPilot


def symmetric_soft_iron(cal: Calibration) -> tuple[np.ndarray, float]:
    """(P, degrees): the symmetric factor of soft_iron = R @ P and the angle of the rotation R it leaves out."""
    import scipy.linalg  # here: it costs `fit`, which imports this module for its option list, start-up time

    rotation, p = scipy.linalg.polar(cal.soft_iron, side="right")  # soft_iron = rotation @ p
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rotation) - 1.0) / 2.0))))
    return 0.5 * (p + p.T), angle


def ardupilot_params(cal: Calibration, compass: int = 1) -> dict[str, float]:
    """The nine COMPASS_* parameters (offsets in mG, matrix dimensionless) of compass 1, 2 or 3.

    A calibration fitted to an ArduPilot log carries the flown parameters (device["params"]): its matrix is then
    written for the COMPASS_SCALE the vehicle holds (ArduPilot multiplies by the scale before the matrix)."""
    p, _ = symmetric_soft_iron(cal)
    flown = _autopilot_params(cal, "ardupilot")
    scale = effective_scale(float(_rename(flown, compass).get(param_name("SCALE", compass), 0.0)))
    ofs = -MILLIGAUSS_PER_UT * cal.hard_iron
    values = {param_name("OFS", compass, a): ofs[i] for i, a in enumerate("XYZ")}
    values.update({param_name("DIA", compass, a): p[i, i] / scale for i, a in enumerate("XYZ")})
    values.update({param_name("ODI", compass, a): p[i, j] / scale
                   for a, (i, j) in zip("XYZ", ((0, 1), (0, 2), (1, 2)))})
    return values


# A flown calibration (the one in force in a log, which a fit kept) is exported as the very parameters the log
# held, not recomputed through hard and soft iron, whose float round trip would change their last digits.
_PARAM_PARTS = re.compile(r"COMPASS_([A-Z]+?)([23]?)(?:_([XYZ]))?")


def _autopilot_params(cal: Calibration, autopilot: str) -> dict:
    device = cal.device or {}
    if device.get("autopilot") != autopilot or not isinstance(device.get("params"), dict):
        return {}
    return device["params"]


def _rename(params: dict, compass: int) -> dict:
    """ArduPilot parameters of one compass, renamed for compass `compass` (COMPASS_OFS2_X -> COMPASS_OFS_X); the
    shared ones (COMPASS_MOTCT) keep their names."""
    out = {}
    for name, value in params.items():
        match = _PARAM_PARTS.fullmatch(name)
        if match is None or match.group(1) in _SHARED:
            out[name] = value
        else:
            out[param_name(match.group(1), compass, match.group(3) or "")] = value
    return out


_SHARED = ("MOTCT",)


def _param_text(value) -> str:
    """A parameter as its shortest exact text: ArduPilot's parameters are float32, so the shortest decimal that
    reads back as the same float32 (repr for a value that is not one)."""
    value = float(value)
    as_float32 = np.float32(value)
    if float(as_float32) == value:
        text = np.format_float_positional(as_float32, unique=True, trim="-")
    else:
        text = repr(value)
    return "0" if text in ("-0", "0") else text


def export_warnings(cal: Calibration) -> list[str]:
    """What an export must say about a calibration before anyone loads it: that it was forced past checks."""
    if not cal.forced:
        return []
    return [f"this calibration was taken with --force, overriding: {'; '.join(cal.forced)}"]


def to_ardupilot(cal: Calibration, compass: int | None = None) -> str:
    """A parameter file (NAME,VALUE lines, '#' comments) that Mission Planner and MAVProxy load (`param load`).

    `compass` defaults to the one a log's calibration is for (device["compass"]), else 1. A flown calibration is
    written back exactly as the log held it. A motor fit that is determined (device["motor"], from a log) adds
    COMPASS_MOTCT and COMPASS_MOT*."""
    device = cal.device or {}
    if compass is None:
        compass = int(device.get("compass", 1)) if str(device.get("compass", "")).isdigit() else 1
    flown = _rename(_autopilot_params(cal, "ardupilot"), compass)
    motor = device.get("motor") if isinstance(device.get("motor"), dict) else None
    lines = [f"# magcal {cal.tool_version} calibration, method {cal.method}, created {cal.created}"]
    lines += [f"# WARNING: {w}" for w in export_warnings(cal)]
    if cal.method == "flown" and flown:
        lines.append("# the calibration the vehicle flew with, kept: its parameters exactly as the log held them")
        values = {k: v for k, v in flown.items() if k.startswith("COMPASS_")}
        if motor and motor.get("determined"):
            values = {k: v for k, v in values.items() if _PARAM_PARTS.fullmatch(k) is None
                      or _PARAM_PARTS.fullmatch(k).group(1) not in ("MOT", "MOTCT")}
            values.update(_motor_params(motor, compass))
            lines.append("# COMPASS_MOTCT/MOT: the motor interference fitted to the log (it differs from the flown)")
        return "\n".join(lines + [f"{name},{_param_text(value)}" for name, value in values.items()]) + "\n"
    _, dropped = symmetric_soft_iron(cal)
    lines.append("# corrected_mG = M @ (raw_mG + COMPASS_OFS), M from COMPASS_DIA/ODI; frame FRD after COMPASS_ORIENT")
    if dropped > 0.01:
        lines.append(f"# NOTE: soft iron is not symmetric; its symmetric part is written, dropping a "
                     f"{dropped:.2f} deg rotation of the corrected field")
    if np.any(cal.deviation != 0):
        lines.append("# NOTE: the heading deviation curve (A..E) has no ArduPilot parameter and is not exported")
    lines += [f"{name},{_number(value)}" for name, value in ardupilot_params(cal, compass).items()]
    if motor and motor.get("determined"):
        lines.append("# COMPASS_MOTCT/MOT: the motor interference fitted to the log")
        lines += [f"{name},{_number(value)}" for name, value in _motor_params(motor, compass).items()]
    elif motor:
        lines.append(f"# motor interference undetermined ({motor.get('undetermined')}); COMPASS_MOT* not written")
    return "\n".join(lines) + "\n"


def _motor_params(motor: dict, compass: int) -> dict[str, float]:
    values = {"COMPASS_MOTCT": float(motor["motct"])}
    values.update({param_name("MOT", compass, a): float(v) for a, v in zip("XYZ", motor["mot_mG"])})
    return values


# ---------------------------------------------------------------------------------------------------------------
# PX4


def to_px4(cal: Calibration) -> str:
    """PX4 parameters (NAME VALUE lines, as QGroundControl's parameter files hold them): the CAL_MAG* values of a
    flown PX4 calibration, exactly as the log held them. A calibration magcal fitted is not written for PX4: PX4
    applies its offsets and matrix in the sensor frame before CAL_MAGn_ROT, and magcal's are in the body frame."""
    flown = _autopilot_params(cal, "px4")
    if cal.method != "flown" or not flown:
        raise CalibrationError("--format px4 writes a kept PX4 calibration (from a PX4 log) only; this one is "
                               f"{cal.method}, in the body frame, and PX4's CAL_MAG* are in the sensor's frame.")
    lines = [f"# magcal {cal.tool_version}: the calibration the vehicle flew with, kept, exactly as the log held it"]
    lines += [f"# WARNING: {w}" for w in export_warnings(cal)]
    lines += [f"{name}\t{_param_text(value)}" for name, value in flown.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------------------
# Adafruit_Sensor_Calibration / MotionCal


def adafruit_dict(cal: Calibration) -> dict:
    """The sensor_calib.json content; mag_field is left out when the field strength is unknown."""
    data = {
        "mag_hardiron": [float(v) for v in cal.hard_iron],
        "mag_softiron": [float(v) for v in cal.soft_iron.ravel()],  # row-major, as the library multiplies
    }
    if not math.isnan(cal.field_uT):
        data["mag_field"] = float(cal.field_uT)
    return data


def to_adafruit_json(cal: Calibration) -> str:
    data = adafruit_dict(cal)
    body = ",\n".join(f'  "{k}": ' + (json.dumps([float(_number(x)) for x in v]) if isinstance(v, list)
                                       else _number(v)) for k, v in data.items())
    return "{\n" + body + "\n}\n"


# ---------------------------------------------------------------------------------------------------------------
# C header

_C_TEMPLATE = """\
/* Magnetometer calibration written by magcal {version}: method {method}, created {created}.
 *
 * corrected = soft_iron * (raw - hard_iron)   (uT, body frame x forward, y right, z down)
 * heading   = h - (A + B sin h + C cos h + D sin 2h + E cos 2h), h = heading of the corrected field ({mode})
 */
#ifndef {guard}
#define {guard}

#include <math.h>

#ifndef MAGCAL_CALIBRATION_T_DEFINED
#define MAGCAL_CALIBRATION_T_DEFINED
typedef struct {{
    float hard_iron_uT[3];
    float soft_iron[3][3];  /* row-major: corrected[i] = sum_j soft_iron[i][j] * (raw[j] - hard_iron_uT[j]) */
    float deviation_deg[5]; /* A, B, C, D, E */
    float field_uT;         /* NaN when unknown */
    float dip_deg;          /* NaN when unknown */
    int tilt_compensated;   /* 1: heading needs roll/pitch; 0: planar heading atan2(-my, mx) */
}} magcal_calibration_t;

static inline void magcal_correct(const magcal_calibration_t *cal, const float raw[3], float out[3])
{{
    float m[3];
    for (int j = 0; j < 3; j++) m[j] = raw[j] - cal->hard_iron_uT[j];
    for (int i = 0; i < 3; i++)
        out[i] = cal->soft_iron[i][0] * m[0] + cal->soft_iron[i][1] * m[1] + cal->soft_iron[i][2] * m[2];
}}

/* Heading in degrees after the deviation curve, from the heading h (degrees) of the corrected field. */
static inline float magcal_apply_deviation(const magcal_calibration_t *cal, float h_deg)
{{
    const float *d = cal->deviation_deg;
    float h = h_deg * 0.017453292519943295f;
    float out = h_deg - (d[0] + d[1] * sinf(h) + d[2] * cosf(h) + d[3] * sinf(2.0f * h) + d[4] * cosf(2.0f * h));
    out = fmodf(out, 360.0f);
    return out < 0.0f ? out + 360.0f : out;
}}
#endif

static const magcal_calibration_t {name} = {{
    .hard_iron_uT = {{{hard}}},
    .soft_iron = {{
        {{{s0}}},
        {{{s1}}},
        {{{s2}}},
    }},
    .deviation_deg = {{{dev}}},
    .field_uT = {field},
    .dip_deg = {dip},
    .tilt_compensated = {tilt},
}};

#endif /* {guard} */
"""


def _c_float(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    text = _number(value)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


def to_c_header(cal: Calibration, name: str = "magcal_calibration") -> str:
    """A C header defining `static const magcal_calibration_t <name>`."""
    if not name.isidentifier():
        raise CalibrationError(f"C name must be an identifier, got {name!r}.")
    floats = lambda values: ", ".join(_c_float(v) for v in values)  # noqa: E731
    return _C_TEMPLATE.format(
        version=cal.tool_version, method=cal.method, created=cal.created,
        mode="tilt-compensated" if cal.heading_mode == "tilt" else "planar, no tilt compensation",
        guard=f"{name.upper()}_H", name=name, hard=floats(cal.hard_iron),
        s0=floats(cal.soft_iron[0]), s1=floats(cal.soft_iron[1]), s2=floats(cal.soft_iron[2]),
        dev=floats(cal.deviation), field=_c_float(cal.field_uT), dip=_c_float(cal.dip_deg),
        tilt=1 if cal.heading_mode == "tilt" else 0,
    )


def export(cal: Calibration, fmt: str, compass: int | None = None) -> str:
    """The calibration as text in one of EXPORT_FORMATS (for `magcal export --format`); `compass` names
    ArduPilot's compass 1, 2 or 3 (default: the log's, else 1)."""
    writers = {"ardupilot": lambda c: to_ardupilot(c, compass), "c": to_c_header, "adafruit": to_adafruit_json,
               "px4": to_px4}
    if fmt not in writers:
        raise CalibrationError(f"unknown export format {fmt!r}; choose one of {', '.join(EXPORT_FORMATS)}.")
    return writers[fmt](cal)
