"""`magcal calibrate DEVICE`: the guided calibration in a terminal.

The session itself is magcal.session (no printing there); this module is its view: a few lines redrawn in place
with ANSI cursor moves when the output is a terminal, plain progress lines otherwise, then a summary (or JSON).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import textwrap
import time
from pathlib import Path

import click
import numpy as np

from magcal.cli_devices import close_quietly, open_device
from magcal.cli_paths import OutputPath
from magcal.confirmation import answer_ahead, confirm_write
from magcal.earth_field import from_location, parse_earth_field
from magcal.errors import Declined, MagcalError, UsageError
from magcal.exit_codes import ExitCode
from magcal.methods import METHOD_NAMES
from magcal.repair import check_board
from magcal.session import GuidedSession, SessionOptions, virtual_hand_for
from magcal.session.coverage import CoverageRing
from magcal.signals import interrupt_on_signals
from magcal.session.events import (STEP_TITLES, STEPS, Failed, FitDone, Identified, Progress, Prompt, Retry,
                                   StepDone, Warning, step_number)

PLAIN_EVERY_S = 1.0     # board seconds between plain progress lines
REDRAW_EVERY_S = 0.05   # wall seconds between redraws of the live lines on a terminal


class TerminalView:
    """Draws session events on `out`; `live` (a terminal) redraws the progress lines in place."""

    def __init__(self, out, live: bool, width: int | None = None):
        self.out = out
        self.live = live
        self.width = width  # None: ask the terminal at each redraw (it may be resized)
        self._live_lines = 0
        self._last_redraw = -math.inf
        self._last_plain = {}
        self._pending = None
        self._fit = None   # the FitDone, for the offsets shown at the confirm step
        self._tilted_in = None   # the attempt in which the tilted circle was asked for

    # --- output primitives --------------------------------------------------------------------------------

    def _write(self, text: str) -> None:
        self.out.write(text)
        self.out.flush()

    def _clear_live(self) -> None:
        if self._live_lines:
            self._write(f"\x1b[{self._live_lines}F\x1b[J")  # up to the first live line, clear to the end
            self._live_lines = 0

    def line(self, text: str = "") -> None:
        """A permanent line (above the live block)."""
        self._clear_live()
        self._write(text + "\n")

    def _columns(self) -> int:
        return self.width or shutil.get_terminal_size((80, 24)).columns

    def _draw_live(self, lines: list[str]) -> None:
        # A line longer than the terminal wraps onto two rows, and moving up by the number of lines would then
        # leave the top row behind on every redraw (the view scrolls): keep each live line within one row.
        width = max(10, self._columns() - 1)
        self._clear_live()
        self._write("".join(line[:width] + "\x1b[K\n" for line in lines))
        self._live_lines = len(lines)

    def close(self) -> None:
        self._flush_pending()
        self._live_lines = 0   # leave the last live lines on screen

    # --- events -------------------------------------------------------------------------------------------

    def __call__(self, event) -> None:
        handler = self.HANDLERS.get(type(event))
        if handler is not None:
            handler(self, event)

    def _on_identified(self, e: Identified) -> None:
        self.line(_step_header("identify"))
        self.line(f"  board      {e.name} ({e.kind})" + (f", firmware {e.firmware}" if e.firmware else "")
                  + (f", uid {e.uid}" if e.uid else ""))
        rates = "/".join(f"{e.rates_hz[s]:g}" for s in e.sensors if s in e.rates_hz)
        self.line(f"  sensors    {', '.join(e.sensors)}" + (f" at {rates} Hz" if rates else ""))
        self.line(f"  holds now  {describe_calibration(e.current)}")

    def _on_prompt(self, e: Prompt) -> None:
        again = f" (attempt {e.attempt})" if e.attempt > 1 and e.step in ("hold_still", "turn") else ""
        part = None
        if e.step == "hold_still":
            self._tilted_in = None
        elif e.step == "tilted_turn":   # the extra circle and the still after it: parts of step 4, not 3 and 4 again
            self._tilted_in, part = e.attempt, 1
        elif e.step == "hold_still_end" and self._tilted_in == e.attempt:
            part = 2
        self.line(f"{_step_header(e.step, part)}{again}")
        if e.step == "confirm":
            self._offsets()
        self.line(f"  >> {e.text}")

    def _offsets(self) -> None:
        for text in offsets_lines(self._fit, self._columns() if self.live else 80):
            self.line(text)

    def _on_progress(self, e: Progress) -> None:
        lines = progress_lines(e, self._columns() if self.live else 80)
        if not lines:
            return
        if self.live:
            self._pending = lines
            now = time.monotonic()
            if now - self._last_redraw >= REDRAW_EVERY_S:
                self._last_redraw = now
                self._draw_live(lines)
            return
        last = self._last_plain.get(e.step, -math.inf)
        self._pending = lines
        if e.t - last >= PLAIN_EVERY_S:
            self._last_plain[e.step] = e.t
            self._flush_pending()

    def _flush_pending(self) -> None:
        """Show the latest progress for good (before a step's result), so its final state stays visible."""
        if self._pending is None:
            return
        if self.live:
            self._draw_live(self._pending)
            self._live_lines = 0
        else:
            self.line("  " + " | ".join(x.strip() for x in self._pending))
        self._pending = None

    def _on_warning(self, e: Warning) -> None:
        self.line(f"  !  {e.text}")

    def _on_retry(self, e: Retry) -> None:
        self.line(f"  x  {e.reason}")
        self.line(f"  -> {e.guidance}")

    def _on_stepdone(self, e: StepDone) -> None:
        text = step_summary(e)
        if text:
            self._flush_pending()
            if e.step == "write" or (e.step == "confirm" and s_by_option(e)):  # steps without a prompt of their own
                self.line(_step_header(e.step))
                if e.step == "confirm":
                    self._offsets()
            self.line(f"  ok {text}")

    def _on_fitdone(self, e: FitDone) -> None:
        self._fit = e
        for text in fit_table(e):
            self.line(text)

    def _on_failed(self, e: Failed) -> None:
        """Nothing here: the failure's sentence ends the session (`magcal: ...` on stderr), once."""
        self._flush_pending()

    HANDLERS = {Identified: _on_identified, Prompt: _on_prompt, Progress: _on_progress, Warning: _on_warning,
                Retry: _on_retry, StepDone: _on_stepdone, FitDone: _on_fitdone, Failed: _on_failed}


def s_by_option(e: StepDone) -> bool:
    """A confirm step that an option answered (--yes): no prompt was shown, so its header is drawn here."""
    return bool(e.summary.get("by"))


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def _step_header(step: str, part: int | None = None) -> str:
    """"Step 3/8  turn ...". The tilted circle and the still after it come after step 4 and are its parts 4.1 and
    4.2, so no number is shown twice in one attempt."""
    if part is None:
        return f"Step {step_number(step)}/{len(STEPS)}  {STEP_TITLES[step]}"
    return f"Step {step_number('hold_still_end')}.{part}/{len(STEPS)}  {STEP_TITLES[step]}"


def describe_calibration(cal) -> str:
    if cal is None:
        return "no calibration (or none it can report)"
    if cal.method == "identity":
        return "no correction (identity calibration)"
    est = cal.quality.get("est_heading_rms_deg")
    when = cal.created[:10] if not cal.created.startswith("1970") else ""
    return (f"{_article(cal.method)} {cal.method} calibration" + (f" from {when}" if when else "")
            + (f", estimated {est:.1f}° RMS" if est else "")
            + ", hard iron " + " ".join(f"{v:.1f}" for v in cal.hard_iron) + " µT")


def progress_lines(e: Progress, width: int = 80) -> list[str]:
    """The live lines of a step, laid out for a terminal `width` columns wide (narrow ones get a shorter ring)."""
    if e.still_s is not None:
        need = e.still_needed_s or 1.0
        n = 20 if width >= 50 else 10
        filled = min(n, round(n * e.still_s / need))
        return [f"  still  [{'#' * filled}{'.' * (n - filled)}]  {e.still_s:4.1f} / {need:.1f} s"]
    if e.step == "verify" and e.heading_deg is not None:
        if width < 50:
            return [f"  heading {e.heading_deg:6.1f}°  gyro {e.yaw_deg:+6.1f}°"]
        return [f"  heading {e.heading_deg:6.1f}°   (turned {e.yaw_deg:+6.1f}° by the gyro)"]
    if e.coverage:
        ring = CoverageRing(len(e.coverage))
        ring.filled = list(e.coverage)
        text = ring.as_text(e.yaw_deg)
        if width < len(text) + 22:  # two sectors per character: the ring still fits a 40-column terminal
            text = "".join(">" if ">" in text[i:i + 2] else "#" if text[i:i + 2] == "##" else
                           "+" if "#" in text[i:i + 2] else "." for i in range(0, len(text), 2))
        # A sector counts once one reading falls in it, so a turn of 342° from yaw -1° already touches all 36
        # (the turn ends there: within close_deg of the start). Say how far it turned, which the yaw shows too.
        covered = ring.covered_deg if e.swept_deg is None else min(ring.covered_deg, e.swept_deg)
        if width < 60:
            return [f"  [{text}] {covered:3.0f}°",
                    f"  yaw {e.yaw_deg:6.1f}°",
                    f"  {e.rate_dps:4.1f}°/s  tilt {e.tilt_deg:4.1f}°"]
        mag = f"   mx {e.mx:6.1f}  my {e.my:6.1f} µT" if e.mx is not None and width >= 90 else ""
        return [f"  ring  [{text}]  {covered:3.0f}/360°",
                f"  yaw {e.yaw_deg:7.1f}°   rate {e.rate_dps:5.1f}°/s   tilt {e.tilt_deg:4.1f}°{mag}"]
    return []


def step_summary(e: StepDone) -> str:
    s = e.summary
    if e.step in ("hold_still", "hold_still_end"):
        bias = " ".join(f"{v:+.2f}" for v in s["gyro_bias_dps"])
        noise = " ".join(f"{v:.2f}" for v in s["gyro_noise_dps"])
        text = f"gyro bias {bias} °/s, gravity {s['gravity_ms2']:.3f} m/s², gyro noise {noise} °/s"
        if "yaw_bias_change_dps" in s:
            text += f", yaw bias changed {s['yaw_bias_change_dps']:.2f} °/s"
        return text
    if e.step == "turn":
        return (f"turned {s['swept_deg']:.0f}° in {s['duration_s']:.1f} s, {s['mag_readings']} readings, "
                f"up to {s['max_rate_dps']:.0f}°/s, tilt {s['tilt_p95_deg']:.1f}° (95th percentile)")
    if e.step == "tilted_turn":
        tilt = f", tipped up {s['tilt_median_deg']:.0f}°" if s.get("tilt_median_deg") is not None else ""
        return f"turned {s['swept_deg']:.0f}° in {s['duration_s']:.1f} s{tilt}, {s['mag_readings']} readings"
    if e.step == "write":
        if not s.get("written"):
            return f"nothing written to the board ({s.get('why')})"
        how = "and committed" if s["committed"] else "(staged, not committed)"
        return f"written {how}, read back and verified; backup of the previous calibration: {s['backup']}"
    if e.step == "verify":
        if not s.get("readings"):
            return "no magnetometer readings while verifying"
        rms = s["heading_vs_gyro_rms_deg"]
        return (f"heading {s['heading_start_deg']:.1f}° -> {s['heading_end_deg']:.1f}° while the gyro turned "
                f"{s['turned_deg']:+.1f}°; heading follows the gyro to {rms:.1f}° RMS ({s['calibration']})")
    if e.step == "confirm":
        if s.get("by"):
            return f"confirmed by {s['by']}"
        return "confirmed" if s.get("confirmed") else "not confirmed: nothing written"
    return ""


def fit_table(e: FitDone) -> list[str]:
    """Every method's figures, each unit in a column of its own (the residuals are in µT or in degrees)."""
    lines = [_step_header("fit"), f"  {'method':<13}{'heading error':>14} {'':<3}{'fit residual':>13} {'':<4}"]
    for row in e.table:
        est, est_unit = (f"{row['est_heading_rms_deg']:.1f}", "°") if row.get("est_heading_rms_deg") is not None \
            else ("-", "")
        if row.get("fit_residual") is not None:
            res, res_unit = f"{row['fit_residual']:.2f}", _unit(row.get("fit_residual_unit"))
        else:
            res, res_unit = "none", ""
        note = ("  <- chosen" if row["chosen"] else "  the board cannot hold it" if not row["board_can_hold"]
                else "  refused by a gate" if row["refused"] else "")
        lines.append(f"  {row['method']:<13}{est:>14} {est_unit:<3}{res:>13} {res_unit:<4}{note}".rstrip())
    lines.append(f"  auto picked {e.reason}" if e.reason else f"  method {e.method}, as asked")
    if e.verdict is not None:
        lines.append(f"  verdict    {e.verdict.label}: {e.verdict.reason}")
    return lines


def _unit(text) -> str:
    return {"uT": "µT", "deg": "°"}.get(text or "", text or "")


def offsets_lines(fit: FitDone | None, width: int = 80) -> list[str]:
    """What will be written: hard iron, soft iron and field of the chosen calibration.

    The user approves these numbers, so no line may be longer than the terminal (`width` columns): a terminal
    breaks a long line wherever the edge falls, mid-number. Narrow terminals get each label on a line of its own
    and the numbers below it, wrapped between numbers only.
    """
    if fit is None:
        return []
    cal = fit.calibration
    hard = [f"{v:7.2f}" for v in cal.hard_iron]
    soft = [[f"{v:7.4f}" for v in row] for row in cal.soft_iron]
    field = getattr(cal, "field_uT", None)
    field = field if field is not None and math.isfinite(field) else None
    deviation = [f"{v:.2f}" for v in cal.deviation] if np.any(np.asarray(getattr(cal, "deviation", ()),
                                                                         dtype=float)) else None
    if width >= 60:
        lines = ["  to write   hard iron " + " ".join(hard) + " µT"]
        for i, row in enumerate(soft):
            lines.append(f"  {'':<10} {'soft iron' if i == 0 else '':<9} " + " ".join(row))
        if field is not None:
            lines.append(f"  {'':<10} field     {field:7.2f} µT")
        if deviation:
            lines.append(f"  {'':<10} deviation " + " ".join(deviation) + " °")
        return lines
    room = max(8, width - 1)
    lines = ["  to write", "  hard iron (µT)", *_numbers(hard, room), "  soft iron"]
    for row in soft:
        lines += _numbers(row, room)
    if field is not None:
        lines.append(f"  field {field:.2f} µT")
    if deviation:
        lines += ["  deviation (°)", *_numbers(deviation, room)]
    return lines


def _numbers(values: list[str], width: int) -> list[str]:
    """Numbers indented by four, as many to a line as fit in `width` columns, never split."""
    return textwrap.wrap(" ".join(v.strip() for v in values), width=width, initial_indent="    ",
                         subsequent_indent="    ", break_long_words=False, break_on_hyphens=False)


def summary_lines(result) -> list[str]:
    """The final message (a failure's goes to stderr instead) and the paths of the files kept."""
    lines = [] if result.exit_code else [result.message]
    for label, path in (("recording", result.recording_path), ("calibration", result.calibration_path),
                        ("backup", (result.write or {}).get("backup")), ("plot", result.plot_path)):
        if path:
            lines.append(f"  {label:<12} {path}")
    return lines


def _parse_sim_hand(text: str) -> list[dict]:
    """'rate_dps=120;degrees=200;' -> one dict per attempt (an empty item is a good turn)."""
    plans = []
    for item in text.split(";"):
        plan = {}
        for part in filter(None, (p.strip() for p in item.split(","))):
            key, _, value = part.partition("=")
            if key not in ("degrees", "rate_dps", "roll", "pitch"):
                raise UsageError(f"--sim-hand takes degrees=, rate_dps=, roll= and pitch=, not {part!r}.")
            try:
                plan[key] = float(value)
            except ValueError:
                raise UsageError(f"--sim-hand needs a number in {part!r}.") from None
        plans.append(plan)
    return plans


def _make_out_dir(path: Path) -> None:
    """The session folder, made before the board is opened: a bad --out is the user's to fix (exit 2), not the
    board's."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        what = "is a file, not a folder" if path.exists() and not path.is_dir() else \
            f"cannot be created ({exc.strerror or exc})"
        raise UsageError(f"The --out folder {path} {what}; choose another --out.") from None


@click.command("calibrate")
@click.argument("device")
@click.option("-y", "--yes", is_flag=True, help="Write the calibration without asking.")
@click.option("--json", "as_json", is_flag=True,
              help="Print the final result as JSON on stdout (the live view goes to stderr).")
@click.option("--method", type=click.Choice(METHOD_NAMES),
              default="auto", show_default=True, help="Fit method; auto picks by cross-validation against the gyro.")
@click.option("--dry-run", is_flag=True, help="Fit and verify, but write nothing to the board.")
@click.option("--no-commit", is_flag=True, help="Stage the calibration on the board without making it persistent.")
@click.option("--out", "out_dir", type=OutputPath(file_okay=False), default="magcal-sessions", show_default=True,
              help="Directory for the session recording, the calibration JSON, the backup and the plot.")
@click.option("--verify-time", "verify_s", type=click.FloatRange(min=0.5, max=600), default=5.0, show_default=True,
              help="Seconds of streaming with the new calibration at the end.")
@click.option("--earth-field", "earth_field", metavar="STRENGTH_uT,DIP_deg",
              help="The Earth's field here: gives a level turn its vertical hard iron (3-D calibration).")
@click.option("--location", metavar="LAT,LON[,ALT_km]",
              help="Where you are: the Earth's field from the World Magnetic Model, instead of --earth-field.")
@click.option("--sim-hand", default=None, hidden=True,
              help="sim:// only: the virtual user's turn per attempt, e.g. 'rate_dps=120;' (too fast, then good).")
@click.pass_context
def calibrate_command(ctx, device, yes, as_json, method, dry_run, no_commit, out_dir, verify_s, earth_field, location,
                      sim_hand):
    """Calibrate a board: hold still, turn, write back, verify.

    Connects and identifies the board, measures the gyro bias while it is held still, follows one slow full turn
    with a live coverage ring, fits (auto plus a table of every method), backs up the board's calibration, writes
    the new one, reads it back, commits it and verifies the corrected heading.

    DEVICE is a serial port, hid://, i2c://, mavlink://, sim:// or replay:// address. Against sim:// the simulated
    user follows the prompts, so the whole session runs by itself.

    Without --yes (or --dry-run) and with no terminal to confirm on, it refuses at once, before any work.
    Ctrl-C, SIGTERM and SIGHUP end it alike (exit 130): a write in progress is put back, and after the commit
    the message says that the new calibration is in force and where the backup is. After SIGKILL or a board that
    died mid-write, the next run against the board finds the write journal and offers to finish or revert it
    (with --yes and no terminal it reverts).

    Exit codes (README "Exit codes"): 0 calibrated, 1 calibration refused after the retries, 2 usage error (or
    no terminal to confirm on: pass --yes), 3 board error, 4 write declined, 70 a bug in magcal (a crash), 130
    interrupted, 141 the output pipe was closed. The session
    recording is kept in --out in every case.
    """
    with interrupt_on_signals():  # SIGTERM and SIGHUP end it as Ctrl-C does, from the first line on
        _calibrate(ctx, device, yes, as_json, method, dry_run, no_commit, out_dir, verify_s, earth_field, location,
                   sim_hand)


def _calibrate(ctx, device, yes, as_json, method, dry_run, no_commit, out_dir, verify_s, earth_field, location,
               sim_hand):
    out = sys.stderr if as_json else sys.stdout
    view = TerminalView(out, live=out.isatty())
    if earth_field and location:
        raise UsageError("give either --earth-field or --location, not both.")
    field = parse_earth_field(earth_field) if earth_field else from_location(location) if location else None
    plans = _parse_sim_hand(sim_hand) if sim_hand else None
    answer = None if yes or dry_run else answer_ahead("The calibration was not written to the board", err=as_json)
    _make_out_dir(Path(out_dir))
    board = open_device(device)
    hand = virtual_hand_for(board, plans)
    if plans and hand is None:
        close_quietly(board)
        raise UsageError("--sim-hand needs a sim:// board.")
    try:
        if not dry_run:  # a write cut short before (SIGKILL, a board that died) is settled before any work
            check_board(board, address=device, purpose="calibrate", yes=yes)
    except BaseException:
        close_quietly(board)
        raise

    def confirm(fit) -> bool:
        """Yes or no; no one to ask raises ConfirmationUnavailable (exit 2), which ends the session there."""
        view.close()
        try:
            confirm_write("  Write this calibration to the board?", yes=False, err=as_json,
                          what="The calibration was not written to the board", answer=answer)
        except Declined:
            return False
        return True

    options = SessionOptions(method=method, yes=yes, dry_run=dry_run, commit=not no_commit, out_dir=Path(out_dir),
                             verify_s=verify_s, address=device, earth_field=field)
    try:
        session = GuidedSession(board, options, listener=view, confirm=confirm, hand=hand)
    except MagcalError:   # e.g. a method this board cannot hold: the group reports it
        close_quietly(board)
        raise
    try:
        result = session.run()
    finally:
        view.close()
        close_quietly(board)
    if result.exit_code == 0 and (result.write or {}).get("why") == "declined":
        result.exit_code = ExitCode.DECLINED  # the same code as a declined `flash` or `restore`
    if as_json:
        click.echo(json.dumps(result.to_json(), indent=2))
    else:
        view.line()
        for text in summary_lines(result):
            view.line(text)
    if result.exit_code:
        click.echo(f"magcal: {result.message}", err=True)
        ctx.exit(result.exit_code)


COMMAND = calibrate_command
