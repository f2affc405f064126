"""Figures of a calibration turn, after the paper's Figs. 1-5, as one PNG with three panels:

    (a) mx-my before and after correction: the raw ellipse and the corrected circle (Fig. 1).
    (b) heading against the rotation angle phi (the attitude filter's yaw): the raw azimuth, each method's
        corrected heading and the gyro line psi0 + phi (Figs. 2-4, left).
    (c) each method's heading error against phi: against `heading_true` when the recording has it, else the
        deviation from that method's own gyro line (Figs. 2-3, right).

matplotlib is an optional extra (`pip install 'magcal-board[plot]'`), imported only when a figure is drawn. The figure
is rendered by the Agg canvas directly, never through pyplot, so no display and no global backend are touched.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from magcal.angles import wrap_180, wrap_360
from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused, UsageError
from magcal.fit import DATA_FITS, METHODS, UnknownMethodError, auto, prepare
from magcal.fit.common import FitData, FitResult, calibration_heading, gyro_offset_deg, heading_2d
from magcal.outputs import open_atomic
from magcal.methods import PAPER_ORDER

# The paper's methods first, then the 3-D ones; "auto" is left out by default because it repeats one of these.
DEFAULT_METHODS = PAPER_ORDER
FIGURE_SIZE_IN = (17.0, 6.8)
DPI = 100
RAW_COLOUR = "0.55"
GYRO_COLOUR = "black"
# One colour per method in every panel and every figure, so a reader learns them once.
METHOD_COLOURS = {
    "conventional": "tab:orange",
    "linear": "tab:green",
    "sinusoidal": "tab:purple",
    "ellipsoid": "tab:brown",
    "joint": "tab:blue",
    "auto": "tab:cyan",
    "calibration": "tab:red",
}


class PlotUnavailableError(UsageError):
    """matplotlib (the optional `plot` extra) is not installed."""


@dataclass
class HeadingCurve:
    """One corrected heading series of the figure, per magnetometer row."""

    key: str  # the method name (or "calibration"), for the report
    label: str  # the legend text
    colour: str
    heading: np.ndarray  # (M,) deg [0, 360)
    gyro_line: np.ndarray  # (M,) deg [0, 360): psi0 + phi lined up with this heading


@dataclass
class PlotReport:
    """What a figure shows: where it went, the methods drawn, those forced past a gate, those left out and why."""

    path: Path
    methods: list[str]
    gated: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    reference: str = "gyro"  # "heading_true" or "gyro": what panel (c) measures the error against
    rms_deg: dict[str, float] = field(default_factory=dict)  # panel (c): RMS error per method, "raw", "calibration"


# ---------------------------------------------------------------------------------------------------------------
# Public entry points


def plot_recording(rec, path, calibration: Calibration | None = None, methods=None, attitude=None) -> PlotReport:
    """Fit `methods` (default: DEFAULT_METHODS) to `rec` and write the three-panel figure to `path` (PNG).

    Panel (a) corrects with `calibration` when given, else with the auto fit's. Methods refused by a quality gate
    are fitted anyway (force=True) and labelled "(gated)"; a method that cannot give any calibration is left out
    and named in the report. `attitude` (an AttitudeTrack of `rec`) saves running the attitude filter again.
    """
    figure_classes()  # fail before the slow part when matplotlib is missing
    names = _method_names(methods)
    data = prepare(rec, attitude)
    results, skipped = {}, {}
    for name in names:
        try:
            results[name] = _fit_forced(data, name)
        except CalibrationRefused as exc:
            skipped[name] = str(exc)
    curves = [_curve_of(name, result, data) for name, result in results.items()]
    if calibration is not None:
        shown = _curve_of_calibration(calibration, f"calibration file ({calibration.method})", data)
        curves.append(shown)
        shown_cal, shown_label, gyro = calibration, shown.label, shown.gyro_line
    else:
        chosen = results.get("auto") or _auto_or_none(data)
        shown_cal = chosen.calibration if chosen else None
        shown_label = f"auto fit ({chosen.method})" if chosen else ""
        gyro = _gyro_line(chosen.heading, chosen.gyro_heading, data) if chosen else None
    report = _draw(rec, data, shown_cal, shown_label, curves, gyro, path)
    report.methods = list(results)
    report.gated = [name for name, result in results.items() if result.warnings]
    report.skipped = skipped
    return report


def save_session_plot(rec, fit_results: dict[str, FitResult], path, attitude=None) -> PlotReport:
    """The figure of a guided session that has already fitted: `fit_results` maps a label to its FitResult.

    The first entry is the chosen calibration (panel (a)); every entry gets a heading and an error curve.
    Each result must belong to this recording (one heading per magnetometer row).
    """
    figure_classes()
    if not fit_results:
        raise UsageError("save_session_plot needs at least one fit result to draw.")
    data = prepare(rec, attitude)
    for label, result in fit_results.items():
        if len(result.heading) != len(data):
            raise UsageError(f"the fit result {label!r} has {len(result.heading)} headings but the recording has "
                             f"{len(data)} magnetometer readings; plot a result with the recording it was fitted to.")
    first_label, first = next(iter(fit_results.items()))
    curves = [_curve_of(label, result, data) for label, result in fit_results.items()]
    report = _draw(rec, data, first.calibration, f"{first_label} ({first.method})", curves, curves[0].gyro_line,
                   path)
    report.methods = list(fit_results)
    report.gated = [label for label, result in fit_results.items() if result.warnings]
    return report


def figure_classes():
    """(Figure, FigureCanvasAgg), imported on first use; a one-sentence UsageError when matplotlib is missing."""
    try:  # matplotlib is the optional `plot` extra, so it is imported here, where a figure is wanted
        import matplotlib  # noqa: F401  (first, so a blocked or missing package fails even if submodules are cached)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotUnavailableError("plotting needs matplotlib, which is not installed; install it with "
                                   "`pip install 'magcal-board[plot]'`.") from None
    return Figure, FigureCanvasAgg


# ---------------------------------------------------------------------------------------------------------------
# Fitting and the curves


def _method_names(methods) -> list[str]:
    names = list(DEFAULT_METHODS if methods is None else methods)
    if not names:
        raise UsageError("no methods to plot; name at least one of " + ", ".join(METHODS) + ".")
    for name in names:
        if name not in METHODS:
            raise UnknownMethodError(f"unknown fit method {name!r}; choose one of {', '.join(METHODS)}.")
    return list(dict.fromkeys(names))  # each once, in the order given


def _fit_forced(data: FitData, name: str) -> FitResult:
    """Fit past the quality gates (their refusals become result.warnings); only an impossible fit raises."""
    if name == "auto":
        return auto.fit_from_data(data, force=True)
    return DATA_FITS[name](data, force=True)


def _auto_or_none(data: FitData) -> FitResult | None:
    try:
        return auto.fit_from_data(data, force=True)
    except CalibrationRefused:
        return None


def _curve_of(label: str, result: FitResult, data: FitData) -> HeadingCurve:
    name = f"auto → {result.method}" if label == "auto" else label
    if result.warnings:
        name += " (gated)"
    colour = METHOD_COLOURS.get(label, METHOD_COLOURS.get(result.method, "tab:gray"))
    return HeadingCurve(label, name, colour, result.heading, _gyro_line(result.heading, result.gyro_heading, data))


def _curve_of_calibration(cal: Calibration, label: str, data: FitData) -> HeadingCurve:
    heading = calibration_heading(cal, data)
    return HeadingCurve("calibration", label, METHOD_COLOURS["calibration"], heading, _gyro_line(heading, None, data))


def _gyro_line(heading, gyro_heading, data: FitData) -> np.ndarray:
    """The fit's own gyro line when it has one, else the start heading that best lines the gyro up with it."""
    if gyro_heading is not None:
        return wrap_360(np.asarray(gyro_heading, dtype=float))
    psi0 = gyro_offset_deg(heading, data.yaw, data.weight)
    return wrap_360(psi0 + np.degrees(data.yaw))


