"""The body-fixed offset finder: found where the board turns, not taken for a room's disturbance or where the
turns cannot show it."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.heading import HeadingSettings, track_heading
from magcal.heading.body_offset import body_offsets
from magcal.recording import read_recording

RATE_HZ, DURATION_S = 50.0, 70.0
FIELD_G = np.array([18.0, 0.0, 42.0])  # µT in the gyro frame
BROAD_FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "broad" / "broad_36_magnet_on_28s.csv"


def turning(axes="all", seed=0):
    """Times and body -> gyro rotations of a board turned by hand: about every axis, or about body z only."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    knots = rng.normal(0.0, 1.5, size=(int(DURATION_S) + 2, 3))  # rad/s, a new rate every second
    w = np.column_stack([np.interp(t, np.arange(len(knots)), knots[:, i]) for i in range(3)])
    if axes == "z":
        w[:, :2] = 0.0
    steps = Rotation.from_rotvec(w / RATE_HZ)
    rotations = [Rotation.identity()]
    for step in steps[1:]:
        rotations.append(rotations[-1] * step)
    return t, Rotation.concatenate(rotations).as_matrix()


def readings(t, R_g, offset=(0.0, 0.0, 0.0), disturbance=(0.0, 0.0, 0.0), during=(20.0, 50.0), seed=1):
    """m_b = R_g^T (F + d) + o + noise, with the offset o or the room's disturbance d only `during`."""
    on = (t >= during[0]) & (t < during[1])
    field = np.where(on[:, None], FIELD_G + np.asarray(disturbance), FIELD_G)
    m_b = np.einsum("nji,nj->ni", R_g, field) + np.where(on[:, None], np.asarray(offset), 0.0)
    return m_b + np.random.default_rng(seed).normal(0.0, 0.5, m_b.shape)


