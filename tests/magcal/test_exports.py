"""Exports: golden text, and applying each export the way the other tool does gives Calibration.correct."""

import json
import math
import shutil
import subprocess

import numpy as np
import pytest

from magcal import exports
from magcal.calibration import Calibration, CalibrationError

SYMMETRIC = np.array([[1.05, 0.02, 0.01], [0.02, 0.97, -0.03], [0.01, -0.03, 1.01]])
RAW = np.array([[20.0, 5.0, 30.0], [-7.0, 11.0, 52.0], [33.3, -44.4, 0.5]])


def make(soft=SYMMETRIC, **overrides):
    values = dict(hard_iron=[12.5, -3.25, 40.0], soft_iron=soft, deviation=[0.5, 1.0, 0.0, 0.0, 0.0],
                  heading_mode="tilt", field_uT=44.0, dip_deg=69.0, method="ellipsoid",
                  created="2025-01-02T03:04:05Z", tool_version="0.1.0")
    values.update(overrides)
    return Calibration(**values)


def parse_ardupilot(text):
    params = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.split(",")
            params[name] = float(value)
    return params


def apply_ardupilot(params, raw_uT):
    """AP_Compass_Backend::correct_field: mag += offsets; mag = mat * mag (milligauss)."""
    p = params
    ofs = np.array([p["COMPASS_OFS_X"], p["COMPASS_OFS_Y"], p["COMPASS_OFS_Z"]])
    mat = np.array([
        [p["COMPASS_DIA_X"], p["COMPASS_ODI_X"], p["COMPASS_ODI_Y"]],
        [p["COMPASS_ODI_X"], p["COMPASS_DIA_Y"], p["COMPASS_ODI_Z"]],
        [p["COMPASS_ODI_Y"], p["COMPASS_ODI_Z"], p["COMPASS_DIA_Z"]],
    ])
    return (raw_uT * 10.0 + ofs) @ mat.T


ARDUPILOT_GOLDEN = """\
# magcal 0.1.0 calibration, method ellipsoid, created 2025-01-02T03:04:05Z
# corrected_mG = M @ (raw_mG + COMPASS_OFS), M from COMPASS_DIA/ODI; frame FRD after COMPASS_ORIENT
# NOTE: the heading deviation curve (A..E) has no ArduPilot parameter and is not exported
COMPASS_OFS_X,-125
COMPASS_OFS_Y,32.5
COMPASS_OFS_Z,-400
COMPASS_DIA_X,1.05
COMPASS_DIA_Y,0.97
COMPASS_DIA_Z,1.01
COMPASS_ODI_X,0.02
COMPASS_ODI_Y,0.01
COMPASS_ODI_Z,-0.03
"""


def test_ardupilot_golden_text():
    assert exports.to_ardupilot(make()) == ARDUPILOT_GOLDEN


def test_ardupilot_applied_as_ardupilot_does_matches_correct():
    cal = make()
    params = parse_ardupilot(exports.to_ardupilot(cal))
    np.testing.assert_allclose(apply_ardupilot(params, RAW), 10.0 * cal.correct(RAW), rtol=1e-6, atol=1e-4)


def test_ardupilot_asymmetric_soft_iron_keeps_its_symmetric_part_and_says_so():
    # soft = R @ P with a 3 degree rotation R about z: ArduPilot gets P, the field loses only R.
    c, s = math.cos(math.radians(3)), math.sin(math.radians(3))
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    cal = make(soft=rotation @ SYMMETRIC, deviation=[0, 0, 0, 0, 0])
    text = exports.to_ardupilot(cal)
    assert "dropping a 3.00 deg rotation" in text
    got = apply_ardupilot(parse_ardupilot(text), RAW)
    np.testing.assert_allclose(got @ rotation.T, 10.0 * cal.correct(RAW), rtol=1e-5, atol=1e-3)


ADAFRUIT_GOLDEN = """\
{
  "mag_hardiron": [12.5, -3.25, 40.0],
  "mag_softiron": [1.05, 0.02, 0.01, 0.02, 0.97, -0.03, 0.01, -0.03, 1.01],
  "mag_field": 44
}
"""


def test_adafruit_golden_text():
    assert exports.to_adafruit_json(make()) == ADAFRUIT_GOLDEN


def test_adafruit_applied_as_the_library_does_matches_correct():
    # Adafruit_Sensor_Calibration::calibrate: m = raw - hardiron; x = m . softiron[0:3], y = m . [3:6], z = [6:9]
    asymmetric = np.array([[1.05, 0.04, 0.01], [0.0, 0.97, -0.03], [0.02, -0.01, 1.01]])
    cal = make(soft=asymmetric)
    data = json.loads(exports.to_adafruit_json(cal))
    hard, soft = np.array(data["mag_hardiron"]), np.array(data["mag_softiron"])
    for raw in RAW:
        m = raw - hard
        out = [m[0] * soft[0] + m[1] * soft[1] + m[2] * soft[2],
               m[0] * soft[3] + m[1] * soft[4] + m[2] * soft[5],
               m[0] * soft[6] + m[1] * soft[7] + m[2] * soft[8]]
        np.testing.assert_allclose(out, cal.correct(raw), rtol=1e-6)


