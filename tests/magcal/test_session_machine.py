"""The guided calibration's state machine, fed with simulated samples (no board, no printing)."""

import math

import numpy as np
import pytest

from devices.board import Sample
from devices.simulated.hand import Still, Tilt, Turn
from devices.simulated.simulate import BoardSimulator
from magcal.angles import wrap_180
from magcal.errors import UsageError
from magcal.fit.common import heading_tilt
from magcal.session import CalibrationMachine, FitDone, Progress, Prompt, Retry, StepDone, Warning
from magcal.session.coverage import CoverageRing
from magcal.session.machine import SessionSettings
from magcal.session.stillness import StillDetector

LEVEL_ONLY = SessionSettings(tilted_turn=False)  # the tests of the level turn alone: no second, tilted circle


def board_samples(segments, place="A", seed=1, heading=40.0):
    """Samples of a simulated board doing `segments`, and the simulator (for its truth)."""
    sim = BoardSimulator(place, seed=seed, start_heading_deg=heading)
    sim.script.extend(segments)
    cols = sim.read()
    samples = [Sample(float(t), (ax, ay, az), (gx, gy, gz), None if math.isnan(mx) else (mx, my, mz))
               for t, ax, ay, az, gx, gy, gz, mx, my, mz in zip(*(cols[c] for c in
                                                                 ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx",
                                                                  "my", "mz")))]
    return samples, sim, cols


def run(machine, samples, batch=10):
    events = machine.start()
    for i in range(0, len(samples), batch):
        events += machine.feed(samples[i:i + batch])
    return events


def of(events, kind, step=None):
    return [e for e in events if isinstance(e, kind) and (step is None or e.step == step)]


# --- the ring and the still test ----------------------------------------------------------------------------


def test_the_ring_fills_one_sector_per_ten_degrees_and_draws_itself():
    ring = CoverageRing()
    assert ring.sector_of(0.0) == 0 and ring.sector_of(9.99) == 0 and ring.sector_of(10.0) == 1
    assert ring.sector_of(-0.5) == 35 and ring.sector_of(725.0) == 0
    for yaw in np.arange(0.0, 180.0, 5.0):
        ring.add(yaw)
    assert ring.covered_deg == 180.0 and not ring.complete and ring.missing() == list(range(18, 36))
    assert ring.as_text(185.0) == "#" * 18 + ">" + "." * 17
    for yaw in np.arange(180.0, 360.0, 5.0):
        ring.add(yaw)
    assert ring.complete


def test_still_detection_passes_a_held_board_and_refuses_a_turning_one():
    still, _, _ = board_samples([Still(4.0)])
    detector = StillDetector()
    for i in range(0, len(still), 10):
        detector.add(still[i:i + 10])
    assert detector.still_for > 2.5
    figures = detector.figures(settle_s=1.0)
    assert abs(figures.gravity - 9.81) < 0.05 and figures.t_start >= detector.still_since + 1.0 - 1e-9
    turning, _, _ = board_samples([Turn(360.0, duration_s=20.0)])
    detector = StillDetector()
    stills = []
    for i in range(0, len(turning), 10):
        detector.add(turning[i:i + 10])
        stills.append(detector.still_for)
    assert max(stills[30:-30]) == 0.0  # all through the turn (its slow ends aside) the board counts as moving


