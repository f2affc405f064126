"""The guided calibration as a state machine: fed board samples, it emits events (magcal.session.events).

    machine = CalibrationMachine(method="auto")
    events = machine.start()                 # Prompt("hold_still")
    while machine.running:
        events = machine.feed(board.read_samples())
    machine.result                           # FitDone, or machine.failure (Failed)

States, driven only by the data (so a board that replays a recorded turn works as well as a user):
  hold_still      the board must be still for `still_s`: gyro bias, gravity and noise are measured; while it
                  moves the machine waits and warns.
  turn            the live attitude (follower.AttitudeFollower) gives yaw (rotation since the turn began); every
                  magnetometer reading fills its 10-degree sector of the coverage ring (turn_watch.TurnWatch);
                  turn rate and tilt are watched. The step ends by itself when every sector is filled and the
                  board is back near where it started.
  tilted_turn     (when a level turn leaves the vertical undetermined) one more circle, the board tipped up.
  hold_still_end  still again: the closing gyro bias and the drift check.
  fit             the attempt's samples are fitted and every method is scored, once (magcal.fit.session_fit).
  fitted / failed the machine is done.
A turn that was too fast, too tilted or incomplete, and a fit a quality gate refuses, give a Retry with guidance and
the session starts again from hold_still, up to `max_attempts`; then it fails (exit code 1): never a bad calibration.
Nothing here prints or touches a board.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.axes import format_axes
from magcal.angles import wrap_180
from magcal.errors import CalibrationRefused, UsageError
from magcal.fit import check_method
from magcal.fit.common import MIN_SPREAD_RATIO, spread_ratio
from magcal.recording import Recording
from magcal.session.capture import Capture
from magcal.session.events import Failed, FitDone, Progress, Prompt, Remount, Retry, StepDone, Warning
from magcal.session.fit_step import FittedPart, fit_attempt
from magcal.session.follower import AttitudeFollower
from magcal.session.mounting import mag_turns_with_gyro, mount_from_gravity
from magcal.session.stillness import StillDetector, StillFigures, StillLimits
from magcal.session.turn_watch import TurnWatch
from magcal.session.verdict import verdict

TILTED_TURN_DEG = 30.0  # how far the second circle tips the board: the vertical then shows H sin(30°) = H / 2
# The tilted circle swings the vertical axis through +-H sin(tilt), the lever arm the vertical hard iron is fitted
# with (magcal.fit.vertical), so its uncertainty grows as 1 / sin(tilt). A circle that leaves it more than twice
# as uncertain as the asked 30° would, sin(tilt) < sin(30°) / 2 (below 14.5°), determines no vertical.
MAX_TILT_PENALTY = 2.0
MIN_TILTED_DEG = math.degrees(math.asin(math.sin(math.radians(TILTED_TURN_DEG)) / MAX_TILT_PENALTY))
MIN_SWEEP_DEG = 30.0  # less than this of a circle is not yet a turn (a stop before it is no "stopped halfway")


@dataclass(frozen=True)
class SessionSettings:
    """The session's thresholds, and why.

    still_s 2 s (after settle_s 1 s, which is not used): enough for the gyro bias to a few tenths of a deg/s
        under hand sway, short enough not to bore anyone.
    max_rate_dps 60: the gyro and magnetometer are not sampled at the same instant and the magnetometer lags a
        little (BROAD: ~10 ms); at 60 deg/s that is already ~0.6 degrees of heading smear, and a hand turning faster
        rarely keeps the board level. too_fast_fraction: the share of the turn's readings allowed above it.
    max_tilt_deg 15: the planar fits accept up to 10 degrees (95th percentile); tilt-compensated ones more, but a
        board held like a compass seldom needs more than a few degrees. too_tilted_fraction as above.
    close_deg 20: "back near the start" once the rotation is within this of a full circle.
    stop_s 3: still this long in the middle of the turn means the user stopped before the circle was complete.
    tilted_turn: without the Earth's field, a level turn cannot tell the vertical hard iron from the vertical field,
        so one more circle with the board tipped up on an edge (TILTED_TURN_DEG) is asked for; extra_wait_s 8: a
        user (or a recorded board) that does not start it within this much board time gets the level-turn fit,
        with the vertical left undetermined and said so.
    """

    still_s: float = 2.0
    settle_s: float = 1.0
    still_timeout_s: float = 120.0
    max_rate_dps: float = 60.0
    too_fast_fraction: float = 0.05
    max_tilt_deg: float = 15.0
    too_tilted_fraction: float = 0.10
    close_deg: float = 20.0
    stop_s: float = 3.0
    turn_timeout_s: float = 180.0
    max_bias_change_dps: float = 1.0  # deg/s; hand sway alone moves a 2 s estimate by a few tenths
    max_attempts: int = 3
    progress_every_s: float = 0.1
    rate_window_s: float = 0.5
    tilted_turn: bool = True
    extra_wait_s: float = 8.0
    limits: StillLimits = StillLimits()


class StepClock:
    """When the current step began, when it last showed progress, and whether it has warned that the board moves."""

    def __init__(self, progress_every_s: float):
        self.progress_every_s = progress_every_s
        self.started: float | None = None   # the step's first chunk
        self.timeout_from: float | None = None   # what its timeout counts from, when not `started`
        self.last_progress = -math.inf
        self.moving_warned = False

    def restart(self, timeout_from: float | None = None) -> None:
        self.started = None
        self.timeout_from = timeout_from
        self.last_progress = -math.inf
        self.moving_warned = False

    def progress_due(self, t: float) -> bool:
        if t - self.last_progress >= self.progress_every_s:
            self.last_progress = t
            return True
        return False


class CalibrationMachine:
    """See the module docstring. `samples` holds the current attempt's samples (for the fit and for tests)."""

    def __init__(self, method: str = "auto", settings: SessionSettings | None = None, candidates=None,
                 deviation: bool = True, earth_field=None, auto_mount: bool = True, axis_map=None):
        """`candidates`: the methods the board can hold (None: all); auto chooses among them only.

        deviation=False: the board stores no deviation curve, so every fit drops it (the joint fit's hard and soft
        iron still compete). earth_field (magcal.earth_field.EarthField): a level turn's vertical hard iron.
        auto_mount: at the first still, ask (a Remount event) for the quarter-turn map that makes the board level
        where gravity shows it lying on another face; the session applies it and the still starts again.
        axis_map: a callable giving the board's chip-to-body map (or None), for the sentence that names axes=."""
        check_method(method)
        if candidates is not None and method != "auto" and method not in candidates:
            raise UsageError(f"this board cannot hold a {method} calibration; choose --method auto or one of "
                             f"{', '.join(candidates)}.")
        self.method = method
        self.candidates = tuple(candidates) if candidates is not None else None
        self.deviation = deviation
        self.earth_field = earth_field
        self.current = None        # the calibration the board holds (set by the session): kept unless beaten
        self.settings = settings or SessionSettings()
        self.auto_mount = auto_mount
        self.mount: Remount | None = None   # the Remount asked for, if any
        self._axis_map = axis_map or (lambda: None)
        self.state = "idle"
        self.attempt = 1
        self.capture = Capture()
        self.clock = StepClock(self.settings.progress_every_s)
        self._still = StillDetector(self.settings.limits)
        self.start_still: StillFigures | None = None   # the first still's figures: the filter starts from them
        self.follower: AttitudeFollower | None = None  # the live attitude, from the turn on
        self.turn: TurnWatch | None = None             # the circle being turned
        self.tilted_done = False   # the second, tilted circle was turned (or skipped) in this attempt
        self.tilt_short = False    # it was tipped up too little to determine the vertical (MIN_TILTED_DEG)
        self._latest_mag = (None, None)   # the latest raw horizontal magnetometer point, for the live plot
        self.fitted: FittedPart | None = None   # the last fit step's recording, track and fits (for the plot)
        self.result: FitDone | None = None
        self.failure: Failed | None = None
        self._handlers = {"hold_still": self._on_hold_still, "turn": self._on_turn, "tilted_turn": self._on_turn,
                          "hold_still_end": self._on_hold_still_end}

    @property
    def running(self) -> bool:
        return self.state in self._handlers

    @property
    def samples(self) -> list:
        return self.capture.samples

    @property
    def skipped_samples(self) -> int:
        return self.capture.skipped

    @property
    def turn_t0(self) -> float | None:
        """Board time at which the current circle began (its yaw is zero there for the level turn)."""
        return self.turn.t0 if self.turn is not None else None

    def recording(self) -> Recording:
        return self.capture.recording(self.attempt)

    # --- driving ------------------------------------------------------------------------------------------

    def start(self) -> list:
        return self._enter_hold_still()

    def feed(self, samples) -> list:
        """Advance with a batch of devices.board.Sample; returns the events it caused."""
        events = []
        for chunk in self.capture.chunks(samples):
            if not self.running:
                continue  # the rest is not used, but its times still count as seen
            self.capture.samples += chunk
            self._still.add(chunk)
            events += self._handlers[self.state](chunk)
            if any(isinstance(e, Remount) for e in events):
                break  # the rest of the batch is in the axes before the turn: the still starts again after it
        return events

    # --- hold still ---------------------------------------------------------------------------------------

    def _enter_hold_still(self) -> list:
        self.state = "hold_still"
        self.capture.new_attempt()
        self.tilted_done = False
        self.tilt_short = False
        self._still.reset()
        self.clock.restart()
        return [Prompt("hold_still", "hold_still", "Hold the board still, level, the way you will hold it while "
                       "turning.", self.attempt)]

    def _still_step(self, step: str, chunk) -> list:
        """Shared by both hold-still steps: progress, a warning when the board moves, None until still enough."""
        s = self.settings
        t = chunk[-1].t
        if self.clock.started is None:
            self.clock.started = chunk[0].t
        events = []
        still_for = self._still.still_for
        grace = s.settle_s + s.limits.window_s   # time to come to rest after the prompt before being nagged
        if still_for == 0.0 and t - self.clock.started > grace and not self.clock.moving_warned:
            events.append(Warning(step, "moving", "The board is moving; hold it still."))
            self.clock.moving_warned = True
        elif still_for > 0.0:
            self.clock.moving_warned = False
        if self.clock.progress_due(t) or still_for >= s.still_s + s.settle_s:   # always show the full bar at the end
            events.append(Progress(step, t, still_s=still_for, still_needed_s=s.still_s + s.settle_s))
        return events

    def _on_hold_still(self, chunk) -> list:
        events = self._still_step("hold_still", chunk)
        if self._still.still_for >= self.settings.still_s + self.settings.settle_s:
            self.start_still = self._still.figures(self.settings.settle_s)
            remount = self._remount(self.start_still.accel_mean)
            if remount is not None:
                return events + [remount] + self._enter_hold_still()
            events.append(StepDone("hold_still", self.start_still.summary()))
            events += self._enter_turn(chunk[-1])
        elif chunk[-1].t - self.clock.started > self.settings.still_timeout_s:
            events += self._fail("hold_still", f"The board was never still for {self.settings.still_s:g} s in "
                                 f"{self.settings.still_timeout_s:g} s; put it down or hold it steady and start again.")
        return events

    def _remount(self, accel_mean):
        """A Remount when gravity shows the board on another face than its map says (once per session)."""
        if not self.auto_mount or self.mount is not None:
            return None
        mount = mount_from_gravity(accel_mean)
        if mount is None or mount.identity:
            return None
        self.mount = Remount("hold_still", mount.matrix, mount.description,
                             f"The board {mount.description}; magcal turns its axes to match, so level is the way "
                             "it lies now. Hold it still again.")
        return self.mount

    # --- turn ---------------------------------------------------------------------------------------------

    def _new_circle(self, t0: float) -> TurnWatch:
        return TurnWatch(t0, self.follower.yaw_deg, self.settings.max_rate_dps, self.settings.max_tilt_deg)

    def _enter_turn(self, last) -> list:
        self.state = "turn"
        self.follower = AttitudeFollower(self.start_still, last.t, self.settings.rate_window_s)
        self.turn = self._new_circle(last.t)
        self._latest_mag = (None, None)
        self.clock.restart()
        return [Prompt("turn", "turn", "Turn slowly on the spot one full circle (about 20 s), keeping the board "
                       "level like a compass.", self.attempt)]

    def _track(self, chunk, count_readings: bool) -> None:
        """Step the live attitude over the chunk; during a turn, count its readings into the circle."""
        follower, turn = self.follower, self.turn
        for sample in chunk:
            follower.step(sample)
            turn.follow(follower.yaw_deg)
            if sample.mag is not None:
                self._latest_mag = (sample.mag[0], sample.mag[1])
                if count_readings:
                    turn.reading(follower.yaw_deg, follower.rate_dps, follower.tilt_deg, sample.mag)

    def _turn_progress(self, step: str, t: float) -> Progress:
        f = self.follower
        return Progress(step, t, yaw_deg=f.yaw_deg, coverage=tuple(self.turn.ring.filled), rate_dps=f.rate_dps,
                        tilt_deg=f.tilt_deg, mx=self._latest_mag[0], my=self._latest_mag[1],
                        swept_deg=self.turn.swept_deg)

    def _on_turn(self, chunk) -> list:
        s, f, turn = self.settings, self.follower, self.turn
        step = self.state  # "turn", or "tilted_turn" (which is meant to be tilted)
        self._track(chunk, count_readings=True)
        t = chunk[-1].t
        events = []
        checks = [("too_fast", f.rate_dps > s.max_rate_dps, f.rate_dps < 0.8 * s.max_rate_dps,
                   f"Too fast ({f.rate_dps:.0f}°/s): slow down, keep below {s.max_rate_dps:.0f}°/s.")]
        if step == "turn":
            checks.append(("too_tilted", f.tilt_deg > s.max_tilt_deg, f.tilt_deg < 0.8 * s.max_tilt_deg,
                           f"Too tilted ({f.tilt_deg:.0f}°): hold the board level, within {s.max_tilt_deg:.0f}°."))
        for kind, bad, calm, text in checks:
            if bad and not turn.warned[kind]:
                events.append(Warning(step, kind, text))
                turn.warned[kind] = True
            elif calm:
                turn.warned[kind] = False
        if self.clock.progress_due(t):
            events.append(self._turn_progress(step, t))
        swept = turn.swept_deg
        back_near_start = swept >= 360.0 - s.close_deg and abs(wrap_180(f.yaw_deg - turn.yaw_start)) <= s.close_deg
        if turn.ring.complete and back_near_start:
            return events + [self._turn_progress(step, t)] + self._end_turn(t)  # the full ring, drawn once
        if step == "tilted_turn" and swept < MIN_SWEEP_DEG and t - turn.t0 > s.extra_wait_s:
            return events + self._skip_tilted_turn()
        stopped = swept > MIN_SWEEP_DEG and self._still.still_for >= s.stop_s
        if stopped or t - turn.t0 > s.turn_timeout_s:
            missing = len(turn.ring.missing())
            why = "you stopped" if stopped else f"{s.turn_timeout_s:g} s passed"
            return events + self._retry(
                "turn", f"The circle is incomplete: {why} with {missing * turn.ring.sector_deg:.0f}° of the ring "
                        f"still empty (the turn swept {swept:.0f}°).",
                "Turn one full circle without stopping, until every sector of the ring is filled.")
        return events

    def _end_turn(self, t: float) -> list:
        s, turn = self.settings, self.turn
        fast, tilted = turn.fast_fraction, turn.tilted_fraction
        if self.state == "tilted_turn":
            self.tilted_done = True
            tilt = turn.tilt_percentile(50)
            self.tilt_short = tilt is None or tilt < MIN_TILTED_DEG
            summary = {"duration_s": round(t - turn.t0, 3), "swept_deg": round(turn.swept_deg, 2),
                       "mag_readings": turn.n_mag, "tilt_median_deg": tilt,
                       "vertical": "undetermined" if self.tilt_short else "determined"}
            events = [StepDone("tilted_turn", summary)]
            if self.tilt_short:
                penalty = math.sin(math.radians(TILTED_TURN_DEG)) / max(math.sin(math.radians(tilt or 0.0)), 1e-9)
                events.append(Warning("tilted_turn", "tilt_short", (
                    f"Vertical undetermined: the circle was tipped up only {tilt or 0.0:.0f}° "
                    f"({TILTED_TURN_DEG:.0f}° was asked), and the vertical hard iron's uncertainty grows as "
                    f"1/sin(tilt), here {penalty:.0f} times what {TILTED_TURN_DEG:.0f}° gives (at least "
                    f"{MIN_TILTED_DEG:.1f}° is needed); the level calibration is used, with no vertical from this "
                    "circle (--earth-field or --location gives it).")))
            return events + self._enter_hold_still_end(t)
        if fast > s.too_fast_fraction:
            return self._retry(
                "turn", f"The turn was too fast: {100 * fast:.0f}% of the readings were taken above "
                        f"{s.max_rate_dps:.0f}°/s (up to {turn.fastest_dps:.0f}°/s).",
                f"Turn again more slowly: a full circle should take 15 to 30 s, never above {s.max_rate_dps:.0f}°/s.")
        if tilted > s.too_tilted_fraction:
            return self._retry(
                "turn", f"The board was too tilted: {100 * tilted:.0f}% of the readings were taken more than "
                        f"{s.max_tilt_deg:.0f}° from level (up to {max(turn.tilts):.0f}°).",
                "Turn again holding the board level, like a compass.")
        if turn.mag and mag_turns_with_gyro(*np.array(turn.mag).T):
            return self._mirrored_magnetometer()
        summary = {
            "duration_s": round(t - turn.t0, 3), "swept_deg": round(turn.swept_deg, 2),
            "coverage_deg": turn.ring.covered_deg, "mag_readings": turn.n_mag,
            "max_rate_dps": round(turn.fastest_dps, 2), "fast_fraction": round(fast, 4),
            "tilt_p95_deg": turn.tilt_percentile(95), "tilted_fraction": round(tilted, 4),
        }
        return [StepDone("turn", summary)] + self._enter_hold_still_end(t)

    def _enter_hold_still_end(self, t: float) -> list:
        self.state = "hold_still_end"
        self.clock.restart(timeout_from=t)
        return [Prompt("hold_still_end", "hold_still", "Stop and hold the board still again.", self.attempt)]

    # --- a tilted circle, when a level turn leaves the vertical undetermined --------------------------------

    def _needs_tilted_turn(self) -> bool:
        if not self.settings.tilted_turn or self.tilted_done or self.earth_field is not None:
            return False
        mag = np.array([smp.mag for smp in self.samples if smp.mag is not None], dtype=float)
        return len(mag) > 10 and spread_ratio(mag) < MIN_SPREAD_RATIO  # the readings lie in one plane

    def _enter_tilted_turn(self, last, chunk) -> list:
        """The second circle: the attitude filter runs on, a new ring is filled, the tilt is what it is for."""
        self.state = "tilted_turn"
        self.capture.level_end = len(self.samples) - len(chunk)  # the level part ends with the end still
        self.turn = self._new_circle(last.t)
        self.clock.restart()
        return [Prompt("tilted_turn", "tilted_turn",
                       f"One more circle for the vertical: tip the board up on one edge, about {TILTED_TURN_DEG:.0f}° "
                       "from level, and turn slowly one full circle like that (or give --earth-field or "
                       "--location next time).", self.attempt)]

    def skip_tilted_turn(self) -> list:
        """For the session: the board stopped sending while the tilted circle was awaited (a recording that ends)."""
        if self.state != "tilted_turn" or self.turn.swept_deg >= MIN_SWEEP_DEG:
            return []
        return self._skip_tilted_turn()

    def _skip_tilted_turn(self) -> list:
        """No second circle came: fit the level turn, and say what it leaves undetermined."""
        self.tilted_done = True
        return [Warning("tilted_turn", "no_tilted_turn",
                        "The tilted circle did not come, so the vertical hard iron stays undetermined; the level "
                        "calibration is used (--earth-field or --location gives the vertical).")] + self._fit()

    # --- hold still again ---------------------------------------------------------------------------------

    def _on_hold_still_end(self, chunk) -> list:
        s = self.settings
        self._track(chunk, count_readings=False)
        events = self._still_step("hold_still_end", chunk)
        t = chunk[-1].t
        if self._still.still_for >= s.still_s + s.settle_s:
            end = self._still.figures(s.settle_s)
            # Only the z bias (yaw) drifts the heading; x and y are held by the accelerometer.
            change = math.degrees(abs(float(end.gyro_bias[2] - self.start_still.gyro_bias[2])))
            summary = {**end.summary(), "yaw_bias_change_dps": round(change, 4)}
            events.append(StepDone("hold_still_end", summary))
            if change > s.max_bias_change_dps:
                events.append(Warning("hold_still_end", "drift",
                                      f"The gyro's yaw bias changed by {change:.2f}°/s during the turn (more than "
                                      f"{s.max_bias_change_dps:g}°/s); the board may still be warming up."))
            if self._needs_tilted_turn():
                return events + self._enter_tilted_turn(chunk[-1], chunk)
            return events + self._fit()
        if t - self.clock.timeout_from > s.still_timeout_s:
            return events + self._retry("hold_still_end", f"The board was not held still after the turn for "
                                        f"{s.still_s:g} s.", "After the turn, hold the board still until asked.")
        return events

    # --- fit ----------------------------------------------------------------------------------------------

    def _fit(self) -> list:
        self.state = "fit"
        self.fitted = fit_attempt(self.recording(), self.capture.level_end if self.tilted_done else None,
                                  self.method, candidates=self.candidates, current=self.current,
                                  earth_field=self.earth_field, deviation=self.deviation,
                                  vertical_from_tilted=not self.tilt_short)
        result = self.fitted.result
        if result is None:
            return self._retry("fit", f"The {self.method} fit was refused: {self.fitted.refusal}",
                               "Turn again: slowly, level, one full circle, away from steel and magnets.")
        self.state = "fitted"
        quality = dict(result.quality)
        self.result = FitDone(result.calibration, result.method, result.reason, quality,
                              self.fitted.table(result.method, self.candidates), self.attempt, fit_result=result,
                              verdict=verdict(quality.get("est_heading_rms_deg"), quality.get("fit_rms_uT")))
        return [StepDone("fit", {"method": result.method, "reason": result.reason}), self.result]

    # --- retry and failure --------------------------------------------------------------------------------

    def _retry(self, step: str, reason: str, guidance: str) -> list:
        events = [Retry(step, self.attempt, reason, guidance)]
        if self.attempt >= self.settings.max_attempts:
            return events + self._fail(step, f"{reason} No calibration was made after {self.attempt} attempts; "
                                             f"{guidance[0].lower()}{guidance[1:]}")
        self.attempt += 1
        return events + self._enter_hold_still()

    def _fail(self, step: str, message: str, exit_code: int = CalibrationRefused.exit_code) -> list:
        self.state = "failed"
        self.failure = Failed(step, message, exit_code)
        return [self.failure]

    def _mirrored_magnetometer(self) -> list:
        """The field turned the same way as the gyro: no rotation of the board fixes that, only the axes= map."""
        current = self._axis_map()
        imu = np.eye(3) if current is None else np.asarray(current, dtype=float)
        mag = np.diag([1.0, -1.0, 1.0]) @ imu
        relative = "" if current is not None else " (relative to the map in use)"
        return self._fail("turn", "The magnetometer's field turned the same way as the gyro, so its axes are "
                          f"mirrored against the IMU's; open the board with axes=imu:{format_axes(imu)};"
                          f"mag:{format_axes(mag)}{relative}.", UsageError.exit_code)
