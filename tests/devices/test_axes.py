"""The one `axes=` syntax: the same text gives the same body frame on serial:// (MotionCal) and i2c://."""

import numpy as np
import pytest

from devices.axes import format_axes, parse_axes
from devices.errors import AddressError
from devices.i2c.board import open_i2c
from devices.registry import parse_address
from tests.doubles.i2c_chips import FakeAK8963, FakeClock, FakeI2CBus, FakeMPU9250, G, constant_scene


def test_both_forms_read_the_same_and_round_trip():
    assert np.array_equal(parse_axes("x,-y,-z"), np.diag([1.0, -1.0, -1.0]))
    assert np.array_equal(parse_axes("x=-y,y=x,z=z"), parse_axes("-y,x,z"))
    assert format_axes(parse_axes(" -Y, x ,z ")) == "-y,x,z"
    for bad in ("x,x,z", "x,y", "x,--y,z", "x=x,y=y,w=z", "forward"):
        with pytest.raises(AddressError, match="like x,-y,-z"):
            parse_axes(bad)


def test_i2c_takes_the_serial_syntax():
    """An MPU-9250 read with axes=-y,x,z from an i2c:// address maps like the i2c form x=-y,y=x,z=z."""
    scheme, _, options = parse_address("i2c://1?axes=-y,x,z")
    assert scheme == "i2c" and options["axes"] == "-y,x,z"
    got = []
    for axes in ("-y,x,z", "x=-y,y=x,z=z"):
        bus = FakeI2CBus(FakeClock())
        imu = bus.attach(FakeMPU9250(constant_scene((1.0, 2.0, 3.0), (0, 0, 0), (10.0, 20.0, 30.0))))
        bus.attach(FakeAK8963(imu, constant_scene((1.0, 2.0, 3.0), (0, 0, 0), (10.0, 20.0, 30.0))))
        with open_i2c(bus, axes=axes, clock=bus.clock) as board:
            board.start_stream()
            sample = None
            for _ in range(50):
                sample = next((s for s in board.read_samples(timeout=0.05) if s.mag is not None), None)
                if sample:
                    break
        got.append(np.concatenate([sample.accel, sample.mag]))
    assert np.allclose(got[0], got[1]) and abs(got[0][0] + 2.0) < 8 * G / 8192
