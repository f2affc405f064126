"""Calibration methods: each fits a Recording and its attitude track and returns a FitResult.

    from magcal.fit import fit, METHODS, FitResult
    result = fit(rec, method="auto", attitude=None, force=False)
    result.calibration   # Calibration (magcal.calibration)
    result.t             # (M,) times of the magnetometer rows
    result.heading       # (M,) deg [0, 360): the fitting session's own corrected heading per magnetometer row
    result.method        # the method actually used ("auto" resolves to one)
    result.reason        # for auto: one sentence why it picked what it picked; else ""
    result.quality       # dict of quality figures (floats)
    result.warnings      # quality gates overridden by force=True
    result.gyro_heading  # (M,) deg or None: the fit's gyro-based heading (start heading + rotation angle)

Methods (one module each): conventional (ellipse to circle, 2-D), linear (paper eq. 5-6), sinusoidal (paper
eq. 7), ellipsoid (3-D hard + soft iron), joint (magnetometer and gyro track together, docs/joint_fit.md) and
auto (picks one by cross-validation against the gyro). Their names, and what each assumes, are magcal.methods;
each name's fit function is magcal.fit.registry. magcal.fit.session_fit fits every method once on a recording,
scores them (magcal.fit.judge) and chooses: `fit`, `calibrate`, `compare` and `evaluate` all go through it.
Quality gates live in magcal.fit.quality; a refusal raises CalibrationRefused unless force=True.
"""

from __future__ import annotations

from magcal.errors import UsageError
from magcal.fit import auto
from magcal.fit.common import FitData, FitInputError, FitResult
from magcal.fit.preparation import FitInput, fit_input, prepare
from magcal.fit.registry import DATA_FITS, RECORDING_FITS
from magcal.fit.session_fit import SessionFit, fit_input_session, fit_session
from magcal.methods import AUTO, METHOD_NAMES
from magcal.threads import single_threaded_blas

# name -> fit_<name>(rec, attitude=None, force=False), in the order --method lists them
METHODS = {name: auto.fit_auto if name == AUTO.name else RECORDING_FITS[name] for name in METHOD_NAMES}


class UnknownMethodError(UsageError, ValueError):
    """The method name is not one of METHODS."""


def check_method(method: str) -> None:
    if method not in METHODS:
        raise UnknownMethodError(f"unknown fit method {method!r}; choose one of {', '.join(METHODS)}.")


@single_threaded_blas()
def fit(rec, method: str = "auto", attitude=None, force: bool = False, gyro_bias=None, current=None,
        earth_field=None, deviation: bool = True) -> FitResult:
    """Fit `rec` with the named method; attitude (AttitudeTrack) is tracked from the recording when None, with
    `gyro_bias` (rad/s) or the bias estimated from the recording when that is None too.

    `current` is the calibration the board holds now (identity for a raw recording). The result replaces it only
    when clearly better on the recording's own evidence (`magcal.fit.session_fit`); otherwise the result is
    `current`, with method "identity" or "current" and a reason saying so. force=True takes the fitted calibration
    anyway. `earth_field` (magcal.earth_field.EarthField) gives a level turn its vertical hard iron;
    deviation=False drops the deviation curve (for a board that cannot store one). A `magcal calibrate` session
    recording is fitted on the rows and parts its session fitted (`magcal.fit.preparation`).
    """
    check_method(method)
    inp = fit_input(rec, attitude, gyro_bias)
    data = inp.data
    result = fit_input_session(inp, method, force=force, current=current, earth_field=earth_field,
                               deviation=deviation).result()
    if data.gyro_bias is not None:
        result.quality.setdefault("gyro_bias_from_still", float(data.gyro_bias.source == "still"))
    result.gyro_bias = data.gyro_bias
    return result


__all__ = ["DATA_FITS", "FitData", "FitInput", "FitInputError", "FitResult", "METHODS", "SessionFit",
           "UnknownMethodError", "check_method", "fit", "fit_input", "fit_input_session", "fit_session", "prepare"]