# --- the steps ------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_good_session_runs_every_step_and_gives_a_calibration_that_corrects_the_heading():
    samples, sim, cols = board_samples([Still(4.0), Turn(360.0, duration_s=20.0), Still(5.0)])
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    events = run(machine, samples)
    prompts = [e.action for e in of(events, Prompt)]
    assert prompts == ["hold_still", "turn", "hold_still"]
    steps = [e.step for e in of(events, StepDone)]
    assert steps == ["hold_still", "turn", "hold_still_end", "fit"]
    assert machine.state == "fitted" and not of(events, Retry)
    turn = of(events, StepDone, "turn")[0].summary
    assert turn["coverage_deg"] == 360.0 and 340.0 <= turn["swept_deg"] <= 365.0
    assert turn["max_rate_dps"] < 60.0 and turn["fast_fraction"] == 0.0
    start = of(events, StepDone, "hold_still")[0].summary
    true_bias = np.degrees(sim.sensors.gyro_bias)
    assert abs(start["gyro_bias_dps"][2] - true_bias[2]) < 0.5  # yaw bias within half a degree per second
    # the live yaw followed the true rotation through the turn
    progress = [e for e in of(events, Progress, "turn")]
    last = progress[-1]
    true_turned = np.degrees(np.unwrap(np.radians(cols["heading_true"])))
    i = int(np.searchsorted(cols["t"], last.t))
    i0 = int(np.searchsorted(cols["t"], machine.turn_t0))  # where the turn's yaw is zero
    assert abs(last.yaw_deg - (true_turned[i] - true_turned[i0])) < 5.0
    assert sum(last.coverage) == 36
    # the calibration makes the heading better than the raw one, to the fits' accuracy target
    fit = machine.result
    assert isinstance(fit, FitDone) and {row["method"] for row in fit.table} >= {"joint", "linear", "conventional"}
    assert sum(row["chosen"] for row in fit.table) == 1
    rows = ~np.isnan(cols["mx"])
    mag = np.column_stack([cols[c][rows] for c in ("mx", "my", "mz")])
    roll, pitch = np.radians(cols["roll_true"][rows]), np.radians(cols["pitch_true"][rows])
    truth = cols["heading_true"][rows]
    cal = fit.calibration
    heading = cal.heading(mag, roll, pitch) if cal.heading_mode == "tilt" else cal.heading(mag)
    rms = lambda h: float(np.sqrt(np.mean(wrap_180(h - truth) ** 2)))  # noqa: E731
    oracle = rms(heading_tilt(sim.sensors.true_calibration.apply(mag), roll, pitch))
    assert rms(heading) <= 1.3 * oracle + 0.5
    assert rms(heading) < 0.6 * rms(heading_tilt(mag, roll, pitch))


def test_it_does_not_go_on_while_the_board_moves():
    samples, _, _ = board_samples([Turn(720.0, duration_s=30.0)])
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    events = run(machine, samples)
    assert machine.state == "hold_still" and not of(events, StepDone)
    assert of(events, Warning, "hold_still")[0].kind == "moving"
    assert [e.action for e in of(events, Prompt)] == ["hold_still"]


def test_a_turn_that_stops_halfway_is_incomplete_and_is_retried():
    samples, _, _ = board_samples([Still(4.0), Turn(200.0, duration_s=10.0), Still(5.0)])
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    events = run(machine, samples)
    retry = of(events, Retry)[0]
    assert retry.step == "turn" and "incomplete" in retry.reason and "you stopped" in retry.reason
    assert "full circle" in retry.guidance
    assert machine.attempt == 2 and machine.state in ("hold_still", "turn")
    assert [e.attempt for e in of(events, Prompt)][-1] == 2


@pytest.mark.parametrize("segments, word", [
    ([Still(4.0), Turn(360.0, duration_s=4.0), Still(4.0)], "too fast"),
    ([Still(1.0), Tilt(25.0, 0.0, 1.0), Still(4.0), Turn(360.0, duration_s=20.0), Still(4.0)], "too tilted"),
])
def test_a_fast_or_tilted_turn_is_refused_with_guidance(segments, word):
    samples, _, _ = board_samples(segments)
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    events = run(machine, samples)
    assert of(events, Warning, "turn")[0].kind == word.replace(" ", "_")
    retry = of(events, Retry)[0]
    assert word in retry.reason and retry.attempt == 1 and machine.result is None


def test_after_the_last_attempt_it_fails_with_exit_code_1():
    one_bad = [Still(4.0), Turn(360.0, duration_s=4.0), Still(1.0)]
    samples, _, _ = board_samples(one_bad * 3 + [Still(4.0)])
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    events = run(machine, samples)
    assert [e.attempt for e in of(events, Retry)] == [1, 2, 3]
    assert machine.state == "failed" and machine.failure.exit_code == 1
    assert "too fast" in machine.failure.message and "3 attempts" in machine.failure.message