def _true_heading(rec, rows) -> np.ndarray | None:
    """heading_true at the magnetometer rows, when the recording has a usable one."""
    if "heading_true" not in rec.extra:
        return None
    try:
        truth = np.asarray(rec.extra["heading_true"][rows], dtype=float)
    except (TypeError, ValueError):
        return None
    return truth if np.isfinite(truth).any() else None


def _rms(err) -> float:
    ok = np.isfinite(err)
    return float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else float("nan")


def _break_wraps(x, y):
    """Insert NaN where a [0, 360) series wraps, so a line does not cut across the panel."""
    jumps = np.flatnonzero(np.abs(np.diff(y)) > 180.0) + 1
    return np.insert(x, jumps, np.nan), np.insert(y, jumps, np.nan)


# ---------------------------------------------------------------------------------------------------------------
# Drawing


def _draw(rec, data: FitData, cal: Calibration | None, cal_label: str, curves: list[HeadingCurve], gyro,
          path) -> PlotReport:
    """gyro: the gyro line psi0 + phi of the calibration shown in panel (a), or None when there is none."""
    figure, canvas_class = figure_classes()
    fig = figure(figsize=FIGURE_SIZE_IN, dpi=DPI, layout="constrained")
    canvas_class(fig)
    ax_mag, ax_heading, ax_error = fig.subplots(1, 3, width_ratios=[1.0, 1.25, 1.25])
    phi = np.degrees(data.yaw)
    rows = np.flatnonzero(rec.has_mag)
    truth = _true_heading(rec, rows)

    _draw_field(ax_mag, data, cal, cal_label)
    _draw_headings(ax_heading, phi, heading_2d(data.mag), curves, gyro)
    rms = _draw_errors(ax_error, data, heading_2d(data.mag), curves, truth)

    name = Path(rec.source).name
    turn = float(np.ptp(phi)) if len(phi) else 0.0
    fig.suptitle(f"{name} — {len(data)} magnetometer readings, turn of {turn:.0f}°", fontsize=13)
    path = Path(path)
    with open_atomic(path, binary=True) as out:  # refuses a device or FIFO; a failed write leaves the old file
        fig.savefig(out, format="png")
    return PlotReport(path, [], reference="heading_true" if truth is not None else "gyro", rms_deg=rms)


