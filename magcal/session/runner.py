"""A guided calibration against a board: the machine's steps plus the board-facing ones, and the files it keeps.

    session = GuidedSession(board, SessionOptions(out_dir="runs", yes=True), listener=print)
    result = session.run()          # SessionResult; result.exit_code is 0, 1, 2, 3 or 130

Steps: 1 identify (board, firmware, sensors, the calibration it holds) -> 2-5 the CalibrationMachine (hold still,
turn, hold still, fit, with retries) -> 6 confirm (skipped with `yes`) and write-back through
magcal.writeback.write_calibration (backup, read back, commit) -> 7 verify (stream a few seconds, the corrected
heading with the calibration now on the board) -> 8 files. Every event goes to `listener`; a Prompt also goes to
`hand` (the sim:// virtual hand).

Files, all in `out_dir`: the session recording (written and flushed as the samples arrive, kept on any failure or
Ctrl-C; columns `step` and `attempt` say which step and attempt each row belongs to; the verify stream restarts the
board's clock, so its rows are shifted to follow on one second after the fit), the calibration JSON, the board's
backup (by the write-back) and, when matplotlib is there, the session plot.

Errors never escape as tracebacks: a board that fails or goes away gives exit 3 with one sentence, a refused
calibration exit 1, Ctrl-C, SIGTERM or SIGHUP exit 130 (the write-back reverts anything half-written, and says
so; after the commit every failure says that the new calibration is in force and where the backup is).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from devices.capabilities import Capability

import magcal
from devices.axes import format_axes
from devices.errors import DeviceDisconnected, DeviceTimeout
from magcal.errors import DEVICE_FAILURES, BoardError, MagcalError, UsageError, device_failure_message
from magcal.fit.common import heading_rms_vs_gyro
from magcal.methods import PLAIN_IRON_NAMES
from magcal.exit_codes import ExitCode
from magcal.plausibility import ImplausibleRecording
from magcal.plot import save_session_plot
from magcal.recording import RecordingWriter
from magcal.signals import interrupt_on_signals
from magcal.session.events import (PART_OF, STEPS, FitDone, Identified, Progress, Prompt, Remount, StepDone, Warning,
                                   step_number)
from magcal.session.follower import AttitudeFollower
from magcal.session.machine import CalibrationMachine, SessionSettings
from magcal.writeback import board_identity, board_label, read_calibration, write_calibration

VERIFY_GAP_S = 1.0   # the verify rows follow the fit's rows this much later in the recording
# step and attempt of each row; fit_part: 1 or 2 for the rows the fit used (level part, tilted circle), else 0,
# so that `magcal fit` on the recording fits what the session fitted (magcal.fit.preparation)
RECORDED_COLUMNS = ("step", "attempt", "fit_part")


@dataclass
class SessionOptions:
    method: str = "auto"
    yes: bool = False            # write without asking
    dry_run: bool = False        # fit and verify on the host; write nothing to the board
    commit: bool = True          # False: stage and verify only (the board keeps its stored calibration)
    out_dir: Path = Path(".")
    verify_s: float = 5.0
    no_data_s: float = 5.0       # wall seconds without a sample: the board has stopped streaming
    poll_s: float = 0.1
    plot: bool = True
    address: str = ""
    earth_field: object = None   # magcal.earth_field.EarthField: gives a level turn its vertical hard iron
    settings: SessionSettings = field(default_factory=SessionSettings)


@dataclass
class SessionResult:
    exit_code: int
    message: str
    board: dict = field(default_factory=dict)
    previous: dict | None = None          # the calibration the board held (Calibration.to_dict())
    fit: FitDone | None = None
    written: bool = False
    write: dict | None = None
    verify: dict | None = None
    steps: dict = field(default_factory=dict)   # StepDone summaries by step
    retries: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    recording_path: Path | None = None
    calibration_path: Path | None = None
    plot_path: Path | None = None
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return self.exit_code == 0

    def to_json(self) -> dict:
        fit = self.fit
        return {
            "ok": self.ok, "exit_code": self.exit_code, "message": self.message, "board": self.board,
            "previous_calibration": self.previous,
            "method": fit.method if fit else None, "reason": fit.reason if fit else None,
            "attempts": fit.attempt if fit else len(self.retries) + (0 if self.interrupted else 1),
            "calibration": fit.calibration.to_dict() if fit else None,
            "quality": _json_ready(fit.quality) if fit else None,
            "verdict": fit.verdict.to_dict() if fit and fit.verdict else None,
            "methods": _json_ready(fit.table) if fit else None,
            "written": self.written, "write": self.write, "verify": _json_ready(self.verify),
            "steps": _json_ready(self.steps), "retries": self.retries, "warnings": self.warnings,
            "recording": _str(self.recording_path), "calibration_file": _str(self.calibration_path),
            "plot": _str(self.plot_path), "interrupted": self.interrupted,
        }


# Pure hard/soft-iron corrections with a symmetric soft-iron matrix and no deviation terms (magcal.methods'
# plain_iron): all that a board with `no_deviation_terms` / `symmetric_soft_iron_only` (a MotionCal sketch, an
# ArduPilot vehicle) can hold. The joint fit's hard and soft iron qualify once its deviation curve is dropped
# (magcal.fit.session_fit.without_deviation); linear is a deviation curve only, and sinusoidal gives an
# asymmetric 2-D matrix.
PLAIN_IRON_METHODS = PLAIN_IRON_NAMES


def methods_the_board_can_hold(info) -> tuple | None:
    """The fit methods whose calibration this board can store, or None when it can store any."""
    return PLAIN_IRON_METHODS if not board_holds_deviation(info) else None


def board_holds_deviation(info) -> bool:
    return not ({Capability.NO_DEVIATION_TERMS, Capability.SYMMETRIC_SOFT_IRON_ONLY} & set(info.capabilities))


class BoardSilent(BoardError):
    """The board sent nothing for no_data_s: it stopped streaming (or a recorded board reached its end)."""


class GuidedSession:
    """One guided calibration of one open board (see the module docstring). The board is not closed here."""

    def __init__(self, board, options: SessionOptions | None = None, *, listener=None, confirm=None, hand=None):
        self.board = board
        self.options = options or SessionOptions()
        self.listener = listener or (lambda event: None)
        self.confirm = confirm or (lambda fit: True)
        self.hand = hand
        self.machine = CalibrationMachine(self.options.method, self.options.settings,
                                          candidates=methods_the_board_can_hold(board.info),
                                          deviation=board_holds_deviation(board.info),
                                          earth_field=self.options.earth_field,
                                          axis_map=lambda: board.axis_map)
        self.result = SessionResult(exit_code=0, message="")
        self.stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        self._writer = None
        self._last_t = -math.inf
        self._t_shift = 0.0
        self._dropped = 0
        self._gap_steps = set()
        self._early = []        # (sample, step, attempt) recorded before a remount, rewritten in the level frame
        self._meta = {}

    # --- the whole session --------------------------------------------------------------------------------

    def run(self) -> SessionResult:
        with interrupt_on_signals():  # SIGTERM and SIGHUP end the session as Ctrl-C does
            return self._run()

    def _run(self) -> SessionResult:
        r = self.result
        try:
            self.options.out_dir = Path(self.options.out_dir)
            self.options.out_dir.mkdir(parents=True, exist_ok=True)
            self._identify()
            self._open_recording()
            fit = self._calibrate()
            if fit is not None and fit.quality.get("kept_current"):
                self.result.write = {"written": False, "why": "no new calibration is clearly better"}
                self._emit(StepDone("write", self.result.write))
                r.message = (f"{self.board.info.name} keeps its calibration: {fit.reason}; nothing was written.")
            elif fit is not None:
                self._save_calibration(fit)
                self._write(fit)
                self._verify(fit)
                self._plot(fit)
                r.message = self._summary_sentence()
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM or SIGHUP (magcal.signals)
            r.exit_code, r.interrupted = 130, True
            report = getattr(exc, "report", None)   # the write-back's own account of where it left the board
            if report:
                r.message = f"{report[0].upper()}{report[1:]}."
            elif self._committed():
                r.message = f"Interrupted after the write; {self._in_force()}."
            elif r.written:   # --no-commit: staged, read back, never made persistent
                r.message = (f"Interrupted after the calibration was staged on {self.board.info.name} (not "
                             "committed): a revert or power cycle drops it, and the stored one stays in force.")
            else:
                r.message = "Interrupted before anything was written; the board keeps its previous calibration."
        except MagcalError as exc:
            r.exit_code, r.message = exc.exit_code, self._after_commit(str(exc))
        except DEVICE_FAILURES as exc:  # the devices layer's, a transport's OSError, an undecodable message
            r.exit_code, r.message = BoardError.exit_code, self._after_commit(device_failure_message(exc))
        finally:
            with contextlib.suppress(Exception):
                self.board.stop_stream()
            if self._writer is not None:
                with contextlib.suppress(Exception):  # a second signal while closing must not lose the summary
                    self._writer.close()
        if r.exit_code not in (0, 1) and r.recording_path is not None:
            r.message = f"{r.message.rstrip('.')}; the recording so far is kept in {r.recording_path}."
        return r

    def _committed(self) -> bool:
        return bool(self.result.written and (self.result.write or {}).get("committed"))

    def _in_force(self) -> str:
        backup = (self.result.write or {}).get("backup")
        return (f"the new calibration is committed to {self.board.info.name} and in force (the previous one is "
                f"backed up in {backup}; `magcal restore {backup} {self.options.address or 'DEVICE'}` brings it "
                "back)")

    def _after_commit(self, message: str) -> str:
        """A failure after the commit (the board gone while verifying, say) must not read as if nothing was
        written: the new calibration is in force, and the backup is where it is."""
        if not self._committed():
            return message
        return f"{message.rstrip('.')}; this happened after the write: {self._in_force()}."

    def _emit(self, event) -> None:
        if isinstance(event, StepDone):
            self.result.steps[event.step] = event.summary
        elif isinstance(event, Warning):
            self.result.warnings.append({"step": event.step, "kind": event.kind, "text": event.text})
        elif hasattr(event, "guidance"):  # Retry
            self.result.retries.append({"step": event.step, "attempt": event.attempt, "reason": event.reason,
                                        "guidance": event.guidance})
        self.listener(event)
        if isinstance(event, Prompt) and self.hand is not None:
            self.hand(event)

    # --- step 1 -------------------------------------------------------------------------------------------

    def _identify(self) -> None:
        info = self.board.info
        self.result.board = {**board_identity(self.board), "sensors": list(info.sensors),
                             "rates_hz": dict(info.rates_hz), "can_store": info.can_store}
        try:
            current = read_calibration(self.board)
        except MagcalError as exc:
            current = None
            self._emit(Warning("identify", "calibration", f"The calibration it holds cannot be read: {exc}"))
        self.result.previous = current.to_dict() if current is not None else None
        self.machine.current = current  # a new calibration must beat it on the session's own evidence
        self._emit(Identified(info.name, info.kind, info.firmware, info.uid, tuple(info.sensors),
                              dict(info.rates_hz), current))
        self._emit(StepDone("identify", {"board": info.name, "firmware": info.firmware, "uid": info.uid}))

    def _stem(self, kind: str) -> str:
        return f"{kind}-{board_label(self.board)}-{self.stamp}"

    def _open_recording(self) -> None:
        info = self.board.info
        meta = {"recorded_by": f"magcal {magcal.__version__} calibrate", "device": self.options.address,
                "board": info.name, "board_kind": info.kind, "firmware": info.firmware, "uid": info.uid,
                "recorded_utc": self.stamp, "method": self.options.method,
                "steps": " ".join(f"{i + 1}={name}" for i, name in enumerate(STEPS))}
        meta.update({f"sim_{k}": v for k, v in self.board.metadata().items()})  # a simulator's truth
        path = self.options.out_dir / f"{self._stem('session')}.csv"
        self._meta = meta
        try:
            self._writer = RecordingWriter(path, extra_columns=RECORDED_COLUMNS, metadata=meta)
        except OSError as exc:
            raise UsageError(f"Cannot write the session recording {path} ({exc.strerror or exc}); choose another "
                             "--out directory.") from None
        self.result.recording_path = path

    def _record(self, samples, step: str, attempt: int, parts=None) -> None:
        """`parts`: each sample's fit part (`Capture.parts`); a sample in the fit belongs to the attempt now."""
        number = step_number(step) if step in STEPS or step in PART_OF else 0
        if self.machine.auto_mount and self.machine.mount is None:
            self._early += [(s, step, attempt) for s in samples]
        parts = parts if parts is not None else [0] * len(samples)
        for s, part in zip(samples, parts):
            t = s.t + self._t_shift
            if t <= self._last_t:
                continue
            self._last_t = t
            self._writer.write_row(t, s.accel, s.gyro, s.mag, step=number,
                                   attempt=self.machine.attempt if part else attempt, fit_part=part)

    def _read(self):
        """The next batch of samples; a board silent for no_data_s (wall time) has stopped streaming."""
        deadline = time.monotonic() + self.options.no_data_s
        while True:
            try:
                batch = self.board.read_samples(timeout=self.options.poll_s)
            except DeviceDisconnected as exc:
                raise BoardError(f"{self.board.info.name} went away in the middle of the session ({exc})") from None
            if batch:
                self._report_gap(batch[0].t)
                return batch
            if time.monotonic() > deadline:
                raise BoardSilent(f"{self.board.info.name} stopped sending samples ({self.options.no_data_s:g} s "
                                  "without data); check the cable and the board, then start again")

    def _report_gap(self, t: float) -> None:
        """Samples the board lost in transit: say so (the driver's clock bridges them, so yaw keeps going)."""
        dropped = self.board.dropped_samples
        step = self.machine.state if self.machine.running else "verify"
        if dropped > self._dropped and step not in self._gap_steps:  # once per step: a lossy link is one fact
            self._emit(Warning(step, "gap", f"{dropped - self._dropped} samples from the board were lost in "
                               f"transit near t = {t:.1f} s; the gap is bridged in time."))
            self._gap_steps.add(step)
        self._dropped = dropped

    # --- steps 2-5 ----------------------------------------------------------------------------------------

    def _calibrate(self) -> FitDone | None:
        try:
            return self._turn_and_fit()
        except ImplausibleRecording as exc:
            # A magnetometer turned against the gyro: a vehicle can say which mounting parameter fixes it
            # (COMPASS_ORIENT, CAL_MAGn_ROT), which beats an axes= map that a vehicle's address does not take.
            said = self.board.orientation_check()
            if not (said and "mounted differently" in said):
                raise
            self._emit(Warning("fit", "orientation", said))
            self.result.exit_code = ExitCode.CALIBRATION_REFUSED
            self.result.message = f"{said}; nothing was written ({exc})"
            return None

    def _turn_and_fit(self) -> FitDone | None:
        machine = self.machine
        self.board.start_stream()
        for event in machine.start():
            self._emit(event)
        while machine.running:
            try:
                batch = self._read()
            except BoardSilent:
                skipped = machine.skip_tilted_turn()  # a board (or recording) that ends before the extra circle
                if not skipped:
                    raise
                for event in skipped:
                    self._emit(event)
                continue
            step, attempt = machine.state, machine.attempt
            events = machine.feed(batch)
            # Recorded before a Remount the batch causes is handled (its rows are turned with the early ones), and
            # after the feed, which tells which part of the fit each sample went into (the fit_part column).
            self._record(batch, step, attempt, machine.capture.parts(batch))
            for event in events:
                if isinstance(event, Remount):
                    self._remount(event)
                self._emit(event)
        self.board.stop_stream()
        self._writer.flush()
        said = self.board.orientation_check()   # a vehicle's compass mounting, seen over the turn
        if said and "mounted differently" in said:
            self._emit(Warning("fit", "orientation", said))
        if machine.failure is not None:
            self.result.exit_code, self.result.message = machine.failure.exit_code, machine.failure.message
            return None
        self.result.fit = machine.result
        return machine.result

    def _remount(self, event: Remount) -> None:
        """Turn the board's axes by the machine's quarter-turn map, and the rows recorded so far with them."""
        self.board.set_mount(event.matrix)   # every board turns its axes (devices.board.Board)
        r = np.asarray(event.matrix, dtype=float)
        self._writer.close()
        meta = {**self._meta, "mount": f"{event.description} (axes turned by {format_axes(r)})"}
        self._writer = RecordingWriter(self.result.recording_path, extra_columns=RECORDED_COLUMNS, metadata=meta)
        self._last_t = -math.inf
        early, self._early = self._early, []
        for s, step, attempt in early:
            turned = type(s)(s.t, tuple(r @ s.accel), tuple(r @ s.gyro), None if s.mag is None else tuple(r @ s.mag))
            self._record([turned], step, attempt)

    def _save_calibration(self, fit: FitDone) -> None:
        fit.calibration = replace(fit.calibration, device={**board_identity(self.board),
                                                           "address": self.options.address})
        path = self.options.out_dir / f"{self._stem('calibration')}.json"
        fit.calibration.save(path)
        self.result.calibration_path = path

    # --- step 6 -------------------------------------------------------------------------------------------

    def _write(self, fit: FitDone) -> None:
        o = self.options
        if o.dry_run:
            self.result.write = {"written": False, "why": "dry run"}
            self._emit(StepDone("write", self.result.write))
            return
        if o.yes:
            self._emit(StepDone("confirm", {"confirmed": True, "by": "--yes"}))
        else:
            self._emit(Prompt("confirm", "confirm", f"Write this {fit.method} calibration to "
                              f"{self.board.info.name}?", fit.attempt))
            if not self.confirm(fit):
                self.result.write = {"written": False, "why": "declined"}
                self._emit(StepDone("confirm", {"confirmed": False}))
                return
            self._emit(StepDone("confirm", {"confirmed": True}))
        still = self.machine.start_still
        if still is not None:  # the gyro's zero rate measured at rest goes with the calibration (a MotionCal sketch)
            self.board.set_imu_offsets(gyro=still.gyro_bias)
        try:
            done = write_calibration(self.board, fit.calibration, backup_dir=o.out_dir, commit=o.commit,
                                     address=o.address or None, command="calibrate")
        except (DeviceTimeout, BoardError) as exc:  # write_calibration translates the devices layer's errors
            if not isinstance(exc, DeviceTimeout) and not isinstance(exc.__cause__, DeviceTimeout):
                raise
            # It identified and streamed minutes ago, so "is it the right firmware?" is the wrong question now.
            raise BoardError(f"{self.board.info.name} stopped answering after it had identified and streamed; "
                             "nothing was written; check its cable and power (reset it if it froze) and "
                             "start again") from None
        self.result.written = True
        self.result.write = {"written": True, "committed": done.committed, "verified": done.verified,
                             "attempts": done.attempts, "backup": str(done.backup_path)}
        self._emit(StepDone("write", self.result.write))

    # --- step 7 -------------------------------------------------------------------------------------------

    def _verify(self, fit: FitDone) -> None:
        """Stream a few seconds and show the heading the calibration in force gives; compare it with the gyro."""
        cal = fit.calibration
        source = "host (not written)"
        if self.result.written and self.result.write.get("committed"):
            cal = read_calibration(self.board) or cal   # what the board really holds now
            source = "board"
        elif self.result.written:
            source = "staged on the board"
        self._emit(Prompt("verify", "verify", "Point the board in a few directions and check the heading.",
                          fit.attempt))
        self._t_shift = self._last_t + VERIFY_GAP_S
        self.board.start_stream()
        follower = None   # the same live attitude as the turn's, from the first still's figures
        first = None
        headings, yaws = [], []
        last_progress = -math.inf
        while follower is None or follower.t - first < self.options.verify_s:
            batch = self._read()
            if follower is None:
                self._t_shift -= batch[0].t
                first = batch[0].t
                follower = AttitudeFollower(self.machine.start_still, first, self.options.settings.rate_window_s)
            self._record(batch, "verify", fit.attempt)
            for s in batch:
                if s.t <= follower.t and headings:
                    continue
                follower.step(s)
                if s.mag is None:
                    continue
                roll, pitch, yaw = follower.roll, follower.pitch, follower.yaw
                h = float(cal.heading(np.asarray(s.mag), roll, pitch)) if cal.heading_mode == "tilt" else \
                    float(cal.heading(np.asarray(s.mag)))
                headings.append(h)
                yaws.append(yaw)
                if s.t - last_progress >= self.options.settings.progress_every_s:
                    last_progress = s.t
                    self._emit(Progress("verify", s.t, heading_deg=h, yaw_deg=math.degrees(yaw),
                                        mx=s.mag[0], my=s.mag[1]))
        prev = follower.t
        self.board.stop_stream()
        self._writer.flush()
        headings, yaws = np.array(headings), np.array(yaws)
        agree = heading_rms_vs_gyro(headings, yaws) if len(headings) else math.nan
        self.result.verify = {
            "calibration": source, "duration_s": round(prev - first, 3), "readings": len(headings),
            "heading_start_deg": round(float(headings[0]), 2) if len(headings) else None,
            "heading_end_deg": round(float(headings[-1]), 2) if len(headings) else None,
            "turned_deg": round(math.degrees(float(yaws[-1] - yaws[0])), 2) if len(yaws) else None,
            "heading_vs_gyro_rms_deg": round(agree, 3) if math.isfinite(agree) else None,
        }
        self._emit(StepDone("verify", self.result.verify))
        if math.isfinite(agree) and agree > max(10.0, 3 * fit.quality.get("est_heading_rms_deg", 0.0)):
            self._emit(Warning("verify", "verify", f"The corrected heading strays {agree:.1f}° RMS from the gyro "
                               "while verifying; the field may be disturbed here, or the calibration is poor."))

    # --- step 8 -------------------------------------------------------------------------------------------

    def _plot(self, fit: FitDone) -> None:
        if not self.options.plot or fit.fit_result is None:
            return
        try:
            import matplotlib  # noqa: F401  - the optional plot extra: without it the session has no figure
        except ImportError:
            return
        path = self.options.out_dir / f"{self._stem('session')}.png"
        try:
            fitted = self.machine.fitted   # the recording and attitude track the fit used: nothing tracked twice
            save_session_plot(fitted.recording, {"chosen": fit.fit_result}, path, attitude=fitted.track)
        except (MagcalError, ValueError, TypeError):
            return   # the plot is a bonus; the calibration and the recording are what count
        self.result.plot_path = path

    def _summary_sentence(self) -> str:
        r = self.result
        fit = r.fit
        est = fit.quality.get("est_heading_rms_deg")
        label = f" ({fit.verdict.label})" if fit.verdict is not None and fit.verdict.label != "unknown" else ""
        quality = f", estimated heading error {est:.1f}° RMS{label}" if est is not None else ""
        if r.write and r.write.get("written"):
            where = "committed to the board" if r.write["committed"] else "staged on the board (not committed)"
        else:
            where = f"not written to the board ({r.write['why']})" if r.write else "not written to the board"
        return f"Calibrated with {fit.method}{quality}; {where}."


def _str(path) -> str | None:
    return None if path is None else str(path)


def _json_ready(value):
    """Floats rounded and NaN as null, through dicts and lists."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return None if not math.isfinite(v) else v
    if isinstance(value, np.integer):
        return int(value)
    return value