def test_an_unknown_method_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown fit method"):
        CalibrationMachine(method="magic")


def test_samples_whose_time_does_not_increase_are_skipped():
    samples, _, _ = board_samples([Still(1.0)])
    machine = CalibrationMachine(settings=LEVEL_ONLY)
    machine.start()
    machine.feed(samples[:50])
    machine.feed(samples[40:60])
    assert machine.skipped_samples == 10 and len(machine.samples) == 60


@pytest.mark.slow
def test_a_board_that_holds_only_hard_and_soft_iron_gets_a_method_it_can_hold():
    from devices.board import BoardInfo
    from magcal.session.runner import methods_the_board_can_hold

    motioncal = BoardInfo(name="sketch", kind="motioncal", capabilities=("no_deviation_terms",))
    candidates = methods_the_board_can_hold(motioncal)
    assert candidates == ("joint", "ellipsoid", "conventional")  # joint's hard and soft iron, its curve dropped
    assert methods_the_board_can_hold(BoardInfo(name="sim", kind="simulated")) is None
    with pytest.raises(UsageError, match="cannot hold a linear calibration"):
        CalibrationMachine(method="linear", candidates=candidates)
    samples, _, _ = board_samples([Still(4.0), Turn(360.0, duration_s=20.0), Still(5.0)])
    machine = CalibrationMachine(candidates=candidates, deviation=False, settings=LEVEL_ONLY)
    run(machine, samples)
    fit = machine.result
    assert fit.method == "joint" and not np.any(fit.calibration.deviation)
    assert {row["method"] for row in fit.table if not row["board_can_hold"]} == {"sinusoidal", "linear"}


# --- the tilted circle: the vertical a level turn cannot see -------------------------------------------------


@pytest.mark.slow
def test_without_the_earth_field_a_tilted_circle_gives_the_vertical_hard_iron():
    samples, sim, _ = board_samples([Still(4.0), Turn(360.0, duration_s=20.0), Still(5.0), Tilt(30.0, 0.0, 1.5),
                                     Turn(360.0, duration_s=20.0), Still(5.0)])
    machine = CalibrationMachine()
    events = run(machine, samples)
    assert [e.action for e in of(events, Prompt)] == ["hold_still", "turn", "hold_still", "tilted_turn", "hold_still"]
    fit = machine.result
    assert fit.quality.get("vertical_from_tilted_circle") == 1.0
    truth = sim.sensors.true_calibration
    assert abs(fit.calibration.hard_iron[2] - truth.hard_iron[2]) < 3.0
    field = float(sim.metadata()["field_uT"])
    assert abs(fit.calibration.field_uT - field) < 0.1 * field


@pytest.mark.slow
def test_a_tilted_circle_that_never_comes_leaves_the_level_calibration_and_says_so():
    samples, _, _ = board_samples([Still(4.0), Turn(360.0, duration_s=20.0), Still(15.0)])
    machine = CalibrationMachine()
    events = run(machine, samples)
    assert [w.kind for w in of(events, Warning, "tilted_turn")] == ["no_tilted_turn"]
    assert machine.result is not None and machine.result.quality.get("vertical_undetermined") == 1.0


@pytest.mark.slow
def test_with_the_earth_field_no_tilted_circle_is_asked_for():
    from magcal.earth_field import EarthField

    samples, sim, _ = board_samples([Still(4.0), Turn(360.0, duration_s=20.0), Still(5.0)])
    machine = CalibrationMachine(earth_field=EarthField(48.0, 62.0))
    events = run(machine, samples)
    assert "tilted_turn" not in [e.action for e in of(events, Prompt)]
    assert abs(machine.result.calibration.hard_iron[2] - sim.sensors.true_calibration.hard_iron[2]) < 3.0