def flying(seed=0):
    """Times and body -> gyro rotations of a vehicle in flight: near level (roll and pitch swing by ±10°) while it
    yaws at random."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    rate = np.interp(t, np.arange(int(DURATION_S) + 2), rng.normal(0.0, 0.5, int(DURATION_S) + 2))  # rad/s
    yaw = np.cumsum(rate) / RATE_HZ
    roll = np.radians(10.0) * np.sin(2 * np.pi * t / 7.0)
    pitch = np.radians(10.0) * np.sin(2 * np.pi * t / 11.0 + 1.0)
    return t, Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()


def find(t, R_g, m_b, strength_check=True, field_uT=None):
    s = HeadingSettings()
    return body_offsets(t, m_b, np.ones(len(t), bool), R_g, s.offset_block_s, s.offset_max_run_s,
                        s.error_correlation_s, s.offset_false_alarm, s.offset_prior_uT,
                        s.field_tolerance if strength_check else None, field_uT)


def test_an_offset_that_appears_mid_recording_is_found_where_it_is():
    t, R_g = turning()
    offsets, runs = find(t, R_g, readings(t, R_g, offset=(3.0, -2.0, 5.0)))
    assert len(runs) == 1
    assert abs(runs[0].start_s - 20.0) <= 1.0 and abs(runs[0].end_s - 50.0) <= 1.0
    inside = (t > 21.0) & (t < 49.0)
    assert np.abs(offsets[inside] - [3.0, -2.0, 5.0]).max() < 0.3  # measured 0.05
    assert not offsets[(t < 19.0) | (t > 51.0)].any()


def test_a_room_disturbance_fixed_in_space_is_not_taken_for_an_offset():
    t, R_g = turning()
    _, runs = find(t, R_g, readings(t, R_g, disturbance=(4.0, 3.0, -2.0)))
    assert runs == []


def test_a_board_still_or_turning_about_one_axis_shows_no_offset_along_it():
    t, _ = turning()
    still = np.broadcast_to(np.eye(3), (len(t), 3, 3))
    assert find(t, still, readings(t, still, offset=(3.0, -2.0, 5.0)))[1] == []
    t, yaw_only = turning(axes="z")
    assert find(t, yaw_only, readings(t, yaw_only, offset=(0.0, 0.0, 5.0)))[1] == []
    # across the turning axis the offset shows, and only that part is taken
    offsets, runs = find(t, yaw_only, readings(t, yaw_only, offset=(4.0, 0.0, 5.0)))
    assert len(runs) == 1
    inside = (t > 21.0) & (t < 49.0)
    assert np.abs(offsets[inside, 0] - 4.0).max() < 0.3  # measured 0.03
    assert np.abs(offsets[inside, 2]).max() < 0.5  # the axis turned about: left to the calibration


@pytest.mark.parametrize("seed", [0, 1])
def test_a_near_level_vehicle_scale_error_on_body_z_is_not_taken_for_an_offset(seed):
    """Near level, body z is the field's vertical: a z offset changes the run's field mostly where the run's own
    field absorbs it, and what is left follows the tilt. A residual scale error on body z (COMPASS_DIA_Z off by
    15 %) follows the tilt the same way, and without the strength check is taken as a 6 µT offset along z
    (measured 6.1-6.3 µT), moving the field 6 µT off its strength; log171 showed that (docs/heading.md)."""
    t, R_g = flying(seed)
    m_b = np.einsum("nji,nj->ni", R_g, np.broadcast_to(FIELD_G, (len(t), 3))) * [1.0, 1.0, 1.15]
    m_b = m_b + np.random.default_rng(seed + 10).normal(0.0, 0.3, m_b.shape)
    (run,) = find(t, R_g, m_b, strength_check=False)[1]
    assert run.offset_uT[2] > 4.0  # the mechanism the check is there for
    assert find(t, R_g, m_b)[1] == []


def test_an_offset_that_restores_the_known_field_strength_is_still_taken():
    """A real offset through the whole flight: taking it out leaves the run's field at the Earth's strength,
    which the calibration knows, so the strength check takes exactly what the search takes without it. (With the
    strength unknown, the readings' median stands in for it; the hand-turned tests above run that way.)"""
    t, R_g = flying()
    m_b = readings(t, R_g, offset=(4.0, -3.0, 5.0), during=(0.0, DURATION_S))
    field_uT = float(np.linalg.norm(FIELD_G))
    offsets, runs = find(t, R_g, m_b, field_uT=field_uT)
    assert runs == find(t, R_g, m_b, strength_check=False)[1]
    taken = np.any(offsets != 0.0, axis=1)
    assert taken.mean() > 0.8  # measured 0.93 (the partition leaves one 5 s stretch without)
    assert np.abs(offsets[taken, :2] - [4.0, -3.0]).max() < 0.3  # measured within 0.13


def test_the_magnet_on_the_broad_board_is_found_and_taken_out():
    """BROAD trial 36 (fixtures/broad): a magnet 5 cm from the IMU, about (0.1, 0.2, 6.1) µT in the body frame,
    on for the whole excerpt, with the board's own calibration (identity)."""
    rec = read_recording(BROAD_FIXTURE)
    calibration = Calibration.identity(44.3, 68.5)  # the magnet-free parts of trial 36
    track = track_heading(rec, calibration)
    assert len(track.body_offsets) == 1
    run = track.body_offsets[0]
    assert run.start_s < 6.0 and run.end_s > 27.0  # the board turns from 3.6 s on; measured 5.0 to 28.0 s
    assert np.linalg.norm(np.array(run.offset_uT) - [0.1, 0.2, 6.1]) < 0.7  # measured (0.5, 0.3, 5.9)
    assert any("body-fixed offset of 5.9 µT" in note for note in track.notes)
    without = track_heading(rec, calibration, HeadingSettings(find_body_offset=False))
    truth = rec.extra["heading_true"]
    errors = [np.sqrt(np.nanmean(wrap_180(h - truth) ** 2)) for h in (track.heading, without.heading)]
    assert errors[0] < 3.2 and errors[1] > errors[0] + 1.5, errors  # measured 2.62 against 5.19


@pytest.mark.parametrize("seed", [2, 3])
def test_a_clean_recording_takes_no_offset(seed):
    t, R_g = turning(seed=seed)
    assert find(t, R_g, readings(t, R_g, seed=seed))[1] == []


def test_magcal_heading_reports_the_offset_it_took_out(tmp_path):
    from click.testing import CliRunner

    from magcal.cli import cli

    calibration = tmp_path / "cal.json"
    Calibration.identity(44.3, 68.5).save(calibration)
    result = CliRunner().invoke(cli, ["heading", str(BROAD_FIXTURE), "-c", str(calibration), "--json"])
    assert result.exit_code == 0, result.output
    offsets = json.loads(result.output)["body_offsets"]
    assert len(offsets) == 1 and np.linalg.norm(np.array(offsets[0]["offset_uT"]) - [0.1, 0.2, 6.1]) < 0.7


def test_a_gap_in_the_recording_and_missing_readings_are_handled():
    """A clock jump of 11 days (a logger restarted) costs no time, and NaN readings are left out."""
    t, R_g = turning()
    m_b = readings(t, R_g, offset=(3.0, -2.0, 5.0))
    m_b[::7] = np.nan
    t = np.where(t >= 35.0, t + 1e6, t)
    offsets, runs = find(t, R_g, m_b)
    assert len(runs) == 2  # a run does not span the gap
    assert abs(runs[0].start_s - 20.0) <= 1.0 and abs(runs[1].end_s - (50.0 + 1e6)) <= 1.0
    assert np.abs(offsets[(t > 21.0) & (t < 34.0)] - [3.0, -2.0, 5.0]).max() < 0.3