def _draw_field(ax, data: FitData, cal: Calibration | None, cal_label: str) -> None:
    raw = data.mag
    ax.plot(raw[:, 0], raw[:, 1], ".", ms=2, color=RAW_COLOUR, label="raw")
    if cal is not None:
        corrected = cal.correct(raw)
        ax.plot(corrected[:, 0], corrected[:, 1], ".", ms=2, color=METHOD_COLOURS["calibration"],
                label=f"corrected: {cal_label}")
        radius = float(np.median(np.hypot(corrected[:, 0], corrected[:, 1])))
        angle = np.linspace(0, 2 * np.pi, 361)
        ax.plot(radius * np.cos(angle), radius * np.sin(angle), "--", lw=1, color="black",
                label=f"circle r = {radius:.1f} µT")
        ax.plot(*cal.hard_iron[:2], "+", ms=12, mew=2, color=RAW_COLOUR,
                label=f"raw centre = hard iron ({cal.hard_iron[0]:.1f}, {cal.hard_iron[1]:.1f}) µT")
    ax.plot(0, 0, "+", ms=12, mew=2, color="black")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("mx (forward), µT")
    ax.set_ylabel("my (right), µT")
    ax.set_title("(a) field in the board's x-y plane")
    ax.grid(alpha=0.3)
    _legend_below(ax)


def _draw_headings(ax, phi, raw_heading, curves: list[HeadingCurve], gyro) -> None:
    ax.plot(*_break_wraps(phi, raw_heading), color=RAW_COLOUR, lw=1.2, label="raw azimuth")
    for curve in curves:
        ax.plot(*_break_wraps(phi, curve.heading), color=curve.colour, lw=1.0, label=curve.label)
    if gyro is not None:
        psi0 = float(wrap_360(gyro[0] - phi[0]))
        ax.plot(*_break_wraps(phi, gyro), "--", color=GYRO_COLOUR, lw=1.0,
                label=f"gyro: ψ0 + φ (ψ0 = {psi0:.1f}°)")
    ax.set_xlabel("rotation angle φ (gyro/EKF yaw), deg")
    ax.set_ylabel("heading, deg clockwise from magnetic north")
    ax.set_yticks(np.arange(0, 361, 45))
    ax.set_ylim(0, 360)
    ax.set_title("(b) heading against rotation angle")
    ax.grid(alpha=0.3)
    _legend_below(ax)


def _draw_errors(ax, data: FitData, raw_heading, curves: list[HeadingCurve], truth) -> dict[str, float]:
    """Without a true heading, each series is measured against its own best-aligned gyro line, as the fits'
    est_heading_rms_deg is: the gyro knows the turn, not where north is."""
    phi = np.degrees(data.yaw)
    reference = "heading_true" if truth is not None else "the gyro line"
    raw_err = wrap_180(raw_heading - (truth if truth is not None else _gyro_line(raw_heading, None, data)))
    rms = {"raw": _rms(raw_err)}
    ax.plot(phi, raw_err, color=RAW_COLOUR, lw=1.0, label=f"raw azimuth ({rms['raw']:.1f}° RMS)")
    for curve in curves:
        err = wrap_180(curve.heading - (truth if truth is not None else curve.gyro_line))
        rms[curve.key] = _rms(err)
        ax.plot(phi, err, color=curve.colour, lw=1.0, label=f"{curve.label} ({rms[curve.key]:.1f}° RMS)")
    ax.axhline(0, color="black", lw=0.8)
    if truth is None:
        ax.text(0.01, 0.01, "no heading_true: each line is measured against its own gyro line\n"
                "(the linear fit is its gyro line, so it shows 0 by construction)",
                transform=ax.transAxes, fontsize=8, va="bottom", color="0.3")
    ax.set_xlabel("rotation angle φ (gyro/EKF yaw), deg")
    ax.set_ylabel(f"heading error against {reference}, deg")
    ax.set_title(f"(c) heading error against {reference}")
    ax.grid(alpha=0.3)
    _legend_below(ax)
    return rms


def _legend_below(ax) -> None:
    """A legend under the panel, where it hides no data; dot markers enlarged so their colour reads."""
    legend = ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2, fontsize=9, frameon=False)
    for handle in legend.legend_handles:  # matplotlib >= 3.7
        if getattr(handle, "get_marker", lambda: None)() == ".":
            handle.set_markersize(10)
