"""The consensus stage of the joint fit: the part of a flat turn that agrees on one hard iron and one field."""

import numpy as np
import pytest

from magcal.angles import wrap_180
from magcal.fit import joint
from magcal.fit.common import FitData
from magcal.fit.consensus import find_consensus, reading_noise_uT

RNG = np.random.default_rng(11)
HARD = np.array([12.0, -8.0, 15.0])
H, V = 22.5, 42.3


def level_turn(disturbance, soft2=np.eye(2), psi0_deg=40.0, n=1440, noise=0.3):
    """Raw readings of a level board turning once; disturbance(psi) is a world-fixed NED field (n, 3)."""
    yaw = np.linspace(0, 2 * np.pi, n, endpoint=False)
    psi = yaw + np.radians(psi0_deg)
    world = np.column_stack([np.full(n, H), np.zeros(n), np.full(n, V)]) + disturbance(psi)
    c, s = np.cos(psi), np.sin(psi)
    body = np.column_stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1], world[:, 2]])
    d = np.eye(3)
    d[:2, :2] = np.linalg.inv(soft2)
    raw = body @ d.T + HARD + noise * RNG.standard_normal((n, 3))
    zeros = np.zeros(n)
    return FitData.build(np.arange(n) * 0.02, raw, zeros, zeros.copy(), yaw)


def radiator(centre_deg=100.0, width_deg=50.0, strength=30.0):
    """A strong, smooth, local bump of field over one stretch of the turn (a radiator passed at arm's length)."""
    def field(psi):
        bump = strength * np.exp(-0.5 * (wrap_180(np.degrees(psi) - centre_deg) / (width_deg / 2)) ** 2)
        return np.column_stack([0.6 * bump, 0.5 * bump, bump])
    return field


def test_noise_estimate_from_second_differences():
    data = level_turn(lambda psi: np.zeros((len(psi), 3)), noise=0.3)
    assert reading_noise_uT(data.mag) == pytest.approx(0.3, rel=0.15)


def test_consensus_ignores_a_local_disturbance_that_pulls_the_whole_turn_fit():
    data = level_turn(radiator())
    found = find_consensus(data)
    assert found is not None
    assert found.hard_iron[:2] == pytest.approx(HARD[:2], abs=0.3)
    assert np.degrees(found.start_heading_rad) == pytest.approx(40.0, abs=0.5)
    assert found.horizontal_uT == pytest.approx(H, rel=0.02)
    psi = np.degrees(data.yaw) + 40.0
    near = np.abs(wrap_180(psi - 100.0)) < 25  # inside the bump
    far = np.abs(wrap_180(psi - 100.0)) > 90
    assert not found.agree[near].any() and found.agree[far].mean() > 0.95
    # the robust whole-turn fit alone is pulled by the bump; that is what the consensus is for
    p = joint.solve(data)
    assert np.linalg.norm(p[:2] - HARD[:2]) > 3 * np.linalg.norm(found.hard_iron[:2] - HARD[:2])


def test_consensus_refits_the_horizontal_soft_iron():
    soft2 = np.array([[1.10, 0.04], [0.04, 0.92]])  # 18 % between the axes: too much to hold at identity
    found = find_consensus(level_turn(radiator(), soft2=soft2))
    assert found is not None
    s = found.soft_iron[:2, :2]
    assert s / np.sqrt(np.linalg.det(s)) == pytest.approx(soft2 / np.sqrt(np.linalg.det(soft2)), abs=0.01)
    assert found.hard_iron[:2] == pytest.approx(HARD[:2], abs=0.3)


def test_no_consensus_when_the_field_changes_all_along_the_turn():
    steps = RNG.normal(0, 8.0, (36, 3))  # a different world field every 10 degrees: nothing agrees widely
    data = level_turn(lambda psi: steps[(np.degrees(psi) % 360 // 10).astype(int)])
    assert find_consensus(data) is None


def test_no_consensus_from_one_short_stretch():
    # clean over 60 degrees only, a different field every 10 degrees elsewhere: the clean readings agree, but
    # 60 degrees cannot separate the hard iron from the field, so no consensus is claimed
    steps = RNG.normal(0, 8.0, (36, 3))
    steps[:6] = 0.0
    data = level_turn(lambda psi: steps[(np.degrees(psi) % 360 // 10).astype(int)], psi0_deg=0.0)
    assert find_consensus(data) is None
