"""Each method's fit function, under its name in `magcal.methods` (a method is the module of its name)."""

from __future__ import annotations

from magcal.fit import conventional, ellipsoid, joint, linear, sinusoidal
from magcal.fit.common import FitResult
from magcal.fit.preparation import prepare
from magcal.methods import FITTED_NAMES

_BY_MODULE = {module.__name__.rsplit(".", 1)[1]: module for module in (conventional, linear, sinusoidal, ellipsoid,
                                                                       joint)}
if set(_BY_MODULE) != set(FITTED_NAMES):  # a method added to one list and not the other must not start at all
    raise ImportError(f"magcal.methods lists {FITTED_NAMES} but magcal.fit has {tuple(_BY_MODULE)}")

# name -> fit_from_data(data, force=False) -> FitResult, most general first (the order of magcal.methods.FITTED)
DATA_FITS = {name: _BY_MODULE[name].fit_from_data for name in FITTED_NAMES}


def on_recording(fit_from_data):
    """`fit_from_data` for a whole recording: fit(rec, attitude=None, force=False, **options), the attitude
    tracked from the recording when None (`preparation.prepare`)."""

    def fit_recording(rec, attitude=None, force: bool = False, **options) -> FitResult:
        return fit_from_data(prepare(rec, attitude), force, **options)

    return fit_recording


# name -> fit(rec, attitude=None, force=False, **the method's options) -> FitResult, for a whole recording
RECORDING_FITS = {name: on_recording(DATA_FITS[name]) for name in FITTED_NAMES}
