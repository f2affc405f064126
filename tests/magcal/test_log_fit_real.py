"""The done-when of the log fit on the real ArduCopter 3.3 flight log171.bin (../shared/data/logs, CC BY-SA 3.0):
`fit` judges each compass against the calibration it flew with, and `heading` with the result agrees with the
autopilot's ATT.Yaw at least as well as the flown calibration does, + 0.5°.

It needs a reader that delivers the log's calibration in force and its ATT attitude (magcal/logs/, another
module's); until the reader does, it skips and says why.
"""

import json
from pathlib import Path

import pytest

from magcal.errors import MagcalError
from magcal.recording import read_recording

LOG = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "logs" / "log171.bin"


@pytest.fixture(scope="module")
def log171():
    if not LOG.exists():
        pytest.skip(f"shared data {LOG} is not present")
    pytest.importorskip("pymavlink")
    try:
        rec = read_recording(LOG)
    except MagcalError as exc:
        pytest.skip(f"the DataFlash reader cannot read log171 yet ({exc})")
    except AttributeError as exc:  # the 3.x reader before the layout-aware one (issue 20: "AttributeError: TimeUS")
        pytest.skip(f"the DataFlash reader cannot read log171's layout yet ({exc!r})")
    if rec.current is None or "ref_yaw" not in rec.extra:
        pytest.skip("the DataFlash reader does not deliver the flown calibration and ATT (rec.current, ref_yaw) yet")
    return LOG


@pytest.mark.slow
@pytest.mark.parametrize("compass", [1, 2])
def test_log171_heading_agrees_with_att_yaw_as_well_as_the_flown_calibration(log171, compass, run_cli, tmp_path):
    cal = tmp_path / "cal.json"
    fitted = run_cli("fit", log171, "--compass", compass, "-o", cal, "--json")
    assert fitted.exit_code == 0, fitted.output
    report = json.loads(fitted.stdout)
    assert report["log"]["current_calibration"] == "flown"
    heading = run_cli("heading", log171, "--compass", compass, "-c", cal, "--json")
    assert heading.exit_code == 0, heading.output
    rows = {r["candidate"]: r for r in json.loads(heading.stdout)["reference_agreement"]}
    assert rows["output"]["rms_deg"] <= rows["current"]["rms_deg"] + 0.5
