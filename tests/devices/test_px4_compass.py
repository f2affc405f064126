"""PX4's magnetometer correction (devices/mavlink/px4_compass.py) against values worked by hand from
PX4's Magnetometer::Correct, and the round trips magcal relies on."""

import numpy as np

from devices.mavlink import px4_compass as px4

PARAMS = {"CAL_MAG0_XOFF": 0.10, "CAL_MAG0_YOFF": -0.05, "CAL_MAG0_ZOFF": 0.20,
          "CAL_MAG0_XSCALE": 1.10, "CAL_MAG0_YSCALE": 0.95, "CAL_MAG0_ZSCALE": 1.02,
          "CAL_MAG0_XODIAG": 0.03, "CAL_MAG0_YODIAG": -0.02, "CAL_MAG0_ZODIAG": 0.01}
YAW_90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def test_correct_by_hand():
    offset, scale, comp = px4.correction_of(PARAMS)
    # raw (0.3, 0.1, 0.4) G: minus OFF is (0.2, 0.15, 0.2); S times that, row by row.
    got = px4.apply([[0.3, 0.1, 0.4]], offset, scale)[0]
    want = [1.10 * 0.2 + 0.03 * 0.15 - 0.02 * 0.2, 0.03 * 0.2 + 0.95 * 0.15 + 0.01 * 0.2,
            -0.02 * 0.2 + 0.01 * 0.15 + 1.02 * 0.2]
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert np.allclose(comp, 0.0)


def test_missing_params_are_px4_defaults():
    offset, scale, comp = px4.correction_of({}, slot=2)
    assert np.allclose(offset, 0) and np.allclose(scale, np.eye(3)) and np.allclose(comp, 0)


def test_undo_inverts_apply_with_rotation_and_power():
    rng = np.random.default_rng(3)
    raw = rng.normal(0, 0.4, (50, 3))
    offset, scale, _ = px4.correction_of(PARAMS)
    comp, power = np.array([0.01, -0.02, 0.03]), rng.uniform(0, 0.03, 50)
    field = px4.apply(raw, offset, scale, YAW_90, power, comp)
    np.testing.assert_allclose(px4.undo(field, offset, scale, YAW_90, power, comp), raw, atol=1e-12)


def test_hard_soft_round_trip_and_agreement_with_correct():
    hard, soft = px4.as_hard_soft(PARAMS, rotation=YAW_90)
    raw_sensor = np.array([[0.3, 0.1, 0.4], [-0.2, 0.5, 0.1]])
    offset, scale, _ = px4.correction_of(PARAMS)
    via_px4 = px4.apply(raw_sensor, offset, scale, YAW_90) / px4.GAUSS_PER_UT
    via_magcal = (soft @ ((YAW_90 @ raw_sensor.T).T / px4.GAUSS_PER_UT - hard).T).T
    np.testing.assert_allclose(via_magcal, via_px4, atol=1e-9)
    back = px4.params_for(hard, soft, rotation=YAW_90)
    for name, value in back.items():
        assert abs(value - PARAMS[name]) < 1e-12, name