def test_adafruit_leaves_out_an_unknown_field():
    assert "mag_field" not in json.loads(exports.to_adafruit_json(make(field_uT=math.nan)))


def test_c_header_golden_lines():
    text = exports.to_c_header(make(dip_deg=math.nan))
    assert "#ifndef MAGCAL_CALIBRATION_H" in text
    assert ".hard_iron_uT = {12.5f, -3.25f, 40.0f}," in text
    assert "        {1.05f, 0.02f, 0.01f},\n        {0.02f, 0.97f, -0.03f},\n        {0.01f, -0.03f, 1.01f}," in text
    assert ".deviation_deg = {0.5f, 1.0f, 0.0f, 0.0f, 0.0f}," in text
    assert ".field_uT = 44.0f," in text and ".dip_deg = NAN," in text and ".tilt_compensated = 1," in text


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_header_compiles_and_corrects_like_python(tmp_path):
    asymmetric = np.array([[1.05, 0.04, 0.01], [0.0, 0.97, -0.03], [0.02, -0.01, 1.01]])
    cal = make(soft=asymmetric, deviation=[0.5, 1.0, -0.5, 0.25, 0.1])
    (tmp_path / "cal.h").write_text(exports.to_c_header(cal, name="board_cal"))
    rows = "".join(f"{{{r[0]}f, {r[1]}f, {r[2]}f}}," for r in RAW)
    (tmp_path / "main.c").write_text(f"""
#include <stdio.h>
#include "cal.h"
int main(void) {{
    const float raw[][3] = {{{rows}}};
    for (int k = 0; k < {len(RAW)}; k++) {{
        float out[3];
        magcal_correct(&board_cal, raw[k], out);
        printf("%.6f %.6f %.6f\\n", out[0], out[1], out[2]);
    }}
    printf("%.5f %.5f\\n", magcal_apply_deviation(&board_cal, 100.0f), magcal_apply_deviation(&board_cal, 0.1f));
    return 0;
}}
""")
    exe = tmp_path / "main"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Werror", "-o", str(exe), str(tmp_path / "main.c"), "-lm"],
                   check=True, capture_output=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split("\n")
    got = np.array([[float(v) for v in line.split()] for line in lines[:len(RAW)]])
    np.testing.assert_allclose(got, cal.correct(RAW), rtol=1e-5, atol=1e-4)
    dev = [float(v) for v in lines[len(RAW)].split()]
    expected = [(h - cal.deviation_at(h)) % 360 for h in (100.0, 0.1)]
    np.testing.assert_allclose(dev, expected, atol=1e-3)


def test_unknown_format_and_bad_c_name_are_refused():
    with pytest.raises(CalibrationError, match="unknown export format"):
        exports.export(make(), "qgroundcontrol")  # (px4 is a format now: a kept PX4 calibration's parameters)
    with pytest.raises(CalibrationError, match="identifier"):
        exports.to_c_header(make(), name="my-cal")


def test_ardupilot_export_loads_into_a_vehicle_with_mavproxys_param_load(tmp_path):
    """pymavlink's MAVParmDict.load (what MAVProxy's `param load` runs) sets every value of the export on a
    vehicle (the fake ArduPilot of tests/doubles), for compass 2 under ArduPilot's COMPASS_*2 names."""
    pytest.importorskip("pymavlink")
    import contextlib
    import io

    from pymavlink import mavparm, mavutil

    from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle

    path = tmp_path / "compass2.param"
    path.write_text(exports.export(make(deviation=[0, 0, 0, 0, 0]), "ardupilot", compass=2), encoding="utf-8")
    with FakeArduPilotVehicle(link="udp") as vehicle:
        gcs = mavutil.mavlink_connection(f"udpin:{vehicle.address[4:]}", source_system=255)
        try:
            assert gcs.wait_heartbeat(timeout=5) is not None
            gcs.target_system, gcs.target_component = 1, 1
            params = mavparm.MAVParmDict()
            params.update(vehicle.params)
            with contextlib.redirect_stdout(io.StringIO()):
                assert params.load(str(path), mav=gcs)
        finally:
            gcs.close()
        assert vehicle.params["COMPASS_OFS2_X"] == pytest.approx(-125.0)
        assert vehicle.params["COMPASS_ODI2_Z"] == pytest.approx(-0.03)
        assert vehicle.params["COMPASS_OFS_X"] == 85.0  # compass 1 untouched
