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
auto (picks one by cross-validation against the gyro). Quality gates live in magcal.fit.quality; a refusal
raises CalibrationRefused unless force=True.
"""

from __future__ import annotations

from magcal.errors import UsageError
from magcal.fit import auto, conventional, ellipsoid, joint, linear, sinusoidal
from magcal.fit.common import FitData, FitInputError, FitResult, prepare
from magcal.threads import single_threaded_blas

# Most general first: auto tries them in this order and, forced with everything refused, uses the first.
DATA_FITS = {
    "joint": joint.fit_from_data,
    "ellipsoid": ellipsoid.fit_from_data,
    "sinusoidal": sinusoidal.fit_from_data,
    "linear": linear.fit_from_data,
    "conventional": conventional.fit_from_data,
}

METHODS = {
    "auto": auto.fit_auto,
    "conventional": conventional.fit_conventional,
    "linear": linear.fit_linear,
    "sinusoidal": sinusoidal.fit_sinusoidal,
    "ellipsoid": ellipsoid.fit_ellipsoid,
    "joint": joint.fit_joint,
}


class UnknownMethodError(UsageError, ValueError):
    """The method name is not one of METHODS."""


@single_threaded_blas()
def fit(rec, method: str = "auto", attitude=None, force: bool = False, gyro_bias=None, current=None,
        earth_field=None, deviation: bool = True) -> FitResult:
    """Fit `rec` with the named method; attitude (AttitudeTrack) is tracked from the recording when None, with
    `gyro_bias` (rad/s) or the bias estimated from the recording when that is None too.

    `current` is the calibration the board holds now (identity for a raw recording). The result replaces it only
    when clearly better on the recording's own evidence (`magcal.fit.auto`); otherwise the result is `current`,
    with method "identity" or "current" and a reason saying so. force=True takes the fitted calibration anyway.
    `earth_field` (magcal.earth_field.EarthField) gives a level turn its vertical hard iron; deviation=False
    drops the deviation curve (for a board that cannot store one).
    """
    if method not in METHODS:
        raise UnknownMethodError(f"unknown fit method {method!r}; choose one of {', '.join(METHODS)}.")
    data = prepare(rec, attitude, gyro_bias)
    if method == "auto":
        result = auto.fit_from_data(data, force, current=current, earth_field=earth_field, deviation=deviation)
    else:
        result = auto.fit_from_data(data, force, candidates=[method], current=current, refuse_like_the_method=True,
                                    earth_field=earth_field, deviation=deviation)
    if data.gyro_bias is not None:
        result.quality.setdefault("gyro_bias_from_still", float(data.gyro_bias.source == "still"))
    result.gyro_bias = data.gyro_bias
    return result


__all__ = ["DATA_FITS", "FitData", "FitInputError", "FitResult", "METHODS", "UnknownMethodError", "fit", "prepare"]
