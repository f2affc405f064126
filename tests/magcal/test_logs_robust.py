"""No log, however cut or garbled, crashes a reader (magcal/logs): random bytes, and every format cut short or with
bytes flipped, end in a MagcalError (one sentence, exit 1 or 2) or a recording, never another exception."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")
pytest.importorskip("rosbags")

from magcal.errors import MagcalError  # noqa: E402
from magcal.recording import read_recording  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402
from tests.doubles.ardupilot_log import compass_params  # noqa: E402
from tests.doubles.mavlink_tlog import ardupilot_tlog  # noqa: E402
from tests.doubles.ros1_bag import write_ros1_bag  # noqa: E402

EXCERPT = Path(__file__).resolve().parents[2] / "fixtures" / "logs" / "px4_sample_excerpt.ulg"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    rec = simulated_recording(place="A", seed=1, still_s=0.2, turn_s=1.0)
    tlog = ardupilot_tlog(folder / "a.tlog", rec, compass_params((10.0, 20.0, 30.0)), params_after_s=0.2)
    bag = write_ros1_bag(folder / "a.bag", rec.t, rec.accel, rec.gyro, rec.mag)
    return {"tlog": tlog.read_bytes(), "bag": bag.read_bytes(), "ulog": EXCERPT.read_bytes()[:60_000]}


def _read(path):
    try:
        rec = read_recording(path)
    except MagcalError as exc:
        assert str(exc) and "\n" not in str(exc)
        return None
    assert len(rec) > 0 and np.all(np.diff(rec.t) > 0)
    return rec


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=600))
def test_random_bytes_are_refused_in_one_sentence(tmp_path, data):
    path = tmp_path / "x"
    path.write_bytes(data)
    _read(path)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["tlog", "bag", "ulog"]), cut=st.floats(0.0, 1.0),
       flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=4))
def test_cut_or_garbled_logs_never_crash(tmp_path, logs, kind, cut, flips):
    data = bytearray(logs[kind][: max(1, int(len(logs[kind]) * cut))])
    for where, value in flips:
        data[min(len(data) - 1, int(where * len(data)))] = value
    path = tmp_path / f"x.{kind}"
    path.write_bytes(bytes(data))
    _read(path)
