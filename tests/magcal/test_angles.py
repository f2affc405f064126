import math

import numpy as np
import pytest

from magcal.angles import angle_diff, circular_mean, unwrap_deg, wrap_180, wrap_360, wrap_pi


def test_wrap_360_interval_and_edges():
    assert wrap_360(0.0) == 0.0
    assert wrap_360(360.0) == 0.0
    assert wrap_360(-90.0) == 270.0
    assert wrap_360(725.5) == pytest.approx(5.5)
    assert wrap_360(-1e-15) == 0.0  # would round to 360.0 with a plain modulo
    out = wrap_360(np.array([-720.0, -1.0, 359.999, 1e6]))
    assert isinstance(out, np.ndarray)
    assert np.all((out >= 0) & (out < 360))
    np.testing.assert_allclose(out, [0.0, 359.0, 359.999, 1e6 % 360])


def test_wrap_180_half_open_interval():
    assert wrap_180(180.0) == 180.0
    assert wrap_180(-180.0) == 180.0
    assert wrap_180(190.0) == pytest.approx(-170.0)
    assert wrap_180(540.0) == 180.0
    assert wrap_180(-179.0) == -179.0
    x = np.linspace(-1000, 1000, 2001)
    w = wrap_180(x)
    assert np.all((w > -180) & (w <= 180))
    np.testing.assert_allclose(np.cos(np.radians(w)), np.cos(np.radians(x)), atol=1e-12)


def test_wrap_pi_and_scalar_type():
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert isinstance(wrap_pi(1.0), float)


def test_angle_diff_takes_the_short_way():
    assert angle_diff(10.0, 350.0) == pytest.approx(20.0)
    assert angle_diff(350.0, 10.0) == pytest.approx(-20.0)
    np.testing.assert_allclose(angle_diff(np.array([0.0, 90.0]), np.array([270.0, 0.0])), [90.0, 90.0])


def test_unwrap_deg_makes_a_turn_continuous():
    true = np.linspace(0, 725, 500)
    np.testing.assert_allclose(unwrap_deg(wrap_360(true)), true, atol=1e-9)
    with pytest.raises(ValueError, match="1-D"):
        unwrap_deg(np.zeros((2, 2)))


def test_circular_mean_across_north_and_weighted():
    assert circular_mean([350.0, 10.0]) == pytest.approx(0.0, abs=1e-9)
    assert circular_mean([350.0, 20.0]) == pytest.approx(5.0)
    assert circular_mean([0.0, 90.0], weights=[1.0, 3.0]) == pytest.approx(math.degrees(math.atan2(3, 1)))
    assert 0 <= circular_mean([-10.0]) < 360


def test_circular_mean_refuses_bad_input():
    with pytest.raises(ValueError, match="cancel"):
        circular_mean([0.0, 180.0])
    with pytest.raises(ValueError, match="at least one"):
        circular_mean([])
    with pytest.raises(ValueError, match="weights"):
        circular_mean([0.0, 10.0], weights=[1.0])
    with pytest.raises(ValueError, match="non-negative"):
        circular_mean([0.0, 10.0], weights=[1.0, -1.0])


def test_tilt_compensation_undoes_roll_and_pitch():
    from magcal.angles import tilt_compensated

    # level: the horizontal components are the readings' own x and y
    assert tilt_compensated(20.0, -5.0, 40.0, 0.0, 0.0) == (20.0, -5.0)
    # a board rolled 90° right (FRD) sees the horizontal y field on its -z axis
    xh, yh = tilt_compensated(20.0, 0.0, -7.0, math.pi / 2, 0.0)
    assert xh == pytest.approx(20.0) and yh == pytest.approx(7.0)
    # a board pitched nose up 30° sees part of the vertical (down) field on its x axis; undone, x is the north part
    north, down, pitch = 20.0, 40.0, math.radians(30.0)
    mx, mz = north * math.cos(pitch) - down * math.sin(pitch), north * math.sin(pitch) + down * math.cos(pitch)
    xh, yh = tilt_compensated(mx, 0.0, mz, 0.0, pitch)
    assert xh == pytest.approx(north) and yh == pytest.approx(0.0)


def test_the_deviation_curve_for_one_heading_and_many():
    from magcal.angles import deviation_deg

    coef = [1.0, 2.0, -3.0, 0.5, 0.25]
    h = 30.0
    r = math.radians(h)
    expected = 1.0 + 2.0 * math.sin(r) - 3.0 * math.cos(r) + 0.5 * math.sin(2 * r) + 0.25 * math.cos(2 * r)
    assert float(deviation_deg(h, coef)) == pytest.approx(expected)
    many = deviation_deg(np.array([0.0, 30.0, 90.0]), coef)
    assert many.shape == (3,) and many[1] == pytest.approx(expected) and many[2] == pytest.approx(1.0 + 2.0 - 0.25)
