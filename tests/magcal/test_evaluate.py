"""Table I reproduction and the real-data score, against the accuracy targets (few seeds, to stay fast)."""

from pathlib import Path

import numpy as np
import pytest

from magcal.evaluate import (PAPER_TABLE_I, evaluate, evaluate_recording, format_recordings, format_table,
                             oracle_heading, rms_error, simulated, turn_mask)
from magcal.recording import read_recording

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "broad" / "broad_36_magnet_on_28s.csv"


@pytest.fixture(scope="module")
def table():
    return evaluate(seeds=2)


@pytest.mark.slow
def test_table_has_every_row_and_the_paper_beside_it(table):
    for row in ("none", "conventional", "linear", "sinusoidal", "ellipsoid", "joint", "auto", "oracle",
                "joint cross-session", "auto cross-session"):
        assert set(table["rows"][row]) == {"A", "B", "C"}
    assert table["paper"]["linear"] == dict(zip("ABC", PAPER_TABLE_I["linear"]))
    text = format_table(table)
    assert "conventional" in text and "(29.0)" in text and "target" in text


def test_accuracy_targets_hold(table):
    failed = {k: v for k, v in table["targets"].items() if not v["ok"]}
    assert not failed


def test_paper_ordering_is_plausible(table):
    rows = table["rows"]
    mean = lambda row, p: rows[row][p]["mean"]  # noqa: E731
    for place in "ABC":
        # every correction helps, and the disturbance grows from A to C as in the paper
        assert mean("conventional", place) < mean("none", place)
    assert mean("none", "A") < mean("none", "B") < mean("none", "C")
    # the paper's headline: at the worst place the linear fit beats the ellipse-based corrections by far
    assert mean("linear", "C") < 0.6 * mean("conventional", "C")
    # no correction within 25% of the paper's figures (the simulator's places are tuned to them)
    for place, paper in zip("ABC", PAPER_TABLE_I["none"]):
        assert mean("none", place) == pytest.approx(paper, rel=0.25)


def test_joint_beats_every_other_method_at_every_place(table):
    # seeds 0-1; measured 2.8 / 5.4 / 5.5 for joint against linear, the best of the rest, 3.9 / 8.7 / 8.0
    rows = table["rows"]
    for place in "ABC":
        for other in ("conventional", "linear", "sinusoidal", "ellipsoid"):
            assert rows["joint"][place]["mean"] < 0.9 * rows[other][place]["mean"], (place, other)
            assert (rows["joint cross-session"][place]["mean"]
                    < 0.9 * rows[f"{other} cross-session"][place]["mean"]), (place, other)


def test_oracle_is_the_true_calibration():
    rec = simulated("A", 0)
    turn = turn_mask(rec)
    oracle = rms_error(oracle_heading(rec)[turn], rec.extra["heading_true"][rec.has_mag][turn])
    assert 0.5 < oracle < 10.0  # the world-fixed objects remain; the board's own errors are gone


def test_real_recording_best_method_below_measured_bound():
    result = evaluate_recording(read_recording(FIXTURE))
    errors = result["errors"]
    # measured 8.6° (joint and ellipsoid) against 16.0° with no correction; the 2-D methods are refused
    # (full 3-D rotations)
    assert min(errors["joint"], errors["ellipsoid"]) < 9.5
    assert errors["auto"] < 0.7 * errors["none (tilt-compensated)"]
    assert {"conventional", "linear", "sinusoidal"} <= set(result["gated"])
    assert all("tilted up to" in result["gated"][m] for m in ("conventional", "linear", "sinusoidal"))
    assert "broad_36_magnet_on_28s.csv" in format_recordings([result])


def test_real_recording_recovers_the_attached_magnet():
    from magcal.fit import fit

    cal = fit(read_recording(FIXTURE), "joint").calibration
    # the magnet adds about (0.1, 0.2, 6.1) µT on top of the dataset's own calibration (README)
    assert np.linalg.norm(cal.hard_iron - [0.1, 0.2, 6.1]) < 3.5
    assert cal.field_uT == pytest.approx(44.0, abs=4.0) and cal.dip_deg == pytest.approx(69.0, abs=4.0)
